"""Axle positions x_i(t) from axle-counter times and, when known, RFID axle offsets.

The train is rigid along the track: every axle follows the same motion of a
reference point, ``x_i(t) = x_ref(t) - d_i``, with ``d_i`` the distance of axle
i behind that point and a uniformly accelerated reference motion

    x_ref(t) = x0 + v0 t + a t^2 / 2        (t in s from ``t0_ns``).

Each detection of axle i by a counter head at ``x_h`` at time ``t`` gives one
equation ``x0 + v0 t + a t^2/2 - d_i = x_h``, linear in the unknowns, so one
least-squares solve over all detections fits the motion:

- with RFID offsets (``d_i`` known, reference = front buffer of the first
  vehicle) the unknowns are ``x0, v0, a``; a missing detection costs one
  equation and nothing else;
- without them (reference = axle 0, ``d_0 = 0``) the spacings ``d_1..d_{n-1}``
  are unknowns too; each axle seen by two heads pins the speed, many axles
  at different times pin the acceleration.

The acceleration is fitted only when the system is over-determined with it,
otherwise the motion is taken as constant speed (flag ``constant_speed``).

A train that brakes to a stand and moves off again (stop-and-go) is not one
uniformly accelerated motion. When the RFID offsets are known and one motion
leaves a detection more than ``STOP_TRIGGER_M`` off, the detections are split at
their longest pause and fitted as braking to a stand at ``x_s`` and moving off
from there (flag ``stop_and_go``):

    x_ref(t) = x_s - a1 (t_stop - t)^2 / 2   (t <= t_stop)
             = x_s                           (t_stop <= t <= t_go)
             = x_s + a2 (t - t_go)^2 / 2     (t >= t_go)

five unknowns (x_s, t_stop, a1, t_go, a2), nonlinear least squares. Where the
train stood is what matters for the weighing (the load cells see it for the whole
stand); it is pinned from both sides, by the braking before and the moving off
after, and the fit's residuals say whether the two agree.
Residuals are reported as time (measured minus predicted detection time) and as
position, for the solver's refinement and for quality flags.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import least_squares

from wim_estimator.errors import KinematicsError
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import AxleDetection, VehicleRead

__all__ = [
    "AxleKinematics",
    "TrainLayout",
    "fit_kinematics",
    "reversal",
    "train_layout",
]

STOP_TRIGGER_M = 0.05
"""One uniformly accelerated motion that leaves a detection further than this (m) off
is tried as stop-and-go; a sound passage fits to millimetres (counter jitter)."""

# Axles of one vehicle closer than this belong to the same bogie (m); Y25 and
# passenger bogies have 1.8-2.6 m wheelbases, bogie centres are >= 5 m apart.
BOGIE_GAP_M = 3.0


@dataclass(frozen=True, eq=False)
class AxleKinematics:
    """The fitted motion of every axle of one train.

    Attributes
    ----------
    t0_ns : time origin (ns); every ``t_s`` argument is seconds from it.
    x0_m, v0_mps, accel_mps2 : reference-point motion
        ``x_ref(t) = x0 + v0 t + a t^2/2`` in the site frame.
    offsets_m : array (n_axles,), distance of each axle behind the reference
        point (m); from RFID (reference: front buffer) or inferred (reference:
        axle 0, so ``offsets_m[0] == 0``).
    offsets_source : ``"rfid"`` or ``"counter"``.
    section_x_m : position at which ``section_speed_mps`` is evaluated
        (the middle of the instrumented section).
    det_axle : array (n_det,), axle index of each detection used.
    det_head : head id of each detection used.
    det_t_s : array (n_det,), detection times (s from ``t0_ns``).
    residuals_s : array (n_det,), measured minus predicted detection time (s).
    residuals_m : array (n_det,), predicted axle position minus head position
        at the measured time (m).
    param_cov : array (3, 3), covariance of (x0, v0, a) from the residual
        scatter (zeros when the fit has no redundancy).
    flags : e.g. ``constant_speed``, ``speed_from_hint``, ``rfid_offsets_ignored``,
        ``stop_and_go``.
    stop_t_s, go_t_s : a stop-and-go train stands from ``stop_t_s`` to ``go_t_s``
        (s from ``t0_ns``; ``v0 + a stop_t_s = 0``), then moves off with
        ``accel2_mps2``; both inf for one uniformly accelerated motion.
    """

    t0_ns: int
    x0_m: float
    v0_mps: float
    accel_mps2: float
    offsets_m: np.ndarray
    offsets_source: str
    section_x_m: float
    det_axle: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    det_head: tuple[str, ...] = ()
    det_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    residuals_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    residuals_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    param_cov: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    flags: tuple[str, ...] = ()
    stop_t_s: float = math.inf
    go_t_s: float = math.inf
    accel2_mps2: float = 0.0

    @property
    def n_axles(self) -> int:
        return int(self.offsets_m.shape[0])

    @property
    def stops(self) -> bool:
        """Whether the train stood and moved off again (stop-and-go)."""
        return math.isfinite(self.go_t_s)

    @property
    def stop_x_m(self) -> float:
        """Where the reference point stood (m; inf without a stop)."""
        if not self.stops:
            return math.inf
        t = self.stop_t_s
        return self.x0_m + self.v0_mps * t + 0.5 * self.accel_mps2 * t * t

    def _after_go_s(self, t: np.ndarray) -> np.ndarray:
        """(t - t_go) while moving off again, else 0 (s)."""
        return np.maximum(t - self.go_t_s, 0.0) if self.stops else np.zeros_like(t)

    def t_s(self, stamp_ns: int | np.ndarray) -> float | np.ndarray:
        """Seconds from ``t0_ns`` of an integer ns stamp (scalar or array)."""
        return (np.asarray(stamp_ns, dtype=np.int64) - self.t0_ns) * 1e-9

    def x_ref_m(self, t_s: float | np.ndarray) -> np.ndarray:
        """Reference-point position (m) at ``t_s`` (s from ``t0_ns``), same shape."""
        t_all = np.asarray(t_s, dtype=np.float64)
        t = np.minimum(t_all, self.stop_t_s)
        tg = self._after_go_s(t_all)
        return (self.x0_m + self.v0_mps * t + 0.5 * self.accel_mps2 * t * t
                + 0.5 * self.accel2_mps2 * tg * tg)

    def x_m(self, t_s: float | np.ndarray) -> np.ndarray:
        """Positions of every axle, array (n_axles, n_t), for times ``t_s`` (n_t,) in s."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        return self.x_ref_m(t)[None, :] - self.offsets_m[:, None]

    def speed_mps(self, t_s: float | np.ndarray) -> np.ndarray:
        """Train speed (m/s) at ``t_s`` (s from ``t0_ns``), same shape."""
        t = np.asarray(t_s, dtype=np.float64)
        return (self.v0_mps + self.accel_mps2 * np.minimum(t, self.stop_t_s)
                + self.accel2_mps2 * self._after_go_s(t))

    def time_at_s(self, x_m: float) -> np.ndarray:
        """Time (s from ``t0_ns``) each axle reaches ``x_m``, array (n_axles,).

        NaN for an axle a braking train never brings there.
        """
        delta = x_m + self.offsets_m - self.x0_m
        disc = self.v0_mps**2 + 2.0 * self.accel_mps2 * delta
        with np.errstate(invalid="ignore", divide="ignore"):
            root = np.sqrt(disc)
            # 2*delta / (v0 + root) is the forward root, stable for a -> 0.
            t = 2.0 * delta / (self.v0_mps + root)
            if self.stops:  # beyond the stand: reached after moving off again
                beyond = delta + self.x0_m - self.stop_x_m
                t = np.where(beyond > 0, self.go_t_s + np.sqrt(2.0 * beyond / self.accel2_mps2),
                             t)
                disc = np.where(beyond > 0, 0.0, disc)
        return np.where(disc >= 0.0, t, np.nan)

    def axle_speeds_mps(self, x_m: float) -> np.ndarray:
        """Speed (m/s) of the train when each axle passes ``x_m``, array (n_axles,)."""
        return self.speed_mps(self.time_at_s(x_m))

    @property
    def section_speed_mps(self) -> float:
        """Mean speed (m/s) over the axles' passages of ``section_x_m``."""
        return float(np.nanmean(self.axle_speeds_mps(self.section_x_m)))

    @property
    def section_speed_std_mps(self) -> float:
        """Standard error (m/s) of the speed when the train's middle passes the section."""
        t_mid = float(np.nanmean(self.time_at_s(self.section_x_m)))
        grad = np.array([0.0, 1.0, t_mid])
        return float(math.sqrt(max(grad @ self.param_cov @ grad, 0.0)))

    @property
    def rms_residual_s(self) -> float:
        """RMS of the detection-time residuals (s); 0 without detections."""
        r = self.residuals_s
        return float(np.sqrt(np.mean(r * r))) if r.size else 0.0

    def adjusted(self, dt_s: float = 0.0, speed_factor: float = 1.0) -> AxleKinematics:
        """This motion delayed by ``dt_s`` and with speeds scaled by ``speed_factor``.

        The pivot is the time ``t_c`` at which the train's middle passes
        ``section_x_m``: ``x'(t) = X(t_c) + f (X(t - dt) - X(t_c))``, so the
        train still passes the section's middle there, ``dt_s`` later. For the
        solver's refinement of a counter time offset or speed error.
        """
        t_c = float(np.nanmean(self.time_at_s(self.section_x_m)))
        x_c = float(self.x_ref_m(t_c))
        f = speed_factor
        x0 = (1.0 - f) * x_c + f * (
            self.x0_m - self.v0_mps * dt_s + 0.5 * self.accel_mps2 * dt_s**2
        )
        v0 = f * (self.v0_mps - self.accel_mps2 * dt_s)
        return replace(
            self, x0_m=x0, v0_mps=v0, accel_mps2=f * self.accel_mps2,
            stop_t_s=self.stop_t_s + dt_s, go_t_s=self.go_t_s + dt_s,
            accel2_mps2=f * self.accel2_mps2, flags=(*self.flags, "adjusted"),
        )


