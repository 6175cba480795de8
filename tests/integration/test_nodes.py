"""The nodes one at a time over DDS: bad messages, namespaces, parameter files, shutdown."""

from __future__ import annotations

import signal
from pathlib import Path

import numpy as np
from conftest import wait_until
from std_msgs.msg import String

from wim_msgs_py import convert, topics
from wim_msgs_py.records import AxleDetection, ChannelInfo, SampleBlock, SiteInfo

CONFIG = Path(__file__).resolve().parents[2] / "config"
SITE = SiteInfo(
    site_id="test-site",
    channels=tuple(ChannelInfo(f"lc_{i}", 0.6 * i) for i in range(3)),
    sample_rate_hz=1000.0,
    counter_heads_x_m={"entry": -10.0, "exit": 10.0},
)


def _block(stamp_ns: int, channels: tuple[str, ...] = SITE.channel_names) -> object:
    data = np.tile(np.arange(100.0), (len(channels), 1))
    return convert.block_to_msg(SampleBlock(stamp_ns, 1000.0, channels, data))


def _counter(listener, topic: str, key: str) -> int:
    """The largest value of ``key`` in any status published on ``topic`` so far."""
    values = [int(kv.value) for msg in listener.got(topic) for s in msg.status
              for kv in s.values if kv.key == key]
    return max(values, default=0)


def _site_and_raw(listener, ns: str = "") -> tuple[object, object]:
    site_pub = listener.publisher(f"{ns}/{topics.SITE.name}", topics.SITE.msg_class(),
                                  topics.SITE.qos_profile())
    raw_pub = listener.publisher(f"{ns}/{topics.RAW_BLOCKS.name}",
                                 topics.RAW_BLOCKS.msg_class(), topics.RAW_BLOCKS.qos_profile())
    site_pub.publish(convert.site_to_msg(SITE))
    return site_pub, raw_pub


def test_conditioning_rejects_bad_blocks_counts_them_and_goes_on(procs, listener):
    listener.subscribe(topics.DIAGNOSTICS.name, topics.DIAGNOSTICS.msg_class(),
                       topics.DIAGNOSTICS.qos_profile())
    listener.subscribe(topics.CONDITIONED_BLOCKS.name, topics.CONDITIONED_BLOCKS.msg_class(),
                       topics.CONDITIONED_BLOCKS.qos_profile())
    _, raw = _site_and_raw(listener)
    procs.start("cond", ["-m", "wim_estimator.conditioning_node", "--ros-args",
                         "-p", "diagnostics_period_s:=0.2"])
    listener.wait_for_subscribers(topics.RAW_BLOCKS.name, 1)
    listener.wait_for_publishers(topics.CONDITIONED_BLOCKS.name, 1)
    raw.publish(_block(10**9, ("lc_0", "lc_1", "other")))  # wrong channel set
    bad = _block(10**9 + 10**8)
    bad.data = bytes(bad.data)[:-8]  # truncated payload: not n_samples points
    raw.publish(bad)
    raw.publish(_block(10**9 + 2 * 10**8))  # a good one after the bad ones
    wait_until(lambda: len(listener.got(topics.CONDITIONED_BLOCKS.name)) >= 1, 15,
               "the good block conditioned")
    wait_until(lambda: _counter(listener, topics.DIAGNOSTICS.name, "rejected.block") >= 2, 10,
               "two rejections counted on /diagnostics")
    reasons = [kv.value for msg in listener.got(topics.DIAGNOSTICS.name) for s in msg.status
               if s.name.endswith("conditioning/node")
               for kv in s.values if kv.key == "last_rejection"]
    assert "block.data" in reasons[-1]  # the last one: the truncated payload, by field
    out = convert.block_from_msg(listener.got(topics.CONDITIONED_BLOCKS.name)[0])
    assert out.channels == SITE.channel_names and out.stamp_ns == 10**9 + 2 * 10**8
    assert procs.stop("cond") == 0
    assert "Traceback" not in procs.log("cond")


