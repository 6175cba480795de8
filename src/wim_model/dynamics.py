"""Time integration of the track with moving loads and with coupled vehicles.

Scheme
    HHT-alpha (Hilber-Hughes-Taylor), unconditionally stable and second-order accurate;
    ``rho_inf`` = 1 (the default) is exactly Newmark's average acceleration
    (gamma = 1/2, beta = 1/4, no numerical damping); rho_inf < 1 damps the highest
    frequencies (alpha_f = (1 - rho)/(1 + rho), gamma = 1/2 + alpha_f,
    beta = (1 + alpha_f)^2 / 4). Written in the acceleration form: with predictors
    u~ = u + dt v + (1/2 - beta) dt^2 a and v~ = v + (1 - gamma) dt a,

        S a' = (1 - af) F' + af F - C ((1 - af) v~ + af v) - K ((1 - af) u~ + af u),
        S = M + (1 - af) gamma dt C + (1 - af) beta dt^2 K,
        u' = u~ + beta dt^2 a',  v' = v~ + gamma dt a'.

    The track's S is factorised ONCE (banded Cholesky, LAPACK pbtrf/pbtrs); for coupled
    vehicles its inverse G = S^-1 is also formed once as a dense matrix (the track has a
    few hundred to a few thousand DOFs) because the moving contact needs its entries at
    the wheels.

Coupling (models b-e)
    The contact forces P (n_wheels) enter the track as N(x)^T P and the vehicle as
    -E^T P (E picks the wheel DOFs). Track and vehicles form one block-diagonal
    system (one banded solve per step). Each step first advances it with P = 0, then the
    wheel compressions are linear in P: g - A P, with the small matrix
    A = diag(1/k_H) + c B G B^T, c = (1 - af) beta dt^2, G = S^-1 and B the compression
    rows (wheel DOF minus the rail under it) — a Schur complement of size n_wheels, no
    refactorisation. A and its inverse are precomputed for blocks of steps (the wheel
    positions are known in advance); the unilateral law is solved by
    `wim_model.contact.solve_unilateral`.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.linalg import lapack
from scipy.sparse.csgraph import reverse_cuthill_mckee

from wim_model.contact import RailInterface, solve_unilateral
from wim_model.track import TrackModel
from wim_model.vehicles import Train, Vehicle
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import G_MPS2

MODELS = ("a", "b", "c", "d", "e")
# HHT spectral radius used by default: 0.9 (alpha_f = 0.053) damps only the highest
# frequencies; with 1.0 (plain average acceleration) the rigid contact of models b, c
# (a moving position constraint) shows the scheme's weak instability and diverges.
RHO_INF_DEFAULT = 0.9
_BLOCK_STEPS = 512  # steps per block of recorded states / precomputed contact matrices
_NATURAL_BAND_MAX = 12  # keep the DOF order when its half bandwidth is this small


@dataclass(frozen=True)
class Scheme:
    """HHT-alpha time step ``dt_s`` (s) and spectral radius ``rho_inf`` in [0.5, 1]."""

    dt_s: float
    rho_inf: float = RHO_INF_DEFAULT

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt_s) and self.dt_s > 0):
            raise RecordError("dt_s", f"must be a finite number > 0, got {self.dt_s!r}")
        if not (0.5 <= self.rho_inf <= 1.0):
            raise RecordError("rho_inf", f"must be in [0.5, 1], got {self.rho_inf!r}")

    @property
    def alpha_f(self) -> float:
        """HHT alpha (0 for Newmark average acceleration)."""
        return (1.0 - self.rho_inf) / (1.0 + self.rho_inf)

    @property
    def gamma(self) -> float:
        """Newmark gamma."""
        return 0.5 + self.alpha_f

    @property
    def beta(self) -> float:
        """Newmark beta."""
        return 0.25 * (1.0 + self.alpha_f) ** 2


@dataclass(frozen=True, eq=False)
class VehicleSystem:
    """Linear vehicle equations M q'' + C q' + K q = f - E^T P of the train on one rail.

    Attributes
    ----------
    M, C, K : (n_q, n_q) dense matrices (kg, N s/m, N/m; pitch DOFs in rad).
    f_n : (n_q,) constant forces (gravity, N).
    wheel_dof : (n_wheels,) the DOF of each wheel centre (one per axle, train order).
    compliance_m_per_n : (n_wheels,) 1 / k_H (0 = rigid, bilateral contact).
    """

    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    f_n: np.ndarray
    wheel_dof: np.ndarray
    compliance_m_per_n: np.ndarray

    @property
    def unilateral(self) -> bool:
        """Contact springs that can lift off (models d, e)."""
        return bool(np.all(self.compliance_m_per_n > 0))

    def static_state(self, wheel_z_m: np.ndarray) -> np.ndarray:
        """(n_q,) static equilibrium with the wheel centres held at ``wheel_z_m``."""
        q = np.zeros(self.f_n.size)
        q[self.wheel_dof] = wheel_z_m
        free = np.setdiff1d(np.arange(self.f_n.size), self.wheel_dof)
        if free.size:
            kff = self.K[np.ix_(free, free)]
            rhs = self.f_n[free] - self.K[np.ix_(free, self.wheel_dof)] @ wheel_z_m
            q[free] = np.linalg.solve(kff, rhs)
        return q


def _spring(k_mat: np.ndarray, c_mat: np.ndarray, b: np.ndarray, k: float, c: float) -> None:
    """Add a spring-damper on the relative displacement b @ q (compression positive)."""
    k_mat += k * np.outer(b, b)
    c_mat += c * np.outer(b, b)


def _planar_vehicle(veh: Vehicle, side: str, path: str) -> tuple[np.ndarray, ...]:
    """Model (e) of one vehicle on one rail: DOFs [z_body, th_body, z_b1, th_b1, z_b2,
    th_b2, z_w1..z_wn]; a body or bogie point at offset o moves z + (o - o_ref) th. Each
    of the two bogies has 2 or 3 axles (Bo'Bo', Co'Co').

    Static loads are met exactly: every wheel's primary force is Q_j - m_w g; each bogie's
    secondary force S_k = sum of its primary forces - m_b g acts at the offset e_k from the
    bogie centre that balances the moment of unequal axle loads; the body's centre of
    gravity lies where the S_k balance, its mass is sum S_k / g. A 3-axle bogie frame on
    3 springs is statically indeterminate: on a level rail its primary forces are affine
    in the axle position, so its static loads must be too (equal loads are).
    """
    bog = veh.bogie_of_axle()
    counts = sorted(int((bog == k).sum()) for k in (0, 1))
    if counts[0] < 2 or counts[1] > 3 or sorted(bog.tolist()) != bog.tolist():
        raise RecordError(f"{path}.axle_offsets_m", "model e needs 2 bogies of 2 or 3 axles")
    q_n = veh.wheel_loads_n(side)
    m_w, m_b = veh.unsprung_mass_kg / 2, veh.bogie_mass_kg / 2
    j_b = veh.bogie_pitch_inertia_kgm2 / 2
    o_ax = np.asarray(veh.axle_offsets_m, dtype=float)
    o_bg = np.asarray(veh.bogie_centre_offsets_m, dtype=float)
    r_n = q_n - m_w * G_MPS2
    s_n = np.array([r_n[bog == k].sum() - m_b * G_MPS2 for k in (0, 1)])
    if np.any(r_n <= 0) or np.any(s_n <= 0):
        raise RecordError(f"{path}.axle_loads_n", "wheel loads too small for the model-e masses")
    for k in (0, 1):
        o, r = o_ax[bog == k], r_n[bog == k]
        if o.size == 3 and np.ptp(r - np.polyval(np.polyfit(o, r, 1), o)) > 1e-9 * r.max():
            raise RecordError(f"{path}.axle_loads_n",
                              "a 3-axle bogie's loads must be affine in the axle position")
    e_m = np.array([(r_n[bog == k] * (o_ax[bog == k] - o_bg[k])).sum() / s_n[k] for k in (0, 1)])
    o_sec = o_bg + e_m
    o_cg = float((s_n * o_sec).sum() / s_n.sum())
    m_c = float(s_n.sum() / G_MPS2)
    j_c = veh.body_pitch_inertia_kgm2 * m_c / veh.body_mass_kg
    na = veh.n_axles
    n = 6 + na
    M = np.diag([m_c, j_c, m_b, j_b, m_b, j_b] + [m_w] * na)
    K = np.zeros((n, n))
    C = np.zeros((n, n))
    for k in (0, 1):
        b = np.zeros(n)
        b[0], b[1] = 1.0, o_sec[k] - o_cg
        b[2 + 2 * k], b[3 + 2 * k] = -1.0, -e_m[k]
        _spring(K, C, b, veh.secondary_k_n_per_m, veh.secondary_c_ns_per_m)
    for j in range(na):
        k = bog[j]
        b = np.zeros(n)
        b[2 + 2 * k], b[3 + 2 * k] = 1.0, o_ax[j] - o_bg[k]
        b[6 + j] = -1.0
        _spring(K, C, b, veh.primary_k_n_per_m, veh.primary_c_ns_per_m)
    f = np.array([m_c * G_MPS2, 0.0, m_b * G_MPS2, 0.0, m_b * G_MPS2, 0.0] + [m_w * G_MPS2] * na)
    return M, C, K, f, np.arange(6, n)


def _wheel_models(veh: Vehicle, side: str, model: str, path: str) -> tuple[np.ndarray, ...]:
    """Models (b)-(d), wheel by wheel: (b) the unsprung mass m_w under the rest of its
    static load as a dead force; (c), (d) a sprung mass Q/g - m_w on the primary
    suspension on m_w. DOFs per wheel: [z_wheel] or [z_sprung, z_wheel]."""
    q_n = veh.wheel_loads_n(side)
    m_w = veh.unsprung_mass_kg / 2
    na = veh.n_axles
    if model == "b":
        return (np.diag(np.full(na, m_w)), np.zeros((na, na)), np.zeros((na, na)),
                q_n.copy(), np.arange(na))
    m_s = q_n / G_MPS2 - m_w
    if np.any(m_s <= 0):
        raise RecordError(f"{path}.axle_loads_n", "wheel loads below the unsprung mass")
    n = 2 * na
    M = np.diag(np.ravel(np.column_stack([m_s, np.full(na, m_w)])))
    K = np.zeros((n, n))
    C = np.zeros((n, n))
    for j in range(na):
        b = np.zeros(n)
        b[2 * j], b[2 * j + 1] = 1.0, -1.0
        _spring(K, C, b, veh.primary_k_n_per_m, veh.primary_c_ns_per_m)
    f = np.ravel(np.column_stack([m_s, np.full(na, m_w)])) * G_MPS2
    return M, C, K, f, 2 * np.arange(na) + 1


def vehicle_system(train: Train, model: str, side: str) -> VehicleSystem:
    """The vehicle equations of ``train`` on rail ``side`` for model ``b``..``e``
    (block diagonal: vehicles are not coupled to each other)."""
    if model not in ("b", "c", "d", "e"):
        raise RecordError("model", f"vehicle DOFs exist for models b-e, got {model!r}")
    blocks = [(_planar_vehicle if model == "e" else
               lambda v, s, p: _wheel_models(v, s, model, p))(v, side, f"train.vehicles.{i}")
              for i, v in enumerate(train.vehicles)]
    sizes = [b[0].shape[0] for b in blocks]
    offs = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    M, C, K = (sp.block_diag([b[i] for b in blocks]).toarray() for i in range(3))
    f = np.concatenate([b[3] for b in blocks])
    wheel = np.concatenate([o + b[4] for o, b in zip(offs, blocks, strict=True)])
    rigid = model in ("b", "c")
    comp = np.concatenate([np.full(v.n_axles, 0.0 if rigid else 1.0 / v.contact_k_n_per_m)
                           for v in train.vehicles])
    return VehicleSystem(M, C, K, f, wheel, comp)


# --- the integrators -------------------------------------------------------------------


class _BandedSPD:
    """Cholesky factors of a sparse symmetric positive definite matrix in band storage
    (natural DOF order when narrow, else reverse Cuthill-McKee): one LAPACK ``pbtrs``
    per solve, about 10 us for the paper track (a sparse LU solve costs ~5x more)."""

    def __init__(self, S: sp.spmatrix) -> None:
        S = sp.csr_matrix(S)
        n = S.shape[0]
        perm = np.arange(n)
        coo = S.tocoo()
        if np.abs(coo.row - coo.col).max(initial=0) > _NATURAL_BAND_MAX:
            perm = reverse_cuthill_mckee(S, symmetric_mode=True).astype(np.int64)
            S = S[perm][:, perm].tocsr()
            coo = S.tocoo()
        bw = int(np.abs(coo.row - coo.col).max(initial=0))
        ab = np.zeros((bw + 1, n))
        upper = coo.col >= coo.row
        ab[bw + coo.row[upper] - coo.col[upper], coo.col[upper]] = coo.data[upper]
        self.c = sla.cholesky_banded(ab)
        self.perm = perm
        self.iperm = np.argsort(perm)
        self.natural = bool(np.array_equal(perm, np.arange(n)))

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """S^-1 rhs for rhs (n,) or (n, k)."""
        if self.natural:
            return lapack.dpbtrs(self.c, rhs)[0]
        return lapack.dpbtrs(self.c, rhs[self.perm])[0][self.iperm]


class _Second:
    """One linear second-order system stepped by a `Scheme`, state s = [v; u; a] (3 n).

    The right side's state part is one product ``rhs = R @ s`` (R formed once from the
    predictors), ``solve`` applies S^-1 (banded Cholesky for the sparse track, a dense
    inverse for a small dense system), ``advance`` forms the next state.
    """

    def __init__(self, M: object, C: object, K: object, scheme: Scheme) -> None:
        dt, af = scheme.dt_s, scheme.alpha_f
        self.af, self.q = af, 1.0 - af
        q = self.q
        self.h1 = (0.5 - scheme.beta) * dt * dt
        self.h2 = (1.0 - scheme.gamma) * dt
        self.bdt2 = scheme.beta * dt * dt
        self.gdt = scheme.gamma * dt
        self.dt = dt
        S = M + q * scheme.gamma * dt * C + q * self.bdt2 * K
        # C (q v~ + af v) + K (q u~ + af u) in terms of v, u, a
        blocks = [C + q * dt * K, K, q * (self.h2 * C + self.h1 * K)]
        if sp.issparse(S):
            self.R = -sp.hstack(blocks).tocsr()
            self.solve = _BandedSPD(S).solve
        else:
            self.R = -np.hstack(blocks)
            self.solve = np.linalg.inv(S).__matmul__
        self.n = S.shape[0]

    def inverse(self) -> np.ndarray:
        """(n, n) dense S^-1 (C order)."""
        return np.ascontiguousarray(self.solve(np.eye(self.n)))

    def state(self, u: np.ndarray) -> np.ndarray:
        """(3 n,) the state at rest at displacement ``u``."""
        out = np.zeros(3 * self.n)
        out[self.n:2 * self.n] = u
        return out

    def u_pred(self, s: np.ndarray, a_new: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Next displacement at DOFs ``idx`` for new accelerations ``a_new`` (at idx)."""
        n = self.n
        return s[n + idx] + self.dt * s[idx] + self.h1 * s[2 * n + idx] + self.bdt2 * a_new

    def advance(self, s: np.ndarray, a_new: np.ndarray) -> np.ndarray:
        """Next state [v'; u'; a'] from state ``s`` and new accelerations ``a_new``."""
        n = self.n
        v, u, a = s[:n], s[n:2 * n], s[2 * n:]
        out = np.empty(3 * n)
        out[:n] = v + self.h2 * a + self.gdt * a_new
        out[n:2 * n] = u + self.dt * v + self.h1 * a + self.bdt2 * a_new
        out[2 * n:] = a_new
        return out