@dataclass(frozen=True, eq=False)
class TrainLayout:
    """The train as the RFID reads describe it.

    Attributes
    ----------
    offsets_m : array (n_axles,), each axle's distance behind the front buffer
        of the first vehicle (m).
    vehicle_of_axle : array (n_axles,), 0-based vehicle index of each axle.
    bogie_of_axle : array (n_axles,), 0-based bogie index over the whole train
        (axles of one vehicle closer than ``BOGIE_GAP_M`` share a bogie).
    vehicle_ids, vehicle_types : one per vehicle, in train order.
    """

    offsets_m: np.ndarray
    vehicle_of_axle: np.ndarray
    bogie_of_axle: np.ndarray
    vehicle_ids: tuple[str, ...]
    vehicle_types: tuple[str, ...]

    @property
    def n_axles(self) -> int:
        return int(self.offsets_m.shape[0])


def train_layout(reads: Sequence[VehicleRead]) -> TrainLayout:
    """Axle offsets and vehicle/bogie grouping of a train from its RFID reads.

    Raises
    ------
    RecordError
        (``vehicle_reads.position``) when the reads' positions are not exactly
        0..n-1 once each, i.e. a vehicle was missed or read twice.
    """
    ordered = sorted(reads, key=lambda r: r.position)
    positions = [r.position for r in ordered]
    if positions != list(range(len(ordered))) or not ordered:
        raise RecordError(
            "vehicle_reads.position", f"must be 0..n-1 once each, got {positions}"
        )
    offsets, vehicle, bogie = [], [], []
    front_m = 0.0
    n_bogies = 0
    for v_index, read in enumerate(ordered):
        offs = np.asarray(read.axle_offsets_m)
        new_bogie = np.concatenate([[True], np.diff(offs) >= BOGIE_GAP_M])
        bogie.append(n_bogies + np.cumsum(new_bogie) - 1)
        n_bogies += int(new_bogie.sum())
        offsets.append(front_m + offs)
        vehicle.append(np.full(offs.shape, v_index))
        front_m += read.length_m
    return TrainLayout(
        offsets_m=np.concatenate(offsets),
        vehicle_of_axle=np.concatenate(vehicle),
        bogie_of_axle=np.concatenate(bogie),
        vehicle_ids=tuple(r.vehicle_id for r in ordered),
        vehicle_types=tuple(r.vehicle_type for r in ordered),
    )


