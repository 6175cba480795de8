"""``AxleDetection`` <-> ``sensor_msgs/TimeReference``.

``header.stamp`` and ``time_ref`` both hold the detection time,
``header.frame_id`` the counter head id, ``source`` the axle index in decimal.
"""

from __future__ import annotations

import re
from collections.abc import Collection

from sensor_msgs.msg import TimeReference

from wim_msgs_py.convert.stamps import stamp_from_msg, stamp_to_msg
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import AxleDetection

_INDEX = re.compile(r"0|[1-9][0-9]*")


def detection_to_msg(detection: AxleDetection) -> TimeReference:
    """One axle detection as one ``TimeReference``."""
    msg = TimeReference()
    msg.header.stamp = stamp_to_msg(detection.stamp_ns, "detection.stamp_ns")
    msg.header.frame_id = detection.head
    msg.time_ref = stamp_to_msg(detection.stamp_ns, "detection.stamp_ns")
    msg.source = str(detection.axle_index)
    return msg


def detection_from_msg(
    msg: TimeReference, *, heads: Collection[str] | None = None
) -> AxleDetection:
    """Validate and read a detection.

    Parameters
    ----------
    msg : the message.
    heads : the counter head ids of the site (``SiteInfo.counter_heads_x_m``);
        when given, any other head is rejected.
    """
    stamp_ns = stamp_from_msg(msg.header.stamp, "detection.header.stamp")
    if stamp_from_msg(msg.time_ref, "detection.time_ref") != stamp_ns:
        raise RecordError("detection.time_ref", "must equal header.stamp")
    if not _INDEX.fullmatch(msg.source):
        raise RecordError("detection.source", f"must be a decimal axle index, got {msg.source!r}")
    head = msg.header.frame_id
    if heads is not None and head not in heads:
        raise RecordError("detection.header.frame_id", f"{head!r} is not a head of {sorted(heads)}")
    return AxleDetection(stamp_ns=stamp_ns, head=head, axle_index=int(msg.source))
