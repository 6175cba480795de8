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
- the site's sleeper stiffnesses: with a `SiteSensitivity`, one Gauss-Newton
  step fits the relative support stiffness of every sleeper near the section
  jointly with the loads (on block means of the samples, which keep the
  information of these band-limited signals at a tenth of the cost), then the
  loads are solved again on the corrected basis; the stiffnesses' uncertainty
  is added to the loads' covariance; their prior is nominal, or what earlier
  passages learnt (`SiteLearning`);
- without one (fallback), a common scale of the loads from the channel sum
  while the axles are inside the section (load conservation: the sum does not
  depend on the individual sleeper stiffnesses, the per-channel shapes do);
- a standard error per axle from the covariance scaled by the reduced chi^2,
  and fit-quality figures (weighted residual RMS, chi^2 per degree of freedom
  against the noise seen where no axle is near, and the signal the model leaves
  unexplained beyond that noise, relative).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from wim_estimator.basis import AxlePositions, Basis, RigidAxles, Windows, as_positions
from wim_estimator.errors import SolverError
from wim_estimator.sensitivity import SiteSensitivity, SiteStiffness
from wim_msgs_py.errors import RecordError

MODES = ("paper", "best")
COV_BAND = 8  # covariance kept within +-8 axles: any bogie or vehicle


@dataclass(frozen=True)
class SolverOptions:
    """Tuning of the ``best`` solver (defaults are the benchmarked ones).

    huber_k : Huber threshold in noise sigmas.
    max_gn : Gauss-Newton steps of the kinematic refinement.
    refine_kinematics : fit a common time offset and speed scale.
    refine_chi2_drop : keep the refinement only if it lowers chi^2 by more than
        this (a 2-parameter fit lowers it by ~2 on pure noise).
    health_gain_tol : a channel whose gain against the model differs from 1 by
        more than this is dropped.
    health_noise_ratio : a channel whose noise exceeds this many times the
        median channel noise is dropped.
    offsets : fit one offset per channel.
    offset_prior : standard deviation expected of the offsets (channel unit), a
        Gaussian prior centred on 0 (ridge); None = free offsets.
    conservation_scale : rescale the loads by the channel sum's own scale where
        the axles are inside the section (see `conservation_scale`); not with
        a calibrated basis, nor when a channel is dropped.
    conservation_margin : channels at each end of the section left out of that
        inside.
    site_fit : fit the sleepers' support stiffnesses when a `SiteSensitivity` is
        given (not with a calibrated basis, which knows them).
    site_prior : standard deviation expected of each sleeper's relative
        stiffness (Gaussian prior on 0: keeps a sleeper the data cannot see, e.g.
        next to a dropped channel, at nominal).
    site_margin_bays : sleepers fitted beyond each end of the section (bays).
    site_block : samples per block mean of the stiffness fit.
    """

    huber_k: float = 2.5
    max_gn: int = 3
    refine_kinematics: bool = True
    refine_chi2_drop: float = 25.0
    offset_prior: float | None = None
    health_gain_tol: float = 0.4
    health_noise_ratio: float = 8.0
    offsets: bool = True
    conservation_scale: bool = True
    conservation_margin: int = 2
    site_fit: bool = True
    site_prior: float = 0.15
    site_margin_bays: int = 2
    site_block: int = 10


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
        noise; NaN when there are no quiet samples). With a quiet load cell it is
        the model's error that it measures: realistic cells (0.05 % of range) give
        3-50 on sound trains at 5-10 m/s, where the seed's (+-5 %) give 1.
    model_error : the rms of the residuals under the axles beyond the quiet samples'
        noise (less three times the noise's own standard error of it), relative to
        the rms of the fitted signal there (0.01: the model leaves at least 1 % of the
        signal unexplained); unlike ``quality``, the same whatever the noise, where the
        noise lets it be seen. NaN as ``quality`` (``paper``: not computed).
    shift_m, speed_scale : the kinematic refinement (x += shift + (scale - 1)
        * (x - x_ref)); 0 and 1 when not refined.
    load_scale : the load-conservation scale applied to the loads (1 when not
        applied).
    flags : reasons for low confidence (``channel_dropped:<j>``, ...).
    site_sleeper_x_m, site_delta, site_std : (n_m,) the sleepers whose support
        stiffness was fitted (m), the fitted relative change of each (ln Kt: +0.05
        = 5 % stiffer than nominal) and its standard error; empty when not fitted.
    site : the same with its covariance, the prior of the next passage
        (`SiteLearning`); None when not fitted.
    residual : (n_ch, n_s) samples minus the fitted model (offsets included), of the
        last fit (before a load-conservation scale); what a plot of the fit shows.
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
    model_error: float = float("nan")
    shift_m: float = 0.0
    speed_scale: float = 1.0
    load_scale: float = 1.0
    iterations: int = 1
    flags: tuple[str, ...] = ()
    site_sleeper_x_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    site_delta: np.ndarray = field(default_factory=lambda: np.zeros(0))
    site_std: np.ndarray = field(default_factory=lambda: np.zeros(0))
    site: SiteStiffness | None = None
    residual: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))