def fit_kinematics(
    detections: Sequence[AxleDetection],
    heads_x_m: Mapping[str, float],
    *,
    axle_offsets_m: Sequence[float] | np.ndarray | None = None,
    t0_ns: int | None = None,
    section_x_m: float = 0.0,
    accel: bool | None = None,
    speed_hint_mps: float | None = None,
    associate: bool = True,
) -> AxleKinematics:
    """Fit the motion of every axle to the counter detections.

    Parameters
    ----------
    detections : the train's detections, any heads, any order; ``axle_index``
        names the axle (0 = first).
    heads_x_m : head id -> head position in the site frame (m),
        e.g. ``site.counter_heads_x_m``.
    axle_offsets_m : array (n_axles,), each axle's distance behind the train's
        front buffer (m), e.g. ``train_layout(reads).offsets_m``. Ignored (flag
        ``rfid_offsets_ignored``) when the detections name an axle beyond it.
    t0_ns : time origin of the result; default the first detection.
    section_x_m : where ``section_speed_mps`` is evaluated (m).
    accel : fit the acceleration (True), assume constant speed (False), or
        fit it when the system is over-determined with it (None).
    speed_hint_mps : speed (e.g. the RFID reader's) used, at constant speed,
        when the detections alone do not determine it (one head, no offsets).
    associate : when a head counted another number of axles than expected (a
        missed or doubled axle shifts a counter's own indices), re-number that
        head's detections by time against the motion fitted to a complete head
        (needs the RFID offsets or the speed hint); flags
        ``detections_reassociated`` and, for detections near no axle,
        ``detections_unmatched`` (those are left out).

    Returns
    -------
    AxleKinematics

    Raises
    ------
    RecordError
        (``detection.head``) for a head not in ``heads_x_m``.
    KinematicsError
        when the detections do not determine every axle's motion.
    """
    dets = _checked_detections(detections, heads_x_m)
    flags: list[str] = []
    if associate:
        dets, assoc_flags = _associate_by_time(dets, heads_x_m, axle_offsets_m, speed_hint_mps)
        flags += assoc_flags
    origin = dets[0].stamp_ns if t0_ns is None else int(t0_ns)
    axle = np.array([d.axle_index for d in dets], dtype=int)
    t = np.array([(d.stamp_ns - origin) * 1e-9 for d in dets])
    xh = np.array([float(heads_x_m[d.head]) for d in dets])
    offsets, n_axles, offset_flags = _known_offsets(axle, axle_offsets_m)
    flags += offset_flags
    params, cov, with_accel, v_fixed = _solve_motion(t, xh, axle, n_axles, offsets, accel,
                                                     speed_hint_mps)
    if not with_accel:
        flags.append("constant_speed")
    if v_fixed:
        flags.append("speed_from_hint")
    x0, v0, a = params[:3]
    source = "rfid" if offsets is not None else "counter"
    if offsets is None:
        offsets = np.concatenate([[0.0], params[3:]])
    kin = _with_residuals(AxleKinematics(
        t0_ns=origin, x0_m=float(x0), v0_mps=float(v0), accel_mps2=float(a),
        offsets_m=offsets, offsets_source=source, section_x_m=float(section_x_m),
        det_axle=axle, det_head=tuple(d.head for d in dets), det_t_s=t,
        param_cov=cov, flags=tuple(flags),
    ), axle, t, xh)
    if source == "rfid" and np.max(np.abs(kin.residuals_m)) > STOP_TRIGGER_M:
        stop = _fit_stop(kin, t, xh + offsets[axle])
        if stop is not None and np.max(np.abs(stop.residuals_m)) < np.max(
                np.abs(kin.residuals_m)):
            return stop
    return kin


