"""One passage of a train over the modelled line: motion, probes, `simulate`, and the
superposition path `moving_unit_load_response` (seed eqs. 3-5 and 9).

Models (seed section 3, Figures 9-10): (a) travelling constant forces (the static wheel
loads; a rail profile or wheel flat has no effect on them); (b) force plus the unsprung
mass riding rigidly on the rail; (c) quarter vehicle, primary suspension, rigid contact;
(d) (c) with a linearised Hertz contact spring; (e) planar vehicle: body and two bogies
in bounce and pitch, four wheelsets, primary and secondary suspension, contact springs.
Rigid contact (b, c) is an exact bilateral constraint (Lagrange multiplier); contact in
(d), (e) is unilateral (`wim_model.contact`). One wheel per axle runs on the simulated rail
``side`` with that rail's share of the axle load. A train may start and end off the model:
model (a) loads off it have no effect; in models (b)-(e) wheels off it roll on a static
continuation of the nominal track (`wim_model.contact.RailInterface`), so vehicles roll on
and off without a step. Cost of (b)-(e) per step grows with n_wheels^2..3 (the contact
system): meant for trains of a few vehicles; long trains use model (a).

Superposition: a linear, time-invariant line under forces moving at one constant speed
responds with f_tot(t) = sum_i F_i f(t - t_di) (seed eq. 5), f the response to ONE unit
force. `simulate` uses this for model (a) at constant speed (`moving_unit_load_response`,
then delayed sums); accelerating trains and models (b)-(e) are integrated directly.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.sparse as sp

from wim_model.contact import flat_impact_steps, wheel_irregularity_m
from wim_model.dynamics import (
    MODELS,
    RHO_INF_DEFAULT,
    Scheme,
    integrate_coupled,
    integrate_moving_forces,
    vehicle_system,
)
from wim_model.track import TrackModel
from wim_model.vehicles import Train
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import RAILS

# Default steps (s), from convergence runs (paper-8 at 20 m/s, paper track): the peak
# load-cell force changes by < 0.01 % from 1 ms to 0.5 ms in models a and e (the smooth
# passage is quasi-static: a sleeper's response lasts ~30 ms). A 50 mm flat's impact
# (lasting L/v ~ 2.5 ms, exciting the ~1 kHz contact resonance) peaks 0.16 % (0.1 ms) and
# 0.9 % (0.2 ms) above the 0.05 ms value; 0.1 ms is used when a wheel has a flat, and
# only where it is needed (`_IMPACT_*`): elsewhere the step is the model's default.
DT_DEFAULT_S = {"a": 1e-3, "b": 1e-3, "c": 1e-3, "d": 1e-3, "e": 1e-3}
DT_FLATS_S = 1e-4
# The fine step covers each strike from 2 ms before the flat's leading edge meets the
# rail (more than one coarse step) to 10 ms after its trailing edge leaves it (the
# ~1 kHz contact ringing has decayed), while the wheel is within 3 m of the model: off
# it the rail is static and its response reaches no probe (tests/test_flats.py compares
# with the fine step everywhere).
_IMPACT_LEAD_S = 2e-3
_IMPACT_TAIL_S = 10e-3
_IMPACT_ZONE_M = 3.0
_UNIT_DX_MAX_M = 0.02  # travel per step of the unit-load response (interpolation grid)
_EXIT_MARGIN_M = 1.0  # default end: last axle this far past the model end


class RailProfile(Protocol):
    """A vertical rail profile: ``r_m(x)`` (m, dip positive) at positions x (m)."""

    def r_m(self, x_m: np.ndarray) -> np.ndarray:
        """Profile at ``x_m`` (any shape), same shape."""
        ...


@dataclass(frozen=True)
class Motion:
    """Front buffer position x_front(t) (t >= 0, site frame): uniformly accelerated,
    x_front0 + v t + a t^2 / 2, until a braking train stops; then at rest.

    ``accel_mps2`` < 0 brakes; the train stops at t_stop = v / |a| and stays there, or,
    with a finite ``stop_s``, stands that long and moves off again with
    ``restart_accel_mps2`` (> 0: on in the same direction, a stop-and-go train; < 0:
    back the way it came, a reversing train):
    x_front(t) = x_stop + a2 (t - t_go)^2 / 2 for t > t_go = t_stop + stop_s.
    """

    speed_mps: float
    accel_mps2: float = 0.0
    x_front0_m: float = 0.0
    stop_s: float = math.inf
    restart_accel_mps2: float = 0.0

    def __post_init__(self) -> None:
        for name in ("speed_mps", "accel_mps2", "x_front0_m", "restart_accel_mps2"):
            if not math.isfinite(getattr(self, name)):
                raise RecordError(f"motion.{name}", "must be finite")
        if self.speed_mps < 0:
            raise RecordError("motion.speed_mps", f"must be >= 0, got {self.speed_mps!r}")
        if self.speed_mps == 0 and self.accel_mps2 <= 0:
            raise RecordError("motion.speed_mps", "is 0 and the train does not accelerate")
        if not self.stop_s >= 0:
            raise RecordError("motion.stop_s", f"must be >= 0, got {self.stop_s!r}")
        if math.isfinite(self.stop_s) and (self.accel_mps2 >= 0 or self.restart_accel_mps2 == 0):
            raise RecordError("motion.stop_s", "needs a braking train (accel_mps2 < 0) and "
                              "a restart_accel_mps2 other than 0")

    @property
    def stop_time_s(self) -> float:
        """When the train stops (inf if it never does)."""
        return -self.speed_mps / self.accel_mps2 if self.accel_mps2 < 0 else math.inf

    @property
    def go_time_s(self) -> float:
        """When a stopped train moves off again (inf if it never does)."""
        return self.stop_time_s + self.stop_s

    @property
    def stop_x_m(self) -> float:
        """Where the front buffer stands still (m; inf if the train never stops)."""
        t = self.stop_time_s
        return self.x_front0_m + self.speed_mps * t + 0.5 * self.accel_mps2 * t * t

    def _after_go(self, t_s: np.ndarray) -> np.ndarray:
        """(t - t_go) where the train moves again, else 0 (s)."""
        return np.maximum(t_s - self.go_time_s, 0.0) if math.isfinite(self.go_time_s) else 0.0 * t_s

    def front_m(self, t_s: np.ndarray) -> np.ndarray:
        """Front buffer position (m) at times ``t_s`` (any shape)."""
        t_all = np.asarray(t_s, dtype=float)
        t = np.minimum(t_all, self.stop_time_s)
        tg = self._after_go(t_all)
        return (self.x_front0_m + self.speed_mps * t + 0.5 * self.accel_mps2 * t * t
                + 0.5 * self.restart_accel_mps2 * tg * tg)

    def time_at(self, x_front_m: float | np.ndarray) -> np.ndarray:
        """Times (s) at which the front buffer first reaches ``x_front_m`` (any shape; a 0-d
        array for a number): the smallest positive root, in the form stable for a -> 0,
        t = 2 d / (v0 + sqrt(v0^2 + 2 a d)), d = x - x_front0; past the stop of a train
        that goes on, t_go + sqrt(2 (x - x_stop) / a2). NaN where the point is not ahead
        at t = 0 (d <= 0) or never reached (the train stops, or turns back, first).
        """
        d = np.asarray(x_front_m, dtype=np.float64) - self.x_front0_m
        disc = self.speed_mps**2 + 2.0 * self.accel_mps2 * d
        with np.errstate(invalid="ignore", divide="ignore"):
            t = 2.0 * d / (self.speed_mps + np.sqrt(disc))
            if math.isfinite(self.go_time_s) and self.restart_accel_mps2 > 0:
                beyond = d + self.x_front0_m - self.stop_x_m
                t = np.where(beyond > 0, self.go_time_s
                             + np.sqrt(2.0 * beyond / self.restart_accel_mps2), t)
        return np.where((d > 0) & np.isfinite(t), t, np.nan)

    def time_back_at(self, x_front_m: float | np.ndarray) -> np.ndarray:
        """Times (s) at which a reversing train's front buffer comes back to ``x_front_m``
        (any shape): t_go + sqrt(2 (x_stop - x) / |a2|); NaN where it never passed there
        or does not reverse."""
        x = np.asarray(x_front_m, dtype=np.float64)
        if not (math.isfinite(self.go_time_s) and self.restart_accel_mps2 < 0):
            return np.full(x.shape, np.nan)
        back = self.stop_x_m - x
        with np.errstate(invalid="ignore"):
            t = self.go_time_s + np.sqrt(2.0 * back / -self.restart_accel_mps2)
        return np.where((back > 0) & (x >= self.x_front0_m), t, np.nan)

    def speed_at(self, t_s: float | np.ndarray) -> np.ndarray:
        """Speed (m/s) at times ``t_s``: zero while a braking train stands, negative while
        a reversing one backs."""
        t = np.asarray(t_s, dtype=float)
        return (np.maximum(self.speed_mps + self.accel_mps2 * t, 0.0)
                + self.restart_accel_mps2 * self._after_go(t))


@dataclass(frozen=True)
class Probes:
    """Where the responses are wanted (site frame, m): load cells under sleepers, foot
    bending and web shear strain gauges on the rail."""

    sleeper_x_m: tuple[float, ...] = ()
    bending_x_m: tuple[float, ...] = ()
    shear_x_m: tuple[float, ...] = ()

    def operator(self, track: TrackModel) -> sp.csr_matrix:
        """(n_cells + n_bending + n_shear, 2 n_dof) rows on the state [u; v]."""
        n = track.n_dof
        rows = []
        if self.sleeper_x_m:
            su, sv = track.load_cell_operator(self.sleeper_x_m)
            rows.append(sp.hstack([su, sv]))
        for x, kind in ((self.bending_x_m, "bending"), (self.shear_x_m, "shear")):
            if x:
                rows.append(sp.hstack([track.strain_operator(x, kind),
                                       sp.csr_matrix((len(x), n))]))
        if not rows:
            return sp.csr_matrix((0, 2 * n))
        return sp.vstack(rows).tocsr()

    def split(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows of ``y`` (n_out, n) -> (sleeper force, bending strain, shear strain)."""
        a = len(self.sleeper_x_m)
        b = a + len(self.bending_x_m)
        return y[:a], y[a:b], y[b:]


