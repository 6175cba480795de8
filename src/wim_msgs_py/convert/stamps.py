"""ROS times (``builtin_interfaces/Time``, ``rosgraph_msgs/Clock``) <-> integer ns."""

from __future__ import annotations

from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock

from wim_msgs_py.errors import RecordError

NS_PER_S = 1_000_000_000
_MAX_SEC = 2**31 - 1  # Time.sec is int32


def stamp_to_msg(stamp_ns: int, field: str = "stamp") -> Time:
    """``stamp_ns`` (ns, >= 0) as ``Time(sec, nanosec)``."""
    sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
    if not (0 <= sec <= _MAX_SEC):
        raise RecordError(field, f"{stamp_ns} ns is outside 0 .. {_MAX_SEC} s")
    return Time(sec=sec, nanosec=nanosec)


def stamp_from_msg(msg: Time, field: str = "stamp") -> int:
    """``Time`` as ns; rejects a negative time or ``nanosec`` >= 1e9."""
    if msg.sec < 0:
        raise RecordError(f"{field}.sec", f"must be >= 0, got {msg.sec}")
    if msg.nanosec >= NS_PER_S:
        raise RecordError(f"{field}.nanosec", f"must be < 1e9, got {msg.nanosec}")
    return msg.sec * NS_PER_S + msg.nanosec


def clock_to_msg(now_ns: int) -> Clock:
    """A ``/clock`` message for simulated time ``now_ns`` (ns)."""
    return Clock(clock=stamp_to_msg(now_ns, "clock"))


def clock_from_msg(msg: Clock) -> int:
    """The simulated time (ns) a ``/clock`` message carries."""
    return stamp_from_msg(msg.clock, "clock")
