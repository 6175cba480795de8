import re
import subprocess
import sys
from pathlib import Path

import pytest
from rclpy.qos import QoSCompatibility, qos_check_compatible

from wim_msgs_py import records
from wim_msgs_py.errors import RecordError
from wim_msgs_py.jsoncodec import SCHEMAS
from wim_msgs_py.qos import SENSOR_DATA, QosSpec
from wim_msgs_py.topics import (
    ALARMS,
    CLOCK_TOPIC,
    DIAGNOSTICS,
    RAW_BLOCKS,
    SITE,
    TOPICS,
    message_class,
    topic,
)


@pytest.mark.parametrize("t", TOPICS, ids=lambda t: t.name)
def test_type_name_is_the_class_it_imports(t):
    pkg, _, name = t.type_name.split("/")
    cls = t.msg_class()
    assert cls.__name__ == name
    assert cls.__module__.startswith(f"{pkg}.msg")


@pytest.mark.parametrize("t", TOPICS, ids=lambda t: t.name)
def test_record_named_by_topic_exists(t):
    assert t.record == "int" or isinstance(getattr(records, t.record), type)


def test_names_unique_and_relative_except_ros_tool_topics():
    names = [t.name for t in TOPICS]
    assert len(set(names)) == len(names)
    assert {n for n in names if n.startswith("/")} == {"/diagnostics", "/clock"}


@pytest.mark.parametrize("t", [t for t in TOPICS if t is not CLOCK_TOPIC], ids=lambda t: t.name)
def test_publishers_offer_reliable_rep2003(t):
    assert t.qos.reliability == "reliable"


def test_site_info_is_latched_for_late_joiners():
    assert SITE.qos.as_dict() == {
        "reliability": "reliable",
        "durability": "transient_local",
        "history": "keep_last",
        "depth": 1,
    }


def test_viewer_with_sensor_data_qos_matches_the_reliable_driver():
    assert RAW_BLOCKS.lossy_qos == SENSOR_DATA
    ok, why = qos_check_compatible(RAW_BLOCKS.qos.to_rclpy(), SENSOR_DATA.to_rclpy())
    assert ok == QoSCompatibility.OK, why
    # The reverse pairing is what REP-2003 forbids drivers to impose.
    bad, _ = qos_check_compatible(SENSOR_DATA.to_rclpy(), RAW_BLOCKS.qos.to_rclpy())
    assert bad == QoSCompatibility.ERROR


@pytest.mark.parametrize("t", TOPICS, ids=lambda t: t.name)
def test_plain_dict_describes_the_rclpy_profile(t):
    d, p = t.qos.as_dict(), t.qos_profile()
    assert d["reliability"] == p.reliability.name.lower()
    assert d["durability"] == p.durability.name.lower()
    assert d["history"] == p.history.name.lower()
    assert d["depth"] == p.depth


def test_lossless_topics_hold_a_train_burst():
    # 400 axles (100 wagons) x 2 heads, 100 vehicle reads; reports/alarms: many trains.
    assert topic("wim/axle_counter").qos.depth >= 800
    assert topic("wim/train_info").qos.depth >= 100
    assert ALARMS.qos.depth >= 50 and topic("wim/passages").qos.depth >= 50


def test_lookup_by_name_with_or_without_leading_slash():
    assert topic("wim/site") is SITE
    assert topic("/wim/site") is SITE
    assert topic("/diagnostics") is DIAGNOSTICS
    with pytest.raises(RecordError, match="not a topic"):
        topic("wim/nothing")


def test_bad_qos_and_type_names_are_rejected():
    with pytest.raises(RecordError, match=r"qos.reliability"):
        QosSpec("sometimes", "volatile", "keep_last", 1)
    with pytest.raises(RecordError, match=r"qos.depth"):
        QosSpec("reliable", "volatile", "keep_last", 0)
    with pytest.raises(RecordError, match="pkg/msg/Name"):
        message_class("std_msgs/String")
    with pytest.raises(RecordError, match="type_name"):
        message_class("std_msgs/msg/NoSuchThing")


def test_contract_modules_import_without_ros():
    code = (
        "import sys, wim_msgs_py, wim_msgs_py.records, wim_msgs_py.topics, wim_msgs_py.jsoncodec;"
        "ros = [m for m in sys.modules if m.split('.')[0] in "
        "('rclpy', 'std_msgs', 'sensor_msgs', 'diagnostic_msgs', 'rosgraph_msgs')];"
        "print(ros); sys.exit(bool(ros))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def test_the_pages_topic_table_is_the_code_s():
    """docs/interfaces.md's table of topics (names, types, publisher QoS, depths) is what
    a foreign node or recorder is built from: it must be `TOPICS`, row for row."""
    page = (Path(__file__).resolve().parents[1] / "docs" / "interfaces.md").read_text()
    lines = page.splitlines()
    start = lines.index("| topic | type | publisher QoS | record (`wim_msgs_py.records`) "
                        "| who, when |")
    rows = {}
    for ln in lines[start + 2:]:
        if not ln.startswith("|"):
            break
        name, type_cell, qos = (c.strip() for c in ln.split("|")[1:4])
        type_name, *schema = re.findall(r"`([^`]+)`", type_cell)
        m = re.fullmatch(r"(\w+), \**(\w+)\**, keep_last (\d+)", qos)
        assert m, f"{name}: QoS {qos!r} not in the table's form"
        rows[name.strip("`")] = (type_name, *schema, m.group(1), m.group(2), int(m.group(3)))
    schemas = {t.name: (SCHEMAS[getattr(records, t.record)],) for t in TOPICS
               if hasattr(records, t.record) and getattr(records, t.record) in SCHEMAS}
    assert rows == {t.name: (t.type_name, *schemas.get(t.name, ()), t.qos.reliability,
                             t.qos.durability, t.qos.depth) for t in TOPICS}
    assert {t.qos.history for t in TOPICS} == {"keep_last"}
