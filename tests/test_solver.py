"""Solver on a synthetic basis: a closed-form Winkler influence line with a lag.

The "true" signals are built from the same closed form evaluated directly (not
through the table), so the tests check the solver, the sparse design and the
table interpolation together against an independent computation.
"""

import numpy as np
import pytest

from wim_estimator.basis import Basis
from wim_estimator.solver import SolverOptions, solve
from wim_msgs_py.errors import RecordError

BETA = 1.36  # 1/m, seed Table 2 beam on Winkler foundation
A_M = 0.6
LAG_S = 0.011  # G(s) group delay of a 20 Hz, zeta 0.7 sensor ~ 2 zeta / omega_n
CH_X = np.arange(10) * 0.6
RATE = 1000.0


def share(x_rel):
    """Rail-seat share of a point load (Zimmermann): a*beta/2 e^-b|x| (cos bx + sin b|x|)."""
    bx = BETA * np.abs(x_rel)
    return A_M * BETA / 2 * np.exp(-bx) * (np.cos(bx) + np.sin(bx))


def true_response(x_rel, v):
    return share(x_rel - v * LAG_S)


def synthetic_basis(speeds=(5.0, 10.0, 20.0, 30.0, 40.0)):
    x = np.arange(-7.0, 9.0 + 1e-9, 0.01)
    vals = np.stack([np.stack([true_response(x, v)] * CH_X.size) for v in speeds])
    return Basis(CH_X, -7.0, 0.01, np.array(speeds), vals, key="synthetic")


def passage(loads, offsets_m, v, *, noise=0.0, bias=0.0, seed=0):
    """Samples of the 10 channels and the true axle positions for a constant speed."""
    offsets_m = np.asarray(offsets_m)
    t = np.arange(0.0, (offsets_m[-1] + 30.0) / v, 1.0 / RATE)
    x_front0 = -10.0
    ax = x_front0 + v * t[None, :] - offsets_m[:, None]
    y = np.zeros((CH_X.size, t.size))
    for a, xi in zip(loads, ax, strict=True):
        y += a * true_response(xi[None, :] - CH_X[:, None], v)
    rng = np.random.default_rng(seed)
    y += rng.uniform(-noise, noise, size=y.shape)
    y += bias * rng.choice([-1.0, 1.0], size=(CH_X.size, 1))
    return y, ax


LOADS = np.array([22.0, 22.0, 21.0, 21.0, 9.5, 13.0, 16.5, 17.0]) * 9.80665e3 / 2
OFFS = np.array([1.62, 3.42, 8.62, 10.42, 13.66, 15.46, 20.66, 22.46])


def err_pct(est, true=LOADS):
    return np.abs(est / true - 1.0) * 100.0


@pytest.fixture(scope="module")
def basis():
    return synthetic_basis()


def test_paper_is_exact_least_squares_on_clean_data(basis):
    y, ax = passage(LOADS, OFFS, 20.0)
    sol = solve(y, ax, np.full(8, 20.0), basis, mode="paper")
    assert err_pct(sol.loads_n).max() < 0.01


def test_paper_equals_dense_pseudo_inverse(basis):
    y, ax = passage(LOADS, OFFS, 17.0, noise=2e3, seed=3)
    sol = solve(y, ax, np.full(8, 17.0), basis, mode="paper")
    F = basis.design(ax, np.full(8, 17.0))[0].toarray()
    a = np.linalg.lstsq(F, y.reshape(-1), rcond=None)[0]
    np.testing.assert_allclose(sol.loads_n, a, rtol=1e-9)


def test_best_fits_channel_offsets(basis):
    y, ax = passage(LOADS, OFFS, 20.0, bias=2e3)
    sol = solve(y, ax, np.full(8, 20.0), basis, mode="best")
    assert err_pct(sol.loads_n).max() < 0.02
    rng = np.random.default_rng(0)
    rng.uniform(size=y.shape)
    signs = rng.choice([-1.0, 1.0], size=(CH_X.size, 1)).ravel()
    np.testing.assert_allclose(sol.offsets, 2e3 * signs, atol=5.0)


def test_best_std_matches_scatter_over_seeds(basis):
    """The standard error agrees with the spread of estimates over noise seeds."""
    est, std = [], []
    for seed in range(30):
        y, ax = passage(LOADS, OFFS, 20.0, noise=5e3, seed=seed)
        sol = solve(y, ax, np.full(8, 20.0), basis, mode="best")
        est.append(sol.loads_n)
        std.append(sol.std_n)
    ratio = np.std(est, axis=0) / np.mean(std, axis=0)
    assert np.all((ratio > 0.6) & (ratio < 1.5)), ratio


def test_best_drops_a_dead_channel(basis):
    y, ax = passage(LOADS, OFFS, 20.0, noise=5e3, seed=1)
    y[4] = np.random.default_rng(9).uniform(-5e3, 5e3, y.shape[1])  # dead: noise only
    sol = solve(y, ax, np.full(8, 20.0), basis, mode="best")
    assert not sol.channel_used[4] and sol.channel_used.sum() == 9
    assert "channel_dropped:4" in sol.flags
    assert err_pct(sol.loads_n).max() < 3.0


def test_best_refines_a_speed_error(basis):
    """The counter reports 2 % too fast: refined back, loads within noise."""
    v = 20.0
    y, _ = passage(LOADS, OFFS, v, noise=5e3, seed=2)
    # wrong kinematics: same positions at the first counter head (x = -5), 2 % faster
    t = np.arange(y.shape[1]) / RATE
    t_head = (-5.0 + 10.0 + OFFS) / v
    ax_wrong = -5.0 + 1.02 * v * (t[None, :] - t_head[:, None])
    plain = solve(y, ax_wrong, np.full(8, 1.02 * v), basis, "best",
                  SolverOptions(refine_kinematics=False))
    sol = solve(y, ax_wrong, np.full(8, 1.02 * v), basis, "best")
    assert abs(sol.speed_scale * 1.02 - 1.0) < 0.002
    assert err_pct(sol.loads_n).max() < min(1.5, err_pct(plain.loads_n).max())


