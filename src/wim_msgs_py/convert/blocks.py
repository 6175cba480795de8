"""``SampleBlock`` <-> ``sensor_msgs/PointCloud2``, numpy buffer views only.

Layout (``docs/interfaces.md``): one point per sample (height 1, width =
n_samples), little endian, fields all FLOAT64 count 1 packed from offset 0:
``t`` (s after ``header.stamp``, sample k at k / rate_hz) then one field per
channel named by the channel. The rate travels as the period ``t[1]``; the
reader returns the float of fewest significant digits whose reciprocal is
``t[1]``, which restores every rate of up to 15 significant digits exactly
(the writer refuses the others). A 1-sample block has no ``t[1]``: its reader
must be told the rate (the site's ``sample_rate_hz``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

from wim_msgs_py.convert.stamps import stamp_from_msg, stamp_to_msg
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import SampleBlock
from wim_msgs_py.topics import SITE_FRAME

TIME_FIELD = "t"
_WIRE = np.dtype("<f8")
# A sample may sit this fraction of a period off the uniform grid (other
# writers may compute t as k * (1 / rate) and round differently).
_GRID_TOL = 1e-6
# Relative mismatch of the block's rate against an expected rate still
# counted as the same rate (an expected 1000 Hz read back as 1000.0000000000001).
_RATE_TOL = 1e-9


@lru_cache(maxsize=1024)
def rate_from_period(period_s: float) -> float:
    """The rate (Hz) a block with ``t[1] == period_s`` was written with.

    Among the doubles whose reciprocal rounds to ``period_s`` (at most a few
    ulps around ``1 / period_s``), the one with the shortest decimal form,
    so that 49 Hz comes back as 49.0 and not 49.00000000000001.
    """
    r0 = 1.0 / period_s
    candidates = [r0]
    lo = hi = r0
    for _ in range(3):
        lo, hi = math.nextafter(lo, 0.0), math.nextafter(hi, math.inf)
        candidates += [lo, hi]
    exact = [c for c in candidates if 1.0 / c == period_s] or [r0]
    return min(exact, key=lambda c: (len(repr(c)), abs(c - r0)))


def block_to_msg(block: SampleBlock, *, frame_id: str = SITE_FRAME) -> PointCloud2:
    """A block as a ``PointCloud2`` (one copy of the samples, no Python loop over them).

    Raises ``RecordError`` when a channel is named ``t`` or the rate cannot be
    carried exactly (more than 15 significant digits).
    """
    rate_hz = float(block.rate_hz)
    if rate_from_period(1.0 / rate_hz) != rate_hz:
        raise RecordError(
            "block.rate_hz",
            f"{rate_hz!r} Hz cannot be carried exactly; round it to 15 significant digits",
        )
    if TIME_FIELD in block.channels:
        raise RecordError("block.channels", f"{TIME_FIELD!r} is the time field's name")
    n_ch, n = block.data.shape
    rows = np.empty((n, n_ch + 1), dtype=_WIRE)
    rows[:, 0] = np.arange(n) / rate_hz
    rows[:, 1:] = block.data.T
    msg = PointCloud2()
    msg.header.stamp = stamp_to_msg(block.stamp_ns, "block.stamp_ns")
    msg.header.frame_id = frame_id
    msg.height = 1
    msg.width = n
    msg.fields = [
        PointField(name=name, offset=i * _WIRE.itemsize, datatype=PointField.FLOAT64, count=1)
        for i, name in enumerate((TIME_FIELD, *block.channels))
    ]
    msg.is_bigendian = False
    msg.point_step = (n_ch + 1) * _WIRE.itemsize
    msg.row_step = msg.point_step * n
    msg.data = rows.tobytes()
    msg.is_dense = bool(np.isfinite(block.data).all())
    return msg


def block_from_msg(
    msg: PointCloud2,
    *,
    channels: Sequence[str] | None = None,
    rate_hz: float | None = None,
    frame_id: str = SITE_FRAME,
    max_samples: int | None = None,
) -> SampleBlock:
    """Validate a ``PointCloud2`` block and read it (a view of the buffer, one copy).

    Parameters
    ----------
    msg : the message.
    channels : expected channel names; the block must hold exactly this set
        (any order: rows are returned in this order).
    rate_hz : expected sample rate (Hz); the block's must agree to 1e-9
        relative and the record then carries this value. Required for 1-sample
        blocks.
    frame_id : expected ``header.frame_id``.
    max_samples : most samples per channel accepted (None: no limit); checked
        before the payload is read, so a huge block costs nothing.

    Raises
    ------
    RecordError
        naming the offending field (``block.fields[2].datatype``, ``block.t``,
        ...) and what is wrong with it.
    """
    if msg.header.frame_id != frame_id:
        raise RecordError(
            "block.header.frame_id", f"must be {frame_id!r}, got {msg.header.frame_id!r}"
        )
    stamp_ns = stamp_from_msg(msg.header.stamp, "block.header.stamp")
    if max_samples is not None and msg.width > max_samples:
        raise RecordError("block.width", f"{msg.width} samples, more than the "
                          f"{max_samples} a block may hold")
    names = _check_layout(msg)
    rows = np.frombuffer(msg.data, dtype=_WIRE).reshape(msg.width, len(names) + 1)
    block_rate_hz = _rate(rows[:, 0], rate_hz)
    order = _channel_order(names, channels)
    data = rows[:, 1:].T if order is None else rows[:, 1 + order].T
    return SampleBlock(
        stamp_ns=stamp_ns,
        rate_hz=block_rate_hz,
        channels=tuple(names) if channels is None else tuple(channels),
        data=np.ascontiguousarray(data, dtype=np.float64),
    )


def _check_layout(msg: PointCloud2) -> list[str]:
    """The channel names, after checking the layout is the contract's."""
    if msg.height != 1:
        raise RecordError("block.height", f"must be 1, got {msg.height}")
    if msg.width < 1:
        raise RecordError("block.width", "must be >= 1 (samples)")
    if msg.is_bigendian:
        raise RecordError("block.is_bigendian", "must be false (little endian)")
    fields = msg.fields
    if len(fields) < 2:
        raise RecordError(
            "block.fields", f"need {TIME_FIELD!r} and >= 1 channel, got {len(fields)}"
        )
    for i, f in enumerate(fields):
        path = f"block.fields[{i}]"
        if f.datatype != PointField.FLOAT64:
            raise RecordError(f"{path}.datatype", f"must be FLOAT64 (8), got {f.datatype}")
        if f.count != 1:
            raise RecordError(f"{path}.count", f"must be 1, got {f.count}")
        if f.offset != i * _WIRE.itemsize:
            raise RecordError(f"{path}.offset", f"must be {i * _WIRE.itemsize}, got {f.offset}")
    if fields[0].name != TIME_FIELD:
        raise RecordError("block.fields[0].name", f"must be {TIME_FIELD!r}, got {fields[0].name!r}")
    names = [f.name for f in fields[1:]]
    if len(set(names)) != len(names) or TIME_FIELD in names or "" in names:
        raise RecordError("block.fields", f"channel names must be unique and non-empty: {names}")
    point_step = len(fields) * _WIRE.itemsize
    if msg.point_step != point_step:
        raise RecordError("block.point_step", f"must be {point_step}, got {msg.point_step}")
    if msg.row_step != point_step * msg.width:
        raise RecordError(
            "block.row_step", f"must be {point_step * msg.width}, got {msg.row_step}"
        )
    if len(msg.data) != msg.row_step:
        raise RecordError("block.data", f"must hold {msg.row_step} bytes, got {len(msg.data)}")
    return names