def solve(
    samples: np.ndarray,
    axle_x_m: np.ndarray | AxlePositions,
    axle_speed_mps: np.ndarray,
    basis: Basis,
    mode: str = "best",
    options: SolverOptions | None = None,
    sensitivity: SiteSensitivity | None = None,
    site_prior: SiteStiffness | None = None,
) -> Solution:
    """Estimate the axle loads of one passage.

    Parameters
    ----------
    samples : (n_ch, n_s) channel samples, same channel order as ``basis``.
    axle_x_m : (n_axles, n_s) position of each axle at each sample time (m),
        or an `AxlePositions` (`RigidAxles`: linear memory for long trains).
    axle_speed_mps : (n_axles,) speed of each axle over the section (m/s).
    basis : the influence basis (nominal or site-calibrated).
    mode : ``paper`` (seed eq. 10) or ``best``.
    sensitivity : the basis's `SiteSensitivity` (same configuration): ``best``
        then fits the site's sleeper stiffnesses (``SolverOptions.site_fit``).
    site_prior : what earlier passages found of them (`SiteLearning.prior`), used
        instead of the nominal prior when it is of this basis and these sleepers.
    """
    y = np.asarray(samples, dtype=np.float64)
    pos = as_positions(axle_x_m)
    v = np.asarray(axle_speed_mps, dtype=np.float64).reshape(-1)
    _check(y, pos, v, basis, mode)
    if mode == "paper":
        return _solve_paper(y, pos, v, basis)
    return _solve_best(y, pos, v, basis, options or SolverOptions(), sensitivity, site_prior)


def _check(y: np.ndarray, pos: AxlePositions, v: np.ndarray, basis: Basis, mode: str) -> None:
    if mode not in MODES:
        raise RecordError("solver.mode", f"must be one of {MODES}, got {mode!r}")
    if y.ndim != 2 or y.shape[0] != basis.n_channels:
        raise RecordError(
            "solver.samples", f"must be ({basis.n_channels}, n_samples), got {y.shape}"
        )
    if pos.n_samples != y.shape[1] or pos.n_axles == 0:
        raise RecordError(
            "solver.axle_x_m",
            f"must be (n_axles >= 1, {y.shape[1]}), got ({pos.n_axles}, {pos.n_samples})",
        )
    if v.shape != (pos.n_axles,) or not np.all(v > 0):
        raise RecordError("solver.axle_speed_mps", f"must be ({pos.n_axles},) speeds > 0")
    if not np.all(np.isfinite(y)):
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


def _solve_paper(y: np.ndarray, ax: AxlePositions, v: np.ndarray, basis: Basis) -> Solution:
    n_ch, n_s = y.shape
    win = basis.windows(ax, v)
    state = _State(n_ch, n_s, ax.n_axles, SolverOptions(offsets=False))
    a, r, rss, _ = state.fit(win, None, y)
    n = ax.n_axles
    s2 = rss / max(1, r.size - n)
    band, var_sum = _cov_band(state.lu, n, n)
    return Solution(
        loads_n=a,
        std_n=np.sqrt(np.maximum(band[:, COV_BAND] * s2, 0.0)),
        cov_band=band * s2,
        train_std_n=float(np.sqrt(max(var_sum * s2, 0.0))),
        offsets=np.zeros(n_ch),
        noise=r.reshape(n_ch, n_s).std(axis=1),
        channel_used=np.ones(n_ch, dtype=bool),
        fit_rms=float(np.sqrt(s2)),
        quality=float("nan"),
        residual=r.reshape(n_ch, n_s),
    )


def _robust_sigma(r: np.ndarray) -> np.ndarray:
    """(n_ch,) 1.4826 * MAD per row, floored so that an ideal channel keeps a finite weight."""
    med = np.median(r, axis=1, keepdims=True)
    s = 1.4826 * np.median(np.abs(r - med), axis=1)
    floor = 1e-9 * max(1.0, float(np.max(np.abs(r))))
    return np.maximum(s, floor)


@dataclass(frozen=True, eq=False)
class _Fit:
    """One weighted fit of the loads: loads ``a``, residual ``r`` (flat), chi^2, the
    design ``win`` and its kinematics (``shift`` m, speed scale 1 + ``eps``), and the
    factorised normal matrix and channel offsets it produced (the solution's
    covariance and offsets are those of the fit it keeps)."""

    a: np.ndarray
    r: np.ndarray
    chi2: float
    win: Windows
    shift: float
    eps: float
    lu: spla.SuperLU
    b: np.ndarray


@dataclass(frozen=True, eq=False)
class _Axles:
    """The passage's axle positions and speeds, placed with a kinematic correction."""

    ax: AxlePositions
    v: np.ndarray
    x_ref: float

    def design(self, model: Basis, shift: float, eps: float) -> Windows:
        return model.windows(self.ax.adjusted(shift, 1.0 + eps, self.x_ref),
                             self.v * (1.0 + eps))