def test_rejects_bad_shapes(basis):
    y, ax = passage(LOADS, OFFS, 20.0)
    with pytest.raises(RecordError, match=r"solver\.samples"):
        solve(y[:5], ax, np.full(8, 20.0), basis)
    with pytest.raises(RecordError, match=r"solver\.mode"):
        solve(y, ax, np.full(8, 20.0), basis, mode="magic")
    with pytest.raises(RecordError, match=r"solver\.axle_speed_mps"):
        solve(y, ax, np.full(7, 20.0), basis)


def test_group_std_matches_dense_covariance(basis):
    """Band-derived group errors equal those of the dense (F^T F)^-1 of the paper solve."""
    from wim_estimator.solver import group_std

    y, ax = passage(LOADS, OFFS, 20.0, noise=3e3, seed=4)
    sol = solve(y, ax, np.full(8, 20.0), basis, mode="paper")
    F = basis.design(ax, np.full(8, 20.0))[0].toarray()
    r = y.reshape(-1) - F @ sol.loads_n
    C = np.linalg.inv(F.T @ F) * (r @ r) / (r.size - 8)
    for grp in ([0, 1], [0, 1, 2, 3], [4, 5, 6, 7]):
        assert group_std(sol.cov_band, np.array(grp)) == pytest.approx(
            np.sqrt(C[np.ix_(grp, grp)].sum()), rel=1e-6)
    assert sol.train_std_n == pytest.approx(np.sqrt(C.sum()), rel=1e-6)


def redistributed_response(x_rel_all, v, k, delta):
    """Channel responses when sleeper ``k`` is stiffer: it takes (1 + delta) of its
    nominal share, the other sleepers give up that excess in proportion to their
    shares, so the loads still add up (statics). (n_ch, n_s) for ``x_rel_all`` the
    load's position relative to every channel (n_ch, n_s)."""
    s = true_response(x_rel_all, v)
    extra = delta * s[k]
    others = s.sum(axis=0) - s[k]
    out = s - extra * s / np.where(others == 0.0, 1.0, others)
    out[k] = (1.0 + delta) * s[k]
    return out


def test_conservation_scale_recovers_train_mass_with_a_stiff_sleeper(basis):
    """One instrumented sleeper 20 % stiffer: the per-channel fit is biased, the
    channel sum is not; the conservation scale brings the train mass back to the truth."""
    v = 20.0
    t = np.arange(0.0, (OFFS[-1] + 30.0) / v, 1.0 / RATE)
    ax = -10.0 + v * t[None, :] - OFFS[:, None]
    y = np.zeros((CH_X.size, t.size))
    for a, xi in zip(LOADS, ax, strict=True):
        y += a * redistributed_response(xi[None, :] - CH_X[:, None], v, 4, 0.2)
    y += np.random.default_rng(7).uniform(-500.0, 500.0, size=y.shape)
    old = solve(y, ax, np.full(8, v), basis, "best", SolverOptions(conservation_scale=False))
    new = solve(y, ax, np.full(8, v), basis, "best")
    err_old = abs(old.loads_n.sum() / LOADS.sum() - 1.0) * 100.0
    err_new = abs(new.loads_n.sum() / LOADS.sum() - 1.0) * 100.0
    assert err_old > 0.3  # the bias the scale is there for
    assert err_new < 0.2 * err_old
    assert new.load_scale != 1.0 and old.load_scale == 1.0


def test_model_error_is_the_unexplained_share_of_the_signal_whatever_the_noise(basis):
    """``model_error``: an exact model leaves nothing beyond the noise; a signal it cannot
    take (a 97 Hz tone while the axles are over the channels) reads as its share of the
    signal's rms there, less what the noise could hide: 3 % under a quiet cell's noise
    (+-50 N, chi^2/dof in the hundreds), 12 % under the seed's (+-5 kN, whose chi^2/dof
    stays below the old learning gate of 4); the seed's noise hides a 3 % tone."""
    v = 20.0
    y0, ax = passage(LOADS, OFFS, v)
    rel = ax[:, None, :] - CH_X[None, :, None]  # (axle, channel, sample)
    busy = np.any((rel >= -7.0) & (rel <= 9.0), axis=0)  # the basis's window
    t = np.arange(y0.shape[1]) / RATE
    tone = np.sqrt(2.0) * np.sin(2 * np.pi * 97.0 * t)[None, :] * busy
    tone *= np.sqrt(np.mean(y0[busy] ** 2) / np.mean(tone[busy] ** 2))  # 100 % of the signal
    for noise, share in ((50.0, 0.03), (5e3, 0.12)):
        y = y0 + np.random.default_rng(4).uniform(-noise, noise, size=y0.shape)
        assert solve(y, ax, np.full(8, v), basis).model_error < 0.002, noise
        sol = solve(y + share * tone, ax, np.full(8, v), basis)
        assert 0.9 * share < sol.model_error <= 1.01 * share, noise
        assert (sol.quality > 100) if noise < 1e3 else (sol.quality < 4), noise
    hidden = y0 + np.random.default_rng(4).uniform(-5e3, 5e3, size=y0.shape) + 0.03 * tone
    assert solve(hidden, ax, np.full(8, v), basis).model_error < 0.02
