"""Over DDS: publish contract messages -> wim-record -> bag; wim-replay that bag ->
wim-record again -> the same decoded messages, and the recorded QoS survives."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import wait_until
from rclpy.serialization import deserialize_message

from disks import tiny_disk
from wim_msgs_py import topics
from wim_msgs_py.bag import BagReader
from wim_msgs_py.convert import (
    block_from_msg,
    block_to_msg,
    detection_from_msg,
    detection_to_msg,
    vehicle_from_msg,
    vehicle_to_msg,
)
from wim_msgs_py.records import AxleDetection, SampleBlock, VehicleRead

T0_NS = 1_765_000_000_000_000_000
CHANNELS = tuple(f"lc_l_{i:02d}" for i in range(10))
N_BLOCKS = 30
USED = {
    "/wim/load_cells/raw": (topics.RAW_BLOCKS, block_from_msg),
    "/wim/axle_counter": (topics.AXLE_COUNTER, detection_from_msg),
    "/wim/train_info": (topics.TRAIN_INFO, vehicle_from_msg),
    "/wim/site": (topics.SITE, None),
}


def _published() -> dict[str, list]:
    rng = np.random.default_rng(5)
    blocks = [
        SampleBlock(T0_NS + k * 100_000_000, 1000.0, CHANNELS, rng.normal(2e4, 50.0, (10, 100)))
        for k in range(N_BLOCKS)
    ]
    dets = [AxleDetection(T0_NS + k * 7_000_000, "entry", k) for k in range(20)]
    reads = [
        VehicleRead(T0_NS + k, f"31 80 {k:04d}", "wagon", k, 14.0, (1.5, 3.3, 10.7, 12.5), 20.0)
        for k in range(3)
    ]
    return {"/wim/load_cells/raw": blocks, "/wim/axle_counter": dets, "/wim/train_info": reads}


def _to_msg(topic: str, record: object) -> object:
    return {"/wim/load_cells/raw": block_to_msg, "/wim/axle_counter": detection_to_msg,
            "/wim/train_info": vehicle_to_msg}[topic](record)


def _decoded(bag) -> dict[str, list]:
    reader = BagReader(bag)
    out: dict[str, list] = {name: [] for name in USED}
    for m in reader.messages():
        spec, from_msg = USED[m.topic]
        msg = deserialize_message(m.data, spec.msg_class())
        out[m.topic].append(from_msg(msg) if from_msg else msg.data)
    return out


def _record(procs, name: str, bag):
    return procs.start(name, ["-m", "wim_msgs_py.recorder", "--out", str(bag),
                       "--topics", *USED, "--discovery-interval", "0.2"])


@pytest.mark.timeout(90)
def test_record_replay_record_gives_the_same_messages(procs, listener, tmp_path):
    from std_msgs.msg import String

    published = _published()
    bag_a, bag_b = tmp_path / "a", tmp_path / "b"
    _record(procs, "rec_a", bag_a)
    pubs = {name: listener.publisher(name, spec.msg_class(), spec.qos_profile())
            for name, (spec, _) in USED.items()}
    for name in USED:
        listener.wait_for_subscribers(name, 1, timeout_s=30)
    pubs["/wim/site"].publish(String(data='{"site": "a"}'))
    for name, records in published.items():
        for record in records:
            pubs[name].publish(_to_msg(name, record))
    wait_until(lambda: all(p.wait_for_all_acked() for p in pubs.values()), 10, "acks")
    assert procs.stop("rec_a") == 0, procs.log("rec_a")

    got_a = _decoded(bag_a)
    for name, records in published.items():
        assert got_a[name] == records, name
    assert got_a["/wim/site"] == ['{"site": "a"}']
    site_qos = BagReader(bag_a).topics["/wim/site"].offered_qos_profiles
    assert [q["durability"] for q in site_qos] == ["transient_local"]

    # The type hashes we store are those DDS announces for the publishers.
    for name in USED:
        announced = listener.node.get_publishers_info_by_topic(name)[0].topic_type_hash
        assert BagReader(bag_a).topics[name].type_description_hash == str(announced)

    # Replay into a second recorder: the replay waits until the recorder is matched.
    listener.close()
    _record(procs, "rec_b", bag_b)
    replay = procs.start("replay", ["-m", "wim_msgs_py.replay", str(bag_a), "--rate", "4",
                                    "--wait-for-subscribers", "1", "--wait-timeout", "30"])
    assert replay.wait(60) == 0, procs.log("replay")
    assert f"{sum(len(v) for v in got_a.values())} messages" in procs.log("replay")
    assert procs.stop("rec_b") == 0, procs.log("rec_b")
    got_b = _decoded(bag_b)
    assert got_b == got_a
    info_b = BagReader(bag_b).topics
    assert [q["durability"] for q in info_b["/wim/site"].offered_qos_profiles] == [
        "transient_local"]
    assert all(info_b[n].type == spec.type_name for n, (spec, _) in USED.items())


@pytest.mark.timeout(90)
def test_replay_clock_and_a_late_topic_then_sigterm_finalises(procs, listener, tmp_path):
    """The recorder picks up a topic whose publisher appears late and is finalised by
    SIGTERM; replaying with --clock publishes /clock at bag time, within the bag's span."""
    import signal

    from rosgraph_msgs.msg import Clock

    from wim_msgs_py.convert import clock_from_msg

    bag = tmp_path / "late"
    rec = _record(procs, "rec", bag)
    dets = _published()["/wim/axle_counter"]
    early = listener.publisher("/wim/axle_counter", topics.AXLE_COUNTER.msg_class(),
                               topics.AXLE_COUNTER.qos_profile())
    listener.wait_for_subscribers("/wim/axle_counter", 1, timeout_s=30)
    for d in dets[:10]:
        early.publish(detection_to_msg(d))
    late = listener.publisher("/wim/train_info", topics.TRAIN_INFO.msg_class(),
                              topics.TRAIN_INFO.qos_profile())
    listener.wait_for_subscribers("/wim/train_info", 1, timeout_s=30)
    reads = _published()["/wim/train_info"]
    for r in reads:
        late.publish(vehicle_to_msg(r))
    for d in dets[10:]:
        early.publish(detection_to_msg(d))
    wait_until(lambda: early.wait_for_all_acked() and late.wait_for_all_acked(), 10, "acks")
    rec.send_signal(signal.SIGTERM)
    assert rec.wait(20) == 0, procs.log("rec")
    got = _decoded(bag)
    assert got["/wim/axle_counter"] == dets and got["/wim/train_info"] == reads

    reader = BagReader(bag)
    listener.subscribe("/clock", Clock, topics.CLOCK_TOPIC.qos_profile())
    for spec in (topics.AXLE_COUNTER, topics.TRAIN_INFO):  # the replay waits for these
        listener.subscribe("/" + spec.name, spec.msg_class(), spec.qos_profile())
    replay = procs.start("replay", ["-m", "wim_msgs_py.replay", str(bag), "--clock", "200",
                                    "--rate", "0.1", "--wait-for-subscribers", "1"])
    assert replay.wait(60) == 0, procs.log("replay")
    clock_ns = [clock_from_msg(m) for m in listener.got("/clock")]
    assert len(clock_ns) > 10
    assert len(listener.got("/wim/axle_counter")) == len(dets)
    assert clock_ns == sorted(clock_ns)
    assert reader.start_time_ns <= clock_ns[0] and clock_ns[-1] <= reader.end_time_ns


