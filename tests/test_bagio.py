"""Records -> bag -> records: equal, any namespace, bad messages counted, damage survived."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import TimeReference

from wim_msgs_py import convert, topics
from wim_msgs_py.bag import BagCorruptError, BagReader, BagWriter
from wim_msgs_py.bagio import is_bag, read_records_bag, topic_name, write_records_bag
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import (
    AxleDetection,
    AxleResult,
    AxleTruth,
    ChannelInfo,
    FilterSpec,
    GroupResult,
    PassageReport,
    SampleBlock,
    SiteInfo,
    TrainTruth,
    VehicleRead,
)

T0 = 1_767_225_600_000_000_000
RATE = 1000.0
N_BLOCK = 100


def site(site_id: str = "km_1") -> SiteInfo:
    return SiteInfo(
        site_id=site_id,
        channels=tuple(ChannelInfo(f"lc_l_{i:02d}", 0.6 * i) for i in range(4)),
        sample_rate_hz=RATE,
        counter_heads_x_m={"entry": -10.0, "exit": 15.4},
        rfid_x_m=-20.0,
    )


def blocks(s: SiteInfo, n: int, seed: int = 0) -> list[SampleBlock]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        data = rng.normal(0.0, 2e3, (len(s.channels), N_BLOCK))
        if k == 2:
            data[1, 5] = np.nan  # a missing sample travels as NaN
        out.append(SampleBlock(T0 + k * N_BLOCK * 1_000_000, RATE, s.channel_names, data))
    return out


def events() -> tuple[list[AxleDetection], list[VehicleRead], list[TrainTruth]]:
    dets = [AxleDetection(T0 + 200_000_000 + 1_270_000_000 * h + 90_000_000 * i, head, i)
            for h, head in enumerate(("entry", "exit")) for i in range(4)]
    reads = [VehicleRead(T0 + 150_000_000, "31 80 4666 123-4", "Shimmns", 0, 12.04,
                         (1.62, 3.42, 8.62, 10.42), 20.0)]
    axles = tuple(AxleTruth(i, 0, off, 2e5, 1e5, 1e5, T0 + 300_000_000 + i)
                  for i, off in enumerate((1.62, 3.42, 8.62, 10.42)))
    truths = [TrainTruth(f"t{k}", "km_1", T0 + 250_000_000 + k * 10**9, 20.0, 0.0,
                         ("31 80 4666 123-4",), axles) for k in range(2)]
    return dets, reads, truths


def report() -> PassageReport:
    axle = AxleResult(0, 0, 0, 2.1e5, 2e3, 20.0, T0 + 400_000_000)
    group = GroupResult("train", 0, "", (0,), 2.1e5, 2e3)
    return PassageReport("km_1-000001", "km_1", T0, T0 + 900_000_000, "best", 20.0, (axle,),
                         (), (), group, 800.0, 1.0)


def write_all(path: Path, namespace: str = "", **kw: object) -> tuple:
    s = site()
    b = blocks(s, 10)
    dets, reads, truths = events()
    write_records_bag(path, s, b, dets[::-1], reads, truths, [report()], namespace=namespace,
                      **kw)
    return s, b, dets, reads, truths


def test_round_trip_gives_the_records_written(tmp_path):
    s, b, dets, reads, truths = write_all(tmp_path / "bag")
    rec = read_records_bag(tmp_path / "bag", lenient=False)
    assert rec.site == s
    assert rec.blocks == tuple(b)
    assert rec.detections == tuple(sorted(dets, key=lambda d: d.stamp_ns))
    assert rec.vehicle_reads == tuple(reads)
    assert rec.truths == tuple(truths) and rec.truth is None  # two trains: no single truth
    assert rec.reports == (report(),)
    assert (rec.problems, rec.rejected, rec.namespace, rec.conditioned) == ((), {}, "", False)
    assert rec.filter_spec is None


def test_log_times_are_the_stamps_and_qos_the_contract(tmp_path):
    _s, b, dets, _reads, truths = write_all(tmp_path / "bag")
    reader = BagReader(tmp_path / "bag")
    by_topic: dict[str, list[int]] = {}
    for m in reader.messages():
        by_topic.setdefault(m.topic, []).append(m.log_time_ns)
    assert by_topic["/wim/load_cells/raw"] == [x.stamp_ns for x in b]
    assert by_topic["/wim/axle_counter"] == sorted(d.stamp_ns for d in dets)
    assert by_topic["/wim/truth"] == [t.stamp_ns for t in truths]
    assert by_topic["/wim/passages"] == [report().end_ns]
    assert by_topic["/wim/site"] == [b[0].stamp_ns]  # the first stamp of all
    for name, info in reader.topics.items():
        t = topics.topic(name)
        assert info.type == t.type_name
        (offer,) = info.offered_qos_profiles
        assert {k: offer[k] for k in t.qos.as_dict()} == t.qos.as_dict()
    assert reader.topics["/wim/site"].offered_qos_profiles[0]["durability"] == "transient_local"


def test_same_records_give_the_same_bytes(tmp_path):
    for name in ("a", "b"):
        write_all(tmp_path / name / "bag")
    a, b = (tmp_path / n / "bag" / "bag_0.mcap" for n in ("a", "b"))
    assert a.read_bytes() == b.read_bytes()


def test_namespace_prefix_is_written_and_found(tmp_path):
    s, b, *_ = write_all(tmp_path / "bag", namespace="site_a")
    names = set(BagReader(tmp_path / "bag").topics)
    assert "/site_a/wim/load_cells/raw" in names and "/site_a/wim/site" in names
    assert not any(n.startswith("/wim/") for n in names)
    rec = read_records_bag(tmp_path / "bag")
    assert rec.namespace == "/site_a" and rec.block_topic == "/site_a/wim/load_cells/raw"
    assert rec.site == s and rec.blocks == tuple(b)
    assert topic_name(topics.DIAGNOSTICS, "site_a") == "/diagnostics"


def merged(out: Path, bags: list[Path]) -> Path:
    """One bag holding every topic and message of ``bags`` (as recorded together)."""
    with BagWriter(out) as w:
        readers = [BagReader(p) for p in bags]
        for r in readers:
            for info in r.topics.values():
                if info.name not in w.topics:
                    w.add_topic(info.name, info.type, list(info.offered_qos_profiles))
        for m in sorted((m for r in readers for m in r.messages()), key=lambda m: m.log_time_ns):
            w.write(m.topic, m.data, m.log_time_ns)
    return out


def test_two_sites_in_one_bag_need_a_namespace(tmp_path):
    _s, b, *_ = write_all(tmp_path / "a", namespace="site_a")
    write_records_bag(tmp_path / "b", site("km_2"), blocks(site("km_2"), 3, seed=1), [], [],
                      namespace="/site_b")
    bag = merged(tmp_path / "both", [tmp_path / "a", tmp_path / "b"])
    with pytest.raises(RecordError, match="several sites") as err:
        read_records_bag(bag)
    assert "/site_a" in str(err.value) and "/site_b" in str(err.value)
    assert read_records_bag(bag, namespace="site_a").blocks == tuple(b)
    other = read_records_bag(bag, namespace="/site_b")
    assert other.site.site_id == "km_2" and len(other.blocks) == 3
    with pytest.raises(RecordError, match="site_c"):
        read_records_bag(bag, namespace="site_c")


def test_conditioned_blocks_are_used_when_no_raw_ones(tmp_path):
    spec = FilterSpec(lowpass_hz=45.0, notch_hz=(50.0,))
    _s, b, *_ = write_all(tmp_path / "cond", conditioned=spec)
    rec = read_records_bag(tmp_path / "cond")
    assert rec.conditioned and rec.block_topic == "/wim/load_cells/conditioned"
    assert rec.blocks == tuple(b) and rec.filter_spec == spec
    with pytest.raises(RecordError, match="raw"):
        read_records_bag(tmp_path / "cond", blocks="raw")
    # Both present: raw by default, conditioned on request.
    write_all(tmp_path / "raw")
    both = merged(tmp_path / "both", [tmp_path / "raw", tmp_path / "cond"])
    assert not read_records_bag(both).conditioned
    assert read_records_bag(both, blocks="conditioned").conditioned


def test_garbage_and_contract_breaking_messages_are_counted_and_the_rest_read(tmp_path):
    _s, b, dets, *_ = write_all(tmp_path / "good")
    bad_source = TimeReference()
    bad_source.header.frame_id = "entry"
    bad_source.source = "first"  # not a decimal axle index
    injected = {
        "/wim/axle_counter": [b"\x00\x01\x00\x00garbage", serialize_message(bad_source)],
        "/wim/load_cells/raw": [b"\x00\x01\x00\x00\xff\xff\xff\xff"],
    }
    with BagWriter(tmp_path / "bad") as w:
        r = BagReader(tmp_path / "good")
        for info in r.topics.values():
            w.add_topic(info.name, info.type, list(info.offered_qos_profiles))
        for m in r.messages():
            w.write(m.topic, m.data, m.log_time_ns)
            for data in injected.pop(m.topic, []):
                w.write(m.topic, data, m.log_time_ns)
    rec = read_records_bag(tmp_path / "bad", lenient=False)
    assert rec.rejected == {"/wim/axle_counter": 2, "/wim/load_cells/raw": 1}
    assert rec.blocks == tuple(b)
    assert rec.detections == tuple(sorted(dets, key=lambda d: d.stamp_ns))
    text = "\n".join(rec.problems)
    assert "/wim/axle_counter" in text and "CDR does not decode" in text
    assert "detection.source" in text and "'first'" in text
    assert "/wim/load_cells/raw" in text


def test_a_truncated_bag_reads_leniently_up_to_its_last_complete_chunk(tmp_path):
    s = site()
    b = blocks(s, 400)  # ~1.4 MB uncompressed per 1 MB chunk: 3 chunks of noise
    write_records_bag(tmp_path / "bag", s, b, [], [], compression="none")
    mcap = tmp_path / "bag" / "bag_0.mcap"
    size = mcap.stat().st_size
    with mcap.open("r+b") as f:
        f.truncate(int(size * 0.8))
        os.fsync(f.fileno())
    with pytest.raises(BagCorruptError) as err:
        read_records_bag(tmp_path / "bag", lenient=False)
    assert err.value.readable_chunks >= 1 and "readable" in str(err.value)
    rec = read_records_bag(tmp_path / "bag")
    n = len(rec.blocks)
    assert 0 < n < len(b) and rec.blocks == tuple(b[:n])
    assert n + 1 == err.value.readable_messages  # the site and n blocks
    assert rec.problems and "bag_0.mcap" in rec.problems[0]
    # Cut inside the first chunk: the site is lost with it, and the error says why.
    with mcap.open("r+b") as f:
        f.truncate(1000)
    with pytest.raises(RecordError, match=r"no wim/site.*bag_0\.mcap: truncated"):
        read_records_bag(tmp_path / "bag")


def test_writer_and_reader_refuse_what_does_not_fit(tmp_path):
    s = site()
    b = blocks(s, 3)
    with pytest.raises(RecordError, match=r"blocks\[2\].stamp_ns"):
        write_records_bag(tmp_path / "order", s, [b[0], b[2], b[1]], [], [])
    other = SampleBlock(b[0].stamp_ns, RATE, ("x",), np.zeros((1, 5)))
    with pytest.raises(RecordError, match=r"blocks\[0\].channels"):
        write_records_bag(tmp_path / "chans", s, [other], [], [])
    with BagWriter(tmp_path / "nosite") as w:
        w.add_topic("/wim/load_cells/raw", topics.RAW_BLOCKS.type_name)
        w.write("/wim/load_cells/raw", serialize_message(convert.block_to_msg(b[0])), 1)
    with pytest.raises(RecordError, match="wim/site"):
        read_records_bag(tmp_path / "nosite")
    with pytest.raises(RecordError, match="blocks"):
        read_records_bag(tmp_path / "nosite", blocks="all")


def test_is_bag_knows_directories_and_bare_files(tmp_path):
    write_all(tmp_path / "bag")
    assert is_bag(tmp_path / "bag") and is_bag(tmp_path / "bag" / "bag_0.mcap")
    assert not is_bag(tmp_path) and not is_bag(tmp_path / "missing")
    assert read_records_bag(tmp_path / "bag" / "bag_0.mcap").blocks == read_records_bag(
        tmp_path / "bag").blocks


def test_canonical_cdr_is_rmw_cdr_with_zero_padding():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState, NavSatFix

    from wim_msgs_py.bagio import serialize_canonical

    fix = NavSatFix(latitude=1.5, position_covariance_type=2)
    fix.header.frame_id = "abc"  # 8-byte values after a string and an int8
    joints = JointState(name=["a", "bcd"], position=[1.0, 2.0])  # empty double sequences too
    diag = DiagnosticArray(status=[DiagnosticStatus(level=b"\x01", name="n",
                                                    values=[KeyValue(key="k", value="vv")])])
    for msg in (fix, joints, diag, convert.block_to_msg(blocks(site(), 1)[0])):
        data = serialize_canonical(msg)
        assert deserialize_message(data, type(msg)) == msg
        assert len(data) == len(serialize_message(msg))
        assert all(serialize_canonical(msg) == data for _ in range(20))