def _rate(t_s: np.ndarray, expected_hz: float | None) -> float:
    """The sample rate from the ``t`` column, checked uniform and against ``expected_hz``."""
    if t_s[0] != 0.0:
        raise RecordError("block.t", f"t[0] must be 0 (the sample at header.stamp), got {t_s[0]}")
    if len(t_s) == 1:
        if expected_hz is None:
            raise RecordError("block.t", "a 1-sample block does not carry its rate: pass rate_hz")
        return float(expected_hz)
    period_s = float(t_s[1])
    if not (math.isfinite(period_s) and period_s > 0):
        raise RecordError("block.t", f"t[1] must be a period > 0 s, got {period_s}")
    rate_hz = rate_from_period(period_s)
    off = np.abs(t_s - np.arange(len(t_s)) / rate_hz) * rate_hz  # in periods
    bad = ~(off <= _GRID_TOL)  # NaN counts as bad
    if bad.any():
        k = int(np.argmax(bad))
        raise RecordError(
            "block.t", f"not uniform at {rate_hz} Hz: t[{k}] = {t_s[k]} s is {off[k]} periods off"
        )
    if expected_hz is None:
        return rate_hz
    if abs(rate_hz - expected_hz) > _RATE_TOL * expected_hz:
        raise RecordError("block.rate_hz", f"is {rate_hz} Hz, expected {expected_hz} Hz")
    return float(expected_hz)


def _channel_order(names: list[str], expected: Sequence[str] | None) -> np.ndarray | None:
    """Column indices that put the block's channels in ``expected`` order (None: as is)."""
    if expected is None or list(expected) == names:
        return None
    missing = [c for c in expected if c not in names]
    extra = [c for c in names if c not in expected]
    if missing or extra or len(expected) != len(names):
        raise RecordError(
            "block.fields", f"channels do not fit the site: missing {missing}, unexpected {extra}"
        )
    return np.array([names.index(c) for c in expected])