@dataclass(frozen=True, eq=False)
class Response:
    """Histories of one passage on one rail.

    Attributes
    ----------
    t_s : (n_steps,) times, 0 at the start (s), step dt.
    sleeper_force_n : (n_cells, n_steps) load-cell forces, `Probes.sleeper_x_m` order (N,
        compression positive; what the load cell measures: `TrackModel.load_cell_operator`).
    bending_strain, shear_strain : (n_gauges, n_steps) rail strains (1).
    front_m : (n_steps,) front buffer position (m). axle_offsets_m : (n_wheels,) axle
        offsets from the front buffer (m), train order.
    wheel_x_m : (n_wheels, n_steps) wheel (axle) positions (m) = front_m - offsets,
        formed on first access (for a 400-axle train it is 200 MB).
    contact_force_n : (n_wheels, n_steps) wheel-rail contact forces (N, >= 0 in d, e);
        for model (a) a read-only broadcast of the static loads (no memory).
    static_wheel_load_n : (n_wheels,) static wheel loads on this rail (N).
    """

    t_s: np.ndarray
    sleeper_force_n: np.ndarray
    bending_strain: np.ndarray
    shear_strain: np.ndarray
    front_m: np.ndarray
    axle_offsets_m: np.ndarray
    contact_force_n: np.ndarray
    static_wheel_load_n: np.ndarray

    @functools.cached_property
    def wheel_x_m(self) -> np.ndarray:
        """(n_wheels, n_steps) wheel positions (m)."""
        return self.front_m[None, :] - self.axle_offsets_m[:, None]


