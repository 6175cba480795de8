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
dynamics the data cannot separate from the loads, and a variance floor learnt
from traffic (`DynamicLearning`) the rest (the modes left out).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from wim_estimator.basis import AxlePositions, Basis, Windows
from wim_estimator.solver import COV_BAND, Solution
from wim_model.dynamics import vehicle_system
from wim_model.vehicles import Train, Vehicle


@dataclass(frozen=True)
class Mode:
    """One suspension mode of a vehicle on one rail: ``omega_rad_s`` and ``phi``
    (n_axles,) the wheel force per unit modal amplitude, max |phi| = 1."""

    omega_rad_s: float
    phi: np.ndarray


def vehicle_modes(veh: Vehicle, wheel_loads_n: np.ndarray | None = None,
                  max_hz: float = 4.0) -> tuple[Mode, ...]:
    """The undamped modes of ``veh``'s suspension below ``max_hz`` (wheels held), its
    static loads scaled to the mass of ``wheel_loads_n`` (N per wheel on the left rail,
    the estimate) when given: a loaded and an empty wagon of a type differ."""
    if wheel_loads_n is not None:
        nominal = np.asarray(veh.axle_loads_n, dtype=float)
        est = 2.0 * float(np.sum(wheel_loads_n))
        s = float(np.clip(est / nominal.sum(), 0.5, 2.0)) if np.isfinite(est) else 1.0
        veh = replace(veh, axle_loads_n=tuple(float(x) for x in nominal * s))
    vs = vehicle_system(Train((veh,)), "e", "left")
    free = np.setdiff1d(np.arange(vs.M.shape[0]), vs.wheel_dof)
    m, k = vs.M[np.ix_(free, free)], vs.K[np.ix_(free, free)]
    w2, vec = np.linalg.eig(np.linalg.solve(m, k))
    out = []
    for j in np.argsort(w2.real):
        om = float(np.sqrt(max(w2[j].real, 0.0)))
        if om / (2 * np.pi) > max_hz:
            break
        phi = -vs.K[np.ix_(vs.wheel_dof, free)] @ vec[:, j].real
        out.append(Mode(om, phi / np.max(np.abs(phi))))
    return tuple(out)


@dataclass(frozen=True)
class DynamicPrior:
    """Prior of the modal amplitudes: standard deviation ``amplitude_rel`` of the
    vehicle's mean wheel load per mode and quadrature (A_m, B_m); ``significance``: the
    chi^2 per amplitude below which a vehicle's modes are not used."""

    amplitude_rel: float = 0.05
    significance: float = 2.0


@dataclass(frozen=True, eq=False)
class StaticSolution:
    """Static loads (N per wheel) and their covariance from `static_loads`."""

    loads_n: np.ndarray
    std_n: np.ndarray
    cov: np.ndarray
    amplitudes: np.ndarray