def reversal(detections: Sequence[AxleDetection], heads_x_m: Mapping[str, float],
             axle_offsets_m: Sequence[float] | np.ndarray) -> AxleKinematics | None:
    """The motion of a train that came in, stood and backed out, when the detections of
    one head say so; else None.

    A head that does not know the direction numbers the axles that come back on: 2k
    detections of a train of ``len(axle_offsets_m)`` >= k axles, the first k its axles
    0..k-1 going in, the rest k-1..0 coming back. They are that when they fit braking to
    a stand and moving off backwards (the stop-and-go fit with a2 < 0) to within
    ``STOP_TRIGGER_M``; at least 3 each way are needed to tell.
    """
    offsets = np.asarray(axle_offsets_m, dtype=np.float64)
    by_head: dict[str, list[AxleDetection]] = {}
    for d in _checked_detections(detections, heads_x_m):
        by_head.setdefault(d.head, []).append(d)
    for head, dets in sorted(by_head.items()):
        k, odd = divmod(len(dets), 2)
        if odd or not 3 <= k <= offsets.size:
            continue
        axle = np.concatenate([np.arange(k), np.arange(k)[::-1]])
        t = np.array([(d.stamp_ns - dets[0].stamp_ns) * 1e-9 for d in dets])
        xh = np.full(t.size, float(heads_x_m[head]))
        base = AxleKinematics(t0_ns=dets[0].stamp_ns, x0_m=0.0, v0_mps=0.0, accel_mps2=0.0,
                              offsets_m=offsets, offsets_source="rfid", section_x_m=0.0,
                              det_axle=axle, det_head=(head,) * t.size, det_t_s=t)
        back = _fit_stop(base, t, xh + offsets[axle], direction=-1.0, split=k)
        if back is not None and np.max(np.abs(back.residuals_m)) <= STOP_TRIGGER_M:
            return back
    return None