def _response(probes: Probes, t: np.ndarray, y: np.ndarray, front: np.ndarray,
              offsets: np.ndarray, force: np.ndarray, static: np.ndarray) -> Response:
    cells, bend, shear = probes.split(y)
    return Response(t, cells, bend, shear, front, offsets, force, static)


def moving_unit_load_response(track: TrackModel, speed_mps: float, probes: Probes,
                              dt_s: float, *, rho_inf: float = RHO_INF_DEFAULT,
                              progress: Callable[[float], None] | None = None) -> Response:
    """The probes' response to ONE unit force (1 N) crossing the whole model at constant
    speed (model a): the f of seed eq. 5 and the basis [f*] of seed eq. 9.

    Parameters
    ----------
    track : the line. speed_mps : v > 0 (m/s). probes : where to respond.
    dt_s : time step = output step (s).
    rho_inf : HHT spectral radius (1 = Newmark average acceleration).

    Returns
    -------
    `Response` with one wheel: ``wheel_x_m[0]`` = ``front_m`` (n_steps,) is the load position
    x(t_k) = x_start_m - v dt + v k dt (k = 0 .. n_steps - 1): the load enters the model
    at step 1, so the line is at rest before it; the run ends when the load is 1 m past
    the model end (the free decay after that is below the track's end criterion).
    Responses are per newton: N/N for load cells, strain per N for gauges.
    ``contact_force_n`` is 1.

    Cost: one sparse solve per step (~(x_end - x_start)/(v dt) steps).
    """
    if not (math.isfinite(speed_mps) and speed_mps > 0):
        raise RecordError("speed_mps", f"must be a finite number > 0, got {speed_mps!r}")
    scheme = Scheme(dt_s, rho_inf)
    x0 = track.x_start_m - speed_mps * dt_s
    n_steps = math.ceil((track.x_end_m + _EXIT_MARGIN_M - x0) / (speed_mps * dt_s)) + 1
    t = dt_s * np.arange(n_steps)
    x = (x0 + speed_mps * t)[:, None]
    y = integrate_moving_forces(track, scheme, x, np.ones(1), probes.operator(track),
                                static_start=False, progress=progress)
    return _response(probes, t, y, x[:, 0], np.zeros(1), np.ones((1, n_steps)), np.ones(1))