def _columns(win: Windows, vehicle_of: np.ndarray, modes: list[tuple[Mode, ...]],
             t_s: np.ndarray) -> list[tuple[int, int, np.ndarray]]:
    """Every unknown's column as (k0, k1, (n_ch, k1 - k0) block): the loads, then per
    vehicle and mode the cos and sin columns."""
    cols = [(int(win.k0[i]), int(win.k1[i]), win.values[i]) for i in range(win.n_axles)]
    for k, vm in enumerate(modes):
        axles = np.nonzero(vehicle_of == k)[0]
        k0, k1 = int(win.k0[axles].min()), int(win.k1[axles].max())
        for mode in vm:
            base = np.zeros((win.n_channels, k1 - k0))
            for i, ph in zip(axles, mode.phi, strict=True):
                base[:, win.k0[i] - k0:win.k1[i] - k0] += ph * win.values[i]
            tt = t_s[k0:k1]
            cols.append((k0, k1, base * np.cos(mode.omega_rad_s * tt)))
            cols.append((k0, k1, base * np.sin(mode.omega_rad_s * tt)))
    return cols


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
    prior : of the modal amplitudes. max_hz : the modes fitted (`vehicle_modes`).
    """
    prior = prior or DynamicPrior()
    x_ref = float(np.mean(basis.channel_x_m))
    win = basis.windows(ax.adjusted(sol.shift_m, sol.speed_scale, x_ref),
                        speeds_mps * sol.speed_scale)
    n_ax = win.n_axles
    modes = [vehicle_modes(veh, sol.loads_n[vehicle_of == k], max_hz) if veh is not None
             else () for k, veh in enumerate(train_vehicles)]
    cols = _columns(win, vehicle_of, modes, t_s)
    used = sol.channel_used
    w = np.where(used, 1.0 / sol.noise**2, 0.0)
    n_ch, n_s = y.shape
    n_c = len(cols)
    # per channel an offset and a zero drift (linear in time): nuisances the slow modal
    # columns would otherwise take up
    tau = (np.arange(n_s) - 0.5 * (n_s - 1)) / n_s
    n_u = n_c + 2 * n_ch
    N = np.zeros((n_u, n_u))
    rhs = np.zeros(n_u)
    r = np.nan_to_num(sol.residual) if sol.residual.size else y
    for a, (k0a, k1a, ba) in enumerate(cols):
        wa = ba * w[:, None]
        rhs[a] = np.sum(wa * r[:, k0a:k1a])
        N[a, n_c:n_c + n_ch] = wa.sum(axis=1)
        N[a, n_c + n_ch:] = wa @ tau[k0a:k1a]
        for b in range(a, n_c):
            k0b, k1b, bb = cols[b]
            lo, hi = max(k0a, k0b), min(k1a, k1b)
            if hi > lo:
                N[a, b] = np.sum(wa[:, lo - k0a:hi - k0a] * bb[:, lo - k0b:hi - k0b])
    for j in range(n_ch):
        i0, i1 = n_c + j, n_c + n_ch + j
        if not used[j]:
            N[i0, i0] = N[i1, i1] = 1.0
            continue
        N[i0, i0], N[i0, i1], N[i1, i1] = w[j] * n_s, w[j] * tau.sum(), w[j] * tau @ tau
        rhs[i0], rhs[i1] = w[j] * r[j].sum(), w[j] * r[j] @ tau
    N = np.triu(N) + np.triu(N, 1).T
    scale = np.concatenate([[np.mean(sol.loads_n[vehicle_of == k])] * (2 * len(vm))
                            for k, vm in enumerate(modes)]) if n_c > n_ax else np.zeros(0)
    zi = np.arange(n_ax, n_c)
    N[zi, zi] += 1.0 / (prior.amplitude_rel * scale) ** 2
    # the residual's chi^2 per dof: the noise weights' scale (as the solver's covariance)
    chi2 = float(np.sum(w[:, None] * r**2) / max(1, used.sum() * n_s - n_u))
    Ninv = np.linalg.inv(N)
    delta = Ninv @ rhs
    cov = Ninv[:n_ax, :n_ax] * chi2
    loads = sol.loads_n + delta[:n_ax]
    # a vehicle whose modes the data do not show (chi^2 of its amplitudes below
    # `significance` per amplitude) keeps the constant-load fit: its modes would only
    # add variance (at low speed, on a smooth rail)
    j = n_ax
    for k, vm in enumerate(modes):
        z = slice(j, j + 2 * len(vm))
        j += 2 * len(vm)
        if not vm:
            continue
        cz = Ninv[z, z] * chi2
        if delta[z] @ np.linalg.solve(cz, delta[z]) < prior.significance * 2 * len(vm):
            m = vehicle_of == k
            loads[m] = sol.loads_n[m]
            idx = np.nonzero(m)[0]
            cov[np.ix_(idx, idx)] = np.diag(sol.std_n[m] ** 2)
    return StaticSolution(loads, np.sqrt(np.diag(cov)), cov, delta[n_ax:n_c])


VEHICLE_CORRELATION = 0.5  # of the residual dynamic errors of one vehicle's axles


class DynamicLearning:
    """The site's residual dynamic error, learnt from reference loads in the traffic.

    What `static_loads` leaves of the dynamics (modes above its band, the part of the
    modes the zone cannot separate from the loads, forced response off resonance)
    grows with speed: its variance per axle is modelled as

        var_i = (k Q_i)^2 (v / V_REF_MPS)^3

    (the profile's excitation of the suspension grows with the speed; on the field
    benchmark's class-5 development sites the rms error after `static_loads` is 0.5, 1.8
    and 3.2 % at 10, 20 and 30 m/s: v^1.5 in amplitude). ``k`` is the site's own:
    every axle of known static load Q (a locomotive of known mass, identified by its
    RFID) at speed v gives e^2 = (error^2 - fit variance) / Q^2, whose expectation is
    k^2 w with w = (v / V_REF)^3, and k^2 = sum e^2 / sum w (the maximum likelihood
    estimate for variances proportional to w: a slow train, whose dynamic error is
    small beside its noise, weighs little), started from a prior ``k0`` worth ``n0``
    axles at V_REF. A rougher rail learns a larger k.
    """

    V_REF_MPS = 20.0

    def __init__(self, k0: float = 0.02, n0: float = 4.0) -> None:
        self.sum_e2 = n0 * k0**2
        self.sum_w = n0

    @property
    def k(self) -> float:
        """Residual dynamic error at V_REF_MPS, relative to the load (1)."""
        return float(np.sqrt(max(self.sum_e2, 0.0) / self.sum_w))

    def dynamic_std_n(self, loads_n: np.ndarray, speed_mps: float) -> np.ndarray:
        """(n_axles,) the dynamic standard error of each load (N)."""
        return self.k * np.abs(loads_n) * (speed_mps / self.V_REF_MPS) ** 1.5

    def learn(self, loads_n: np.ndarray, fit_std_n: np.ndarray, speed_mps: float,
              known_n: np.ndarray, reference: np.ndarray) -> None:
        """Learn from the axles ``reference`` (bool, (n_axles,)) of known static loads
        ``known_n`` (N): their estimates ``loads_n`` with the fit's own standard errors."""
        ref = np.asarray(reference, dtype=bool)
        if not ref.any():
            return
        e2 = ((loads_n[ref] - known_n[ref]) ** 2 - fit_std_n[ref] ** 2) / known_n[ref] ** 2
        self.sum_e2 += float(np.sum(e2))
        self.sum_w += float(ref.sum()) * (speed_mps / self.V_REF_MPS) ** 3