def _fit(state: _State, win: Windows, y: np.ndarray, shift: float, eps: float) -> _Fit:
    a, r, chi2, _ = state.fit(win, None, y)
    return _Fit(a, r, chi2, win, shift, eps, state.lu, state.b)


def _weighted_fit(state: _State, win: Windows, y: np.ndarray, shift: float = 0.0,
                  eps: float = 0.0) -> _Fit:
    """A fit, the noise, health and Huber weights from its residual, the fit again."""
    first = _fit(state, win, y, shift, eps)
    state.reweight(y, win, first.a, first.r)
    return _fit(state, win, y, shift, eps)


def _refine_kinematics(state: _State, axles: _Axles, model: Basis, fit: _Fit,
                       y: np.ndarray) -> _Fit:
    """Gauss-Newton on a common time offset and speed scale from ``fit``'s, kept only
    when the data ask for it: a chi^2 drop far beyond the ~2 a 2-parameter fit gains on
    pure noise (otherwise it would only add variance); then re-weighted."""
    opt = state.opt
    if not opt.refine_kinematics or opt.max_gn < 1:
        return fit
    threshold = opt.refine_chi2_drop * max(fit.chi2 / max(state.dof(), 1), 1.0)
    shift, eps, a, win = fit.shift, fit.eps, fit.a, fit.win
    for it in range(1, opt.max_gn + 1):
        g = [win.combine(a, slope=True), win.combine(a, slope=True, weight_x=axles.x_ref)]
        a, _, chi2_g, step = state.fit(win, g, y)
        if it == 1 and fit.chi2 - chi2_g < threshold:
            return fit  # not significant: keep the kinematics given
        shift, eps = shift + float(step[0]), eps + float(step[1])
        win = axles.design(model, shift, eps)
        state.iterations += 1
        if abs(step[0]) < 1e-4 and abs(step[1]) < 1e-6:
            break
    return _weighted_fit(state, win, y, shift, eps)


def _site_step(state: _State, axles: _Axles, basis: Basis, sensitivity: SiteSensitivity,
               fit: _Fit, site_prior: SiteStiffness | None, y: np.ndarray
               ) -> tuple[_SiteFit, _Fit]:
    """The site's sleeper stiffnesses, fitted jointly with a further time offset and
    speed scale (which could otherwise have bent to the site's shape errors), the loads
    on the corrected basis, and, when the kinematics were refined on the nominal one,
    the refinement again on the corrected basis."""
    x_ref = axles.x_ref
    v_fit = axles.v * (1.0 + fit.eps)
    kin = [fit.win.combine(fit.a, slope=True),
           fit.win.combine(fit.a, slope=True, weight_x=x_ref)]
    red0 = fit.chi2 / max(state.dof(), 1)  # the weights' noise scale, for the prior's units
    site = _fit_site(y, state, fit.win, v_fit, fit.a, basis, sensitivity, kin, site_prior,
                     red0)
    spread = (0.95 * float(v_fit.min()), 1.05 * float(v_fit.max()))  # room for eps
    model = sensitivity.corrected(basis, site.sleeper_x_m, site.delta, spread)
    shift, eps = fit.shift, fit.eps
    refined = bool(shift or eps)
    if refined:  # the joint fit's correction of the refinement, then converge
        shift, eps = shift + site.kin_step[0], eps + site.kin_step[1]
    fit = _fit(state, axles.design(model, shift, eps), y, shift, eps)
    if refined:
        fit = _refine_kinematics(state, axles, model, fit, y)
    return site, fit


def _covariance(state: _State, fit: _Fit, site: _SiteFit | None
                ) -> tuple[np.ndarray, float]:
    """The loads' covariance band and the variance of their sum, scaled by the reduced
    chi^2, with what the stiffnesses' uncertainty adds."""
    n_extra = (2 if fit.shift or fit.eps else 0) + (site.delta.size if site else 0)
    red = fit.chi2 / max(state.dof() - n_extra, 1)
    band, var_sum = _cov_band(fit.lu, state.n_ax, state.n_par(0))
    if site is not None:
        band, var_sum = band + site.band_extra, var_sum + site.var_sum_extra
    return band * red, var_sum * red


