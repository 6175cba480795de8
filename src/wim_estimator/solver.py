"""Axle loads from one passage: seed eq. 10 (``paper``) and our ``best`` solver.

Both work on arrays: the samples of every channel, the position of every axle
at every sample time (from the kinematics) and a :class:`~wim_estimator.basis.Basis`.

``paper``: a* = ([f*]^T [f*])^-1 [f*]^T f*_tot over all samples and channels.

``best`` (docs/estimator.md gives the why):
- unknowns: the axle loads plus one offset per channel (tare residue, bias);
- weighted least squares, each channel weighted by 1/sigma_j^2, sigma_j its
  noise level estimated robustly (MAD) from its own residuals;
- iteratively re-weighted with Huber weights (spikes), and a channel-health
  test that drops a dead, stuck or wild channel (its fitted gain against the
  model far from 1, or its noise far above the others);
- a Gauss-Newton refinement of the kinematics, x_i(t) -> x_i(t) + d0 +
  eps * (x_i(t) - x_ref), i.e. a time offset and a speed scale common to the
  train, for a counter that is off;
- [f*] is sparse (an axle touches a channel for a few metres): the design
  matrix is built sparse and the normal equations, banded in axle order plus
  the offset (and kinematic) columns at the end, are factorised by a sparse
  LU without reordering, so time and memory grow linearly with the train;
- a standard error per axle from the covariance scaled by the reduced chi^2,
  and fit-quality figures (weighted residual RMS, chi^2 per degree of freedom
  against the noise seen where no axle is near).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from wim_estimator.basis import Basis
from wim_estimator.errors import SolverError
from wim_msgs_py.errors import RecordError

MODES = ("paper", "best")
COV_BAND = 8  # covariance kept within +-8 axles: any bogie or vehicle


@dataclass(frozen=True)
class SolverOptions:
    """Tuning of the ``best`` solver (defaults are the benchmarked ones).

    huber_k : Huber threshold in noise sigmas.
    max_iter : re-weighting / Gauss-Newton iterations.
    refine_kinematics : fit a common time offset and speed scale.
    health_gain_tol : a channel whose gain against the model differs from 1 by
        more than this is dropped.
    health_noise_ratio : a channel whose noise exceeds this many times the
        median channel noise is dropped.
    offsets : fit one offset per channel.
    """

    huber_k: float = 2.5
    max_iter: int = 6
    refine_kinematics: bool = True
    health_gain_tol: float = 0.4
    health_noise_ratio: float = 8.0
    offsets: bool = True


@dataclass(frozen=True)
class Solution:
    """Result of one solve.

    loads_n : (n_axles,) load per axle on the instrumented rail (N per unit of
        the basis).
    std_n : (n_axles,) standard error of each load (N).
    cov_band : (n_axles, 2 COV_BAND + 1) covariance band of the loads (N^2),
        see `group_std`.
    train_std_n : standard error of the sum of all loads (N).
    offsets : (n_ch,) fitted channel offsets (channel unit; zeros in ``paper``).
    noise : (n_ch,) noise sigma of each channel (channel unit).
    channel_used : (n_ch,) bool, False for a channel dropped as unhealthy.
    fit_rms : weighted RMS residual (channel unit).
    quality : chi^2 per degree of freedom, residuals against each channel's
        noise where no axle is near (1 = the model explains everything but the
        noise; NaN when there are no quiet samples).
    shift_m, speed_scale : the kinematic refinement (x += shift + (scale - 1)
        * (x - x_ref)); 0 and 1 when not refined.
    flags : reasons for low confidence (``channel_dropped:<j>``, ...).
    """

    loads_n: np.ndarray
    std_n: np.ndarray
    cov_band: np.ndarray
    train_std_n: float
    offsets: np.ndarray
    noise: np.ndarray
    channel_used: np.ndarray
    fit_rms: float
    quality: float
    shift_m: float = 0.0
    speed_scale: float = 1.0
    iterations: int = 1
    flags: tuple[str, ...] = ()


def solve(
    samples: np.ndarray,
    axle_x_m: np.ndarray,
    axle_speed_mps: np.ndarray,
    basis: Basis,
    mode: str = "best",
    options: SolverOptions | None = None,
) -> Solution:
    """Estimate the axle loads of one passage.

    Parameters
    ----------
    samples : (n_ch, n_s) channel samples, same channel order as ``basis``.
    axle_x_m : (n_axles, n_s) position of each axle at each sample time (m).
    axle_speed_mps : (n_axles,) speed of each axle over the section (m/s).
    basis : the influence basis (nominal or site-calibrated).
    mode : ``paper`` (seed eq. 10) or ``best``.
    """
    y = np.asarray(samples, dtype=np.float64)
    ax = np.asarray(axle_x_m, dtype=np.float64)
    v = np.asarray(axle_speed_mps, dtype=np.float64).reshape(-1)
    _check(y, ax, v, basis, mode)
    if mode == "paper":
        return _solve_paper(y, ax, v, basis)
    return _solve_best(y, ax, v, basis, options or SolverOptions())


def _check(y: np.ndarray, ax: np.ndarray, v: np.ndarray, basis: Basis, mode: str) -> None:
    if mode not in MODES:
        raise RecordError("solver.mode", f"must be one of {MODES}, got {mode!r}")
    if y.ndim != 2 or y.shape[0] != basis.n_channels:
        raise RecordError(
            "solver.samples", f"must be ({basis.n_channels}, n_samples), got {y.shape}"
        )
    if ax.ndim != 2 or ax.shape[1] != y.shape[1] or ax.shape[0] == 0:
        raise RecordError(
            "solver.axle_x_m", f"must be (n_axles >= 1, {y.shape[1]}), got {ax.shape}"
        )
    if v.shape != (ax.shape[0],) or not np.all(v > 0):
        raise RecordError("solver.axle_speed_mps", f"must be ({ax.shape[0]},) speeds > 0")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(ax))):
        raise RecordError("solver.samples", "must be finite (mask or drop bad samples first)")


def _factor(normal: sp.spmatrix) -> spla.SuperLU:
    # Unknowns are ordered axles (banded) then the dense tail: no reordering keeps
    # the fill inside band + tail, i.e. linear in the number of axles.
    try:
        return spla.splu(
            sp.csc_matrix(normal),
            permc_spec="NATURAL",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )
    except RuntimeError as exc:
        msg = f"normal matrix singular ({exc}): does every axle pass the channels?"
        raise SolverError(msg) from exc


def _cov_band(lu: spla.SuperLU, n: int, size: int) -> tuple[np.ndarray, float]:
    """Band of the inverse's leading n x n block and the variance of the sum of those n.

    Returns ``band`` (n, 2 COV_BAND + 1) with ``band[i, COV_BAND + d] = C[i, i + d]``
    (0 outside), enough for the sum over any group of up to COV_BAND + 1
    consecutive axles (a bogie, a vehicle), and ``1^T C 1`` for the train.
    """
    K = COV_BAND
    band = np.zeros((n, 2 * K + 1))
    step = 256  # blocks of unit vectors keep the memory bounded for long trains
    for s in range(0, n, step):
        m = min(step, n - s)
        e = np.zeros((size, m))
        e[np.arange(s, s + m), np.arange(m)] = 1.0
        cols = lu.solve(e)
        for d in range(-K, K + 1):
            i = np.arange(s, s + m)
            ok = (i + d >= 0) & (i + d < n)
            band[i[ok], K + d] = cols[i[ok] + d, np.nonzero(ok)[0]]
    ones = np.zeros(size)
    ones[:n] = 1.0
    return band, float(ones @ lu.solve(ones))


def group_std(cov_band: np.ndarray, axles: np.ndarray) -> float:
    """Standard error of the sum of the loads of consecutive ``axles`` (from the band)."""
    K = (cov_band.shape[1] - 1) // 2
    idx = np.asarray(axles, dtype=np.int64)
    if idx.size and idx.max() - idx.min() > K:
        raise RecordError("solver.group", f"spans more than {K + 1} axles (covariance band)")
    var = sum(float(cov_band[i, K + (k - i)]) for i in idx for k in idx)
    return float(np.sqrt(max(var, 0.0)))


def _solve_paper(y: np.ndarray, ax: np.ndarray, v: np.ndarray, basis: Basis) -> Solution:
    F = basis.design(ax, v)
    n = F.shape[1]
    lu = _factor((F.T @ F).tocsc())
    a = lu.solve(F.T @ y.reshape(-1))
    r = y.reshape(-1) - F @ a
    dof = max(1, r.size - n)
    s2 = float(r @ r) / dof
    band, var_sum = _cov_band(lu, n, n)
    n_ch = y.shape[0]
    noise = r.reshape(n_ch, -1).std(axis=1)
    return Solution(
        loads_n=a,
        std_n=np.sqrt(np.maximum(band[:, COV_BAND] * s2, 0.0)),
        cov_band=band * s2,
        train_std_n=float(np.sqrt(max(var_sum * s2, 0.0))),
        offsets=np.zeros(n_ch),
        noise=noise,
        channel_used=np.ones(n_ch, dtype=bool),
        fit_rms=float(np.sqrt(s2)),
        quality=float("nan"),
    )


def _robust_sigma(r: np.ndarray) -> np.ndarray:
    """(n_ch,) 1.4826 * MAD per row, floored so that an ideal channel keeps a finite weight."""
    med = np.median(r, axis=1, keepdims=True)
    s = 1.4826 * np.median(np.abs(r - med), axis=1)
    floor = 1e-9 * max(1.0, float(np.max(np.abs(r))))
    return np.maximum(s, floor)


def _solve_best(
    y: np.ndarray, ax: np.ndarray, v: np.ndarray, basis: Basis, opt: SolverOptions
) -> Solution:
    n_ch, n_s = y.shape
    n_ax = ax.shape[0]
    yf = y.reshape(-1)
    chan = np.repeat(np.arange(n_ch), n_s)
    E = sp.csc_matrix((np.ones(n_ch * n_s), (np.arange(n_ch * n_s), chan)), (n_ch * n_s, n_ch))
    x_ref = float(np.mean(basis.channel_x_m))
    shift, eps = 0.0, 0.0
    used = np.ones(n_ch, dtype=bool)
    sigma = np.ones(n_ch)
    w = np.ones(n_ch * n_s)
    flags: list[str] = []
    a = np.zeros(n_ax)
    b = np.zeros(n_ch)
    it = 0
    for it in range(1, opt.max_iter + 1):
        xk = ax + shift + eps * (ax - x_ref)
        F = basis.design(xk, v * (1.0 + eps))
        cols = [F, E] if opt.offsets else [F]
        refine = opt.refine_kinematics and it > 1
        if refine:
            D = basis.design(xk, v * (1.0 + eps), slope=True)
            g_shift = D @ a
            g_scale = _scaled_column(D, a, xk - x_ref, n_s)
            cols.append(sp.csc_matrix(np.column_stack([g_shift, g_scale])))
        A = sp.hstack(cols, format="csc")
        lu, theta = _weighted_solve(A, w, yf, n_ax, used if opt.offsets else None)
        a = theta[:n_ax]
        b = theta[n_ax : n_ax + n_ch] if opt.offsets else np.zeros(n_ch)
        step = theta[-2:] if refine else np.zeros(2)
        r = yf - A @ theta
        # the health test and the weights use the residual of this iterate
        R = r.reshape(n_ch, n_s)
        sigma = _robust_sigma(R)
        pred = (F @ a).reshape(n_ch, n_s)
        used_new = _healthy(y - b[:, None], pred, sigma, used, opt)
        dropped = used & ~used_new
        used = used_new
        flags.extend(f"channel_dropped:{j}" for j in np.nonzero(dropped)[0])
        u = np.minimum(1.0, opt.huber_k / np.maximum(np.abs(R / sigma[:, None]), 1e-12))
        w = (u / sigma[:, None] ** 2 * used[:, None]).reshape(-1)
        shift += float(step[0])
        eps += float(step[1])
        if it > 2 and not dropped.any() and abs(step[0]) < 1e-4 and abs(step[1]) < 1e-6:
            break
    # final linear solve at the refined kinematics with the final weights
    xk = ax + shift + eps * (ax - x_ref)
    F = basis.design(xk, v * (1.0 + eps))
    A = sp.hstack([F, E] if opt.offsets else [F], format="csc")
    lu, theta = _weighted_solve(A, w, yf, n_ax, used if opt.offsets else None)
    a = theta[:n_ax]
    b = theta[n_ax:] if opt.offsets else np.zeros(n_ch)
    r = yf - A @ theta
    n_par = A.shape[1] + (2 if opt.refine_kinematics else 0)
    n_eff = int(np.count_nonzero(w))
    dof = max(1, n_eff - n_par)
    chi2 = float(np.sum(w * r**2))
    red = chi2 / dof
    band, var_sum = _cov_band(lu, n_ax, A.shape[1])
    fit_rms = float(np.sqrt(np.mean(r.reshape(n_ch, n_s)[used] ** 2)))
    quality = _quality(r.reshape(n_ch, n_s), F, used, n_s)
    return Solution(
        loads_n=a,
        std_n=np.sqrt(np.maximum(band[:, COV_BAND] * red, 0.0)),
        cov_band=band * red,
        train_std_n=float(np.sqrt(max(var_sum * red, 0.0))),
        offsets=b,
        noise=sigma,
        channel_used=used,
        fit_rms=fit_rms,
        quality=quality,
        shift_m=shift,
        speed_scale=1.0 + eps,
        iterations=it,
        flags=tuple(flags),
    )


def _weighted_solve(
    A: sp.csc_matrix, w: np.ndarray, y: np.ndarray, n_ax: int, used: np.ndarray | None
) -> tuple[spla.SuperLU, np.ndarray]:
    """Solve min sum w (y - A theta)^2 by the sparse normal equations.

    The offset of a dropped channel (no weighted rows) is pinned to 0 by a unit
    diagonal so the system stays regular.
    """
    Aw = sp.diags(w) @ A
    normal = (A.T @ Aw).tocsc()
    if used is not None and not used.all():
        pin = np.zeros(A.shape[1])
        pin[n_ax + np.nonzero(~used)[0]] = 1.0
        normal = (normal + sp.diags(pin)).tocsc()
    lu = _factor(normal)
    return lu, lu.solve(Aw.T @ y)


def _scaled_column(D: sp.csc_matrix, a: np.ndarray, dx: np.ndarray, n_s: int) -> np.ndarray:
    """sum_i a_i D[row, i] * dx[i, k(row)]: the model's derivative w.r.t. the speed scale."""
    c = D.tocoo()
    return np.bincount(
        c.row, c.data * a[c.col] * dx[c.col, c.row % n_s], minlength=D.shape[0]
    )


