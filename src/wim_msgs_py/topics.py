"""Every topic of the contract: name, standard message type, QoS, units, frame.

Names are relative (no leading ``/``) so that a node's namespace and remapping
apply: a node in namespace ``/site_a`` publishes ``/site_a/wim/passages``.
``/diagnostics`` and ``/clock`` are absolute because the ROS tools expect them
there. ``docs/interfaces.md`` gives the field layout of every message.

QoS follows REP-2003: every publisher (drivers included) offers ``qos``
(reliable); a lossless consumer requests the same; a viewer of raw sensor data
may request ``SENSOR_DATA`` (best effort), which a reliable publisher serves.
Depths are chosen so that a burst of one train (as-fast-as-possible replay)
fits the history: nothing is dropped while the reader keeps up on average.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from wim_msgs_py.errors import RecordError
from wim_msgs_py.qos import CLOCK, SENSOR_DATA, QosSpec, reliable

SITE_FRAME = "wim_site"


@dataclass(frozen=True)
class Topic:
    """One topic of the contract.

    Attributes
    ----------
    name : ROS name, relative unless it starts with ``/``.
    type_name : message type as ``pkg/msg/Name`` (rosbag2 and MCAP spelling).
    qos : what publishers offer and lossless subscribers request.
    record : the ``wim_msgs_py.records`` class (or Python type) a message maps to.
    units : units of the payload (SI).
    frame : ``header.frame_id`` written (``""`` when the type has no header).
    lossy_qos : a cheaper subscription a viewer may use, or ``None``.
    """

    name: str
    type_name: str
    qos: QosSpec
    record: str
    units: str
    frame: str = ""
    lossy_qos: QosSpec | None = None

    def msg_class(self) -> type:
        """The Python message class, e.g. ``sensor_msgs.msg.PointCloud2``."""
        return message_class(self.type_name)

    def qos_profile(self) -> Any:
        """``qos`` as an ``rclpy.qos.QoSProfile``."""
        return self.qos.to_rclpy()


def message_class(type_name: str) -> type:
    """Import the message class of ``pkg/msg/Name`` (no rclpy.init needed)."""
    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        raise RecordError("type_name", f"must look like pkg/msg/Name, got {type_name!r}")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.msg"), parts[2])
    except (ImportError, AttributeError) as e:
        raise RecordError("type_name", f"{type_name}: {e}") from e


# Blocks: 1000 = 100 s of the stream at real time, 10 s at the soak's 10x, 5 s at the
# tests' 20x: a reader on a loaded machine may stall that long without losing one
# (keep-last 100 overflowed at 20-50x under load).
RAW_BLOCKS = Topic(
    "wim/load_cells/raw", "sensor_msgs/msg/PointCloud2", reliable(1000), "SampleBlock",
    "t: s after header.stamp; channels: their ChannelInfo.unit (N for load cells)",
    SITE_FRAME, SENSOR_DATA,
)
RAIL_STRAIN = Topic(
    "wim/rail_strain/raw", "sensor_msgs/msg/PointCloud2", reliable(100), "SampleBlock",
    "t: s after header.stamp; channels: the site's impacts.bridges, shear-strain "
    "difference (1)", SITE_FRAME, SENSOR_DATA,
)
CONDITIONED_BLOCKS = Topic(
    "wim/load_cells/conditioned", "sensor_msgs/msg/PointCloud2", reliable(1000), "SampleBlock",
    "as raw, filtered, tared and calibrated", SITE_FRAME, SENSOR_DATA,
)
AXLE_COUNTER = Topic(
    "wim/axle_counter", "sensor_msgs/msg/TimeReference", reliable(1000), "AxleDetection",
    "header.stamp: detection time", "<head id>",
)
TRAIN_INFO = Topic(
    "wim/train_info", "std_msgs/msg/String", reliable(500), "VehicleRead",
    "JSON wim/vehicle_read/1: m, m/s, ns",
)
SITE = Topic(
    "wim/site", "std_msgs/msg/String", reliable(1, transient_local=True), "SiteInfo",
    "JSON wim/site_info/3: m, Hz, N",
)
CONDITIONING = Topic(
    "wim/conditioning", "std_msgs/msg/String", reliable(1, transient_local=True), "FilterSpec",
    "JSON wim/filter_spec/1: Hz",
)
PASSAGES = Topic(
    "wim/passages", "std_msgs/msg/String", reliable(100), "PassageReport",
    "JSON wim/passage_report/3: N, m/s, ns",
)
ALARMS = Topic(
    "wim/alarms", "diagnostic_msgs/msg/DiagnosticArray", reliable(100), "Alarm",
    "values in the alarm's unit key",
)
TRUTH = Topic(
    "wim/truth", "std_msgs/msg/String", reliable(100), "TrainTruth",
    "JSON wim/train_truth/1: N, m, m/s, ns (simulator only)",
)
DIAGNOSTICS = Topic(
    "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", reliable(10), "HealthStatus",
    "free key/values per status",
)
CLOCK_TOPIC = Topic(
    "/clock", "rosgraph_msgs/msg/Clock", CLOCK, "int", "ns (simulated time)",
)

TOPICS: tuple[Topic, ...] = (
    RAW_BLOCKS, CONDITIONED_BLOCKS, RAIL_STRAIN, AXLE_COUNTER, TRAIN_INFO, SITE, CONDITIONING,
    PASSAGES, ALARMS, TRUTH, DIAGNOSTICS, CLOCK_TOPIC,
)


def topic(name: str) -> Topic:
    """The topic of the contract called ``name`` (without namespace).

    A leading ``/`` is ignored for the relative topics, so ``/wim/site`` finds
    ``wim/site``.
    """
    for t in TOPICS:
        if name in (t.name, "/" + t.name.lstrip("/")):
            return t
    raise RecordError("topic", f"{name!r} is not a topic of the contract")