def _solve_best(
    y: np.ndarray, ax: AxlePositions, v: np.ndarray, basis: Basis, opt: SolverOptions,
    sensitivity: SiteSensitivity | None, site_prior: SiteStiffness | None,
) -> Solution:
    n_ch, n_s = y.shape
    state = _State(n_ch, n_s, ax.n_axles, opt)
    axles = _Axles(ax, v, float(np.mean(basis.channel_x_m)))
    # 1. noise level and health of every channel, Huber weights
    fit = _weighted_fit(state, axles.design(basis, 0.0, 0.0), y)
    # 2. the kinematics on the nominal basis (a counter that is off moves the axles by
    # more than the site's shape errors, which a linear step would not follow)
    fit = _refine_kinematics(state, axles, basis, fit, y)
    # 3. the site's sleeper stiffnesses
    site = None
    if opt.site_fit and sensitivity is not None and not basis.calibrated:
        site, fit = _site_step(state, axles, basis, sensitivity, fit, site_prior, y)
    band, var_sum = _covariance(state, fit, site)
    # 4. without a site fit, the conservation scale (not with a calibrated basis, which
    # knows the site's sensitivities: the scale would only add its noise)
    a, scale = fit.a, 1.0
    if (site is None and opt.conservation_scale and not basis.calibrated
            and state.used.all()):
        cs = conservation_scale(y - fit.b[:, None], fit.win, a, basis.channel_x_m,
                                opt.conservation_margin)
        if cs is not None:
            a, band, var_sum, scale = _rescaled(a, band, var_sum, *cs)
    R = fit.r.reshape(n_ch, n_s)
    quality, model_error = _fit_figures(y, R, fit.b, _active(fit.win), state.used)
    return Solution(
        loads_n=a,
        std_n=np.sqrt(np.maximum(band[:, COV_BAND], 0.0)),
        cov_band=band,
        train_std_n=float(np.sqrt(max(var_sum, 0.0))),
        offsets=fit.b,
        noise=state.sigma,
        channel_used=state.used,
        fit_rms=float(np.sqrt(np.mean(R[state.used] ** 2))),
        quality=quality,
        model_error=model_error,
        shift_m=fit.shift,
        speed_scale=1.0 + fit.eps,
        load_scale=scale,
        iterations=state.iterations,
        flags=tuple(state.flags),
        site_sleeper_x_m=site.sleeper_x_m if site else np.zeros(0),
        site_delta=site.delta if site else np.zeros(0),
        site_std=np.sqrt(np.maximum(np.diag(site.cov_delta), 0.0)) if site else np.zeros(0),
        site=(SiteStiffness(basis.key, site.sleeper_x_m, site.delta, site.cov_delta,
                            site.passages) if site else None),
        residual=R,
    )


@dataclass(frozen=True, eq=False)
class _SiteFit:
    """Fitted sleeper stiffnesses and what their uncertainty adds to the loads' covariance."""

    sleeper_x_m: np.ndarray
    delta: np.ndarray
    kin_step: tuple[float, float]  # the joint fit's (shift, eps) step
    cov_delta: np.ndarray  # (n_m, n_m)
    band_extra: np.ndarray  # (n_ax, 2 COV_BAND + 1), before the reduced chi^2
    var_sum_extra: float  # idem
    passages: int  # the prior's, plus this one


def _fit_site(y: np.ndarray, state: _State, win: Windows, v: np.ndarray, a: np.ndarray,
              basis: Basis, sens: SiteSensitivity, kin: list[np.ndarray],
              prior: SiteStiffness | None, red: float) -> _SiteFit:
    """One Gauss-Newton step on [loads | offsets | sleeper stiffnesses | kinematics]
    from ``a``; ``kin`` are the (n_ch, n_s) derivatives of the model along a time
    offset and a speed scale, fitted alongside but not applied (step 3 refines them).

    The model of channel j is ``sum_i a_i (f*_j + sum_m delta_m D_mj)(x_i - x_j)``
    plus its offset: linear in the loads, bilinear in (loads, delta); from loads
    already within ~1 % one step converges (a second changed nothing measurable).
    The step is solved on weighted block means of ``site_block`` samples (see
    `_Blocks`), so the n_m extra columns cost a tenth while the information of
    these band-limited signals is kept. The stiffnesses' prior is ``prior`` when it
    belongs to this basis and these sleepers, else 0 +- ``site_prior`` each; ``red``
    (reduced chi^2 of the weighted fit so far) puts it in the weights' units, so that
    the posterior is not over-confident when the weights' noise level is off (as it
    is for uniform noise, whose MAD-based sigma is 28 % high), which would compound
    from passage to passage.
    """
    opt = state.opt
    sleepers = sens.sleepers_near(basis.channel_x_m, opt.site_margin_bays)
    n_m = sleepers.size
    blocks = _Blocks(max(1, opt.site_block), y.shape[1], state.w)
    win_b = blocks.windows(win)
    g = _delta_columns(win_b, v, a, basis.channel_x_m, sens,
                       sens.pairs(basis.channel_x_m, sleepers), blocks.q)
    cols = [*g, *(blocks.mean(k) for k in kin)]
    precision = np.zeros((len(cols), len(cols)))  # the kinematics: no prior
    mean = np.zeros(len(cols))
    learnt = prior is not None and prior.matches(basis.key, sleepers)
    if learnt:
        precision[:n_m, :n_m] = np.linalg.inv(prior.cov) * red
        mean[:n_m] = prior.delta
    else:
        precision[:n_m, :n_m] = np.eye(n_m) * opt.site_prior ** -2.0 * red
    blk = _State(y.shape[0], blocks.n_b, win.n_axles, opt)
    blk.w, blk.used = blocks.w, state.used
    _, _, _, coef = blk.fit(win_b, cols, blocks.mean(y), g_prior=(precision, mean))
    # the delta columns of the joint inverse: X_ad = J Cov(delta), X_dd = Cov(delta), so
    # the loads' covariance gains J Cov(delta) J^T = X_ad X_dd^-1 X_ad^T
    first = blk.n_par(0)
    e = np.zeros((blk.n_par(len(cols)), n_m))
    e[first + np.arange(n_m), np.arange(n_m)] = 1.0
    x = blk.lu.solve(e)
    x_ad, x_dd = x[: win.n_axles], x[first : first + n_m]
    z = np.linalg.solve(x_dd, x_ad.T).T  # (n_ax, n_m)
    K, n_ax = COV_BAND, win.n_axles
    band = np.zeros((n_ax, 2 * K + 1))
    for d in range(-K, K + 1):
        i = np.arange(max(0, -d), min(n_ax, n_ax - d))
        band[i, K + d] = np.einsum("im,im->i", z[i], x_ad[i + d])
    col = x_ad.sum(axis=0)
    return _SiteFit(sleepers, coef[:n_m], (float(coef[n_m]), float(coef[n_m + 1])),
                    x_dd * red, band, float(col @ np.linalg.solve(x_dd, col)),
                    (prior.passages if learnt else 0) + 1)


