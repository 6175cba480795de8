"""Wheel-rail contact: the irregularity each wheel sees and the unilateral contact law.

Contact law (models b-e), per wheel j, displacements positive DOWNWARD:
    compression  delta_j = z_j - w_j - r(x_j) - dr_j(t)
    z_j wheel centre, w_j rail under the wheel, r the rail profile (dip positive),
    dr_j the wheel-flat radius defect (`wim_model.vehicles`). Models (b), (c): rigid,
    bilateral (delta = 0, a Lagrange multiplier, the force may pull). Models (d), (e):
    linearised Hertz spring P_j = k_H delta_j if delta_j > 0 else 0 (a wheel can lift).
Within a time step the forces solve the small linear system A P = g (A of size n_wheels,
from `wim_model.dynamics`) on the set of wheels in contact, found by active-set iteration.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import scipy.sparse as sp

from wim_model.track import TrackModel, TrackParams, build_track
from wim_model.vehicles import Train

_CONTINUATION_USE_M = 12.0  # continuation positions are clamped to this distance (m)


class RailInterface:
    """The rail a wheel sees anywhere along the line (models b-e).

    On the model: `TrackModel.rail_shape`. Beyond each end: a static continuation of the
    NOMINAL track (rail on sleepers, massless superelement, condensed onto the end node):
    it adds its end stiffness to the model (`end_stiffness`) and a wheel at distance d
    beyond the end sees w = phi(d) . u_end + g(d) P (phi: the continuation's static shape
    for unit end displacements; g: its receptance with the end held), so a vehicle rolls
    on and off the model without a step (a free rail end deflects ~2x more than the
    interior: a wheel coming off rigid ground would drop onto it). Past 12 m the values
    are taken at 12 m (phi ~ 1e-7).
    """

    def __init__(self, track: TrackModel) -> None:
        p: TrackParams = track.params
        piece = build_track(dataclasses.replace(p, n_instrumented=1,
                                                margin_m=_CONTINUATION_USE_M))
        k = piece.K.tolil()
        sup = p.support
        if sup.layers == 1:  # the shared end sleeper is already in the model
            k[0, 0] -= sup.kt_n_per_m
        else:
            s0 = 2 * piece.node_x_m.size
            k[0, 0] -= sup.kp_n_per_m
            k[s0, s0] -= sup.kp_n_per_m
            k[0, s0] += sup.kp_n_per_m
            k[s0, 0] += sup.kp_n_per_m
        kd = k.toarray()
        o = np.arange(2, piece.n_dof)
        koo_inv = np.linalg.inv(kd[np.ix_(o, o)])
        koi = kd[np.ix_(o, [0, 1])]
        self._k_end = kd[:2, :2] - koi.T @ koo_inv @ koi
        shapes = np.zeros((piece.n_dof, 2))
        shapes[0, 0] = shapes[1, 1] = 1.0
        shapes[2:] = -koo_inv @ koi
        self._shapes = shapes
        self._kinv = np.zeros((piece.n_dof, piece.n_dof))
        self._kinv[np.ix_(o, o)] = koo_inv
        self._piece = piece
        self._track = track
        nn = track.node_x_m.size
        self._end_dofs = (np.array([0, 1]), np.array([2 * nn - 2, 2 * nn - 1]))

    def end_stiffness(self) -> sp.csc_matrix:
        """(n_dof, n_dof) the continuations' stiffness on the model's end DOFs (N/m...)."""
        n = self._track.n_dof
        rows, cols, vals = [], [], []
        for side, dofs in enumerate(self._end_dofs):
            sign = np.array([1.0, -1.0]) if side == 0 else np.ones(2)  # mirrored theta
            ke = self._k_end * np.outer(sign, sign)
            rows += np.repeat(dofs, 2).tolist()
            cols += np.tile(dofs, 2).tolist()
            vals += ke.ravel().tolist()
        return sp.csc_matrix((vals, (rows, cols)), shape=(n, n))

    def shape(self, x_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(dofs (k, 4), weights (k, 4), extra receptance g (k,) m/N) at ``x_m`` (k,)."""
        x = np.asarray(x_m, dtype=float)
        dofs, wts = self._track.rail_shape(x)
        g = np.zeros(x.size)
        for side, dofs_end in enumerate(self._end_dofs):
            d = (self._track.x_start_m - x) if side == 0 else (x - self._track.x_end_m)
            out = d > 0
            if not out.any():
                continue
            dd = np.minimum(d[out], _CONTINUATION_USE_M)
            pd, pn = self._piece.rail_shape(self._piece.x_start_m + dd)
            phi = np.einsum("ka,kai->ki", pn, self._shapes[pd])
            if side == 0:
                phi[:, 1] = -phi[:, 1]
            dofs[out] = np.concatenate([dofs_end, dofs_end])[None, :]
            wts[out] = np.column_stack([phi, np.zeros_like(phi)])
            kin = self._kinv[pd[:, :, None], pd[:, None, :]]
            g[out] = np.einsum("ka,kab,kb->k", pn, kin, pn)
        return dofs, wts, g