def superpose(unit: Response, unit_x0_m: float, speed_mps: float, dt_s: float,
              n_steps: int, load_x0_m: np.ndarray, force_n: np.ndarray) -> np.ndarray:
    """Seed eq. 5: sum_i F_i f(t - t_di) on the grid t_k = k dt.

    Parameters
    ----------
    unit : `moving_unit_load_response` (step ``dt_u``), stacked outputs taken in the
        order cells, bending, shear. unit_x0_m : its load position at its t = 0 (m).
    speed_mps, dt_s, n_steps : the output grid.
    load_x0_m : (n_loads,) load positions at t = 0 (m). force_n : (n_loads,) forces (N).

    Returns
    -------
    (n_out, n_steps). Load i is at the unit load's place at tau = t - t_di with
    t_di = (unit_x0 - x_i0) / v; f is linearly interpolated in tau between its samples
    (exact when t_di / dt_u is an integer and dt = dt_u; otherwise the error is
    <= (v dt_u)^2 / 8 max|d^2 f/dx^2|, with v dt_u <= 2 cm by default). Before the load
    enters and after it leaves the model f = 0.
    """
    f = np.vstack([unit.sleeper_force_n, unit.bending_strain, unit.shear_strain])
    dt_u = float(unit.t_s[1] - unit.t_s[0])
    n_u = f.shape[1]
    f = np.hstack([f, np.zeros((f.shape[0], 1))])
    out = np.zeros((f.shape[0], n_steps))
    for x_i, f_i in zip(load_x0_m, force_n, strict=True):
        t_d = (unit_x0_m - x_i) / speed_mps
        k0 = max(0, math.ceil(t_d / dt_s - 1e-9))
        k1 = min(n_steps, math.floor((t_d + (n_u - 1) * dt_u) / dt_s + 1e-9) + 1)
        if k1 <= k0:
            continue
        tau = np.clip((dt_s * np.arange(k0, k1) - t_d) / dt_u, 0.0, n_u - 1)
        j = np.minimum(tau.astype(np.int64), n_u - 1)
        w = tau - j
        out[:, k0:k1] += f_i * (f[:, j] * (1.0 - w) + f[:, j + 1] * w)
    return out


def _n_steps(track: TrackModel, train: Train, motion: Motion, dt_s: float,
             t_end_s: float | None) -> int:
    if t_end_s is None:
        last = float(train.axle_offsets_m[-1])
        t_end_s = float(motion.time_at(track.x_end_m + _EXIT_MARGIN_M + last))
        if not math.isfinite(t_end_s):  # reversing: until it has backed off the model
            t_end_s = float(motion.time_back_at(track.x_start_m - _EXIT_MARGIN_M))
        if not math.isfinite(t_end_s):  # stopped for good
            t_end_s = motion.stop_time_s + 1.0
    if not (math.isfinite(t_end_s) and t_end_s > 0):
        raise RecordError("t_end_s", f"must be a finite number > 0, got {t_end_s!r}")
    return math.floor(t_end_s / dt_s + 1e-9) + 1


def _default_dt(train: Train, model: str, side: str) -> float:
    has_flats = any(v.flat_of_axle(i, side) is not None
                    for v in train.vehicles for i in range(v.n_axles))
    return DT_FLATS_S if has_flats and model != "a" else DT_DEFAULT_S[model]