def _fit_stop(kin: AxleKinematics, t: np.ndarray, x_ref: np.ndarray, direction: float = 1.0,
              split: int | None = None) -> AxleKinematics | None:
    """``kin`` refitted as stop-and-go (module doc) to the reference point's positions
    ``x_ref`` (m) at the detection times ``t`` (s), split at their longest pause (or
    before the ``split``-th by time); None when either side has fewer than 2
    detections, the whole fewer than 6, or the fit does not give a stand between the
    two sides. ``direction`` -1: moving off backwards (a2 < 0, a reversing train)."""
    order = np.argsort(t, kind="stable")
    ts, xs = t[order], x_ref[order]
    if ts.size < 6:
        return None
    if split is None:
        split = int(np.argmax(np.diff(ts))) + 1
    if split < 2 or ts.size - split < 2:
        return None
    p0 = _stop_guess(ts[:split], xs[:split], ts[split:], xs[split:], direction)
    if p0 is None:
        return None

    def resid(p: np.ndarray) -> np.ndarray:
        x_s, t_stop, a1, t_go, a2 = p
        before = x_s - 0.5 * a1 * np.maximum(t_stop - ts, 0.0) ** 2
        after = x_s + 0.5 * a2 * np.maximum(ts - t_go, 0.0) ** 2
        return np.where(np.arange(ts.size) < split, before, after) - xs

    fit = least_squares(resid, p0, x_scale="jac", method="lm")
    x_s, t_stop, a1, t_go, a2 = fit.x
    if not (fit.success and a1 > 0 and a2 * direction > 0
            and ts[split - 1] <= t_stop <= t_go <= ts[split]):
        return None
    jtj = fit.jac.T @ fit.jac
    if np.linalg.matrix_rank(jtj) < 5:
        return None
    dof = ts.size - 5
    cov5 = float(fit.fun @ fit.fun) / dof * np.linalg.inv(jtj) if dof > 0 else np.zeros((5, 5))
    # (x0, v0, a) of the braking side: x0 = x_s - a1 t_stop^2 / 2, v0 = a1 t_stop, a = -a1
    jac = np.array([[1.0, -a1 * t_stop, -0.5 * t_stop**2, 0.0, 0.0],
                    [0.0, a1, t_stop, 0.0, 0.0],
                    [0.0, 0.0, -1.0, 0.0, 0.0]])
    stop = replace(kin, x0_m=float(x_s - 0.5 * a1 * t_stop**2), v0_mps=float(a1 * t_stop),
                   accel_mps2=float(-a1), stop_t_s=float(t_stop), go_t_s=float(t_go),
                   accel2_mps2=float(a2), param_cov=jac @ cov5 @ jac.T,
                   flags=(*(f for f in kin.flags if f != "constant_speed"), "stop_and_go"))
    xh = x_ref - stop.offsets_m[kin.det_axle]
    return _with_residuals(stop, kin.det_axle, t, xh)


