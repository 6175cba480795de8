"""Records <-> standard ROS 2 messages, validated on read (``RecordError`` names the field).

Every pair is ``<thing>_to_msg(record) -> msg`` and ``<thing>_from_msg(msg) -> record``;
the wire layout of each is in ``docs/interfaces.md``.
"""

from wim_msgs_py.convert.blocks import TIME_FIELD, block_from_msg, block_to_msg, rate_from_period
from wim_msgs_py.convert.detections import detection_from_msg, detection_to_msg
from wim_msgs_py.convert.diagnostics import (
    ALARM_KEYS,
    alarm_from_status,
    alarm_to_status,
    alarms_from_msg,
    alarms_to_msg,
    health_from_msg,
    health_to_msg,
    status_from_msg,
    status_to_msg,
)
from wim_msgs_py.convert.documents import (
    document_from_msg,
    document_to_msg,
    filter_from_msg,
    filter_to_msg,
    report_from_msg,
    report_to_msg,
    site_from_msg,
    site_to_msg,
    truth_from_msg,
    truth_to_msg,
    vehicle_from_msg,
    vehicle_to_msg,
)
from wim_msgs_py.convert.stamps import clock_from_msg, clock_to_msg, stamp_from_msg, stamp_to_msg

__all__ = [
    "ALARM_KEYS",
    "TIME_FIELD",
    "alarm_from_status",
    "alarm_to_status",
    "alarms_from_msg",
    "alarms_to_msg",
    "block_from_msg",
    "block_to_msg",
    "clock_from_msg",
    "clock_to_msg",
    "detection_from_msg",
    "detection_to_msg",
    "document_from_msg",
    "document_to_msg",
    "filter_from_msg",
    "filter_to_msg",
    "health_from_msg",
    "health_to_msg",
    "rate_from_period",
    "report_from_msg",
    "report_to_msg",
    "site_from_msg",
    "site_to_msg",
    "stamp_from_msg",
    "stamp_to_msg",
    "status_from_msg",
    "status_to_msg",
    "truth_from_msg",
    "truth_to_msg",
    "vehicle_from_msg",
    "vehicle_to_msg",
]
