"""Axle counter and RFID reader models (seed 4: n, v and t_di measured on site).

Both read the train's rigid-body motion in closed form: the front buffer is at
x_front(t) = x_front0 + v0 t + a t^2 / 2 (site frame, m), and an axle with offset
o behind the front buffer is at x_front(t) - o. With a < 0 the train stops at
t = v0 / |a| and stays there (a head beyond the stopping point never sees the
axle), or moves off again after a stand: on (stop-and-go) or back (reversing; the
heads count the axles that cross them backwards too, as a head that does not know
the direction does). The times come from ``Motion.time_at`` and ``Motion.speed_at`` (one
definition, in ``wim_model.simulate``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import AxleDetection, VehicleRead

DEFAULT_JITTER_S = 1e-4


class MotionLike(Protocol):
    """What the detectors read of ``wim_model.simulate.Motion``."""

    def time_at(self, x_front_m: np.ndarray) -> np.ndarray: ...

    def time_back_at(self, x_front_m: np.ndarray) -> np.ndarray: ...

    def speed_at(self, t_s: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class VehicleTag:
    """What the RFID tag of one vehicle tells, plus where the vehicle is in the train.

    Attributes
    ----------
    vehicle_id, vehicle_type : as written on the tag.
    length_m : length over buffers (m).
    axle_offsets_m : nominal axle positions behind the vehicle's front buffer (m).
    front_offset_m : the vehicle's front buffer behind the train's front buffer (m).
    """

    vehicle_id: str
    vehicle_type: str
    length_m: float
    axle_offsets_m: tuple[float, ...]
    front_offset_m: float


def axle_counter(
    axle_offsets_m: Sequence[float],
    motion: MotionLike,
    heads_x_m: Mapping[str, float],
    *,
    jitter_s: float = DEFAULT_JITTER_S,
    rng: np.random.Generator,
    start_ns: int = 0,
    t_end_s: float = math.inf,
) -> list[AxleDetection]:
    """Detections of every axle at every counter head.

    Parameters
    ----------
    axle_offsets_m : axle positions behind the train's front buffer (m), shape (n_axles,).
    motion : the train's motion.
    heads_x_m : head id -> head position (site frame, m).
    jitter_s : standard deviation of the Gaussian timing error of each detection (s).
    rng : numpy Generator; draws one normal number per detected axle, head by head
        in the mapping's order.
    start_ns : epoch of t = 0 (ns).
    t_end_s : detections after this time (end of the recording) are not reported.

    Returns
    -------
    Detections sorted by stamp; ``axle_index`` counts the axles seen by that head, from 0.
    """
    if not (jitter_s >= 0):
        raise RecordError("counter.jitter_s", f"must be >= 0, got {jitter_s}")
    offsets = np.asarray(axle_offsets_m, dtype=np.float64)
    out: list[AxleDetection] = []
    for head, x_m in heads_x_m.items():
        # a reversing train's axles cross the head again, backwards: a head that does
        # not know the direction counts them on
        t = np.concatenate([motion.time_at(x_m + offsets), motion.time_back_at(x_m + offsets)])
        t = np.sort(t[np.isfinite(t) & (t <= t_end_s)])
        t = t + rng.normal(0.0, jitter_s, size=t.size)
        out.extend(
            AxleDetection(stamp_ns=start_ns + round(ti * 1e9), head=head, axle_index=i)
            for i, ti in enumerate(t)
        )
    out.sort(key=lambda d: (d.stamp_ns, d.head))
    return out


def rfid_reads(
    vehicles: Sequence[VehicleTag],
    motion: MotionLike,
    x_m: float,
    *,
    speed_bias_pct: float = 0.0,
    speed_sigma_pct: float = 0.0,
    rng: np.random.Generator,
    start_ns: int = 0,
    t_end_s: float = math.inf,
) -> list[VehicleRead]:
    """One read per vehicle whose front buffer passes the reader at ``x_m``.

    The measured speed is the true speed at that moment times
    (1 + speed_bias_pct / 100 + speed_sigma_pct / 100 * N(0, 1)); ``rng`` draws
    one normal number per vehicle read.
    """
    if not (speed_sigma_pct >= 0):
        raise RecordError("rfid.speed_sigma_pct", f"must be >= 0, got {speed_sigma_pct}")
    fronts = np.array([v.front_offset_m for v in vehicles], dtype=np.float64)
    t = motion.time_at(x_m + fronts)
    seen = np.flatnonzero(np.isfinite(t) & (t <= t_end_s))
    errors = speed_bias_pct / 100.0 + speed_sigma_pct / 100.0 * rng.normal(size=seen.size)
    speeds = motion.speed_at(t[seen]) * (1.0 + errors)
    return [
        VehicleRead(
            stamp_ns=start_ns + round(float(t[j]) * 1e9),
            vehicle_id=vehicles[j].vehicle_id,
            vehicle_type=vehicles[j].vehicle_type,
            position=int(j),
            length_m=vehicles[j].length_m,
            axle_offsets_m=vehicles[j].axle_offsets_m,
            speed_mps=float(v),
        )
        for j, v in zip(seen, speeds, strict=True)
    ]