def _stop_guess(ta: np.ndarray, xa: np.ndarray, tb: np.ndarray, xb: np.ndarray,
                direction: float) -> np.ndarray | None:
    """A start for the stop-and-go fit: each side's own parabola where it has 3 points
    (its vertex is the stand), else its last (first) two points' mean speed taken as
    uniformly slowing to (growing from) the stand the other side gives."""
    def vertex(t: np.ndarray, x: np.ndarray) -> tuple[float, float, float] | None:
        if t.size < 3:
            return None
        c2, c1, c0 = np.polyfit(t, x, 2)
        if abs(c2) < 1e-12:
            return None
        tv = -c1 / (2.0 * c2)
        return float(c0 + c1 * tv + c2 * tv * tv), float(tv), float(2.0 * c2)

    va, vb = vertex(ta, xa), vertex(tb, xb)
    if va is None and vb is None:
        return None
    x_s = va[0] if va is not None else vb[0]  # type: ignore[index]

    def from_pair(t1: float, x1: float, t2: float, x2: float, sign: float
                  ) -> tuple[float, float]:
        v = abs(x2 - x1) / max(t2 - t1, 1e-9)
        gap = max(abs(0.5 * (x1 + x2) - x_s), 1e-3)
        acc = v * v / (2.0 * gap)
        return 0.5 * (t1 + t2) + sign * v / acc, acc

    if va is not None and va[2] < 0:
        t_stop, a1 = va[1], -va[2]
    else:
        t_stop, a1 = from_pair(ta[-2], xa[-2], ta[-1], xa[-1], 1.0)
    if vb is not None and vb[2] * direction > 0:
        t_go, a2 = vb[1], vb[2]
    else:
        t_go, a2 = from_pair(tb[0], xb[0], tb[1], xb[1], -1.0)
        a2 *= direction
    return np.array([x_s, t_stop, a1, t_go, a2])


def _checked_detections(detections: Sequence[AxleDetection], heads_x_m: Mapping[str, float]
                        ) -> list[AxleDetection]:
    """The detections by time; RecordError for a head the site does not have."""
    dets = sorted(detections, key=lambda d: (d.stamp_ns, d.head, d.axle_index))
    if not dets:
        raise KinematicsError("no detections to fit the axle motion to")
    for d in dets:
        if d.head not in heads_x_m:
            raise RecordError(
                "detection.head", f"unknown head {d.head!r}, known {sorted(heads_x_m)}"
            )
    return dets


def _known_offsets(axle: np.ndarray, axle_offsets_m: Sequence[float] | np.ndarray | None
                   ) -> tuple[np.ndarray | None, int, list[str]]:
    """(offsets or None, number of axles, flags): the RFID offsets when they cover every
    detected axle, else None and the count the detections give (each axle seen)."""
    offsets = None if axle_offsets_m is None else np.asarray(axle_offsets_m, dtype=np.float64)
    if offsets is not None and axle.max() < offsets.shape[0]:
        return offsets, int(offsets.shape[0]), []
    flags = [] if offsets is None else ["rfid_offsets_ignored"]
    n_axles = int(axle.max()) + 1
    unseen = sorted(set(range(n_axles)) - set(axle.tolist()))
    if unseen:
        raise KinematicsError(f"axles {unseen} have no detection and no RFID offset")
    return None, n_axles, flags


def _with_residuals(kin: AxleKinematics, axle: np.ndarray, t: np.ndarray, xh: np.ndarray
                    ) -> AxleKinematics:
    """``kin`` with each detection's misfit, in m along the track and in s."""
    res_m = kin.x_ref_m(t) - kin.offsets_m[axle] - xh
    with np.errstate(divide="ignore", invalid="ignore"):
        res_s = res_m / kin.speed_mps(t)
    return replace(kin, residuals_m=res_m, residuals_s=res_s)


def _associate_by_time(
    dets: list[AxleDetection],
    heads_x_m: Mapping[str, float],
    offsets: Sequence[float] | np.ndarray | None,
    speed_hint_mps: float | None,
) -> tuple[list[AxleDetection], list[str]]:
    """Re-number the detections of incomplete heads by time (see `fit_kinematics`)."""
    by_head: dict[str, list[AxleDetection]] = {}
    for d in dets:
        by_head.setdefault(d.head, []).append(d)
    n_expected = len(offsets) if offsets is not None else max(len(v) for v in by_head.values())
    if len(by_head) < 2 or all(len(v) == n_expected for v in by_head.values()):
        return dets, []
    complete = [h for h, v in by_head.items()
                if sorted(d.axle_index for d in v) == list(range(n_expected))]
    if not complete:
        return dets, []
    ref = min(complete, key=lambda h: heads_x_m[h])
    try:
        kin = fit_kinematics(by_head[ref], heads_x_m, axle_offsets_m=offsets,
                             speed_hint_mps=speed_hint_mps, associate=False)
    except KinematicsError:
        return dets, []
    out = list(by_head[ref])
    changed = unmatched = False
    for head, head_dets in by_head.items():
        if head == ref:
            continue
        t_pred = kin.t0_ns + kin.time_at_s(heads_x_m[head]) * 1e9
        gaps = np.diff(t_pred)
        gaps = gaps[np.isfinite(gaps)]  # the motion may not bring every axle there
        tol = max(0.5 * float(gaps.min()) if gaps.size else 0.0, 1e6)
        # Track the prediction error along the train (a speed hint or an
        # extrapolated acceleration drifts slowly, a missed axle jumps a gap).
        drift = 0.0
        best: dict[int, tuple[float, AxleDetection]] = {}
        for d in head_dets:
            err = np.abs(t_pred + drift - d.stamp_ns)
            if not np.any(np.isfinite(err)) or np.nanmin(err) > tol:
                unmatched = True
                continue
            i = int(np.nanargmin(err))
            if i in best:
                unmatched = True
                if err[i] >= best[i][0]:
                    continue
            best[i] = (float(err[i]), d)
            drift = d.stamp_ns - t_pred[i]
        for i, (_, d) in best.items():
            changed |= i != d.axle_index
            out.append(AxleDetection(stamp_ns=d.stamp_ns, head=d.head, axle_index=i))
    flags = (["detections_reassociated"] if changed else []) + (
        ["detections_unmatched"] if unmatched else [])
    out.sort(key=lambda d: (d.stamp_ns, d.head, d.axle_index))
    return out, flags