def _healthy(
    y0: np.ndarray, pred: np.ndarray, sigma: np.ndarray, used: np.ndarray, opt: SolverOptions
) -> np.ndarray:
    """Channels to keep: gain of the data against the model near 1, noise not far above."""
    pp = np.einsum("jk,jk->j", pred, pred)
    gain = np.einsum("jk,jk->j", pred, y0) / np.maximum(pp, 1e-300)
    med_sigma = float(np.median(sigma[used])) if used.any() else 1.0
    ok = used & (np.abs(gain - 1.0) <= opt.health_gain_tol)
    ok &= sigma <= opt.health_noise_ratio * med_sigma
    if ok.sum() < max(3, used.sum() // 2):
        return used  # never drop the majority: then the model, not a channel, is wrong
    return ok


def _quality(R: np.ndarray, F: sp.csc_matrix, used: np.ndarray, n_s: int) -> float:
    """chi^2/dof of the residuals under the axles against the noise of the quiet samples."""
    active = np.zeros(R.size, dtype=bool)
    active[F.indices] = True
    active = active.reshape(R.shape)
    num, den = 0.0, 0
    for j in np.nonzero(used)[0]:
        quiet = R[j, ~active[j]]
        busy = R[j, active[j]]
        if quiet.size < 30 or busy.size == 0:
            continue
        s2 = float(np.var(quiet))
        if s2 <= 0:
            continue
        num += float(np.sum((busy - quiet.mean()) ** 2)) / s2
        den += busy.size
    return num / den if den else float("nan")
