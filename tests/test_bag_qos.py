"""QoS between rclpy and the rosbag2 profile dicts of a bag: recorder side and replay side."""

from __future__ import annotations

import pytest
from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from wim_msgs_py.bag import BagFormatError, TopicInfo, qos_profile
from wim_msgs_py.bag.metadata import INFINITE_SEC_NSEC, normalize_qos, qos_text
from wim_msgs_py.recorder import qos_to_dict, request_qos
from wim_msgs_py.replay import DEFAULT_DEPTH, offer_qos
from wim_msgs_py.topics import SITE


@pytest.mark.parametrize("reliability", [ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT])
@pytest.mark.parametrize("durability", [DurabilityPolicy.VOLATILE,
                                        DurabilityPolicy.TRANSIENT_LOCAL])
def test_profile_round_trips_through_the_bag_dict(reliability, durability):
    profile = QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=7, reliability=reliability, durability=durability,
        deadline=Duration(seconds=2, nanoseconds=5), lifespan=Duration(nanoseconds=123),
        liveliness=LivelinessPolicy.MANUAL_BY_TOPIC,
        liveliness_lease_duration=Duration(seconds=9),
    )
    as_dict = qos_to_dict(profile)
    assert as_dict["deadline"] == {"sec": 2, "nsec": 5}
    back = offer_qos(TopicInfo("/x", "std_msgs/msg/String", (as_dict,)))
    for attr in ("history", "depth", "reliability", "durability", "deadline", "lifespan",
                 "liveliness", "liveliness_lease_duration", "avoid_ros_namespace_conventions"):
        assert getattr(back, attr) == getattr(profile, attr), attr


def test_unknown_history_from_dds_gets_the_contract_depth():
    dds_offer = qos_profile(history="unknown", depth=0, durability="transient_local")
    site = offer_qos(TopicInfo("/wim/site", "std_msgs/msg/String", (dds_offer,)))
    assert (site.history, site.depth) == (HistoryPolicy.KEEP_LAST, SITE.qos.depth)
    assert site.durability == DurabilityPolicy.TRANSIENT_LOCAL
    other = offer_qos(TopicInfo("/elsewhere", "std_msgs/msg/String", (dds_offer,)))
    assert other.depth == DEFAULT_DEPTH


def test_mixed_or_missing_offers_fall_back_to_the_default():
    mixed = (qos_profile(), qos_profile(reliability="best_effort"))
    for offers in (mixed, ()):
        qos = offer_qos(TopicInfo("/x", "std_msgs/msg/String", offers))
        assert qos.reliability == ReliabilityPolicy.RELIABLE
        assert qos.durability == DurabilityPolicy.VOLATILE


def test_request_matches_every_offer():
    reliable = qos_profile()
    best = qos_profile(reliability="best_effort", durability="transient_local")
    latched = qos_profile(durability="transient_local")
    assert request_qos([reliable]).reliability == ReliabilityPolicy.RELIABLE
    assert request_qos([reliable, best]).reliability == ReliabilityPolicy.BEST_EFFORT
    assert request_qos([latched, best]).durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert request_qos([latched, reliable]).durability == DurabilityPolicy.VOLATILE


def test_v8_integer_policies_are_read_as_names():
    v8 = {**qos_profile(), "history": 1, "reliability": 2, "durability": 1, "liveliness": 1}
    p = normalize_qos(v8, "qos")
    assert (p["history"], p["reliability"], p["durability"], p["liveliness"]) == (
        "keep_last", "best_effort", "transient_local", "automatic")


def test_bad_profile_names_the_field():
    with pytest.raises(BagFormatError, match=r"qos\.deadline"):
        normalize_qos({**qos_profile(), "deadline": 5}, "qos")
    with pytest.raises(BagFormatError, match="lacks"):
        normalize_qos({"history": "keep_last"}, "qos")


def test_channel_text_is_yaml_cpp_block_style():
    text = qos_text([qos_profile()])
    assert text.startswith("- history: keep_last\n  depth: 10\n")
    assert f"  deadline:\n    sec: {INFINITE_SEC_NSEC['sec']}\n" in text
    assert not text.endswith("\n") and qos_text([]) == ""