def simulate(track: TrackModel, train: Train, motion: Motion, *, model: str,
             probes: Probes, dt_s: float | None = None, step_s: float | None = None,
             t_end_s: float | None = None, profile: RailProfile | None = None,
             side: str = "left",
             rho_inf: float = RHO_INF_DEFAULT, progress: Callable[[float], None] | None = None
             ) -> Response:
    """Simulate one passage of ``train`` over ``track`` with vehicle model ``model``.

    Parameters
    ----------
    track : the line (`wim_model.track.build_track`). train : vehicles from the front.
    motion : the front buffer's motion. model : ``a`` .. ``e`` (module docstring).
    probes : load cells and strain gauges to record.
    dt_s : output step = fixed time step (s); None = `DT_DEFAULT_S` per model, and when a
        wheel on this rail has a flat (models b-e) output step `DT_FLATS_S`, integrated
        at that step during each strike near the model and at the default step elsewhere
        (outputs in between cubic Hermite interpolated: `integrate_coupled`).
    step_s : with ``dt_s`` given, integrate at ``step_s`` (a multiple of ``dt_s``, s) away
        from the flats' strikes, as the default does (models b-e); None = fixed step.
    t_end_s : duration (s); None = until the last axle is 1 m past the model end (a
        reversing train: the front 1 m before the model start; or 1 s after the train
        stops for good).
    profile : rail profile with vectorised ``r_m(x)`` (m, dip positive); None = smooth.
        Models b-e only (model a is a pure force).
    side : rail simulated, ``left`` or ``right``.
    rho_inf : HHT spectral radius (1 = Newmark average acceleration, no damping; the
        default 0.9 is what keeps the rigid contact of models b, c stable).
    progress : called with the completed fraction (0..1) during long runs.

    Returns
    -------
    `Response` on the grid t_k = k dt, k = 0 .. n_steps - 1. Direct integrations start
    from static equilibrium at t = 0 (vehicle and track); model (a) at constant speed is
    the superposition of `moving_unit_load_response` (every load as if it had entered
    at the model start: the same when all axles start off the model).
    """
    if model not in MODELS:
        raise RecordError("model", f"must be one of {MODELS}, got {model!r}")
    if side not in RAILS:
        raise RecordError("side", f"must be one of {RAILS}, got {side!r}")
    dt = _default_dt(train, model, side) if dt_s is None else float(dt_s)
    scheme = Scheme(dt, rho_inf)
    n_steps = _n_steps(track, train, motion, dt, t_end_s)
    t = dt * np.arange(n_steps)
    offsets = train.axle_offsets_m
    front = motion.front_m(t)
    static = train.static_wheel_loads_n(side)
    constant = np.broadcast_to(static[:, None], (static.size, n_steps))  # no copy
    if model == "a" and motion.accel_mps2 == 0.0:
        unit = moving_unit_load_response(track, motion.speed_mps, probes,
                                         _unit_step(motion.speed_mps, dt), rho_inf=rho_inf,
                                         progress=progress)
        y = superpose(unit, float(unit.wheel_x_m[0, 0]), motion.speed_mps, dt, n_steps,
                      motion.x_front0_m - offsets, static)
        return _response(probes, t, y, front, offsets, constant, static)
    wheel_x = front[:, None] - offsets[None, :]
    out_op = probes.operator(track)
    if model == "a":
        y = integrate_moving_forces(track, scheme, wheel_x, static, out_op, progress=progress)
        return _response(probes, t, y, front, offsets, constant, static)
    veh = vehicle_system(train, model, side)
    s = wheel_irregularity_m(train, side, wheel_x, front - motion.x_front0_m,
                             None if profile is None else profile.r_m)
    coarse, fine = 1, None
    step = DT_DEFAULT_S[model] if dt_s is None else step_s
    if step is not None and step > dt:
        coarse = round(step / dt)
        if abs(coarse * dt - step) > 1e-9 * step:
            raise RecordError("step_s", f"must be a multiple of dt_s = {dt!r}, got {step!r}")
        fine = flat_impact_steps(train, side, wheel_x, front - motion.x_front0_m,
                                 np.gradient(front, dt),
                                 x_lo_m=track.x_start_m - _IMPACT_ZONE_M,
                                 x_hi_m=track.x_end_m + _IMPACT_ZONE_M,
                                 lead_s=_IMPACT_LEAD_S, tail_s=_IMPACT_TAIL_S)
    hist = integrate_coupled(track, scheme, veh, wheel_x, s, static, out_op,
                             coarse_steps=coarse, fine=fine, progress=progress)
    return _response(probes, t, hist.outputs, front, offsets, hist.contact_force_n, static)


def _unit_step(speed_mps: float, dt_s: float) -> float:
    """The unit response's step: dt / m with v dt / m <= `_UNIT_DX_MAX_M`."""
    return dt_s / max(1, math.ceil(speed_mps * dt_s / _UNIT_DX_MAX_M - 1e-9))


__all__ = [
    "DT_DEFAULT_S", "DT_FLATS_S", "Motion", "Probes", "RailProfile", "Response",
    "moving_unit_load_response", "simulate", "superpose",
]