def wheel_irregularity_m(train: Train, side: str, wheel_x_m: np.ndarray,
                         rolled_m: np.ndarray,
                         profile_r_m: Callable[[np.ndarray], np.ndarray] | None
                         ) -> np.ndarray:
    """(n_steps, n_wheels) r(x_j) + dr_j: how much lower each wheel centre sits (m).

    Parameters
    ----------
    train, side : the wheels on rail ``side``, one per axle.
    wheel_x_m : (n_steps, n_wheels) wheel positions (m).
    rolled_m : (n_steps,) distance rolled since t = 0 (m), the same for every wheel.
    profile_r_m : vectorised rail profile r(x) (m, dip positive), or None (smooth).
    """
    s = np.zeros_like(wheel_x_m) if profile_r_m is None else np.asarray(
        profile_r_m(wheel_x_m.ravel()), dtype=float).reshape(wheel_x_m.shape)
    j = 0
    for veh in train.vehicles:
        for axle in range(veh.n_axles):
            flat = veh.flat_of_axle(axle, side)
            if flat is not None:
                s[:, j] += flat.drop_m(rolled_m, veh.wheel_radius_m)
            j += 1
    return s


def flat_impact_steps(train: Train, side: str, wheel_x_m: np.ndarray, rolled_m: np.ndarray,
                      speed_mps: np.ndarray, *, x_lo_m: float, x_hi_m: float,
                      lead_s: float, tail_s: float) -> np.ndarray:
    """(n_steps,) True at the steps where some wheel's flat on rail ``side`` strikes.

    A strike lasts from ``lead_s`` before the flat's leading edge reaches the rail to
    ``tail_s`` after its trailing edge leaves it (the contact ringing), and counts only
    while the wheel is within [x_lo_m, x_hi_m] (m).

    Parameters
    ----------
    wheel_x_m : (n_steps, n_wheels) wheel positions (m). rolled_m : (n_steps,) distance
        rolled since t = 0 (m). speed_mps : (n_steps,) speed (m/s), turns the times into
        distances.
    """
    out = np.zeros(rolled_m.shape, dtype=bool)
    j = 0
    for veh in train.vehicles:
        for axle in range(veh.n_axles):
            flat = veh.flat_of_axle(axle, side)
            if flat is not None:
                s = flat.offset_m(rolled_m, veh.wheel_radius_m)
                half = 0.5 * flat.length_m
                near = (wheel_x_m[:, j] >= x_lo_m) & (wheel_x_m[:, j] <= x_hi_m)
                out |= near & (s > -half - speed_mps * lead_s) & (s < half + speed_mps * tail_s)
            j += 1
    return out


def solve_unilateral(a_mat: np.ndarray, a_inv: np.ndarray, gap_m: np.ndarray,
                     compliance_m_per_n: np.ndarray) -> np.ndarray:
    """Contact forces P >= 0 (N) of A P = g on the wheels in contact.

    Parameters
    ----------
    a_mat : (n, n) A = diag(compliance) + (rail and wheel receptances) (m/N).
    a_inv : (n, n) inverse of ``a_mat`` (all wheels in contact, the usual case).
    gap_m : (n,) g = compression if every force were 0 (m).
    compliance_m_per_n : (n,) 1 / k_H of each wheel.

    A wheel is in contact iff its force is > 0; a wheel out of contact has compression
    g_j - sum_i (A - diag(compliance))_ji P_i <= 0. Active-set iteration from "all in
    contact"; at most n + 1 passes (each pass changes the set; in practice 1-3).
    """
    p = a_inv @ gap_m
    if p.min() >= 0.0:
        return p
    active = p > 0.0
    for _ in range(gap_m.size + 1):
        p = np.zeros_like(gap_m)
        if active.any():
            sub = np.ix_(active, active)
            p[active] = np.linalg.solve(a_mat[sub], gap_m[active])
        compression = gap_m - (a_mat @ p - compliance_m_per_n * p)
        new = active.copy()
        new[active & (p < 0.0)] = False
        new[~active & (compression > 0.0)] = True
        if np.array_equal(new, active):
            break
        active = new
    return np.where(active, np.maximum(p, 0.0), 0.0)


__all__ = ["RailInterface", "flat_impact_steps", "solve_unilateral", "wheel_irregularity_m"]
