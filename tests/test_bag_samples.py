"""Sample standard messages for the bag tests, and value comparison across decoders.

No tests here: the bag test modules import it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.serialization import serialize_message
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header, String

T0_NS = 1_700_000_000_000_000_000
TOPICS = {
    "/wim/train_info": "std_msgs/msg/String",
    "/wim/load_cells/raw": "sensor_msgs/msg/PointCloud2",
    "/wim/alarms": "diagnostic_msgs/msg/DiagnosticArray",
}


def _stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def cloud(i: int, n_points: int = 100) -> PointCloud2:
    """A block of 10 float64 channels x ``n_points`` samples, values depending on ``i``."""
    fields = [PointField(name=f"lc_{c:02d}", offset=8 * c, datatype=PointField.FLOAT64, count=1)
              for c in range(10)]
    data = np.random.default_rng(i).normal(5e4, 1e3, 10 * n_points).tobytes()
    return PointCloud2(
        header=Header(stamp=_stamp(T0_NS + i * 100_000_000), frame_id="wim_site"),
        height=1, width=n_points, fields=fields, is_bigendian=False, point_step=80,
        row_step=80 * n_points, data=data, is_dense=True,
    )


def diag(i: int) -> DiagnosticArray:
    return DiagnosticArray(
        header=Header(stamp=_stamp(T0_NS + i), frame_id=""),
        status=[
            DiagnosticStatus(level=bytes([i % 3]), name=f"alarm {i}", message="axle_overload",
                             hardware_id="wim", values=[KeyValue(key="value", value=str(i))]),
        ],
    )


def samples(n: int) -> list[tuple[str, int, object]]:
    """``n`` rounds of one message per topic: (topic, log_time_ns, message), time-ordered."""
    out = []
    for i in range(n):
        t = T0_NS + i * 10_000_000
        out.append(("/wim/train_info", t, String(data=f"vehicle {i} \u00e9")))
        out.append(("/wim/load_cells/raw", t + 1, cloud(i)))
        out.append(("/wim/alarms", t + 2, diag(i)))
    return out


def write_samples(writer: object, msgs: list[tuple[str, int, object]]) -> None:
    for name, msg_type in TOPICS.items():
        writer.add_topic(name, msg_type, ())
    for topic, t, msg in msgs:
        writer.write(topic, serialize_message(msg), t)


def plain(msg: object) -> object:
    """Field values of a message from any decoder (rclpy, rosbags, mcap_ros2) as plain data."""
    if isinstance(msg, (bytes, bytearray, memoryview)):
        return bytes(msg)
    if isinstance(msg, np.ndarray):
        return msg.tobytes() if msg.dtype == np.uint8 else msg.tolist()
    if isinstance(msg, (list, tuple)) or type(msg).__name__ == "array":
        items = list(msg)
        if items and all(isinstance(x, int) for x in items) and type(msg).__name__ == "array":
            return bytes(items)
        return [plain(x) for x in items]
    if isinstance(msg, (str, int, float, bool)) or msg is None:
        return msg
    names = getattr(msg, "get_fields_and_field_types", None)
    if names is not None:
        keys = list(names())
    elif dataclasses.is_dataclass(msg):  # rosbags
        keys = [f.name for f in dataclasses.fields(msg)]
        keys = [k for k in keys if k[0] != "_" and not k.isupper()]  # no constants
    else:  # mcap_ros2's dynamic classes
        keys = list(type(msg).__slots__)
    out = {}
    for k in keys:
        value = getattr(msg, k)
        if k == "level" and isinstance(value, (bytes, int)):  # byte: bytes in rclpy, int elsewhere
            value = value[0] if isinstance(value, bytes) else value
        out[k] = plain(value)
    return out