def test_estimator_rejects_garbage_json_and_unknown_heads(procs, listener):
    listener.subscribe(topics.DIAGNOSTICS.name, topics.DIAGNOSTICS.msg_class(),
                       topics.DIAGNOSTICS.qos_profile())
    _site_and_raw(listener)
    info = listener.publisher(topics.TRAIN_INFO.name, String, topics.TRAIN_INFO.qos_profile())
    counter = listener.publisher(topics.AXLE_COUNTER.name, topics.AXLE_COUNTER.msg_class(),
                                 topics.AXLE_COUNTER.qos_profile())
    procs.start("est", ["-m", "wim_estimator.estimator_node", "--ros-args",
                        "-p", "diagnostics_period_s:=0.2"])
    listener.wait_for_subscribers(topics.TRAIN_INFO.name, 1)
    listener.wait_for_subscribers(topics.AXLE_COUNTER.name, 1)
    info.publish(String(data="{not json"))
    info.publish(String(data='{"schema": "wim/vehicle_read/1"}'))
    counter.publish(convert.detection_to_msg(AxleDetection(10**9, "nowhere", 0)))
    wait_until(lambda: _counter(listener, topics.DIAGNOSTICS.name, "rejected.vehicle") >= 2, 15,
               "two bad RFID documents counted")
    wait_until(lambda: _counter(listener, topics.DIAGNOSTICS.name, "rejected.detection") >= 1,
               10, "the unknown head counted")
    assert procs.poll_alive("est")
    assert procs.stop("est") == 0
    assert "Traceback" not in procs.log("est")


def test_two_sites_share_one_domain_by_namespace(procs, listener):
    for ns in ("/site_a", "/site_b"):
        listener.subscribe(f"{ns}/{topics.CONDITIONED_BLOCKS.name}",
                           topics.CONDITIONED_BLOCKS.msg_class(),
                           topics.CONDITIONED_BLOCKS.qos_profile())
        procs.start(ns, ["-m", "wim_estimator.conditioning_node", "--ros-args",
                         "-r", f"__ns:={ns}"])
    _, raw_a = _site_and_raw(listener, "/site_a")
    _, raw_b = _site_and_raw(listener, "/site_b")
    for ns in ("/site_a", "/site_b"):
        listener.wait_for_subscribers(f"{ns}/{topics.RAW_BLOCKS.name}", 1)
        listener.wait_for_publishers(f"{ns}/{topics.CONDITIONED_BLOCKS.name}", 1)
    raw_a.publish(_block(1_000_000_000))
    raw_b.publish(_block(2_000_000_000))
    raw_b.publish(_block(2_100_000_000))
    wait_until(lambda: len(listener.got(f"/site_b/{topics.CONDITIONED_BLOCKS.name}")) == 2
               and len(listener.got(f"/site_a/{topics.CONDITIONED_BLOCKS.name}")) == 1, 15,
               "each site's blocks conditioned by its own node")
    stamps_a = [convert.block_from_msg(m).stamp_ns
                for m in listener.got(f"/site_a/{topics.CONDITIONED_BLOCKS.name}")]
    assert stamps_a == [1_000_000_000]


def test_params_file_sets_the_declared_filter(procs, listener):
    listener.subscribe(topics.CONDITIONING.name, topics.CONDITIONING.msg_class(),
                       topics.CONDITIONING.qos_profile())
    _site_and_raw(listener)
    procs.start("cond", ["-m", "wim_estimator.conditioning_node", "--ros-args",
                         "--params-file", str(CONFIG / "wim.yaml"),
                         "-p", "filter.lowpass_hz:=100.0"])
    wait_until(lambda: listener.got(topics.CONDITIONING.name), 15, "the declared filter")
    spec = convert.filter_from_msg(listener.got(topics.CONDITIONING.name)[-1])
    assert spec.notch_hz == (50.0,)  # from the file
    assert spec.lowpass_hz == 100.0  # from -p, which overrides the file
    procs.signal("cond", signal.SIGTERM)
    assert procs.wait("cond") == 0


def test_the_simulator_says_on_diagnostics_that_it_streamed_without_its_subscribers(
        procs, listener):
    listener.subscribe(topics.DIAGNOSTICS.name, topics.DIAGNOSTICS.msg_class(),
                       topics.DIAGNOSTICS.qos_profile())
    procs.start("sim", ["-m", "wim_sim.node", "--ros-args", "-p", "scenario:=paper-8-ideal",
                        "-p", "set:=['model=a']", "-p", "wait_for_subscribers.timeout_s:=0.5",
                        "-p", "diagnostics_period_s:=0.2", "-p", "exit_when_done:=false",
                        "-p", "speedup:=0.0"])

    def status():
        return [s for m in listener.got(topics.DIAGNOSTICS.name) for s in m.status
                if s.name == "wim/sim/node"]

    wait_until(lambda: any(kv.key == "streamed_without" for s in status() for kv in s.values),
               20, "the simulator saying it streamed without them")
    assert status()[-1].level == b"\x01"  # WARN, and it says which it streamed without
    said = {kv.key: kv.value for kv in status()[-1].values}["streamed_without"]
    assert "block" in said and "detection" in said
    assert procs.poll_alive("sim")