class _Blocks:
    """Weighted means over blocks of ``q`` samples (the last one may be shorter).

    Block b of channel j holds sum_k w_jk y_jk / sum_k w_jk over its samples and the
    weight sum_k w_jk: for white noise that is the information of the q samples
    on anything that varies little within a block.
    """

    def __init__(self, q: int, n_s: int, w: np.ndarray) -> None:
        self.q, self.n_b = q, -(-n_s // q)
        self.w_samples = w
        self.w = self._sum(w)
        self._safe = np.where(self.w > 0, self.w, 1.0)

    def _sum(self, arr: np.ndarray, start: int = 0, n_b: int | None = None) -> np.ndarray:
        """Block sums of ``arr`` (..., n) whose first sample is sample ``start``."""
        n_b = self.n_b if n_b is None else n_b
        padded = np.zeros((*arr.shape[:-1], n_b * self.q))
        off = start - (start // self.q) * self.q
        padded[..., off : off + arr.shape[-1]] = arr
        return padded.reshape(*arr.shape[:-1], n_b, self.q).sum(axis=-1)

    def mean(self, arr: np.ndarray) -> np.ndarray:
        """(n_ch, n_b) weighted block means of an (n_ch, n_s) array."""
        return self._sum(self.w_samples * arr) / self._safe

    def windows(self, win: Windows) -> Windows:
        """``win`` on the blocks: weighted block means of each axle's [f*] and d[f*]/dx,
        and its mean position over each block."""
        k0b, k1b = win.k0 // self.q, -(-win.k1 // self.q)
        vals, slopes, xs = [], [], []
        for i in range(win.n_axles):
            k0, b0, n_b = int(win.k0[i]), int(k0b[i]), int(k1b[i] - k0b[i])
            w = self.w_samples[:, k0 : int(win.k1[i])]
            safe = self._safe[:, b0 : b0 + n_b]
            vals.append(self._sum(w * win.values[i], k0, n_b) / safe)
            slopes.append(self._sum(w * win.slopes[i], k0, n_b) / safe)
            count = self._sum(np.ones(win.x_m[i].size), k0, n_b)
            xs.append(self._sum(win.x_m[i], k0, n_b) / np.maximum(count, 1.0))
        return Windows(win.n_channels, self.n_b, k0b, k1b, tuple(vals), tuple(slopes),
                       tuple(xs))


def _delta_columns(win_b: Windows, v: np.ndarray, a: np.ndarray, channel_x_m: np.ndarray,
                   sens: SiteSensitivity, pair: np.ndarray, q: int) -> np.ndarray:
    """(n_m, n_ch, n_b): sum_i a_i D_mj(x_i - x_j) on the blocks of ``win_b``.

    D is box-filtered over the travel of one block (the mean of a block, not the
    value at its centre) and evaluated at each block's mean position.
    ``pair`` (n_m, n_ch) indexes the tables (-1: beyond reach, zero).
    """
    n_m, n_ch = pair.shape
    out = np.zeros((n_m, n_ch, win_b.n_samples))
    chan = np.arange(n_ch)[None, :]
    boxed: dict[tuple[int, int], np.ndarray] = {}
    for i in range(win_b.n_axles):
        xc = win_b.x_m[i]
        if xc.size < 2:
            continue
        step = float(np.median(np.abs(np.diff(xc)))) / q  # travel per sample (m)
        n_box = max(1, round(q * step / sens.dx_m))
        key = (round(float(v[i]) / 0.05), n_box)  # 5 cm/s apart: the same table
        if key not in boxed:
            boxed[key] = _box(sens.at_speed(float(v[i])), n_box)
        table = boxed[key]
        u = (xc[None, :] - channel_x_m[:, None] - sens.x0_m) / sens.dx_m
        i0 = np.floor(u).astype(np.int64)
        inside = (i0 >= 0) & (i0 < table.shape[1] - 1)
        i0 = np.clip(i0, 0, table.shape[1] - 2)
        t0, t1 = table[:, i0], table[:, i0 + 1]  # (n_d, n_ch, n_blocks of the axle)
        d_val = np.where(inside, t0 + (u - i0) * (t1 - t0), 0.0)
        d_val = np.concatenate([d_val, np.zeros((1, *d_val.shape[1:]))])  # row -1: zero
        out[:, :, win_b.k0[i] : win_b.k1[i]] += a[i] * d_val[pair, chan, :]
    return out


def _solution_windows(ax: RigidAxles, speeds_mps: np.ndarray, basis: Basis, sol: Solution
                      ) -> tuple[Windows, np.ndarray, float]:
    """``sol``'s design (the axles placed with its kinematics, as `_solve_best` placed
    them), the speeds it was made at (m/s) and the refinement's pivot (m)."""
    axles = _Axles(ax, np.asarray(speeds_mps, dtype=float), float(np.mean(basis.channel_x_m)))
    eps = sol.speed_scale - 1.0
    return axles.design(basis, sol.shift_m, eps), axles.v * (1.0 + eps), axles.x_ref


def site_columns(ax: RigidAxles, speeds_mps: np.ndarray, basis: Basis, sol: Solution,
                 sensitivity: SiteSensitivity) -> np.ndarray:
    """(n_m, n_ch, n_s): the change of ``sol``'s model of every sample per unit of each
    fitted sleeper's ln Kt (``sol.site_sleeper_x_m``), at its loads and kinematics: the
    site fit's columns, for a fit that takes the stiffnesses up again with more unknowns
    (`wim_estimator.rail_profile.profile_loads`'s ``extra``)."""
    win, v, _ = _solution_windows(ax, speeds_mps, basis, sol)
    pair = sensitivity.pairs(basis.channel_x_m, sol.site_sleeper_x_m)
    return _delta_columns(win, v, sol.loads_n, basis.channel_x_m, sensitivity, pair, 1)


def kinematic_columns(ax: RigidAxles, speeds_mps: np.ndarray, basis: Basis, sol: Solution
                      ) -> np.ndarray:
    """(2, n_ch, n_s): the change of ``sol``'s model of every sample per metre of the
    refinement's common shift and per unit of its speed scale, at its loads and
    kinematics: the refinement's Gauss-Newton columns, for a fit that takes the
    kinematics up again with more unknowns (`wim_estimator.rail_profile.profile_loads`'s
    ``extra``)."""
    win, _, x_ref = _solution_windows(ax, speeds_mps, basis, sol)
    return np.stack([win.combine(sol.loads_n, slope=True),
                     win.combine(sol.loads_n, slope=True, weight_x=x_ref)])


def _box(table: np.ndarray, n: int) -> np.ndarray:
    """(n_d, n_x) running mean over ``n`` grid points, centred (zero beyond the ends)."""
    if n <= 1:
        return table
    c = np.concatenate([np.zeros((table.shape[0], 1)), np.cumsum(table, axis=1)], axis=1)
    n_x = table.shape[1]
    lo = np.clip(np.arange(n_x) - n // 2, 0, n_x)
    hi = np.clip(lo + n, 0, n_x)
    return (c[:, hi] - c[:, lo]) / n


def conservation_scale(
    y0: np.ndarray, win: Windows, a: np.ndarray, channel_x_m: np.ndarray, margin: int
) -> tuple[float, float] | None:
    """Common scale of the loads from the sum of the channels (load conservation).

    The support forces under an axle add up to its load whatever the stiffness
    of each sleeper: a stiffer one takes more, its neighbours less. So while an
    axle is inside the section (between the ``margin``-th channel from either
    end) the sum of the channels is the same for the nominal and the true track
    (within a few 1e-4 on sites perturbed by 5-10 %), while the per-channel
    shapes, which the loads are fitted to, carry the site's sensitivity errors.
    The channel sum is fitted as c * (its model from the axles inside) + c_e *
    (from the axles near the ends, where leakage past the section does depend
    on the site).

    Parameters
    ----------
    y0 : (n_ch, n_s) samples minus the channel offsets, every channel healthy
        (with one missing the sum is not the load).
    win : the design of the fit that gave ``a``.
    a : (n_axles,) fitted loads.
    channel_x_m : (n_ch,) channel positions (m), same frame as ``win.x_m``.
    margin : channels at each end left out of the inside.

    Returns
    -------
    (c, var_c), or None when there is no inside or no axle inside.
    """
    if margin < 0:
        raise RecordError("solver.options.conservation_margin", f"must be >= 0, got {margin}")
    xs = np.sort(np.asarray(channel_x_m, dtype=np.float64))
    if xs.size < 2 * margin + 2:
        return None
    lo, hi = xs[margin], xs[-1 - margin]
    inside = np.zeros(win.n_samples)
    edge = np.zeros(win.n_samples)
    for i in range(win.n_axles):
        f_sum = a[i] * win.values[i].sum(axis=0)
        ins = (win.x_m[i] >= lo) & (win.x_m[i] <= hi)
        inside[win.k0[i] : win.k1[i]] += np.where(ins, f_sum, 0.0)
        edge[win.k0[i] : win.k1[i]] += np.where(ins, 0.0, f_sum)
    G = np.stack([inside, edge], axis=1)
    gtg = G.T @ G
    if gtg[0, 0] <= 0.0 or np.linalg.cond(gtg) > 1e12:
        return None
    total = y0.sum(axis=0)
    coef = np.linalg.solve(gtg, G.T @ total)
    res = total - G @ coef
    s2 = float(res @ res) / max(res.size - 2, 1)
    return float(coef[0]), s2 * float(np.linalg.inv(gtg)[0, 0])


def _rescaled(a: np.ndarray, band: np.ndarray, var_sum: float, c: float, var_c: float
              ) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Loads c * a, their covariance c^2 C + var_c a a^T (band) and train variance."""
    n, K = a.size, COV_BAND
    out = c * c * band
    for d in range(-K, K + 1):
        i = np.arange(max(0, -d), min(n, n - d))
        out[i, K + d] += var_c * a[i] * a[i + d]
    return c * a, out, c * c * var_sum + var_c * float(a.sum()) ** 2, c


class _State:
    """Weights, channel health and offsets of one solve; the normal equations (internal).

    Unknowns, in this order: the axle loads (their normal block is banded: an
    axle only overlaps the few next ones in time), the channel offsets, then
    the dense extra columns ``g`` (the kinematic derivatives).
    """

    def __init__(self, n_ch: int, n_s: int, n_ax: int, opt: SolverOptions) -> None:
        self.n_ch, self.n_s, self.n_ax, self.opt = n_ch, n_s, n_ax, opt
        self.w = np.ones((n_ch, n_s))
        self.used = np.ones(n_ch, dtype=bool)
        self.sigma = np.ones(n_ch)
        self.b = np.zeros(n_ch)
        self.flags: list[str] = []
        self.iterations = 1
        self.lu: spla.SuperLU | None = None

    def n_par(self, n_g: int) -> int:
        return self.n_ax + (self.n_ch if self.opt.offsets else 0) + n_g

    def dof(self) -> int:
        return int(np.count_nonzero(self.w)) - self.n_par(0)

    def fit(self, win: Windows, g: list[np.ndarray] | None, y: np.ndarray,
            g_prior: tuple[np.ndarray, np.ndarray] | None = None
            ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """Weighted LS on [f* | offsets | g]: (loads, residual, chi^2, g coefficients).

        ``g_prior`` (precision (n_g, n_g), mean (n_g,)): a Gaussian prior on the g
        coefficients.
        """
        W, n_ax, n_ch = self.w, self.n_ax, self.n_ch
        G = np.stack(g) if g else np.zeros((0, n_ch, self.n_s))  # (n_g, n_ch, n_s)
        n_g = G.shape[0]
        n_e = n_ch if self.opt.offsets else 0
        n = self.n_par(n_g)
        rows: list[np.ndarray] = []
        cols: list[np.ndarray] = []
        vals: list[np.ndarray] = []
        rhs = np.zeros(n)
        k0, k1 = win.k0, win.k1
        ordered = bool(np.all(np.diff(k0) >= 0))
        e_cols = n_ax + np.arange(n_e)
        g_cols = n_ax + n_e + np.arange(n_g)
        for i in range(n_ax):
            a0, a1 = k0[i], k1[i]
            WV = W[:, a0:a1] * win.values[i]
            rhs[i] = np.sum(WV * y[:, a0:a1])
            partners, entries = [i], [np.sum(WV * win.values[i])]
            for i2 in range(i + 1, n_ax):
                if ordered and k0[i2] >= a1:
                    break
                lo, hi = max(a0, k0[i2]), min(a1, k1[i2])
                if hi > lo:
                    partners.append(i2)
                    entries.append(np.sum(WV[:, lo - a0 : hi - a0]
                                          * win.values[i2][:, lo - k0[i2] : hi - k0[i2]]))
            if n_e:
                partners.extend(e_cols)
                entries.extend(WV.sum(axis=1))
            if n_g:
                partners.extend(g_cols)
                entries.extend(np.einsum("jk,mjk->m", WV, G[:, :, a0:a1]))
            rows.append(np.full(len(partners), i))
            cols.append(np.array(partners))
            vals.append(np.array(entries))
        tail = np.zeros((n - n_ax, n - n_ax))
        if n_e:  # offsets: indicator columns of each channel's rows
            prior = 0.0 if self.opt.offset_prior is None else self.opt.offset_prior ** -2.0
            tail[:n_e, :n_e] = np.diag(W.sum(axis=1) + prior)
            rhs[n_ax : n_ax + n_e] = np.sum(W * y, axis=1)
        if n_g:
            WG = (W[None] * G).reshape(n_g, -1)
            rhs[n_ax + n_e :] = WG @ y.reshape(-1)
            if n_e:
                tail[:n_e, n_e:] = WG.reshape(n_g, n_ch, -1).sum(axis=2).T
                tail[n_e:, :n_e] = tail[:n_e, n_e:].T
            tail[n_e:, n_e:] = WG @ G.reshape(n_g, -1).T
        if n_e and not self.used.all():
            tail[np.nonzero(~self.used)[0], np.nonzero(~self.used)[0]] += 1.0  # pin to 0
        if g_prior is not None:
            tail[n_e:, n_e:] += g_prior[0]
            rhs[n_ax + n_e :] += g_prior[0] @ g_prior[1]
        r_ax, c_ax, v_ax = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
        off = c_ax != r_ax
        tr, tc = np.nonzero(tail)
        normal = sp.csc_matrix(
            (np.concatenate([v_ax, v_ax[off], tail[tr, tc]]),
             (np.concatenate([r_ax, c_ax[off], tr + n_ax]),
              np.concatenate([c_ax, r_ax[off], tc + n_ax]))),
            shape=(n, n),
        )
        self.lu = _factor(normal)
        theta = self.lu.solve(rhs)
        a = theta[:n_ax]
        model = win.combine(a)
        if n_e:
            self.b = theta[n_ax : n_ax + n_e]
            model += self.b[:, None]
        c = theta[n_ax + n_e :]
        if n_g:
            model += np.tensordot(c, G, axes=1)
        r = y - model
        return a, r.reshape(-1), float(np.sum(W * r * r)), c

    def reweight(self, y: np.ndarray, win: Windows, a: np.ndarray, r: np.ndarray) -> None:
        """Noise per channel (MAD), health (drop), Huber weights from a fit's residual."""
        R = r.reshape(self.n_ch, self.n_s)
        self.sigma = _robust_sigma(R)
        used = _healthy(y - self.b[:, None], win.combine(a), self.sigma, self.used, self.opt)
        self.flags.extend(f"channel_dropped:{j}" for j in np.nonzero(self.used & ~used)[0])
        self.used = used
        u = np.minimum(1.0, self.opt.huber_k / np.maximum(np.abs(R / self.sigma[:, None]), 1e-12))
        self.w = u / self.sigma[:, None] ** 2 * self.used[:, None]
        self.iterations += 1


def _active(win: Windows) -> np.ndarray:
    """(n_ch, n_s) True where some axle's f* is non-zero."""
    out = np.zeros((win.n_channels, win.n_samples), dtype=bool)
    for i in range(win.n_axles):
        out[:, win.k0[i] : win.k1[i]] |= win.values[i] != 0.0
    return out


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


def _fit_figures(y: np.ndarray, R: np.ndarray, offsets: np.ndarray, active: np.ndarray,
                 used: np.ndarray) -> tuple[float, float]:
    """(quality, model error) of a fit: the chi^2/dof of the residuals under the axles
    against the noise of the quiet samples, and the rms of those residuals beyond that
    noise relative to the rms of the fitted signal there (`Solution.model_error`). The
    excess is taken less three times its standard error under white noise (the quiet
    samples' variance is an estimate: without that, short trains under the seed's +-5 %
    read up to 11 % of unexplained signal that was noise, model a, 1-3 Shimmns at
    12-25 m/s). NaN without quiet samples."""
    num, den, excess, var_excess, signal = 0.0, 0, 0.0, 0.0, 0.0
    for j in np.nonzero(used)[0]:
        quiet = R[j, ~active[j]]
        busy = R[j, active[j]]
        if quiet.size < 30 or busy.size == 0:
            continue
        s2 = float(np.var(quiet))
        if s2 <= 0:
            continue
        ss = float(np.sum((busy - quiet.mean()) ** 2))
        num += ss / s2
        den += busy.size
        excess += ss - busy.size * s2
        # var of a sum of n squares of N(0, s2): 2 n s2^2; of n times a variance of m
        # samples: n^2 2 s2^2 / m
        var_excess += 2.0 * s2**2 * (busy.size + busy.size**2 / quiet.size)
        signal += float(np.sum((y[j, active[j]] - busy - offsets[j]) ** 2))
    if not den:
        return float("nan"), float("nan")
    unexplained = max(excess - 3.0 * np.sqrt(var_excess), 0.0)
    return num / den, float(np.sqrt(unexplained / signal)) if signal > 0 else float("inf")