@dataclass(frozen=True, eq=False)
class Histories:
    """Integration result: ``outputs`` (n_out, n_steps) = O @ [u; v] at every step and
    ``contact_force_n`` (n_wheels, n_steps)."""

    outputs: np.ndarray
    contact_force_n: np.ndarray


class _Recorder:
    """Collects O @ [u; v] in blocks of steps (one sparse product per block); with
    ``derivative`` also its rate O @ [v; a] (for `_hermite_fill`)."""

    def __init__(self, out_op: sp.csr_matrix, n_steps: int, n_dof: int,
                 derivative: bool = False) -> None:
        self.op = out_op
        self.y = np.empty((out_op.shape[0], n_steps))
        self.yd = np.empty((out_op.shape[0], n_steps)) if derivative else None
        self.buf = np.empty((_BLOCK_STEPS, (3 if derivative else 2) * n_dof))
        self.n = n_dof
        self.k0 = 0
        self.j = 0

    def add(self, u: np.ndarray, v: np.ndarray, a: np.ndarray | None = None) -> None:
        n = self.n
        self.buf[self.j, :n] = u
        self.buf[self.j, n:2 * n] = v
        if self.yd is not None:
            self.buf[self.j, 2 * n:] = a
        self.j += 1
        if self.j == _BLOCK_STEPS:
            self.flush()

    def flush(self) -> None:
        if self.j:
            b = self.buf[:self.j]
            self.y[:, self.k0:self.k0 + self.j] = self.op @ b[:, :2 * self.n].T
            if self.yd is not None:
                self.yd[:, self.k0:self.k0 + self.j] = self.op @ b[:, self.n:].T
            self.k0 += self.j
            self.j = 0


