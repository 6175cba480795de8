"""The message contract: topics, QoS, typed records <-> standard ROS 2 messages, bags.

Importing this package (and ``records``, ``topics``, ``qos``, ``jsoncodec``)
loads no ROS library, so the cores and the bag tools stay ROS-free; the
message conversions live in ``wim_msgs_py.convert``, which imports the
standard message classes (no ``rclpy.init`` needed).
"""

from wim_msgs_py.errors import RecordError, WimError
from wim_msgs_py.jsoncodec import SCHEMAS, from_json, to_json
from wim_msgs_py.qos import QosSpec
from wim_msgs_py.records import (
    Alarm,
    AxleDetection,
    AxleResult,
    AxleTruth,
    ChannelInfo,
    FilterSpec,
    GroupResult,
    HealthStatus,
    PassageReport,
    SampleBlock,
    SensorDynamics,
    SiteInfo,
    TrainTruth,
    VehicleRead,
)
from wim_msgs_py.topics import TOPICS, Topic, topic

__all__ = [
    "SCHEMAS",
    "TOPICS",
    "Alarm",
    "AxleDetection",
    "AxleResult",
    "AxleTruth",
    "ChannelInfo",
    "FilterSpec",
    "GroupResult",
    "HealthStatus",
    "PassageReport",
    "QosSpec",
    "RecordError",
    "SampleBlock",
    "SensorDynamics",
    "SiteInfo",
    "Topic",
    "TrainTruth",
    "VehicleRead",
    "WimError",
    "from_json",
    "to_json",
    "topic",
]
