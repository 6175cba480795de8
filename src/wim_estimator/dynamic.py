"""Static loads from dynamic forces: each vehicle's low suspension modes as unknowns.

A vehicle on a real rail bounces and pitches on its suspension: its wheel forces
are the static loads plus slowly varying modal forces, and the zone's loads
(what `solve` fits, constant forces) are their time means over a few metres,
not the static loads. What the site knows: the vehicle type (RFID) fixes the
suspension and so the modes (frequency omega_m, the force each axle feels per
unit of the mode, phi_mi), and each axle's force varies within the zone. Over
one passage a lightly damped mode is a sinusoid, so the force of axle i is

    P_i(t) = Q_i + sum_m phi_mi (A_m cos omega_m t + B_m sin omega_m t),

linear in the static loads Q and the modal amplitudes (A, B). `static_loads`
fits them together on the passage's samples (refit of the `Solution`: its
offsets, kinematic refinement and noise weights kept), with a Gaussian prior on
the amplitudes (`DynamicPrior`); the covariance of Q then holds the part of the
dynamics the data cannot separate from the loads. What neither fit describes is in
the error bars: `DynamicTable` holds each vehicle kind's residual error by speed and
zone on a rail of the reference roughness, `DynamicLearning` the site's roughness
relative to it (from locomotives of known mass), and `weigh_dynamic` takes per
vehicle the constant or the static loads, whichever the table says is the more
accurate, with a covariance that holds the dynamic part.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
from scipy.linalg import eigh

from wim_estimator.basis import AxlePositions, Basis, Windows
from wim_estimator.solver import COV_BAND, Solution
from wim_model.dynamics import vehicle_system
from wim_model.vehicles import Train, Vehicle, at_loads

if TYPE_CHECKING:  # (rail_profile builds on this module)
    from wim_estimator.rail_profile import RailEvidence
from wim_msgs_py.errors import RecordError


@dataclass(frozen=True)
class Mode:
    """One suspension mode of a vehicle on one rail: ``omega_rad_s``, ``phi`` (n_axles,)
    the wheel force per unit modal amplitude, max |phi| = 1, and ``zeta`` its damping
    ratio (1: the modal damping phi^T C phi / (2 omega phi^T M phi) of the undamped mode
    shape)."""

    omega_rad_s: float
    phi: np.ndarray
    zeta: float = 0.0


def scaled_vehicle(veh: Vehicle, wheel_loads_n: np.ndarray, by_axle: bool = False
                   ) -> Vehicle:
    """``veh``'s type with its nominal axle loads scaled to the mass of ``wheel_loads_n``
    ((n_axles,) N per wheel on one rail, the estimate; the scale clipped to 0.2-2: from
    the catalogue's loaded wagon, 90 t, its empty one is 0.25), built again at that load
    (`wim_model.vehicles.at_loads`): a loaded and an empty wagon of one type have
    different suspensions' frequencies, springs and pitch inertia.

    With ``by_axle`` each axle's nominal load is scaled to its own estimate (a 3-axle
    bogie's to the bogie's, its nominal shares kept: its loads must stay affine in
    position). How the load is shared between the axles moves the body's centre of
    gravity and each bogie's pivot, which couple bounce and pitch: the wheel forces'
    response to the rail differs by up to 0.18 of its peak between paper-8's first wagon
    (22, 22, 21, 21 t) and the same mass shared equally, 0.45 for its second (9.5, 13,
    16.5, 17 t) shared equally within each bogie (model (e), `wheel_force_transfer`). For
    loads that hold the dynamics well (a profile fit's), not the constant loads.

    Example
    -------
    >>> from wim_model.vehicles import shimmns
    >>> off = shimmns([93e3, 127e3, 162e3, 167e3])  # N: paper-8's second wagon
    >>> wheels = np.asarray(off.axle_loads_n) / 2.0
    >>> np.round(scaled_vehicle(shimmns("loaded"), wheels, by_axle=True).axle_loads_n)
    array([ 93000., 127000., 162000., 167000.])
    >>> np.round(scaled_vehicle(shimmns("loaded"), wheels).axle_loads_n)
    array([137250., 137250., 137250., 137250.])
    """
    nominal = np.asarray(veh.axle_loads_n, dtype=float)
    est = 2.0 * np.asarray(wheel_loads_n, dtype=float)
    if not by_axle:
        groups = np.zeros(nominal.size, dtype=int)
    else:
        bogie = veh.bogie_of_axle()
        three = np.bincount(bogie)[bogie] > 2
        groups = np.where(three, bogie, nominal.size + np.arange(nominal.size))
    scale = np.ones(nominal.size)
    for k in np.unique(groups):
        on = groups == k
        s = float(est[on].sum()) / float(nominal[on].sum())
        scale[on] = float(np.clip(s, 0.2, 2.0)) if np.isfinite(s) else 1.0
    return at_loads(veh, nominal * scale)


def vehicle_modes(veh: Vehicle, wheel_loads_n: np.ndarray | None = None,
                  max_hz: float = 4.0) -> tuple[Mode, ...]:
    """The undamped modes of ``veh``'s suspension below ``max_hz`` (wheels held) with their
    damping ratios, its static loads scaled to the mass of ``wheel_loads_n`` (N per wheel
    on the left rail, the estimate) when given: a loaded and an empty wagon of a type
    differ."""
    if wheel_loads_n is not None:
        veh = scaled_vehicle(veh, wheel_loads_n)
    vs = vehicle_system(Train((veh,)), "e", "left")
    free = np.setdiff1d(np.arange(vs.M.shape[0]), vs.wheel_dof)
    m, c, k = (a[np.ix_(free, free)] for a in (vs.M, vs.C, vs.K))
    w2, vec = np.linalg.eig(np.linalg.solve(m, k))
    out = []
    for j in np.argsort(w2.real):
        om = float(np.sqrt(max(w2[j].real, 0.0)))
        if om / (2 * np.pi) > max_hz:
            break
        v = vec[:, j].real
        zeta = float(v @ c @ v / (2.0 * om * (v @ m @ v))) if om > 0 else 0.0
        phi = -vs.K[np.ix_(vs.wheel_dof, free)] @ v
        out.append(Mode(om, phi / np.max(np.abs(phi)), zeta))
    return tuple(out)


KL_GRID = 150  # points of the window on which a mode's covariance is decomposed
KL_TOL = 1e-3  # functions kept: variance above this share of the largest one's
KL_MAX = 8  # and at most this many per mode


def mode_functions(mode: Mode, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How a mode's amplitude may vary over a window of times ``t_s`` (s, (n_t,)).

    Over a passage a mode is a narrow-band random process, not a fixed sinusoid: its
    stationary response to a broadband excitation (the rail's profile) has the
    autocorrelation R(tau) = exp(-zeta w |tau|) (cos w_d tau + zeta w / w_d sin w_d |tau|),
    w_d = w sqrt(1 - zeta^2), of unit variance (the displacement of a damped oscillator
    driven by white noise). Its Karhunen-Loève expansion over the window, q(t) = sum_l
    c_l f_l(t), c_l independent of variance var_l, is the form with the fewest unknowns
    for that covariance: the leading eigenvectors of R on `KL_GRID` points (those above
    `KL_TOL` of the largest, at most `KL_MAX`), of rms 1 over the grid, interpolated to
    ``t_s``. Undamped (zeta 0), R = cos w tau and the functions span {cos wt, sin wt}:
    the two quadratures A cos wt + B sin wt with A and B of variance 1 (the previous
    model: a fixed sinusoid per mode).

    Returns (n_f, n_t) functions and (n_f,) their variances (1: of the mode's amplitude).
    """
    t = np.asarray(t_s, dtype=float)
    g = np.linspace(t[0], t[-1], KL_GRID) if t.size > 1 else np.array([t[0]] * 2)
    tau = np.abs(g[:, None] - g[None, :])
    w, z = mode.omega_rad_s, float(np.clip(mode.zeta, 0.0, 0.99))
    wd = w * math.sqrt(1.0 - z * z)
    r = np.exp(-z * w * tau) * (np.cos(wd * tau) + (z * w / wd) * np.sin(wd * tau))
    # the leading ones only (what is kept): a fraction of the full decomposition's cost
    lam, vec = eigh(r, subset_by_index=[max(0, g.size - KL_MAX), g.size - 1],
                    driver="evr")
    lam, vec = lam[::-1], vec[:, ::-1]
    n_f = int(min(KL_MAX, np.sum(lam > KL_TOL * lam[0])))
    funcs = np.array([np.interp(t, g, vec[:, j] * math.sqrt(g.size)) for j in range(n_f)])
    return funcs, lam[:n_f] / g.size


@dataclass(frozen=True)
class DynamicPrior:
    """Prior of the modal amplitudes: standard deviation of the vehicle's mean wheel load
    per mode (each quadrature of an undamped one, A_m and B_m; `mode_functions`),
    ``amplitude_rel``, or ``quiet_rel`` for load cells quieter than ``quiet_noise_n`` (N
    rms, the solver's estimate: `noise_level_n`); ``significance``: the chi^2 per
    amplitude below which a vehicle's modes are not used.

    The two levels are the development set's (docs/estimator.md, "Tried"): with quiet
    cells what the modes do not describe, not the noise, dominates the data, and a tight
    prior keeps the modes from taking it up (1 %, against the seed's cells' 3 %; the
    weighing over the misfit's correlation time tightens it further, `static_loads`)."""

    amplitude_rel: float = 0.03
    quiet_rel: float = 0.01
    quiet_noise_n: float = 1000.0
    significance: float = 2.0

    def rel(self, noise_n: float) -> float:
        """The amplitudes' standard deviation (of the mean wheel load) for load cells of
        ``noise_n`` N rms."""
        return self.quiet_rel if noise_n < self.quiet_noise_n else self.amplitude_rel


@dataclass(frozen=True, eq=False)
class _ModalSystem:
    """The modal fit's normal equations without the amplitudes' prior (solved twice by
    `static_loads`: white, then over the misfit's correlation time).

    normal, rhs : (n_u, n_u), (n_u,) of the loads' corrections, the amplitudes and the
        channels' nuisances, at the white-noise weights. chi2 : the residual's chi^2 per
        dof at those weights. prior_var : (n_amp,) each amplitude's prior variance per
        unit of (prior std x mean wheel load)^2. amp_vehicle : (n_amp,) its vehicle.
    gram : per vehicle the (n_amp_v, n_amp_v) matrix of its energy (the mean square of
        its modal forces over its window, mean over its modes). mean_load_n :
        (n_vehicles,) each vehicle's mean wheel load (N). n_modes : (n_vehicles,).
    tau : the correlation time (samples) of what the fit leaves (`correlation_samples`):
        the estimate weighs the data as 1 / tau white samples, i.e. the white-noise
        problem with the prior's precision tau times larger; the reported covariance
        stays the white problem's posterior (the noise's part).
    """

    normal: np.ndarray
    rhs: np.ndarray
    chi2: float
    prior_var: np.ndarray
    amp_vehicle: np.ndarray
    gram: tuple[np.ndarray, ...]
    mean_load_n: np.ndarray
    n_modes: np.ndarray
    tau: float = 1.0


@dataclass(frozen=True, eq=False)
class StaticSolution:
    """Static loads (N per wheel) and their covariance from `static_loads`; ``modal``
    (n_vehicles,): the vehicles whose modes were fitted (the others keep the constant
    loads and the fit's variance: what they report is the constant-load estimate);
    ``energy`` (n_vehicles,): the mean square of each vehicle's fitted modal forces over
    its window (mean over its modes) over its mean wheel load squared (1; NaN for a
    vehicle without modes), how much it bounced over the zone, whether or not its modes
    were used; ``modal_loads_n``: the modal fit's loads of every vehicle, before the
    significance gate (None: not kept); ``tau_samples``: the correlation time of what
    the modes leave of the residual (`correlation_samples`), over which the data were
    weighed; ``profile_loads_n``: the loads of the fit with the rail's profile as the
    train's shared unknown (`rail_profile.add_profile`; None: not fitted, as below
    `rail_profile.PROFILE_MIN_SPEED_MPS`); ``profile_fitted`` (n_vehicles,): the vehicles
    whose forces that fit drove by the rail (a type the catalogue does not know keeps
    constant forces in it: its profile loads are not a profile estimate);
    ``profile_rail``: whether that fit was given the site's rail (`rail_profile.
    RailEvidence` of at least `rail_profile.SITE_RAIL_PASSAGES` passages): the table's
    ``profile`` errors are of such fits, ``profile_alone`` of fits without;
    ``site_learnt``: the loads were fitted on the track the site learnt from its slow
    trains; False where the site had learnt nothing yet and a fast train was fitted on
    its own site fit (`learnt_site.SiteSolve.untaught`: ``common_rel_untaught``)."""

    loads_n: np.ndarray
    std_n: np.ndarray
    cov: np.ndarray
    amplitudes: np.ndarray
    modal: np.ndarray
    energy: np.ndarray
    modal_loads_n: np.ndarray | None = None  # every vehicle's modal loads, ungated
    tau_samples: float = 1.0
    profile_loads_n: np.ndarray | None = None  # the rail profile fit's (None: not fitted)
    profile_fitted: np.ndarray | None = None  # (n_vehicles,) whose forces it modelled
    profile_rail: bool = True  # the profile fit was given the site's rail
    site_learnt: bool = True  # fitted on the site's learnt track (not its own site fit)

    def profile_estimator(self, vehicle: int) -> Estimator | None:
        """The table's estimator of ``vehicle``'s profile loads (None: not weighed by it)."""
        if not self.profile_for(vehicle):
            return None
        return "profile" if self.profile_rail else "profile_alone"

    def profile_for(self, vehicle: int) -> bool:
        """Whether the profile fit weighed ``vehicle`` (its forces driven by the rail)."""
        return self.profile_loads_n is not None and (
            self.profile_fitted is None or bool(self.profile_fitted[vehicle]))


@dataclass(frozen=True, eq=False)
class _Blocks:
    """The unknowns' columns in blocks of one sample window: ``blocks`` (k0, k1, (n_b,
    n_ch, k1 - k0)) — one per axle's load, then one per vehicle with its modes'
    functions; ``prior_var``, ``amp_vehicle``, ``gram`` as `_ModalSystem`."""

    blocks: list[tuple[int, int, np.ndarray]]
    prior_var: np.ndarray
    amp_vehicle: np.ndarray
    gram: tuple[np.ndarray, ...]
    n_modes: np.ndarray


def _columns(win: Windows, vehicle_of: np.ndarray, modes: list[tuple[Mode, ...]],
             t_s: np.ndarray) -> _Blocks:
    """Every unknown's column: the loads, then per vehicle and mode its wheel forces'
    influence times each of the mode's functions over the vehicle's window
    (`mode_functions`)."""
    blocks = [(int(win.k0[i]), int(win.k1[i]), win.values[i][None])
              for i in range(win.n_axles)]
    var: list[np.ndarray] = []
    amp_v: list[np.ndarray] = []
    gram = []
    for k, vm in enumerate(modes):
        if not vm:
            gram.append(np.zeros((0, 0)))
            continue
        axles = np.nonzero(vehicle_of == k)[0]
        k0, k1 = int(win.k0[axles].min()), int(win.k1[axles].max())
        cols, fs = [], []
        for mode in vm:
            base = np.zeros((win.n_channels, k1 - k0))
            for i, ph in zip(axles, mode.phi, strict=True):
                base[:, win.k0[i] - k0:win.k1[i] - k0] += ph * win.values[i]
            funcs, v = mode_functions(mode, t_s[k0:k1])
            cols += [base * f for f in funcs]
            fs.append(funcs)
            var.append(v)
            amp_v.append(np.full(v.size, k))
        blocks.append((k0, k1, np.array(cols)))
        # energy: the mean square over the window of each mode's force, mean over modes
        sizes = [f.shape[0] for f in fs]
        g = np.zeros((sum(sizes), sum(sizes)))
        j = 0
        for f in fs:
            g[j:j + f.shape[0], j:j + f.shape[0]] = f @ f.T / (f.shape[1] * len(fs))
            j += f.shape[0]
        gram.append(g)
    return _Blocks(blocks, np.concatenate(var) if var else np.zeros(0),
                   np.concatenate(amp_v).astype(int) if amp_v else np.zeros(0, dtype=int),
                   tuple(gram), np.array([len(vm) for vm in modes]))


def _design(ax: AxlePositions, speeds_mps: np.ndarray, basis: Basis, sol: Solution,
            train_vehicles: Sequence[Vehicle | None], vehicle_of: np.ndarray,
            t_s: np.ndarray, max_hz: float) -> _Blocks:
    """Each vehicle's modes and every unknown's column (`_columns`) at the kinematics
    ``sol`` refined."""
    x_ref = float(np.mean(basis.channel_x_m))
    win = basis.windows(ax.adjusted(sol.shift_m, sol.speed_scale, x_ref),
                        speeds_mps * sol.speed_scale)
    modes = [vehicle_modes(veh, sol.loads_n[vehicle_of == k], max_hz) if veh is not None
             else () for k, veh in enumerate(train_vehicles)]
    return _columns(win, vehicle_of, modes, t_s)


def _normal(blocks: list[tuple[int, int, np.ndarray]], w: np.ndarray, n_s: int,
            r: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Normal matrix and right-hand side (of residual ``r`` (n_ch, n_s); zeros when None)
    of the columns' blocks, then per channel an offset and a zero drift (linear in time),
    with the channels weighted by ``w`` (n_ch,) (0: not used; its nuisances pinned)."""
    n_ch = w.size
    start = np.cumsum([0] + [b.shape[0] for _, _, b in blocks])
    n_c = int(start[-1])
    tau = (np.arange(n_s) - 0.5 * (n_s - 1)) / n_s
    n_u = n_c + 2 * n_ch
    N = np.zeros((n_u, n_u))
    rhs = np.zeros(n_u)
    for a, (k0a, k1a, ba) in enumerate(blocks):
        sa = slice(start[a], start[a + 1])
        wa = ba * w[None, :, None]
        if r is not None:
            rhs[sa] = np.einsum("ics,cs->i", wa, r[:, k0a:k1a])
        N[sa, n_c:n_c + n_ch] = wa.sum(axis=2)
        N[sa, n_c + n_ch:] = wa @ tau[k0a:k1a]
        for b in range(a, len(blocks)):
            k0b, k1b, bb = blocks[b]
            lo, hi = max(k0a, k0b), min(k1a, k1b)
            if hi > lo:
                xa = wa[:, :, lo - k0a:hi - k0a].reshape(wa.shape[0], -1)
                xb = bb[:, :, lo - k0b:hi - k0b].reshape(bb.shape[0], -1)
                N[sa, start[b]:start[b + 1]] = xa @ xb.T
    for j in range(n_ch):
        i0, i1 = n_c + j, n_c + n_ch + j
        if w[j] == 0.0:
            N[i0, i0] = N[i1, i1] = 1.0
            continue
        N[i0, i0], N[i0, i1], N[i1, i1] = w[j] * n_s, w[j] * tau.sum(), w[j] * tau @ tau
        if r is not None:
            rhs[i0], rhs[i1] = w[j] * r[j].sum(), w[j] * r[j] @ tau
    return np.triu(N) + np.triu(N, 1).T, rhs


def correlation_samples(residual: np.ndarray, used: np.ndarray) -> float:
    """The integrated autocorrelation time (samples, >= 1) of a fit's residual (n_ch, n_s)
    over the channels ``used``: 1 + 2 sum of its normalised autocorrelation up to the
    first negative lag, mean over the channels. A sum of n samples of a process with
    this correlation time varies as n / tau_int independent ones would: white noise 1,
    a first-order process of lag-one correlation rho (1 + rho) / (1 - rho)."""
    res = np.nan_to_num(np.asarray(residual, dtype=float))[np.asarray(used, dtype=bool)]
    if res.size == 0 or res.shape[1] < 4:
        return 1.0
    res = res - res.mean(axis=1, keepdims=True)
    spec = np.fft.rfft(res, n=2 * res.shape[1], axis=1)
    ac = np.fft.irfft(np.abs(spec) ** 2, axis=1)[:, :res.shape[1]].mean(axis=0)
    if ac[0] <= 0:
        return 1.0
    ac = ac / ac[0]
    cut = int(np.argmax(ac < 0)) if np.any(ac < 0) else ac.size
    return float(max(1.0, 1.0 + 2.0 * ac[1:cut].sum()))


def static_loads(y: np.ndarray, ax: AxlePositions, speeds_mps: np.ndarray, basis: Basis,
                 sol: Solution, train_vehicles: Sequence[Vehicle | None],
                 vehicle_of: np.ndarray,
                 t_s: np.ndarray, prior: DynamicPrior | None = None, max_hz: float = 4.0
                 ) -> StaticSolution:
    """Static wheel loads of one passage, each vehicle's low modes fitted with them.

    Parameters
    ----------
    y : (n_ch, n_s) the samples `sol` was fitted to. ax, speeds_mps : the axle positions
        and speeds given to `solve`. basis : its basis. sol : its `best` solution.
    train_vehicles : the vehicles by RFID type (their suspensions: `vehicle_modes`); None
        for a type the catalogue does not know (its loads stay constant forces).
    vehicle_of : (n_axles,) vehicle index of every axle. t_s : (n_s,) sample times (s).
    prior : of the modal amplitudes (its level by the solver's noise estimate,
        `noise_level_n`). max_hz : the modes fitted (`vehicle_modes`).

    Each mode's amplitude varies over the vehicle's window as its damping allows
    (`mode_functions`). The data are weighted by the channels' noise over the residual's
    correlation time (`correlation_samples`): what the modes do not describe is smooth
    in time, not white, so n samples of it weigh as n / tau_int (the realistic load
    cells' residual: ~100 samples; the seed's, nearly white: 1-10).
    """
    prior = prior or DynamicPrior()
    cb = _design(ax, speeds_mps, basis, sol, train_vehicles, vehicle_of, t_s, max_hz)
    used = sol.channel_used
    w = np.where(used, 1.0 / sol.noise**2, 0.0)
    n_s = y.shape[1]
    r = np.nan_to_num(sol.residual) if sol.residual.size else y
    N, rhs = _normal(cb.blocks, w, n_s, r)
    n_u = N.shape[0]
    # the residual's chi^2 per dof at the white weights: the noise weights' scale (as
    # the solver's covariance)
    chi2 = float(np.sum(w[:, None] * r**2) / max(1, used.sum() * n_s - n_u))
    mean_load = np.array([float(np.mean(sol.loads_n[vehicle_of == k])) if np.any(vehicle_of == k)
                          else 1.0 for k in range(len(cb.gram))])
    rel = np.full(len(cb.gram), prior.rel(noise_level_n(sol)))
    white = _ModalSystem(N, rhs, chi2, cb.prior_var, cb.amp_vehicle, cb.gram, mean_load,
                        cb.n_modes)
    # what the modal fit leaves is smooth in time, not white: the data weigh as many
    # independent samples as its correlation time allows (a second solve)
    _, delta = _posterior(white, sol.loads_n.size, rel)
    tau = correlation_samples(_misfit(cb.blocks, r, delta, used.size), used)
    return _solve_static(replace(white, tau=tau), sol, vehicle_of, rel, prior.significance)


def _misfit(blocks: list[tuple[int, int, np.ndarray]], r: np.ndarray, delta: np.ndarray,
            n_ch: int) -> np.ndarray:
    """(n_ch, n_s) what the modal fit's solution ``delta`` (the columns' blocks', then the
    channels' offsets and drifts) leaves of the residual ``r``."""
    n_s = r.shape[1]
    out = r.copy()
    j = 0
    for k0, k1, b in blocks:
        out[:, k0:k1] -= np.einsum("i,ics->cs", delta[j:j + b.shape[0]], b)
        j += b.shape[0]
    tau = (np.arange(n_s) - 0.5 * (n_s - 1)) / n_s
    out -= delta[j:j + n_ch, None] + delta[j + n_ch:j + 2 * n_ch, None] * tau[None, :]
    return out


def _posterior(system: _ModalSystem, n_ax: int, rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """With the amplitudes' prior of standard deviations ``rel`` (n_vehicles,; of each
    vehicle's mean wheel load): the posterior covariance per unit chi^2 of the
    white-noise problem (what the load cells' noise leaves: the fit's variance, beside
    which the dynamic table holds the rest), and the solution with the data weighed over
    the misfit's correlation time ``system.tau`` (the white problem with the prior's
    precision tau times larger)."""
    zi = np.arange(n_ax, n_ax + system.prior_var.size)
    s = rel[system.amp_vehicle] * system.mean_load_n[system.amp_vehicle]
    prec = 1.0 / (system.prior_var * np.maximum(s, 1e-9) ** 2)
    N = system.normal.copy()
    N[zi, zi] += prec
    Ninv = np.linalg.inv(N)
    if system.tau == 1.0:
        return Ninv, Ninv @ system.rhs
    N[zi, zi] += (system.tau - 1.0) * prec
    return Ninv, np.linalg.solve(N, system.rhs)


def _solve_static(system: _ModalSystem, sol: Solution, vehicle_of: np.ndarray,
                  rel: np.ndarray, significance: float) -> StaticSolution:
    """`static_loads`' solution of ``system`` with the prior standard deviations ``rel``
    (n_vehicles,) and its significance gate."""
    n_ax = sol.loads_n.size
    n_amp = system.prior_var.size
    Ninv, delta = _posterior(system, n_ax, rel)
    cov = Ninv[:n_ax, :n_ax] * system.chi2
    loads = sol.loads_n + delta[:n_ax]
    modal_loads = loads.copy()
    # a vehicle whose modes the data do not show (chi^2 of its amplitudes below
    # `significance` per amplitude) keeps the constant-load fit: its modes would only
    # add variance (at low speed, on a smooth rail)
    n_v = system.mean_load_n.size
    modal = np.zeros(n_v, dtype=bool)
    energy = np.full(n_v, np.nan)
    for k in range(n_v):
        z = n_ax + np.nonzero(system.amp_vehicle == k)[0]
        m = vehicle_of == k
        if z.size:
            energy[k] = float(delta[z] @ system.gram[k] @ delta[z] / system.mean_load_n[k] ** 2)
            cz = Ninv[np.ix_(z, z)] * system.chi2
            modal[k] = bool(delta[z] @ np.linalg.solve(cz, delta[z]) >= significance * z.size)
        if not modal[k]:
            loads[m] = sol.loads_n[m]
            idx = np.nonzero(m)[0]
            cov[np.ix_(idx, idx)] = np.diag(sol.std_n[m] ** 2)
    return StaticSolution(loads, np.sqrt(np.diag(cov)), cov, delta[n_ax:n_ax + n_amp], modal,
                          energy, modal_loads, system.tau)


def noise_floor(n_s: int, ax: AxlePositions, speeds_mps: np.ndarray, basis: Basis,
                sol: Solution, train_vehicles: Sequence[Vehicle | None],
                vehicle_of: np.ndarray, t_s: np.ndarray, noise_n: float,
                prior: DynamicPrior | None = None, max_hz: float = 4.0,
                rel: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """What white noise alone leaves in the loads: their covariances (N^2, (n_axles,
    n_axles)) for load cells of ``noise_n`` N rms per sample, on the channels and at the
    kinematics of ``sol``, over ``n_s`` samples (the other arguments as `static_loads`).

    ``constant``: constant loads and an offset per channel (the baseline's unknowns),
    (J^T J)^-1 noise_n^2: the Cramér-Rao bound of the constant-load model for Gaussian
    noise, and for any white noise of that variance the smallest covariance of a linear
    unbiased estimator (Gauss-Markov). It knows the site's influence lines and the
    axles' positions, which the solver fits: a lower bound of what the solver can do,
    and of what any estimator of the modal model can (more unknowns only add variance).
    ``modes``: the modal fit's posterior covariance (`static_loads`: the modes'
    functions, a zero drift per channel, the amplitudes' prior) for that noise: the
    Bayesian bound of the modal model, every vehicle's modes fitted, for amplitudes of
    the prior's standard deviation: ``rel`` ((n_vehicles,), of each vehicle's mean wheel
    load) instead of the prior's level gives the bound for amplitudes of that size (the
    posterior covariance of a linear Gaussian model depends on the amplitudes' variance,
    not on the amplitudes, and grows with it).
    """
    prior = prior or DynamicPrior()
    cb = _design(ax, speeds_mps, basis, sol, train_vehicles, vehicle_of, t_s, max_hz)
    n_ax, n_ch = sol.loads_n.size, sol.channel_used.size
    w = np.where(sol.channel_used, 1.0 / noise_n**2, 0.0)
    N, _ = _normal(cb.blocks, w, n_s)
    n_c = N.shape[0] - 2 * n_ch
    zi = np.arange(n_ax, n_c)
    mean_load = np.array([np.mean(sol.loads_n[vehicle_of == k]) for k in cb.amp_vehicle])
    level = np.full(len(cb.gram), prior.rel(noise_n)) if rel is None else np.asarray(rel)
    N[zi, zi] += 1.0 / (cb.prior_var * (np.maximum(level[cb.amp_vehicle], 1e-9)
                                        * mean_load) ** 2)
    const = np.r_[np.arange(n_ax), np.arange(n_c, n_c + n_ch)]
    cov_c = np.linalg.inv(N[np.ix_(const, const)])[:n_ax, :n_ax]
    cov_m = np.linalg.inv(N)[:n_ax, :n_ax]
    return cov_c, cov_m


REFERENCE_PSD = "fra-class-5"  # the table's roughness: the site's level is relative to it
TABLE_SCHEMA = "wim/dynamic_table/2"
# "profile": the rail profile fit given the site's rail (what `SITE_RAIL_PASSAGES` earlier
# passages told of it); "profile_alone": the same fit without it (a site's first fast trains)
Estimator = Literal["constant", "modes", "profile", "profile_alone"]
ESTIMATORS: tuple[Estimator, ...] = ("constant", "modes", "profile", "profile_alone")
REQUIRED_ESTIMATORS: tuple[Estimator, ...] = ("constant", "modes")  # in every zone's table
ENERGY_PARTS = ("dynamic", "noise")
# a zone's train-wide parts (`ZoneTable`), each optional: one value per speed or none
COMMON_PARTS = ("common", "common_rel", "gain", "common_rel_alone", "common_rel_untaught",
                "gain_untaught")
Level = Literal["axle", "vehicle"]
LEVELS: tuple[Level, ...] = ("axle", "vehicle")


FREIGHT_TYPES = ("shimmns", "sgns")  # wagons whose load varies: their kinds by load class


def vehicle_kind(vehicle_type: str, mass_t: float,
                 load_classes_t: tuple[float, float] = (35.0, 70.0)) -> str:
    """``<type>``, or for a freight wagon ``<type>:empty|part|loaded`` by its mass (t):
    an empty and a loaded wagon of one type have different suspensions' responses."""
    if vehicle_type not in FREIGHT_TYPES:
        return vehicle_type
    lo, hi = load_classes_t
    return f"{vehicle_type}:{'empty' if mass_t < lo else 'part' if mass_t < hi else 'loaded'}"


@dataclass(frozen=True)
class ZoneTable:
    """The residual dynamic error of each vehicle kind over one zone length.

    kinds : kind (`DynamicTable.kind`) -> estimator (``constant``: the solver's loads,
        ``modes``: `static_loads`, ``profile``: `rail_profile.profile_loads` where it was
        fitted, the constant loads below its speed; a zone's table may lack it) -> level
        (``axle``: an axle's load, ``vehicle``: the vehicle's mass) -> (n_v,) error scale
        relative to the static load or mass (1) at each of the table's speeds, on a rail
        of the reference roughness, beyond what the fit's own covariance says.
    kind_rho : correlation of the axles' errors between two vehicles of the same kind
        in one train (the same suspension over the same rail at the same speed: nearly
        the same response); within a vehicle it follows from its two levels.
    noise_n : the load cells' noise the table was made with (N rms per channel, the
        solver's estimate, median over the calibration): the modal fit's prior weighs
        more against noisier data, so what the dynamics leave depends on it.
    ref_ms : mean of ((x^2 - f^2) / (a T)^2) over the calibration's reference
        (locomotive) axles, x their relative error, f the fit's, a the rail's roughness:
        T is scaled for 2-sigma coverage, not a root mean square (the errors have heavy
        tails), and this is the second moment `DynamicLearning` must divide by to learn
        a site's roughness on the table's scale.
    energy : kind -> ``dynamic`` and ``noise`` -> (n_v,) per speed: a vehicle's modal
        energy (`StaticSolution.energy`) is E[e] = k^2 D + N on a site of roughness k,
        D the dynamics' part on the reference rail, N the part that does not grow with
        the rail's roughness (what the load cells' noise and the site model's error put
        into the fitted amplitudes); what `DynamicLearning.learn_energy` learns k from.
    common : (n_v,) per speed, the rms over trains of the common acceleration of the
        wheelsets over the zone (m/s^2) on the reference rail, A: every wheelset follows
        the same rail at the same speed, so every axle's zone force gains m_u a, m_u its
        unsprung mass on the rail, a one number per train (the mean vertical
        acceleration over the zone: the curvature of the loaded rail under it times
        v^2). It does not average out in a train's mass, and no fit of one passage can
        tell it from the static loads (a force fixed in position). It correlates the
        errors of every two axles of a train (`weigh_dynamic`). Empty: not modelled.
    common_rel : (n_v,) per speed, the rms relative error common to every axle's load of a
        train on the reference rail, C (1): measured beside ``common`` from the same
        products of errors, it is most of what the trains' axles share (load-
        proportional, and on class 6 0.4-0.47 of class 5: the rail's doing).
    gain : (n_v,) per speed, the rms relative error common to every axle of a train that
        is not the rail's (1, the same on any rail), s: the site model's, a gain on all
        the loads of a passage (the influence lines fitted or learnt from a few passages,
        the cells' biases and zero drifts under them; at 5 m/s, where the dynamics are
        small, most of the trains' error with the realistic cells: 0.09-0.12 % of the
        train's mass, 20-30 x the fit's standard error). With ``common_rel`` it
        correlates every two axles by ((k C)^2 + s^2) Q_i Q_j. Empty: not modelled.
    common_rel_alone : (n_v,) per speed, C of a site's first fast trains, whose profile
        fits had none of its rail (``profile_alone``): not knowing the rail, a fit
        mistakes part of it for the loads of the whole train (the shipped table's
        10-sleeper zone at 15-40 m/s: 1.7-3.1 x C). Empty: ``common_rel``.
    common_rel_untaught, gain_untaught : (n_v,) per speed, C and the s beyond ``gain``
        of the fast trains a site weighs before it has learnt its track from a slow one
        (`learnt_site.SiteSolve.untaught`): each on its own site fit, which at speed
        takes part of the bounce for the track, and its profile fit alone; at the
        table's speeds a site learns from, the first faster speed's. Empty:
        ``common_rel_alone`` and ``gain``.
    """

    kinds: dict[str, dict[str, dict[str, tuple[float, ...]]]]
    kind_rho: float
    noise_n: float = 50.0
    ref_ms: float = 1.0
    energy: dict[str, dict[str, tuple[float, ...]]] = field(default_factory=dict)
    common: tuple[float, ...] = ()
    common_rel: tuple[float, ...] = ()
    gain: tuple[float, ...] = ()
    common_rel_alone: tuple[float, ...] = ()
    common_rel_untaught: tuple[float, ...] = ()
    gain_untaught: tuple[float, ...] = ()


@dataclass(frozen=True)
class DynamicTable:
    """What the dynamics leave in each vehicle kind's loads, by speed and zone length.

    A vehicle's dynamic wheel forces are those of a linear system (its suspension on
    the track) driven by the rail's profile: for profiles of one spectral shape they
    scale with the profile's amplitude, and their share in the zone's estimate depends
    on the kind of vehicle (type and load: its modes), the speed (which wavelengths
    excite them, how many periods the zone averages) and the zone's length. The table
    holds that share for a rail of the reference roughness (`REFERENCE_PSD`, FRA class
    5; class 6 has the same shape at 0.40 of its amplitude), measured on simulated
    traffic (`wim-bench field --calibrate`, model e, sites other than the benchmark's);
    the site's own roughness relative to it is learnt from locomotives
    (`DynamicLearning`).

    speeds_mps : (n_v,) the table's speeds, increasing. zones : zone length
    (instrumented sleepers) -> its `ZoneTable` per load-cell noise (one or more, by
    increasing ``noise_n``). load_classes_t : a freight wagon of the
    table is ``<type>:empty`` below the first mass (t), ``:part`` below the second,
    else ``:loaded``. source : how the table was made.
    """

    speeds_mps: tuple[float, ...]
    zones: dict[int, tuple[ZoneTable, ...]]
    load_classes_t: tuple[float, float] = (35.0, 70.0)
    source: str = ""

    SPEED_EXPONENT = 1.5  # beyond the table's speeds (the class-5 trend of the error)

    def zone(self, n_sleepers: int, noise_n: float | None = None) -> ZoneTable:
        """The table of the zone length nearest ``n_sleepers`` and, of its tables, the one
        of the load-cell noise nearest ``noise_n`` (N rms, by ratio; None: the quietest)."""
        tables = self.zones[min(self.zones, key=lambda n: (abs(n - n_sleepers), n))]
        if noise_n is None or not math.isfinite(noise_n) or noise_n <= 0:
            return tables[0]
        return min(tables, key=lambda z: abs(math.log(noise_n / z.noise_n)))

    def kind(self, zone: ZoneTable, vehicle_type: str, mass_t: float) -> str | None:
        """The table's kind of a vehicle of ``vehicle_type`` weighing ``mass_t`` (the
        estimate, t), None when the table does not know it."""
        kind = vehicle_kind(vehicle_type, mass_t, self.load_classes_t)
        return kind if kind in zone.kinds else None

    def rel_std(self, zone: ZoneTable, kind: str | None, estimator: Estimator,
                speed_mps: float, level: Level = "axle") -> float:
        """Relative error scale (1) of ``kind``'s axles or mass (``level``) at
        ``speed_mps`` on the reference rail, log-linear between the table's speeds,
        ∝ v^1.5 beyond; an unknown kind (None) gets the largest of every kind's (its
        loads are constant forces)."""
        if kind is None:
            return max(self.rel_std(zone, k, "constant", speed_mps, level) for k in zone.kinds)
        if estimator not in zone.kinds[kind]:
            return math.inf  # an estimator the table was not made with: never the better
        return self._by_speed(zone.kinds[kind][estimator][level], speed_mps)

    def common_mps2(self, zone: ZoneTable, speed_mps: float) -> float:
        """The rms common acceleration A of the wheelsets over the zone (m/s^2,
        `ZoneTable.common`) at ``speed_mps`` on the reference rail, linear between the
        table's speeds (`_by_speed`), ∝ v^1.5 beyond; 0 when the table has none."""
        return self._by_speed(zone.common, speed_mps, linear=True) if zone.common else 0.0

    def common_rel(self, zone: ZoneTable, speed_mps: float, k: float,
                   rail_known: bool = True, site_learnt: bool = True) -> float:
        """The rms relative error common to a train's loads (1) at ``speed_mps`` on a rail
        of roughness ``k``: sqrt((k C)^2 + s^2), C linear between the table's speeds
        (`_by_speed`), ∝ v^1.5 beyond (`ZoneTable.common_rel`; not ``rail_known``,
        `ZoneTable.common_rel_alone`; not ``site_learnt``, `ZoneTable.common_rel_untaught`;
        each where the table has it),
        s linear between the table's speeds and the nearest one's beyond
        (`ZoneTable.gain`, and not ``site_learnt`` with `ZoneTable.gain_untaught` in
        quadrature: the site model's error does not grow with the dynamics); 0 when the
        table has neither."""
        if not site_learnt and zone.common_rel_untaught:
            part = zone.common_rel_untaught
        elif not rail_known and zone.common_rel_alone:
            part = zone.common_rel_alone
        else:
            part = zone.common_rel
        c = k * self._by_speed(part, speed_mps, linear=True) if part else 0.0
        s = float(np.interp(speed_mps, self.speeds_mps, zone.gain)) if zone.gain else 0.0
        if not site_learnt and zone.gain_untaught:
            s = math.hypot(s, float(np.interp(speed_mps, self.speeds_mps, zone.gain_untaught)))
        return float(np.hypot(c, s))

    def _by_speed(self, values: Sequence[float], speed_mps: float, linear: bool = False
                  ) -> float:
        """``values`` (one per table speed) at ``speed_mps``: log-linear between the
        table's speeds (``linear``: linear), ∝ v^1.5 beyond.

        The train-wide parts (A, C) are linear: the calibration splits a train's shared
        error between them (nearly alike for like vehicles: `wim-bench field
        --calibrate`) and may give either 0 at a speed (the shipped table, realistic
        cells: A 0 at 30 m/s and 0.90 m/s^2 at 40, C 0.72 % and 0), and log-linear from
        a 0 both vanish between the speeds: at 37.5 m/s, 10 sites per rail class, 0.71
        of the axles and 0.70 of the trains within 2 sigma on class 6
        (docs/estimator.md)."""
        v = np.asarray(self.speeds_mps)
        u = float(np.clip(speed_mps, v[0], v[-1]))
        out = float(np.interp(u, v, values)) if linear else \
            float(np.exp(np.interp(u, v, np.log(np.maximum(np.asarray(values), 1e-6)))))
        return out * (max(speed_mps, 1e-3) / u) ** self.SPEED_EXPONENT

    def energy_parts(self, zone: ZoneTable, kind: str | None, speed_mps: float
                     ) -> tuple[float, float] | None:
        """(D, N) of ``kind``'s modal energy at ``speed_mps`` (`ZoneTable.energy`),
        log-linear between the table's speeds, beyond them the nearest speed's; None
        when the table does not know the kind."""
        if kind not in zone.energy:
            return None
        u = float(np.clip(speed_mps, self.speeds_mps[0], self.speeds_mps[-1]))
        e = zone.energy[kind]
        return (float(np.exp(np.interp(u, self.speeds_mps, np.log(e["dynamic"])))),
                float(np.interp(u, self.speeds_mps, e["noise"])))

    def to_dict(self) -> dict[str, object]:
        return {"schema": TABLE_SCHEMA, "reference_psd": REFERENCE_PSD,
                "speeds_mps": list(self.speeds_mps), "load_classes_t": list(self.load_classes_t),
                "source": self.source,
                "zones": {str(n): [{"kinds": z.kinds, "kind_rho": z.kind_rho,
                                    "noise_n": z.noise_n, "ref_ms": z.ref_ms,
                                    "energy": z.energy,
                                    **{p: list(getattr(z, p)) for p in COMMON_PARTS}}
                                   for z in zs]
                          for n, zs in self.zones.items()}}

    @classmethod
    def from_dict(cls, doc: dict, path: str = "dynamic_table") -> DynamicTable:
        try:
            if doc["schema"] != TABLE_SCHEMA or doc["reference_psd"] != REFERENCE_PSD:
                raise ValueError(f"schema {doc['schema']!r}, rail {doc['reference_psd']!r}")
            speeds = tuple(float(v) for v in doc["speeds_mps"])
            zones = {int(n): tuple(sorted((ZoneTable(
                {k: {e: {lv: tuple(float(x) for x in z["kinds"][k][e][lv]) for lv in LEVELS}
                     for e in ESTIMATORS if e in REQUIRED_ESTIMATORS or e in z["kinds"][k]}
                 for k in z["kinds"]}, float(z["kind_rho"]),
                float(z["noise_n"]), float(z["ref_ms"]),
                {k: {p: tuple(float(x) for x in z["energy"][k][p]) for p in ENERGY_PARTS}
                 for k in z["energy"]},
                *(tuple(float(x) for x in z.get(p, ())) for p in COMMON_PARTS))
                for z in zs),
                key=lambda z: z.noise_n)) for n, zs in doc["zones"].items()}
            lo, hi = (float(x) for x in doc["load_classes_t"])
        except (KeyError, TypeError, ValueError) as exc:
            raise RecordError(path, f"not a dynamic table ({exc})") from exc
        bad = [k for zs in zones.values() for z in zs for k, e in z.kinds.items()
               if any(len(t) != len(speeds) or not all(math.isfinite(x) and x > 0 for x in t)
                      for lv in e.values() for t in lv.values())]
        bad += [f"noise_n {z.noise_n}, ref_ms {z.ref_ms}" for zs in zones.values() for z in zs
                if not (math.isfinite(z.noise_n) and z.noise_n > 0
                        and math.isfinite(z.ref_ms) and z.ref_ms > 0)]
        bad += [f"energy of {k}" for zs in zones.values() for z in zs
                for k, e in z.energy.items()
                if len(e["dynamic"]) != len(speeds) or len(e["noise"]) != len(speeds)
                or not all(math.isfinite(x) and x > 0 for x in e["dynamic"])
                or not all(math.isfinite(x) and x >= 0 for x in e["noise"])]
        bad += [f"{name} {part}" for zs in zones.values() for z in zs
                for name, part in ((p, getattr(z, p)) for p in COMMON_PARTS)
                if part and (len(part) != len(speeds)
                             or not all(math.isfinite(x) and x >= 0 for x in part))]
        if not zones or not all(zones.values()) or len(speeds) < 2 \
                or list(speeds) != sorted(speeds) or bad:
            raise RecordError(path, f"needs increasing speeds, a table per zone and positive "
                              f"errors per speed ({bad})")
        return cls(speeds, zones, (lo, hi), str(doc.get("source", "")))

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))

    @classmethod
    def load(cls, path: str | Path | None = None) -> DynamicTable:
        """The table at ``path``; the one shipped with the package when None."""
        src = Path(path) if path is not None else Path(__file__).parent / "data" / TABLE_FILE
        try:
            doc = json.loads(src.read_text())
        except (OSError, ValueError) as exc:
            raise RecordError(str(src), f"cannot read the dynamic table ({exc})") from exc
        return cls.from_dict(doc, str(src))


TABLE_FILE = "dynamic_table.json"


class DynamicLearning:
    """The site's rail roughness relative to the table's reference, learnt from its
    traffic: the locomotives of known mass (a practice of commercial systems) and how
    much every vehicle bounces over the zone.

    The dynamic forces of a vehicle scale with the profile's amplitude (a linear
    system), and so do its errors and its fitted modal amplitudes. Two kinds of
    observation, each with expectation k^2: (1) every reference axle of static load Q,
    estimated with relative error x and fit variance f^2 (relative), whose kind the
    table gives the relative error T at this speed, has E[x^2 - f^2] = m (k T)^2, m the
    table's second moment of the reference axles (`ZoneTable.ref_ms`: T is the table's
    2-sigma scale, not an rms), so (x^2 - f^2) / (m T^2); (2) every vehicle the table
    knows, of known mass or not, has a modal energy e (`StaticSolution.energy`) with
    E[e] = k^2 D + N (`ZoneTable.energy`), so (e - N) / D: the amplitudes do not depend
    on the phase of the bounce at the zone, as the error does, and every wagon gives
    one. k^2 is their mean (the method of moments for a common scale), each weighted by
    how much of it is noise (`_add`), from a prior ``k0`` worth ``n0`` observations. A
    passage teaches before its vehicles are weighed: they crossed the same rail at the
    same speed.

    ``rail``: what the site's profile-fitted passages told of its rail profile
    (`rail_profile.RailEvidence`, `rail_profile.learn_rail`), given to the next one's
    profile fit; a passage's own is added after it is weighed.
    """

    def __init__(self, k0: float = 0.63, n0: float = 1.0) -> None:
        # k0: between FRA class 6 (0.40) and class 5 (1), their geometric mean; worth one
        # observation: a site's roughness is not known before its traffic is seen
        self.sum_e2 = n0 * k0**2
        self.n = n0
        self.rail: RailEvidence | None = None

    def to_dict(self) -> dict[str, object]:
        return {"sum_e2": self.sum_e2, "n": self.n,
                "rail": None if self.rail is None else self.rail.to_dict()}

    @classmethod
    def from_dict(cls, doc: dict, path: str = "dynamics") -> DynamicLearning:
        """Read `to_dict`'s record; `RecordError` naming the field that is wrong."""
        from wim_estimator.rail_profile import RailEvidence  # (it imports this module)

        out = cls()
        try:
            out.sum_e2, out.n = float(doc["sum_e2"]), float(doc["n"])
            rail = doc["rail"]
        except (KeyError, TypeError, ValueError) as exc:
            raise RecordError(path, f"not a site's dynamics ({exc})") from exc
        if not math.isfinite(out.sum_e2):  # (it may fall below 0: `k` clips it)
            raise RecordError(f"{path}.sum_e2", f"must be finite, got {out.sum_e2}")
        if not (math.isfinite(out.n) and out.n > 0):
            raise RecordError(f"{path}.n", f"must be finite and > 0, got {out.n}")
        out.rail = None if rail is None else RailEvidence.from_dict(rail, f"{path}.rail")
        return out

    @property
    def k(self) -> float:
        """The site's roughness relative to the reference rail (1)."""
        return float(np.sqrt(max(self.sum_e2, 0.0) / self.n))

    def _add(self, ratio: np.ndarray, noise: np.ndarray) -> None:
        """Observations ``ratio`` of k^2 whose noise's part is ``noise`` (same scale): each
        one's spread grows as k^2 + noise, so each is weighted by (k^2 / (k^2 + noise))^2
        at the k learnt so far (a noise-free one counts 1, as the prior's are counted)."""
        k2 = max(self.k ** 2, 1e-6)
        w = (k2 / (k2 + np.maximum(np.asarray(noise, dtype=float), 0.0))) ** 2
        self.sum_e2 += float(np.sum(w * np.asarray(ratio, dtype=float)))
        self.n += float(np.sum(w))

    def learn(self, rel_error: np.ndarray, rel_fit_std: np.ndarray, rel_table: np.ndarray,
              ref_ms: float = 1.0) -> None:
        """Learn from reference axles: their relative errors, fit standard errors and
        table errors (each (n,), relative to the known static loads), ``ref_ms`` the
        table's second moment of such axles (`ZoneTable.ref_ms`)."""
        t2 = ref_ms * np.asarray(rel_table, dtype=float) ** 2
        f2 = np.asarray(rel_fit_std, dtype=float) ** 2
        self._add((np.asarray(rel_error, dtype=float) ** 2 - f2) / t2, f2 / t2)

    def learn_energy(self, energy: np.ndarray, dynamic: np.ndarray, noise: np.ndarray
                     ) -> None:
        """Learn from vehicles' modal energies (`StaticSolution.energy`, (n,)) and the
        table's parts of them (`ZoneTable.energy`: E[e] = k^2 D + N): every vehicle that
        bounced over the zone, of known mass or not, is one more (e - N) / D."""
        e, d, n = (np.asarray(a, dtype=float) for a in (energy, dynamic, noise))
        self._add((e - n) / d, n / d)


@dataclass(frozen=True, eq=False)
class Weighed:
    """`weigh_dynamic`'s result: the solution to report, each vehicle's estimator and its
    table error (relative, on the reference rail: times the site's roughness k, the
    dynamic part); the fit's part of every error is the solution's constant fit's."""

    solution: Solution
    estimator: tuple[str, ...]
    table_rel_std: np.ndarray


def choose_estimator(cost: dict[str, float], modal: bool, profile: Estimator | None
                     ) -> Estimator:
    """The estimator of the smallest ``cost`` (a vehicle's expected mass error) among those
    that weighed it: the constant loads always, the modal ones if its modes were fitted
    (``modal``), the profile fit's if it ran (``profile``: its table estimator,
    `StaticSolution.profile_estimator`); a tie keeps the simpler."""
    avail: list[Estimator] = ["constant"] + (["modes"] if modal else []) \
        + ([profile] if profile is not None else [])
    return min(avail, key=lambda e: cost[e])


def weigh_dynamic(sol: Solution, st: StaticSolution, vehicle_of: np.ndarray,
                  kinds: Sequence[str | None], speed_mps: float, table: DynamicTable,
                  zone: ZoneTable, k: float, unsprung_kg: np.ndarray | None = None
                  ) -> Weighed:
    """Per vehicle, the constant loads of ``sol``, the modal loads of ``st`` or its rail
    profile fit's, whichever the table at the site's roughness ``k`` says weighs the
    vehicle's mass the most accurately (`choose_estimator`: the modes help some kinds at
    some speeds and hurt others; a vehicle whose modes `static_loads` did not fit is not a
    modal one),
    with a covariance that holds the dynamic part: per axle (k T Q)^2, correlated
    within the vehicle so that its mass has the table's vehicle error, by
    ``zone.kind_rho`` between vehicles of one kind, and, given each axle's unsprung
    mass ``unsprung_kg`` ((n_axles,) kg per rail), by the wheelsets' common
    acceleration between any two axles: (k A)^2 m_i m_j (`ZoneTable.common`), and by the
    relative error common to the train's loads, the rail's and the site model's:
    ((k C)^2 + s^2) Q_i Q_j (`DynamicTable.common_rel`); the table's errors of an axle
    and a vehicle hold these, so the vehicle's own part is theirs less them. The fit's
    part is the constant fit's covariance for either estimator: the noise's through the
    loads (the modal fit's posterior also holds its prior's share of the bounce, and what
    its extra unknowns cost in noise is in the modal table, calibrated on that fit's
    errors beyond the same variance). Every standard error derived from it
    (axle, wheel, bogie, vehicle, train) includes all of it."""
    n = sol.loads_n.size
    loads = sol.loads_n.copy()
    d = np.zeros(n)
    rho = np.zeros((n, n))
    chosen: list[str] = []
    rel: list[float] = []
    est_loads = {"constant": sol.loads_n, "modes": st.loads_n, "profile": st.profile_loads_n,
                 "profile_alone": st.profile_loads_n}
    # the common acceleration's part of each axle's error (N): the table's errors hold it
    c = np.zeros(n) if unsprung_kg is None else \
        k * table.common_mps2(zone, speed_mps) * np.asarray(unsprung_kg, dtype=float)
    g = np.zeros(n)  # and the common relative error's (N), set with the loads
    rel_common = table.common_rel(zone, speed_mps, k, st.profile_rail, st.site_learnt)
    # what the table's errors hold of it: an untaught passage's is beyond them (its kinds'
    # errors are of learnt sites)
    rel_held = min(table.common_rel(zone, speed_mps, k, st.profile_rail), rel_common)
    for v_idx, kind in enumerate(kinds):
        m = vehicle_of == v_idx
        mass = abs(float(sol.loads_n[m].sum()))
        cost = {e: table.rel_std(zone, kind, e, speed_mps, "vehicle") for e in ESTIMATORS}
        est = choose_estimator(cost, bool(st.modal[v_idx]), st.profile_estimator(v_idx)) \
            if kind is not None else "constant"
        loads[m] = est_loads[est][m]
        g[m] = rel_common * np.abs(loads[m])
        held = rel_held * np.abs(loads[m])
        t_axle = table.rel_std(zone, kind, est, speed_mps, "axle")
        # the vehicle's own part: the table's less the train's common parts it holds
        d[m] = np.sqrt(np.maximum((k * t_axle * loads[m]) ** 2 - c[m] ** 2 - held**2, 0.0))
        # the within-vehicle correlation that gives the mass its table error
        s1, s2 = float(d[m].sum()), float((d[m] ** 2).sum())
        target = max((k * table.rel_std(zone, kind, est, speed_mps, "vehicle") * mass) ** 2
                     - float(c[m].sum()) ** 2 - float(held.sum()) ** 2, 0.0)
        n_v = int(m.sum())
        r = (target - s2) / (s1**2 - s2) if n_v > 1 and s1**2 > s2 else 0.0
        rho[np.ix_(m, m)] = float(np.clip(r, -1.0 / max(n_v - 1, 1), 1.0))
        chosen.append(est)
        rel.append(t_axle)
    kind_of = np.array([kinds[v] or f"?{v}" for v in vehicle_of])
    other = (vehicle_of[:, None] != vehicle_of[None, :]) & (kind_of[:, None] == kind_of[None, :])
    rho[other] = zone.kind_rho
    np.fill_diagonal(rho, 1.0)
    dyn = np.outer(d, d) * rho + np.outer(c, c) + np.outer(g, g)
    cov = band_full(sol.cov_band) + dyn
    # beyond the band the fit's correlations are in the solver's train variance only
    var_train = sol.train_std_n ** 2 + float(dyn.sum())
    out = replace(sol, loads_n=loads, std_n=np.sqrt(np.diag(cov)), cov_band=cov_band(cov),
                  train_std_n=float(np.sqrt(max(var_train, 0.0))))
    return Weighed(out, tuple(chosen), np.array(rel))


def noise_level_n(sol: Solution) -> float:
    """The passage's load-cell noise (N rms per channel): the median of the solver's
    estimate over the channels it used; what picks the table (`DynamicTable.zone`)."""
    used = sol.noise[sol.channel_used] if sol.channel_used.any() else sol.noise
    return float(np.median(used))


def weigh_learning(sol: Solution, st: StaticSolution, vehicle_of: np.ndarray,
                   kinds: Sequence[str | None], speed_mps: float, table: DynamicTable,
                   zone: ZoneTable, dyn: DynamicLearning, ref: np.ndarray, known_n: np.ndarray,
                   unsprung_kg: np.ndarray | None = None) -> Weighed:
    """`weigh_dynamic` after the site learnt (``dyn``) from the passage's own reference
    axles ``ref`` ((n_axles,) bool: a locomotive's, of known static loads ``known_n``, N
    per wheel; their constant loads' errors): they crossed the same rail at the same speed
    as its wagons."""
    if ref.any() and st.site_learnt:  # (untaught: the site's own fit errs on them too)
        # from the references' constant loads: their fit variance is the noise's, where the
        # modal fit's posterior holds the prior's share of the bounce as well
        t = np.array([table.rel_std(zone, kinds[v], "constant", speed_mps)
                      for v in vehicle_of[ref]])
        dyn.learn(sol.loads_n[ref] / known_n[ref] - 1.0, sol.std_n[ref] / known_n[ref], t,
                  zone.ref_ms)
    parts = [(st.energy[v], table.energy_parts(zone, kind, speed_mps))
             for v, kind in enumerate(kinds)]
    seen = [(e, p) for e, p in parts if p is not None and np.isfinite(e)]
    if seen:
        dyn.learn_energy(np.array([e for e, _ in seen]), np.array([p[0] for _, p in seen]),
                         np.array([p[1] for _, p in seen]))
    return weigh_dynamic(sol, st, vehicle_of, kinds, speed_mps, table, zone, dyn.k,
                         unsprung_kg=unsprung_kg)


UNKNOWN_UNSPRUNG_KG = 1400.0  # a vehicle the catalogue does not know: a freight wheelset


def unsprung_per_axle_kg(vehicles: Sequence[Vehicle | None], vehicle_of: np.ndarray
                         ) -> np.ndarray:
    """(n_axles,) each axle's unsprung mass on one rail (kg: half its wheelset), of its
    vehicle's model (``vehicles[vehicle_of[i]]``; None: `UNKNOWN_UNSPRUNG_KG`)."""
    per = np.array([0.5 * (v.unsprung_mass_kg if v is not None else UNKNOWN_UNSPRUNG_KG)
                    for v in vehicles])
    return per[np.asarray(vehicle_of)]


def band_full(band: np.ndarray) -> np.ndarray:
    """(n, n) covariance of the solver's ``cov_band`` layout, zero beyond the band."""
    n = band.shape[0]
    cov = np.zeros((n, n))
    for d in range(-COV_BAND, COV_BAND + 1):
        i = np.arange(max(0, -d), min(n, n - d))
        cov[i, i + d] = band[i, COV_BAND + d]
    return cov


def cov_band(cov: np.ndarray) -> np.ndarray:
    """(n, 2 COV_BAND + 1) band of a full covariance (the solver's `cov_band` layout)."""
    n = cov.shape[0]
    band = np.zeros((n, 2 * COV_BAND + 1))
    for d in range(-COV_BAND, COV_BAND + 1):
        i = np.arange(max(0, -d), min(n, n - d))
        band[i, COV_BAND + d] = cov[i, i + d]
    return band


__all__ = ["FREIGHT_TYPES", "REFERENCE_PSD", "DynamicLearning",
           "DynamicPrior", "DynamicTable", "Mode", "StaticSolution", "Weighed",
           "ZoneTable", "band_full", "correlation_samples", "cov_band",
           "mode_functions", "noise_floor", "noise_level_n", "static_loads",
           "unsprung_per_axle_kg", "vehicle_kind", "vehicle_modes", "weigh_dynamic",
           "weigh_learning"]