def _solve_motion(
    t: np.ndarray,
    xh: np.ndarray,
    axle: np.ndarray,
    n_axles: int,
    offsets: np.ndarray | None,
    accel: bool | None,
    speed_hint_mps: float | None,
) -> tuple[np.ndarray, np.ndarray, bool, bool]:
    """Least squares for (x0, v0, a[, d_1..d_{n-1}]); returns params with a (0 if
    not fitted), the (3, 3) covariance of (x0, v0, a), whether a was fitted and
    whether v0 was fixed to the hint."""
    m = t.shape[0]
    rhs = xh.copy()
    cols = [np.ones(m), t, 0.5 * t * t]
    if offsets is None:
        spacing = np.zeros((m, n_axles - 1))
        rows = np.nonzero(axle > 0)[0]
        spacing[rows, axle[rows] - 1] = -1.0
    else:
        rhs = rhs + offsets[axle]
        spacing = np.zeros((m, 0))
    full = np.column_stack([*cols, spacing])

    def attempt(keep: list[int], fixed: dict[int, float]) -> tuple[np.ndarray, np.ndarray] | None:
        A = full[:, keep]
        b = rhs - sum((full[:, j] * val for j, val in fixed.items()), np.zeros(m))
        if A.shape[1] > m:
            return None
        scale = np.linalg.norm(A, axis=0)
        scale[scale == 0.0] = 1.0
        As = A / scale
        if np.linalg.matrix_rank(As, tol=1e-9 * max(1.0, np.abs(As).max())) < A.shape[1]:
            return None
        sol, *_ = np.linalg.lstsq(As, b, rcond=None)
        sol = sol / scale
        dof = m - A.shape[1]
        resid = b - A @ sol
        sigma2 = float(resid @ resid) / dof if dof > 0 else 0.0
        cov_k = sigma2 * np.linalg.inv(A.T @ A)
        params = np.zeros(full.shape[1])
        params[keep] = sol
        for j, val in fixed.items():
            params[j] = val
        motion = [r for r, j in enumerate(keep) if j < 3]
        cov = np.zeros((3, 3))
        cov[np.ix_([keep[r] for r in motion], [keep[r] for r in motion])] = cov_k[
            np.ix_(motion, motion)
        ]
        return params, cov

    spacing_cols = list(range(3, full.shape[1]))
    n_unknown_with_a = 3 + len(spacing_cols)
    tries: list[tuple[list[int], dict[int, float], bool]] = []
    if accel is True or (accel is None and m > n_unknown_with_a):
        tries.append(([0, 1, 2, *spacing_cols], {}, True))
    if accel is not True:
        tries.append(([0, 1, *spacing_cols], {2: 0.0}, False))
        if speed_hint_mps is not None:
            tries.append(([0, *spacing_cols], {1: float(speed_hint_mps), 2: 0.0}, False))
    for keep, fixed, with_a in tries:
        out = attempt(keep, fixed)
        if out is not None:
            return out[0], out[1], with_a, 1 in fixed
    raise KinematicsError(
        f"{m} detections of {n_axles} axles do not determine the motion"
        + ("" if speed_hint_mps is not None else " (no speed hint given)")
    )
