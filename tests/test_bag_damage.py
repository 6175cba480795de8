"""Damaged bags: truncation and corruption give clear errors with what is readable,
lenient reads yield the complete chunks, a SIGKILLed writer's bag is repaired,
a full disk stops the writer with the file kept readable."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.highlevel import AnyReader
from std_msgs.msg import String

from disks import tiny_disk
from test_bag_samples import TOPICS, plain, samples, write_samples
from wim_msgs_py.bag import (
    BagCorruptError,
    BagReader,
    BagWriteError,
    BagWriter,
    repair_bag,
)
from wim_msgs_py.bag.scan import scan_mcap
from wim_msgs_py.recorder import main as record_main
from wim_msgs_py.topics import message_class

N_ROUNDS = 30


@pytest.fixture
def bag(tmp_path) -> tuple[Path, list]:
    msgs = samples(N_ROUNDS)
    path = tmp_path / "b"
    with BagWriter(path, chunk_size_b=15_000) as writer:
        write_samples(writer, msgs)
    return path, msgs


def _decoded(reader: BagReader) -> list:
    return [plain(deserialize_message(m.data, message_class(TOPICS[m.topic])))
            for m in reader.messages()]


def _chunk_ends(path: Path) -> list[int]:
    scan = scan_mcap(path)
    return [c.chunk_start_offset + c.chunk_length for c in scan.chunk_indexes]


def test_truncated_file_error_says_what_and_how_much(bag):
    path, msgs = bag
    mcap = path / "b_0.mcap"
    data = mcap.read_bytes()
    cut = _chunk_ends(mcap)[2] + 100  # inside the 4th chunk
    mcap.write_bytes(data[:cut])
    with pytest.raises(BagCorruptError) as err:
        BagReader(path)
    e = err.value
    assert e.path == str(mcap) and "truncated" in e.reason
    assert e.readable_chunks == 3 and 0 < e.readable_messages < len(msgs)
    assert str(e.readable_messages) in str(e) and "readable" in str(e)
    lenient = BagReader(path, lenient=True)
    assert lenient.problems and "truncated" in lenient.problems[0]
    got = _decoded(lenient)
    assert len(got) == e.readable_messages
    assert got == [plain(m) for _, _, m in msgs[: len(got)]]


def test_every_truncation_point_keeps_a_prefix(bag):
    path, msgs = bag
    mcap = path / "b_0.mcap"
    data = mcap.read_bytes()
    ends = _chunk_ends(mcap)
    for cut in range(0, len(data), max(1, len(data) // 37)):
        mcap.write_bytes(data[:cut])
        scan = scan_mcap(mcap)
        assert not scan.complete
        assert scan.chunk_count == sum(1 for e in ends if e <= cut)
        kept = [m.log_time for m in scan.messages]
        assert kept == [t for _, t, _ in msgs[: len(kept)]]


def test_corrupt_chunk_is_reported_and_skipped_leniently(bag):
    path, msgs = bag
    mcap = path / "b_0.mcap"
    data = bytearray(mcap.read_bytes())
    ends = _chunk_ends(mcap)
    data[ends[1] + 200] ^= 0xFF  # a byte inside the 3rd chunk's compressed data
    mcap.write_bytes(bytes(data))
    with pytest.raises(BagCorruptError) as err:
        list(BagReader(path).messages())
    assert err.value.readable_chunks == 2 and "corrupt" in err.value.reason
    got = _decoded(BagReader(path, lenient=True))
    assert got == [plain(m) for _, _, m in msgs[: len(got)]]
    assert len(got) == err.value.readable_messages


def test_not_an_mcap_file(tmp_path):
    (tmp_path / "junk.mcap").write_bytes(b"hello world, not a bag")
    with pytest.raises(BagCorruptError, match="not an MCAP file"):
        BagReader(tmp_path / "junk.mcap")


_KILLED_WRITER = textwrap.dedent(
    """
    import sys
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    from wim_msgs_py.bag import BagWriter
    writer = BagWriter(sys.argv[1], chunk_size_b=2000)
    writer.add_topic("/t", "std_msgs/msg/String")
    i = 0
    while True:
        writer.write("/t", serialize_message(String(data="m%d " % i + "x" * 50)), 1000 + i)
        i += 1
        if i % 100 == 0:
            writer.flush()
            print(i, flush=True)
    """
)


def test_sigkilled_writer_bag_is_repaired(tmp_path):
    bag = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(bag)],
                            stdout=subprocess.PIPE, text=True)
    try:
        flushed = 0
        while flushed < 3000:
            flushed = int(proc.stdout.readline())
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    assert not (bag / "metadata.yaml").exists()
    assert record_main(["repair", str(bag)]) == 0  # `wim-record repair BAG`
    assert (bag / "killed_0.mcap.broken").exists()
    info = BagReader(bag).metadata
    assert info.message_count >= flushed
    with AnyReader([bag]) as reader:
        got = [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages()]
    assert len(got) == info.message_count
    assert got == [f"m{i} " + "x" * 50 for i in range(len(got))]
    # A repaired bag is healthy: repairing again changes nothing.
    again, reports = repair_bag(bag)
    assert reports[0].problem is None and again.message_count == info.message_count


def test_disk_full_stops_with_clear_error_and_keeps_chunks(tmp_path):
    with tiny_disk(tmp_path, "1m") as disk:
        bag = disk / "full"
        writer = BagWriter(bag, compression="none", chunk_size_b=8_000)
        writer.add_topic("/t", "std_msgs/msg/String")
        payload = os.urandom(300).hex()
        with pytest.raises(BagWriteError) as err:
            for i in range(100_000):
                writer.write("/t", serialize_message(String(data=f"{i} {payload}")), 1000 + i)
        e = err.value
        assert "disk full" in str(e) and e.path == str(bag / "full_0.mcap")
        assert e.kept_messages > 0
        with pytest.raises(BagWriteError):  # stays stopped
            writer.write("/t", b"", 0)
        reader = BagReader(bag)  # finalised in place: valid without repair
        got = [deserialize_message(m.data, String).data for m in reader.messages()]
        assert len(got) == e.kept_messages
        assert got == [f"{i} {payload}" for i in range(len(got))]
        shutil.copytree(bag, tmp_path / "copy")
    with AnyReader([tmp_path / "copy"]) as reader:
        assert sum(1 for _ in reader.messages()) == e.kept_messages