@pytest.mark.timeout(90)
def test_recorder_on_a_full_disk_stops_and_keeps_a_readable_bag(procs, listener, tmp_path):
    import time

    with tiny_disk(tmp_path, "1m") as disk:
        bag = disk / "full"
        rec = procs.start("rec", ["-m", "wim_msgs_py.recorder", "--out", str(bag),
                                  "--topics", "/wim/load_cells/raw", "--discovery-interval",
                                  "0.2", "--compression", "none"])
        spec = topics.RAW_BLOCKS
        pub = listener.publisher("/wim/load_cells/raw", spec.msg_class(), spec.qos_profile())
        listener.wait_for_subscribers("/wim/load_cells/raw", 1, timeout_s=30)
        rng = np.random.default_rng(9)
        blocks = [
            SampleBlock(T0_NS + k * 100_000_000, 1000.0, CHANNELS, rng.normal(0, 1, (10, 100)))
            for k in range(200)  # 200 x 8 kB: more than the disk holds
        ]
        for block in blocks:  # paced: acks come with DDS heartbeats, seconds apart
            if rec.poll() is not None:
                break
            pub.publish(block_to_msg(block))
            time.sleep(0.01)
        assert rec.wait(30) == 1
        log = procs.log("rec")
        assert "disk full" in log and str(bag / "full_0.mcap") in log
        got = _decoded_blocks(bag)
        assert 0 < len(got) < len(blocks)
        assert got == blocks[: len(got)]
        assert f"kept {len(got)} messages" in log


def _decoded_blocks(bag) -> list:
    reader = BagReader(bag)  # strict: the writer closed the file on the full disk
    cls = topics.RAW_BLOCKS.msg_class()
    return [block_from_msg(deserialize_message(m.data, cls)) for m in reader.messages()]
