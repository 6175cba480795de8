"""Sleeper-stiffness sensitivity of the basis, and the solver's per-passage site fit.

Checked against independent computations: the basis of a track re-simulated
with the sleeper(s) actually changed, and passages synthesised on such a track.
"""

import numpy as np
import pytest
from scipy.special import chdtri

from wim_estimator import basis as basis_mod
from wim_estimator.basis import Basis, RigidAxles, get_basis, tabulate
from wim_estimator.bench import accuracy as acc
from wim_estimator.sensitivity import (
    FD_STEP,
    SiteLearning,
    SiteStiffness,
    get_sensitivity,
    load_sensitivity,
    stiffness_status,
)
from wim_estimator.solver import SolverOptions, solve
from wim_model.track import TrackScales, build_track
from wim_msgs_py.errors import RecordError

SPEEDS = (17.5, 20.0, 22.5)
CONFIG = acc.basis_config(20.0, speeds_mps=SPEEDS)
PARAMS = CONFIG.track
CH_X = np.asarray(CONFIG.channel_x_m)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    path = tmp_path_factory.mktemp("sens")
    mp.setenv("WIM_CACHE_DIR", str(path))
    mp.setattr(basis_mod, "_MEMO", {})
    yield path
    mp.undo()


@pytest.fixture(scope="module")
def nominal(cache):
    return get_basis(CONFIG), get_sensitivity(CONFIG)


def site_basis(kt_scale: np.ndarray) -> Basis:
    """The basis of a track whose sleepers have the support stiffness multipliers given."""
    track = build_track(PARAMS, scales=TrackScales(kt=kt_scale))
    return Basis(CH_X, CONFIG.x_range_m[0], CONFIG.dx_m, np.array(SPEEDS),
                 tabulate(track, CH_X, CONFIG))


