"""A vehicle's wheel forces on a rough rail, in the frequency domain.

A vehicle running at constant speed v over a rail whose vertical profile is r(x) (m,
dip positive: `irregularity`) is a linear system driven by the profile under each of
its wheels. Model (e)'s vehicle (`dynamics.vehicle_system`: body and two bogies in
bounce and pitch, every wheelset, primary and secondary suspension), with each wheel
held on the rail by its Hertz contact spring k_H in series with the track's static
point stiffness k_t (k_c = 1 / (1/k_H + 1/k_t); the track answers quasi-statically
well below its own resonance, ~50-100 Hz for ballasted track), has the dynamic equations

    (K + k_c E^T E - omega^2 M + i omega C) q = -k_c E^T r,      P = -k_c (E q + r),

q the vehicle's DOFs, E the wheel DOFs, r (n_wheels,) the profile under each wheel and P
the dynamic part of each wheel-rail contact force (N, compression positive, on top of
the static load). For one harmonic of the profile, r(x) = Re[c e^{i Omega x}] (Omega in
rad/m), wheel j sits at x_j = x_front(t) - o_j, so at the time frequency omega = Omega v
the force on wheel i is Re[c e^{i Omega x_i(t)} sum_j T_ij(omega) e^{i Omega (o_i - o_j)}]:
`wheel_force_transfer` returns T (N per m of profile under each wheel).

What it leaves out: the track's own dynamics (P2 resonance, the sleepers' passing
frequency v / a), the contact's nonlinearity and loss of contact, the start of a
passage (a steady random response is assumed). Evidence (tests/test_rough_rail.py):
against `simulate` (model e coupled to the paper track, 1 ms steps) on an FRA class 5
profile, the forces predicted from the profile's own harmonics correlate with the
simulated contact forces at 0.999-0.9999 and their standard deviations agree within
0.7 % (loaded Shimmns at 20 m/s, part-loaded Sgns at 30 m/s, a coach at 10 m/s; dynamic
forces 0.6-14 kN rms).

Example
-------
>>> import numpy as np
>>> from wim_model.rough_rail import wheel_force_transfer
>>> from wim_model.vehicles import shimmns
>>> t = wheel_force_transfer(shimmns("loaded"), np.array([0.0]), 1.2e8)
>>> t.shape
(1, 4, 4)
>>> bool(np.allclose(t[0].real.sum(axis=1), 0.0, atol=1e-3 * 1.2e8))
True

(A profile raised uniformly under every wheel, omega = 0, lifts the whole vehicle and
changes no force.)
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse.linalg as spla

from wim_model.dynamics import vehicle_system
from wim_model.track import TrackParams, build_track
from wim_model.vehicles import Train, Vehicle

__all__ = ["point_stiffness_n_per_m", "wheel_force_transfer"]


def point_stiffness_n_per_m(params: TrackParams) -> float:
    """The static stiffness of the rail under a point load over the middle sleeper of
    the track ``params`` (N/m): load over deflection, supports and rail as modelled."""
    track = build_track(params)
    x = float(track.sleeper_x_m[track.sleeper_x_m.size // 2])
    dofs, w = track.rail_shape(np.array([x]))
    f = np.zeros(track.n_dof)
    f[dofs[0]] = w[0]
    u = spla.spsolve(track.K.tocsc(), f)
    return 1.0 / float(w[0] @ u[dofs[0]])


def wheel_force_transfer(veh: Vehicle, omega_rad_s: np.ndarray, track_k_n_per_m: float,
                         side: str = "left") -> np.ndarray:
    """(n_omega, n_wheels, n_wheels) complex T: the dynamic contact force of wheel i (N)
    per metre of profile (dip) under wheel j at time frequency ``omega_rad_s`` (rad/s,
    (n_omega,)), for ``veh``'s model (e) on rail ``side`` with its contact springs in
    series with a track of static point stiffness ``track_k_n_per_m`` (N/m)."""
    if not (math.isfinite(track_k_n_per_m) and track_k_n_per_m > 0):
        raise ValueError(f"track_k_n_per_m must be finite and > 0, got {track_k_n_per_m}")
    vs = vehicle_system(Train((veh,)), "e", side)
    k_h = np.where(vs.compliance_m_per_n > 0, 1.0 / np.maximum(vs.compliance_m_per_n, 1e-300),
                   np.inf)
    k_c = 1.0 / (1.0 / k_h + 1.0 / track_k_n_per_m)
    n_w, n_q = vs.wheel_dof.size, vs.M.shape[0]
    e = np.zeros((n_w, n_q))
    e[np.arange(n_w), vs.wheel_dof] = 1.0
    k_all = vs.K + e.T @ (k_c[:, None] * e)
    rhs = e.T * k_c[None, :]
    out = np.empty((np.size(omega_rad_s), n_w, n_w), dtype=complex)
    for k, w in enumerate(np.asarray(omega_rad_s, dtype=float)):
        q = np.linalg.solve(k_all - w * w * vs.M + 1j * w * vs.C, rhs)
        out[k] = -(np.diag(k_c) - k_c[:, None] * (e @ q))
    return out
