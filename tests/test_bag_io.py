"""Bags we write open in the stock tools (rosbags, mcap_ros2) with the values written,
bags others write open in ours, and the files are laid out as rosbag2 (Jazzy) lays them."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import String

from test_bag_samples import TOPICS, plain, samples, write_samples
from wim_msgs_py.bag import (
    BagFormatError,
    BagReader,
    BagWriter,
    message_definition,
    qos_profile,
    type_hash,
)
from wim_msgs_py.bag.typesys import SEPARATOR, msg_text
from wim_msgs_py.topics import message_class

N_ROUNDS = 40


@pytest.fixture(scope="module")
def msgs() -> list:
    return samples(N_ROUNDS)


@pytest.fixture(scope="module", params=["zstd", "lz4", "none"])
def split_bag(request, tmp_path_factory, msgs) -> Path:
    """A bag split by size into several files, small chunks, one compression per param."""
    path = tmp_path_factory.mktemp("bags") / f"split_{request.param}"
    with BagWriter(path, compression=request.param, chunk_size_b=20_000,
                   split_size_b=60_000) as writer:
        write_samples(writer, msgs)
    return path


def _expected(msgs: list, topic: str | None = None) -> list:
    return [plain(m) for t, _, m in msgs if topic is None or t == topic]


def test_split_bag_has_several_files_listed_in_metadata(split_bag, msgs):
    files = sorted(p.name for p in split_bag.glob("*.mcap"))
    assert len(files) >= 3
    doc = yaml.safe_load((split_bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert doc["version"] == 9 and doc["storage_identifier"] == "mcap"
    assert doc["ros_distro"] == "jazzy"
    assert doc["relative_file_paths"] == [f"{split_bag.name}_{i}.mcap" for i in range(len(files))]
    assert [f["path"] for f in doc["files"]] == doc["relative_file_paths"]
    assert doc["message_count"] == len(msgs) == sum(f["message_count"] for f in doc["files"])
    counts = {
        t["topic_metadata"]["name"]: t["message_count"] for t in doc["topics_with_message_count"]
    }
    assert counts == {topic: N_ROUNDS for topic in TOPICS}
    times = [t for _, t, _ in msgs]
    assert doc["starting_time"]["nanoseconds_since_epoch"] == min(times)
    assert doc["duration"]["nanoseconds"] == max(times) - min(times)


def test_our_reader_gives_back_every_message_in_time_order(split_bag, msgs):
    reader = BagReader(split_bag)
    got = list(reader.messages())
    assert [m.log_time_ns for m in got] == [t for _, t, _ in msgs]
    assert [m.topic for m in got] == [t for t, _, _ in msgs]
    decoded = [plain(deserialize_message(m.data, message_class(TOPICS[m.topic]))) for m in got]
    assert decoded == _expected(msgs)
    assert {n: t.type for n, t in reader.topics.items()} == TOPICS
    assert reader.message_count == len(msgs)


def test_reader_filters_topics_and_time(split_bag, msgs):
    reader = BagReader(split_bag)
    t_mid = msgs[len(msgs) // 2][1]
    got = list(reader.messages(topics=["/wim/alarms"], start_ns=t_mid))
    want = [t for topic, t, _ in msgs if topic == "/wim/alarms" and t >= t_mid]
    assert [m.log_time_ns for m in got] == want


def test_rosbags_reads_the_directory(split_bag, msgs):
    with RosbagsReader(split_bag) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == TOPICS
        assert reader.message_count == len(msgs)
    with AnyReader([split_bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        got = [(c.topic, plain(reader.deserialize(raw, c.msgtype)))
               for c, _, raw in reader.messages()]
    assert got == [(t, plain(m)) for t, _, m in msgs]


def test_rosbags_reads_each_bare_mcap(split_bag, msgs):
    got = []
    for path in sorted(split_bag.glob("*.mcap"), key=lambda p: int(p.stem.rsplit("_", 1)[1])):
        with AnyReader([path]) as reader:  # types from the schemas in the file
            got += [plain(reader.deserialize(raw, c.msgtype)) for c, _, raw in reader.messages()]
    assert got == _expected(msgs)


def test_mcap_ros2_decodes_with_the_embedded_schemas(split_bag, msgs):
    got = []
    for path in sorted(split_bag.glob("*.mcap"), key=lambda p: int(p.stem.rsplit("_", 1)[1])):
        with path.open("rb") as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            got += [plain(m.decoded_message) for m in reader.iter_decoded_messages()]
    assert got == _expected(msgs)


def test_mcap_file_layout_is_rosbag2s(split_bag, msgs):
    path = next(split_bag.glob("*_0.mcap"))
    with path.open("rb") as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert summary.statistics.message_count > 0
    assert summary.chunk_indexes and all(c.compression in ("zstd", "lz4", "") for c in
                                         summary.chunk_indexes)
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == set(TOPICS.values())
    for name, schema in schemas.items():
        assert schema.encoding == "ros2msg"
        assert schema.data.decode() == message_definition(name)
    for channel in summary.channels.values():
        assert channel.message_encoding == "cdr"
        assert channel.metadata["topic_type_hash"] == type_hash(TOPICS[channel.topic])
        assert yaml.safe_load(channel.metadata["offered_qos_profiles"] or "[]") == []
    bag_meta = yaml.safe_load(metadata["rosbag2"]["serialized_metadata"])
    assert bag_meta["rosbag2_bagfile_information"]["relative_file_paths"] == [path.name]


def test_schema_text_holds_every_dependency_once_after_the_root():
    text = message_definition("diagnostic_msgs/msg/DiagnosticArray")
    parts = text.split(f"\n{SEPARATOR}\n")
    assert parts[0] == msg_text("diagnostic_msgs/msg/DiagnosticArray")
    names = [p.split("\n", 1)[0] for p in parts[1:]]
    for part, name in zip(parts[1:], names, strict=True):
        assert name.startswith("MSG: ")
        assert part.split("\n", 1)[1] == msg_text(name[5:])
    # The transitive closure of nested field types, from rclpy's own introspection.
    closure, todo = set(), ["diagnostic_msgs/msg/DiagnosticArray"]
    while todo:
        cls = message_class(todo.pop())
        for field_type in cls.get_fields_and_field_types().values():
            base = field_type.split("<")[-1].rstrip(">").split("[")[0]
            if "/" in base:
                pkg, name = base.split("/")
                full = f"{pkg}/msg/{name}"
                if full not in closure:
                    closure.add(full)
                    todo.append(full)
    assert sorted(n[5:].replace("/", "/msg/") for n in names) == sorted(closure)


def test_type_hash_is_rihs01():
    value = type_hash("std_msgs/msg/String")
    assert value.startswith("RIHS01_") and len(value) == 7 + 64
    int(value[7:], 16)


def test_offered_qos_is_the_same_in_metadata_and_channel(tmp_path):
    qos = [
        qos_profile(depth=1, durability="transient_local"),
        qos_profile(reliability="best_effort"),
    ]
    with BagWriter(tmp_path / "q") as writer:
        writer.add_topic("/wim/site", "std_msgs/msg/String", qos)
        writer.write("/wim/site", serialize_message(String(data="x")), 5)
    doc = yaml.safe_load((tmp_path / "q" / "metadata.yaml").read_text())
    meta_qos = doc["rosbag2_bagfile_information"]["topics_with_message_count"][0][
        "topic_metadata"]["offered_qos_profiles"]
    with (tmp_path / "q" / "q_0.mcap").open("rb") as stream:
        channel = next(iter(make_reader(stream).get_summary().channels.values()))
    assert yaml.safe_load(channel.metadata["offered_qos_profiles"]) == meta_qos == qos
    assert BagReader(tmp_path / "q").topics["/wim/site"].offered_qos_profiles == tuple(qos)
    with RosbagsReader(tmp_path / "q") as reader:  # rosbags yields nothing on a mismatch
        assert len(list(reader.messages())) == 1


def test_split_by_duration(tmp_path):
    with BagWriter(tmp_path / "d", split_duration_s=1.0) as writer:
        writer.add_topic("/t", "std_msgs/msg/String")
        for i in range(35):
            writer.write("/t", serialize_message(String(data=str(i))), i * 100_000_000)
    files = BagReader(tmp_path / "d").info().files
    assert [f.message_count for f in files] == [10, 10, 10, 5]
    assert all(f.duration_ns < 1_000_000_000 for f in files)


def test_reader_without_metadata_yaml_uses_the_files(split_bag, msgs, tmp_path):
    bare = tmp_path / "nometa"
    bare.mkdir()
    for f in split_bag.glob("*.mcap"):
        (bare / f.name).write_bytes(f.read_bytes())
    reader = BagReader(bare)
    assert reader.info().message_count == len(msgs)
    assert [m.log_time_ns for m in reader.messages()] == [t for _, t, _ in msgs]


def test_bag_written_by_rosbags_opens_in_ours(tmp_path):
    store = get_typestore(Stores.ROS2_JAZZY)
    rs_string = store.types["std_msgs/msg/String"]
    rs_field = store.types["sensor_msgs/msg/PointField"]
    rs_cloud = store.types["sensor_msgs/msg/PointCloud2"]
    header = store.types["std_msgs/msg/Header"](
        stamp=store.types["builtin_interfaces/msg/Time"](sec=3, nanosec=4), frame_id="wim_site")
    path = tmp_path / "foreign"
    with RosbagsWriter(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        c1 = writer.add_connection("/wim/train_info", "std_msgs/msg/String", typestore=store)
        c2 = writer.add_connection("/wim/load_cells/raw", "sensor_msgs/msg/PointCloud2",
                                   typestore=store)
        for i in range(20):
            writer.write(c1, 1000 + 2 * i, store.serialize_cdr(rs_string(data=f"v{i}"),
                                                             "std_msgs/msg/String"))
            cloud = rs_cloud(
                header=header, height=1, width=2,
                fields=[rs_field(name="a", offset=0, datatype=8, count=1)],
                is_bigendian=False, point_step=8, row_step=16,
                data=__import__("numpy").frombuffer(bytes(range(16)), dtype="uint8"),
                is_dense=True,
            )
            writer.write(c2, 1001 + 2 * i, store.serialize_cdr(cloud,
                                                             "sensor_msgs/msg/PointCloud2"))
    reader = BagReader(path)
    assert {n: t.type for n, t in reader.topics.items()} == {
        "/wim/train_info": "std_msgs/msg/String",
        "/wim/load_cells/raw": "sensor_msgs/msg/PointCloud2",
    }
    got = list(reader.messages())
    assert [m.log_time_ns for m in got] == list(range(1000, 1040))
    strings = [
        deserialize_message(m.data, String).data for m in got if m.topic == "/wim/train_info"
    ]
    assert strings == [f"v{i}" for i in range(20)]
    clouds = [deserialize_message(m.data, message_class("sensor_msgs/msg/PointCloud2"))
              for m in got if m.topic == "/wim/load_cells/raw"]
    assert all(bytes(c.data) == bytes(range(16)) and c.header.frame_id == "wim_site"
               for c in clouds)


def test_writer_rejects_bad_input(tmp_path):
    with pytest.raises(BagFormatError, match="compression"):
        BagWriter(tmp_path / "x", compression="gzip")
    with BagWriter(tmp_path / "y") as writer:
        with pytest.raises(BagFormatError, match="absolute"):
            writer.add_topic("rel", "std_msgs/msg/String")
        with pytest.raises(BagFormatError, match="not added"):
            writer.write("/nope", b"", 0)
        with pytest.raises(BagFormatError, match=r"offered_qos_profiles\[0\]\.reliability"):
            writer.add_topic("/q", "std_msgs/msg/String", [{**qos_profile(), "reliability": "x"}])
    with pytest.raises(BagFormatError, match="not an empty directory"):
        BagWriter(tmp_path / "y")