def kt_pattern(sleeper_x_m: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(kt multipliers of every modelled sleeper, ln of those near the section)."""
    track = build_track(PARAMS)
    rng = np.random.default_rng(seed)
    scale = np.ones(PARAMS.n_sleepers)
    idx = track.sleeper_index(sleeper_x_m)
    scale[idx] = 1.0 + rng.choice((-1.0, 1.0), idx.size) * rng.uniform(0.05, 0.10, idx.size)
    return scale, np.log(scale[idx])


@pytest.mark.parametrize("sleeper_x_m", [1.2, -1.2, 5.4])
def test_one_table_per_offset_equals_perturbing_that_sleeper(nominal, sleeper_x_m):
    """Translation invariance: the tables from one perturbed sleeper in the middle of
    the rail equal a finite difference of THIS sleeper seen by every channel."""
    basis, sens = nominal
    scale = np.ones(PARAMS.n_sleepers)
    scale[build_track(PARAMS).sleeper_index([sleeper_x_m])] = 1.0 + FD_STEP
    direct = (site_basis(scale).values - basis.values) / np.log1p(FD_STEP)  # (n_v, n_ch, n_x)
    pair = sens.pairs(CH_X, np.array([sleeper_x_m]))[0]
    for j in range(CH_X.size):
        expected = direct[:, j] if pair[j] >= 0 else np.zeros_like(direct[:, j])
        got = sens.values[pair[j]] if pair[j] >= 0 else 0.0
        scale_ref = np.abs(direct).max()
        assert np.abs(got - expected).max() < 2e-3 * scale_ref, j  # beyond reach: < 1e-3


def test_first_order_correction_explains_a_perturbed_site(nominal):
    """Every sleeper near the section 5-10 % off: nominal + sum delta D is within a small
    fraction of the re-simulated site's basis, where the nominal one is far off."""
    basis, sens = nominal
    sleepers = sens.sleepers_near(CH_X, 2)
    scale, delta = kt_pattern(sleepers, 3)
    true = site_basis(scale).values
    corrected = sens.corrected(basis, sleepers, delta).values
    err_nominal = np.abs(basis.values - true).max()
    err_corrected = np.abs(corrected - true).max()
    assert err_nominal > 0.02 * np.abs(true).max()  # the site really differs
    assert err_corrected < 0.1 * err_nominal


def synth_passage(true: Basis, seed: int, noise_n: float
                  ) -> tuple[np.ndarray, RigidAxles, np.ndarray, np.ndarray]:
    train = acc.paper8()
    v, rate = 20.0, 1000.0
    t = np.arange(0.0, (train.offsets_m[-1] + 25.0) / v, 1.0 / rate)
    ax = RigidAxles(-8.0 + v * t, train.offsets_m)
    speeds = np.full(train.offsets_m.size, v)
    y = true.windows(ax, speeds).combine(train.wheel_n)
    y += np.random.default_rng(seed).uniform(-noise_n, noise_n, y.shape)
    return y, ax, speeds, train.wheel_n


def test_site_fit_recovers_the_stiffnesses_and_the_loads(nominal):
    basis, sens = nominal
    sleepers = sens.sleepers_near(CH_X, 2)
    scale, delta = kt_pattern(sleepers, 5)
    y, ax, speeds, loads = synth_passage(site_basis(scale), 1, 500.0)
    plain = solve(y, ax, speeds, basis, "best", SolverOptions(conservation_scale=False))
    sol = solve(y, ax, speeds, basis, "best", sensitivity=sens)
    inner = (sleepers >= CH_X[0] - 1e-9) & (sleepers <= CH_X[-1] + 1e-9)
    # instrumented sleepers: each stiffness to about a tenth of its 5-10 % deviation
    assert np.abs(sol.site_delta - delta)[inner].max() < 0.012
    assert np.all(sol.site_std[inner] < 0.01)
    err_plain = np.abs(plain.loads_n / loads - 1.0).max()
    err_site = np.abs(sol.loads_n / loads - 1.0).max()
    assert err_plain > 5e-3  # the nominal shapes are wrong by more than the noise allows
    assert err_site < 0.25 * err_plain
    assert abs(sol.loads_n.sum() / loads.sum() - 1.0) < 5e-4
    np.testing.assert_array_equal(sol.site_sleeper_x_m, sleepers)


def test_site_fit_on_a_nominal_site_finds_nothing(nominal):
    """On the nominal track the fitted stiffnesses are zero within their errors."""
    basis, sens = nominal
    y, ax, speeds, loads = synth_passage(basis, 2, 5e3)
    sol = solve(y, ax, speeds, basis, "best", sensitivity=sens)
    inner = (sol.site_sleeper_x_m >= 0.0) & (sol.site_sleeper_x_m <= CH_X[-1] + 1e-9)
    assert np.all(np.abs(sol.site_delta[inner]) < 4.0 * sol.site_std[inner])
    ideal = solve(basis.windows(ax, speeds).combine(loads), ax, speeds, basis, "best",
                  sensitivity=sens)
    assert np.abs(ideal.loads_n / loads - 1.0).max() < 1e-6


def test_cache_round_trip_and_damaged_file(cache, nominal):
    _, sens = nominal
    files = list(cache.glob("sensitivity-*.npz"))
    assert len(files) == 1
    again = load_sensitivity(files[0])
    assert again.key == sens.key and again.reach == sens.reach
    np.testing.assert_array_equal(again.values, sens.values)
    files[0].write_bytes(b"not a table")
    with pytest.raises(RecordError, match="sensitivity"):
        load_sensitivity(files[0])


def test_channels_off_the_sleeper_grid_are_refused(nominal):
    _, sens = nominal
    with pytest.raises(RecordError, match=r"sensitivity\.channel_x_m"):
        sens.pairs(CH_X + 0.1, sens.sleepers_near(CH_X, 2))


def test_learning_sharpens_the_stiffnesses_over_passages(nominal):
    """Each passage starts from the last one's posterior: on one site the instrumented
    sleepers' standard errors fall roughly as 1/sqrt(passages) and the estimates
    converge on the truth; a prior of another basis is ignored."""
    basis, sens = nominal
    sleepers = sens.sleepers_near(CH_X, 2)
    scale, delta = kt_pattern(sleepers, 8)
    true = site_basis(scale)
    inner = (sleepers >= CH_X[0] - 1e-9) & (sleepers <= CH_X[-1] + 1e-9)
    learning = SiteLearning(drift=0.0)
    std, err = [], []
    for k in range(6):
        y, ax, speeds, _ = synth_passage(true, 20 + k, 5e3)
        sol = solve(y, ax, speeds, basis, "best", sensitivity=sens,
                    site_prior=learning.prior("left"))
        learning.update("left", sol.site)
        std.append(sol.site_std[inner].mean())
        err.append(np.sqrt(np.mean((sol.site_delta - delta)[inner] ** 2)))
    assert sol.site.passages == 6
    assert 1.6 < std[0] / std[-1] < 3.2  # sqrt(6) = 2.45
    assert err[-1] < 0.6 * err[0]
    other = SiteStiffness("another-basis", sleepers, delta, np.eye(sleepers.size) * 1e-6, 9)
    sol = solve(y, ax, speeds, basis, "best", sensitivity=sens, site_prior=other)
    assert sol.site.passages == 1


def test_learning_notices_a_changed_site(nominal):
    """After three passages on one site, a fourth on the same site agrees with what was
    learnt (innovation chi^2 within its 0.999 quantile), a passage on another site
    (every sleeper re-drawn 5-10 % off) contradicts it far beyond; with the stale prior
    that passage's train mass is off by several of its reported standard errors."""
    basis, sens = nominal
    sleepers = sens.sleepers_near(CH_X, 2)
    site_a, site_b = (site_basis(kt_pattern(sleepers, seed)[0]) for seed in (8, 9))
    learning = SiteLearning()
    for k in range(3):
        y, ax, speeds, _ = synth_passage(site_a, 40 + k, 5e3)
        sol = solve(y, ax, speeds, basis, "best", sensitivity=sens,
                    site_prior=learning.prior("left"))
        learning.update("left", sol.site)
    prior = learning.prior("left")
    stats = {}
    for name, site in (("same", site_a), ("other", site_b)):
        y, ax, speeds, loads = synth_passage(site, 50, 5e3)
        sol = solve(y, ax, speeds, basis, "best", sensitivity=sens, site_prior=prior)
        stats[name] = (prior.conflict(sol.site), learning.site_changed(prior, sol.site),
                       abs(sol.loads_n.sum() - loads.sum()) / sol.train_std_n)
    limit = float(chdtri(sleepers.size, SiteLearning.CHANGE_P))
    assert stats["same"][0] < limit and not stats["same"][1]
    assert stats["other"][0] > 3.0 * limit and stats["other"][1]
    assert stats["other"][2] > 3.0
    learning.forget("left")
    assert learning.prior("left") is None


def test_learning_drifts_saves_and_refuses_a_damaged_file(tmp_path, nominal):
    _, sens = nominal
    sleepers = sens.sleepers_near(CH_X, 2)
    cov = np.diag(np.full(sleepers.size, 1e-4))
    learning = SiteLearning(drift=0.01)
    learning.update("left", SiteStiffness("k", sleepers, np.full(sleepers.size, 0.03), cov, 4))
    np.testing.assert_allclose(learning.prior("left").cov, cov + 1e-4 * np.eye(sleepers.size))
    assert learning.prior("right") is None
    path = tmp_path / "site.json"
    learning.save(path)
    again = SiteLearning.load(path)
    assert again.drift == 0.01 and again.rails["left"].passages == 4
    np.testing.assert_array_equal(again.rails["left"].cov, cov)
    path.write_text('{"drift": 0.01, "rails": {"left": {"delta": []}}}')
    with pytest.raises(RecordError, match=r"site\.json"):
        SiteLearning.load(path)


def test_stiffness_status_warns_of_a_support_far_from_nominal():
    x = np.array([-0.6, 0.0, 0.6])
    ok = stiffness_status("wim/a/estimator/site_left",
                          SiteStiffness("k", x, np.log([1.02, 0.97, 1.05]), np.eye(3) * 1e-4, 3))
    assert ok.level == "ok" and dict(ok.values)["kt_pct@x=+0.60m"] == "+5.0 ± 1.0"
    void = SiteStiffness("k", x, np.log([1.02, 0.6, 1.0]), np.eye(3) * 1e-4, 3)
    st = stiffness_status("wim/a/estimator/site_left", void)
    assert st.level == "warn" and "x = +0.00 m" in st.message and "-40 %" in st.message
    vague = SiteStiffness("k", x, np.log([1.02, 0.6, 1.0]), np.eye(3) * 0.04, 3)
    assert stiffness_status("n", vague).level == "ok"  # not beyond 3 standard errors