def with_dynamics(sol: Solution, st: StaticSolution, dynamic_std_n: np.ndarray,
                  vehicle_of: np.ndarray, rho: float = VEHICLE_CORRELATION) -> Solution:
    """``sol`` with the static loads of ``st`` and a covariance that holds the dynamic
    part: ``dynamic_std_n`` (n_axles,) per axle, correlated by ``rho`` between the axles
    of one vehicle (they ride on one suspension), independent between vehicles. Every
    standard error derived from it (axle, wheel, bogie, vehicle, train) includes it."""
    same = vehicle_of[:, None] == vehicle_of[None, :]
    d = np.outer(dynamic_std_n, dynamic_std_n) * np.where(same, rho, 0.0)
    np.fill_diagonal(d, dynamic_std_n**2)
    cov = st.cov + d
    return replace(sol, loads_n=st.loads_n, std_n=np.sqrt(np.diag(cov)),
                   cov_band=cov_band(cov), train_std_n=float(np.sqrt(cov.sum())))


def cov_band(cov: np.ndarray) -> np.ndarray:
    """(n, 2 COV_BAND + 1) band of a full covariance (the solver's `cov_band` layout)."""
    n = cov.shape[0]
    band = np.zeros((n, 2 * COV_BAND + 1))
    for d in range(-COV_BAND, COV_BAND + 1):
        i = np.arange(max(0, -d), min(n, n - d))
        band[i, COV_BAND + d] = cov[i, i + d]
    return band


__all__ = ["VEHICLE_CORRELATION", "DynamicLearning", "DynamicPrior", "Mode", "StaticSolution",
           "cov_band", "static_loads", "vehicle_modes", "with_dynamics"]