def _step_plan(n_steps: int, coarse_steps: int, fine: np.ndarray | None) -> np.ndarray:
    """Output-grid indices where the steps end: 0, ..., n_steps - 1 (increasing).

    From an index that is a multiple of ``coarse_steps`` one coarse step spans
    ``coarse_steps`` output steps when no index it covers is ``fine``; else one fine step.
    """
    if coarse_steps == 1 or fine is None or fine.all():
        return np.arange(n_steps)
    # whole coarse intervals [m c, (m + 1) c] with no fine index in (m c, (m + 1) c]
    n_int = (n_steps - 1) // coarse_steps
    busy = np.zeros(n_int, dtype=bool)
    if n_int:
        cover = fine[1:n_int * coarse_steps + 1].reshape(n_int, coarse_steps)
        busy = cover.any(axis=1)
    ends = [np.zeros(1, dtype=np.int64)]
    for m, b in enumerate(busy):
        k = m * coarse_steps
        ends.append(np.arange(k + 1, k + coarse_steps + 1) if b else
                    np.array([k + coarse_steps]))
    ends.append(np.arange(n_int * coarse_steps + 1, n_steps))
    return np.concatenate(ends)


def _hermite_fill(plan: np.ndarray, n_steps: int, y: np.ndarray, yd: np.ndarray,
                  dt_s: float) -> np.ndarray:
    """(n_out, n_steps) outputs on the whole output grid from their values ``y`` and rates
    ``yd`` (n_out, plan.size) at the ``plan`` indices: cubic Hermite in between (error
    O(h^4) for a step h; the values at the plan indices are kept exactly)."""
    if plan.size == n_steps:
        return y
    k = np.arange(n_steps)
    i = np.clip(np.searchsorted(plan, k, side="right") - 1, 0, plan.size - 2)
    span = (plan[i + 1] - plan[i]).astype(float)
    s = (k - plan[i]) / span
    h = span * dt_s
    s2, s3 = s * s, s * s * s
    return ((2 * s3 - 3 * s2 + 1) * y[:, i] + ((s3 - 2 * s2 + s) * h) * yd[:, i]
            + (3 * s2 - 2 * s3) * y[:, i + 1] + ((s3 - s2) * h) * yd[:, i + 1])


def _progress_every(n_steps: int) -> int:
    return max(1, n_steps // 100)


def integrate_moving_forces(track: TrackModel, scheme: Scheme, wheel_x_m: np.ndarray,
                            force_n: np.ndarray, out_op: sp.csr_matrix, *,
                            static_start: bool = True,
                            progress: Callable[[float], None] | None = None) -> np.ndarray:
    """Model (a): downward forces at prescribed positions (direct integration).

    Parameters
    ----------
    track : the line. scheme : time step and HHT parameter.
    wheel_x_m : (n_steps, n_wheels) load positions at t_k = k dt (m).
    force_n : (n_wheels,) the forces (N), constant; or (n_steps, n_wheels), each force
        at each step (a given force history, e.g. a vehicle's wheel-rail forces).
    out_op : (n_out, 2 n_dof) output rows on [u; v].
    static_start : start from static equilibrium under the loads at t = 0 (else at rest
        undeformed, M a0 = f0; the same when every load is off the model at t = 0).

    Returns
    -------
    (n_out, n_steps) outputs.
    """
    n_steps, n_w = wheel_x_m.shape
    n = track.n_dof
    sys2 = _Second(track.M, track.C, track.K, scheme)
    dofs, wts = track.rail_shape(wheel_x_m.ravel())
    dofs = dofs.reshape(n_steps, 4 * n_w)
    forces = np.broadcast_to(np.asarray(force_n, dtype=np.float64), (n_steps, n_w))
    loads = (wts.reshape(n_steps, n_w, 4) * forces[:, :, None]).reshape(n_steps, -1)
    f = np.bincount(dofs[0], loads[0], minlength=n)
    if static_start:
        st = sys2.state(spla.splu(sp.csc_matrix(track.K)).solve(f))
    else:
        st = sys2.state(np.zeros(n))
        if f.any():  # at rest, undeformed: M a0 = f0
            st[2 * n:] = spla.spsolve(sp.csc_matrix(track.M), f)
    rec = _Recorder(out_op, n_steps, n)
    rec.add(st[n:2 * n], st[:n])
    every = _progress_every(n_steps)
    q, af = sys2.q, sys2.af
    for k in range(1, n_steps):
        f_new = np.bincount(dofs[k], loads[k], minlength=n)
        rhs = sys2.R @ st + q * f_new
        if af:
            rhs += af * f
        st = sys2.advance(st, sys2.solve(rhs))
        f = f_new
        rec.add(st[n:2 * n], st[:n])
        if progress is not None and k % every == 0:
            progress(k / n_steps)
    rec.flush()
    return rec.y


def _contact_matrices(G: np.ndarray, dofs: np.ndarray, wts: np.ndarray, g_extra: np.ndarray,
                      compliance: np.ndarray, c: float) -> tuple[np.ndarray, np.ndarray]:
    """A = diag(compliance + g) + c B G B^T and its inverse for a block of steps.

    dofs, wts : (n_b, n_w, 5) DOFs and weights of the compression rows B (the 4 rail
        DOFs under the wheel with -N, the wheel DOF with +1).
    g_extra : (n_b, n_w) receptance of the continuation beyond the model ends (m/N).
    Returns (n_b, n_w, n_w) A and A^-1.
    """
    g = G[dofs[:, :, :, None, None], dofs[:, None, None, :, :]]
    a_mat = c * np.einsum("bia,biajc,bjc->bij", wts, g, wts, optimize=True)
    idx = np.arange(compliance.size)
    a_mat[:, idx, idx] += compliance[None, :] + g_extra
    return a_mat, np.linalg.inv(a_mat)


def integrate_coupled(track: TrackModel, scheme: Scheme, vehicle: VehicleSystem,
                      wheel_x_m: np.ndarray, irregularity_m: np.ndarray,
                      static_wheel_load_n: np.ndarray, out_op: sp.csr_matrix, *,
                      coarse_steps: int = 1, fine: np.ndarray | None = None,
                      progress: Callable[[float], None] | None = None) -> Histories:
    """Models (b)-(e): vehicle and track coupled through the wheel contacts.

    Parameters
    ----------
    track : the line. scheme : the output step and HHT parameter.
    vehicle : its equations.
    wheel_x_m : (n_steps, n_wheels) wheel positions at t_k = k dt (m); off the model the
        wheel runs on the static continuation of the track (`RailInterface`).
    irregularity_m : (n_steps, n_wheels) r(x) + flat drop under each wheel (m).
    static_wheel_load_n : (n_wheels,) static wheel loads, the contact forces of the
        static start (exact: the vehicle models are statically determinate).
    out_op : (n_out, 2 n_dof) output rows on the track's [u; v].
    coarse_steps, fine : variable stepping (`_step_plan`): away from the ``fine`` (n_steps,)
        output steps, one step spans ``coarse_steps`` output steps; the outputs in between
        are cubic Hermite interpolated from the outputs and their rates, the contact
        forces linearly. 1 / None = every step at dt.

    Track and vehicles are stepped as ONE block-diagonal system x = [u; q] (one banded
    solve per step); the contact forces enter as -B^T P with the compression rows
    B x = z_j - w_j. Starts from the static equilibrium of vehicle and track at t = 0.
    A change of step is exact for the scheme (it is one-step: the state [v; u; a] and the
    last contact force carry over).
    """
    n_steps, n_w = wheel_x_m.shape
    n = track.n_dof
    rail = RailInterface(track)
    k_track = (track.K + rail.end_stiffness()).tocsc()
    mats = [sp.block_diag([tm, sp.csr_matrix(vm)]).tocsr() for tm, vm in
            ((track.M, vehicle.M), (track.C, vehicle.C), (k_track, vehicle.K))]
    plan = _step_plan(n_steps, coarse_steps, fine)
    spans = np.diff(plan)
    systems = {1: _Second(*mats, scheme)}
    if (spans > 1).any():
        systems[coarse_steps] = _Second(*mats, Scheme(scheme.dt_s * coarse_steps,
                                                      scheme.rho_inf))
    greens = {h: sysm.inverse() for h, sysm in systems.items()}
    n_all = systems[1].n
    comp = vehicle.compliance_m_per_n
    unilateral = vehicle.unilateral

    def rows(ks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Compression rows B (DOFs, weights) and continuation receptance at steps ks."""
        rd, rw, g = rail.shape(wheel_x_m[ks].ravel())
        m = ks.size
        wheel = np.broadcast_to(n + vehicle.wheel_dof, (m, n_w))[..., None]
        return (np.concatenate([rd.reshape(m, n_w, 4), wheel], axis=2),
                np.concatenate([-rw.reshape(m, n_w, 4), np.ones((m, n_w, 1))], axis=2),
                g.reshape(m, n_w))

    dofs_all, wts_all, g_all = rows(np.zeros(1, dtype=np.int64))
    f_g = np.concatenate([np.zeros(n), vehicle.f_n])
    # static start: P = Q (statically determinate vehicles)
    p = np.asarray(static_wheel_load_n, dtype=float).copy()
    f_tr = np.bincount(dofs_all[0, :, :4].ravel(), (-wts_all[0, :, :4] * p[:, None]).ravel(),
                       minlength=n)
    u0 = spla.splu(k_track).solve(f_tr)
    w0 = -(wts_all[0, :, :4] * u0[dofs_all[0, :, :4]]).sum(axis=1) + g_all[0] * p
    st = systems[1].state(np.concatenate([u0, vehicle.static_state(w0 + irregularity_m[0]
                                                                   + comp * p)]))
    f_c = -np.bincount(dofs_all[0].ravel(), (wts_all[0] * p[:, None]).ravel(),
                       minlength=n_all)  # -B^T P of the last step (HHT)
    variable = plan.size < n_steps
    rec = _Recorder(out_op, plan.size, n, derivative=variable)
    rec.add(st[n_all:n_all + n], st[:n], st[2 * n_all:2 * n_all + n])
    forces = np.empty((plan.size, n_w))
    forces[0] = p
    every = _progress_every(plan.size)
    blk = max(1, min(_BLOCK_STEPS, int(4e6 // (25 * n_w * n_w))))
    af = systems[1].af
    # runs of equal steps, cut into blocks of at most blk steps
    cuts = np.flatnonzero(np.diff(spans)) + 1
    bounds = sorted({0, spans.size, *cuts.tolist(),
                     *range(0, spans.size, blk)})
    for i0, i1 in itertools.pairwise(bounds):
        h = int(spans[i0])
        sysm, G = systems[h], greens[h]
        q, c = sysm.q, sysm.q * sysm.bdt2
        ks = plan[i0 + 1:i1 + 1]
        dofs_all, wts_all, g_all = rows(ks)
        a_blk, ainv_blk = _contact_matrices(G, dofs_all, wts_all, g_all, comp, c)
        for j, k in enumerate(ks):
            d = dofs_all[j]
            wk = wts_all[j]
            rhs = sysm.R @ st + f_g
            if af:
                rhs += af * f_c
            a_free = sysm.solve(rhs)
            gap = (wk * sysm.u_pred(st, a_free[d], d)).sum(axis=1) - irregularity_m[k]
            p = (solve_unilateral(a_blk[j], ainv_blk[j], gap, comp) if unilateral
                 else ainv_blk[j] @ gap)
            bp = (wk * p[:, None]).ravel()
            d_flat = d.ravel()
            st = sysm.advance(st, a_free - q * (bp @ G[d_flat]))
            if af:
                f_c = -np.bincount(d_flat, bp, minlength=n_all)
            forces[i0 + 1 + j] = p
            rec.add(st[n_all:n_all + n], st[:n], st[2 * n_all:2 * n_all + n])
            if progress is not None and (i0 + 1 + j) % every == 0:
                progress((i0 + 1 + j) / plan.size)
    rec.flush()
    if not variable:
        return Histories(rec.y, forces.T.copy())
    k_all = np.arange(n_steps)
    contact = np.array([np.interp(k_all, plan, forces[:, w]) for w in range(n_w)])
    return Histories(_hermite_fill(plan, n_steps, rec.y, rec.yd, scheme.dt_s), contact)


__all__ = [
    "MODELS", "RHO_INF_DEFAULT", "Histories", "Scheme", "VehicleSystem", "integrate_coupled",
    "integrate_moving_forces", "vehicle_system",
]
