"""A site that learns its track from its slow trains (`wim_estimator.learnt_site`), in
the product (`fit_passage`) and on bouncing trains (model e, the field benchmark's
physics): the fast trains are weighed on what the slow ones taught, realistic load cells
teach, a faulty passage does not, a changed support is noticed."""

import math
from pathlib import Path

import numpy as np
import pytest

from wim_estimator.basis import RigidAxles, get_basis
from wim_estimator.bench import field
from wim_estimator.cli import passages_of
from wim_estimator.conditioning import ConditioningConfig
from wim_estimator.dynamic import DynamicLearning, noise_level_n, static_loads
from wim_estimator.errors import ConfigError
from wim_estimator.estimate import EstimatorConfig, dynamic_table, fit_passage
from wim_estimator.learnt_site import MAX_MODEL_ERROR, MAX_SPEED_REFINE, learn_from, site_solve
from wim_estimator.rail_profile import add_profile
from wim_estimator.results import ConfidenceLimits
from wim_estimator.sensitivity import SiteLearning, get_sensitivity
from wim_estimator.solver import kinematic_columns, site_columns, solve
from wim_model import track as track_mod
from wim_model.vehicles import Train, locomotive_bobo, shimmns
from wim_msgs_py.vocabulary import PassageFlag
from wim_sim.run import run_scenario
from wim_sim.scenario import load_scenario

TRAIN = Train((locomotive_bobo("loco"), shimmns("loaded", "v1")))  # short: 8 axles
STATIC_N = TRAIN.static_wheel_loads_n("left")


@pytest.mark.parametrize("bad", [0.0, -5.0, float("nan"), True, "10"])
def test_the_speed_limit_is_validated(bad):
    with pytest.raises(ConfigError, match="site_learn_max_speed_mps"):
        EstimatorConfig(site_learn_max_speed_mps=bad)
    assert EstimatorConfig(site_learn_max_speed_mps=math.inf).site_learn_max_speed_mps == math.inf


@pytest.fixture(scope="module")
def paper8_day(tmp_path_factory):
    """The paper-8 train (model a, Table 3 disturbances) over one site at 5 then 20 m/s."""
    out = []
    for v in (5.0, 20.0):
        run = run_scenario(load_scenario("paper-8", {"model": "a", "motion.speed_mps": v}))
        (passage,) = passages_of(run, ConditioningConfig())
        out.append((run, passage))
    return out, tmp_path_factory.mktemp("cache")


def test_fit_passage_weighs_the_fast_train_on_what_the_slow_one_taught(paper8_day):
    (slow, fast), cache = paper8_day
    config = EstimatorConfig(speeds_mps=(5.0, 20.0), cache_dir=Path(cache))
    learning = SiteLearning()
    early = fit_passage(fast[1], fast[0].site, config, learning)  # nothing learnt: own fit,
    assert learning.rails == {}  # and too fast to teach
    assert PassageFlag.SITE_NOT_LEARNT in early.report.flags  # (its errors beyond its bars)
    first = fit_passage(slow[1], slow[0].site, config, learning)
    assert first.rails["left"].solution.site is not None
    assert PassageFlag.SITE_NOT_LEARNT not in first.report.flags  # it teaches
    assert learning.rails["left"].passages == 1
    again = fit_passage(fast[1], fast[0].site, config, learning)
    assert PassageFlag.SITE_NOT_LEARNT not in again.report.flags
    sol = again.rails["left"].solution
    assert sol.site is None and sol.site_delta.size == 0  # no site fit of its own
    assert learning.rails["left"].passages == 1
    true = np.array([a.left_n for a in fast[0].truth.axles])
    assert np.abs(sol.loads_n / true - 1).max() < 0.03
    # inf: every train fits and teaches the site, as before the speed rule
    every = SiteLearning()
    config_all = EstimatorConfig(speeds_mps=(5.0, 20.0), cache_dir=Path(cache),
                                 site_learn_max_speed_mps=math.inf)
    for run, passage in (slow, fast):
        fit_passage(passage, run.site, config_all, every)
    assert every.rails["left"].passages == 2


def test_a_fast_train_before_any_slow_one_reports_the_untaught_train_error(paper8_day):
    """With the dynamic error model, a fast train weighed on its own site fit (nothing
    learnt yet) holds the table's train-wide error of such passages, a closed form of
    what the site knows (`DynamicTable.common_rel` at its roughness, not site_learnt),
    which is most of its train's standard error; it teaches the site no rail."""
    (_, fast), cache = paper8_day
    config = EstimatorConfig(speeds_mps=(5.0, 20.0), cache_dir=Path(cache), dynamic_k0=1.0)
    dynamics: dict[str, DynamicLearning] = {}
    early = fit_passage(fast[1], fast[0].site, config, SiteLearning(), dynamics)
    assert PassageFlag.SITE_NOT_LEARNT in early.report.flags
    sol, dyn = early.rails["left"].solution, dynamics["left"]
    table = dynamic_table()
    zone = table.zone(10, noise_level_n(sol))
    assert zone.common_rel_untaught and zone.gain_untaught  # (the shipped table has them)
    rel = table.common_rel(zone, 20.0, dyn.k, rail_known=False, site_learnt=False)
    i = table.speeds_mps.index(20.0)  # (a table speed: no interpolation)
    assert rel == pytest.approx(math.hypot(dyn.k * zone.common_rel_untaught[i],
                                           zone.gain[i], zone.gain_untaught[i]), rel=1e-12)
    total_n = float(np.abs(sol.loads_n).sum())
    assert sol.train_std_n >= 0.99 * rel * total_n
    assert dyn.rail is None


@pytest.fixture(scope="module")
def zone():
    cfg = field.basis_config(10)
    return get_basis(cfg), get_sensitivity(cfg)


def _passage(site_seed: int, k: int, speed_mps: float, kt_scale: float | None = None,
             monkeypatch: pytest.MonkeyPatch | None = None
             ) -> tuple[np.ndarray, RigidAxles, np.ndarray]:
    """``TRAIN`` over field site ``site_seed`` (FRA class 5, perturbed 5-10 %), model e,
    realistic load cells; ``kt_scale``: the support of the sleeper at x = 2.7 m scaled."""
    if kt_scale is not None:
        params = track_mod.track_preset(field.TRACK)
        kt = np.ones(params.n_sleepers)
        kt[int(np.argmin(np.abs(track_mod.build_track(params).sleeper_x_m - 2.7)))] = kt_scale
        build = track_mod.build_track
        monkeypatch.setattr(field, "build_track", lambda p, **kw: build(
            p, scales=track_mod.TrackScales(kt=kt), **kw))
    p = field.simulate_passage("fra-class-5", site_seed, speed_mps, TRAIN)
    if kt_scale is not None:
        monkeypatch.undo()
    y = p.samples(field.record(p, "real", np.random.default_rng([site_seed, k])), 10)
    ax, sp = field._kinematics(p, np.random.default_rng([site_seed, k, 3]), 10, y.shape[1])
    return y, ax, sp


def _rms_pct(*loads_n: np.ndarray) -> float:
    """RMS (%) of the relative errors of the axle loads of the trains ``loads_n``."""
    err = np.concatenate([a / STATIC_N - 1.0 for a in loads_n])
    return float(np.sqrt(np.mean(err**2)) * 100)


def test_a_bouncing_fast_train_is_weighed_better_on_the_learnt_site(zone):
    """One site (class 5), realistic cells: the 5 m/s train teaches the site (its fit's
    chi^2/dof far above the old gate of 4, the cells being quiet and the model not exact),
    the 15 and 20 m/s trains are weighed on it without a site fit, and their axle loads
    lie closer to the static loads than with each passage's own site fit (measured on
    sites 1-4: better in 7 of 8 fast passages, 2.03 / 2.66 % rms against 2.50 / 3.17 % here)."""
    basis, sens = zone
    learning = SiteLearning()
    slow = site_solve(*_passage(1, 0, 5.0), basis, sens, learning, "left")
    assert slow.learnt and slow.basis is basis
    assert slow.solution.quality > ConfidenceLimits().max_quality
    assert learning.rails["left"].passages == 1
    own, learnt = [], []
    for k, v in ((1, 15.0), (2, 20.0)):
        y, ax, sp = _passage(1, k, v)
        fit = site_solve(y, ax, sp, basis, sens, learning, "left")
        assert not fit.learnt and fit.solution.site is None
        assert fit.basis.key == basis.key + ":learnt" and fit.basis.calibrated
        learnt.append(fit.solution.loads_n)
        own.append(solve(y, ax, sp, basis, "best", sensitivity=sens).loads_n)
    assert learning.rails["left"].passages == 1  # the fast ones taught nothing
    print("axle rms % own / learnt:", [_rms_pct(a) for a in own], [_rms_pct(a) for a in learnt])
    assert _rms_pct(*learnt) < 0.9 * _rms_pct(*own)


def test_a_faulty_passage_does_not_teach_the_site(zone):
    """The same slow passage teaches when sound; with the RFID's offsets 0.3 m off behind
    the fourth axle, or the counter's speed 5 % off, its model leaves far more than
    `MAX_MODEL_ERROR` of the signal unexplained; with the speed 20 % off the solver's
    correction of the speed is far beyond `MAX_SPEED_REFINE`: none of them teaches."""
    basis, sens = zone
    y, ax, sp = _passage(2, 0, 7.5)
    sound = solve(y, ax, sp, basis, "best", sensitivity=sens)
    assert sound.model_error < 0.5 * MAX_MODEL_ERROR
    assert abs(sound.speed_scale - 1.0) < 0.5 * MAX_SPEED_REFINE
    assert learn_from(SiteLearning(), "left", sound)
    offsets = np.array(ax.offsets_m, dtype=float)
    offsets[4:] += 0.3
    x_c = 2.7

    def faster(f: float) -> tuple[RigidAxles, np.ndarray]:
        return RigidAxles(x_c + f * (ax.x_ref_m - x_c), ax.offsets_m), f * sp

    faults = {"offsets": (RigidAxles(ax.x_ref_m, offsets), sp), "speed 5 %": faster(1.05),
              "speed 20 %": faster(1.2)}
    for name, (axles, speeds) in faults.items():
        sol = solve(y, axles, speeds, basis, "best", sensitivity=sens)
        learning = SiteLearning()
        assert (sol.model_error > 1.5 * MAX_MODEL_ERROR
                or abs(sol.speed_scale - 1.0) > 3.0 * MAX_SPEED_REFINE), name
        assert not learn_from(learning, "left", sol) and learning.rails == {}, name


def test_a_changed_support_is_noticed_an_unchanged_site_is_not(zone, monkeypatch):
    """After a 5 m/s train, a 9 m/s train over the same site agrees with what was learnt
    (it teaches it too); one over the site with a sleeper's support 30 % softer
    contradicts it: weighed on its own data, the site learnt afresh from it."""
    basis, sens = zone
    learning = SiteLearning()
    assert site_solve(*_passage(3, 0, 5.0), basis, sens, learning, "left").learnt
    same = SiteLearning()
    same.update("left", learning.rails["left"])
    fit = site_solve(*_passage(3, 1, 9.0), basis, sens, same, "left")
    assert not fit.relearnt and fit.learnt and same.rails["left"].passages == 2
    y, ax, sp = _passage(3, 1, 9.0, kt_scale=0.7, monkeypatch=monkeypatch)
    fit = site_solve(y, ax, sp, basis, sens, learning, "left")
    assert fit.relearnt and fit.learnt and learning.rails["left"].passages == 1
    own = solve(y, ax, sp, basis, "best", sensitivity=sens)
    np.testing.assert_array_equal(fit.solution.loads_n, own.loads_n)


def test_the_site_columns_are_the_model_s_derivative_in_each_stiffness(zone):
    """`site_columns` against the model re-made on the corrected basis
    (`SiteSensitivity.corrected`, f* + sum delta D tabulated again) at the solution's loads
    and kinematics, a central difference per sleeper: the same within the tables'
    interpolation (measured 0.44 % of each column's peak)."""
    basis, sens = zone
    p = field.simulate_passage("fra-class-5", 1, 20.0, TRAIN, False)  # (model a: quick)
    y = p.samples(field.record(p, "real", np.random.default_rng(1)), 10)
    ax, sp = field._kinematics(p, np.random.default_rng(3), 10, y.shape[1])
    own = solve(y, ax, sp, basis, "best", sensitivity=sens)
    cols = site_columns(ax, sp, basis, own, sens)
    assert cols.shape == (own.site_delta.size, *y.shape)
    adj = ax.adjusted(own.shift_m, own.speed_scale, float(np.mean(basis.channel_x_m)))

    def model(delta: np.ndarray) -> np.ndarray:
        return sens.corrected(basis, own.site_sleeper_x_m, delta).windows(
            adj, sp * own.speed_scale).combine(own.loads_n)

    for m in range(cols.shape[0]):
        step = np.zeros(cols.shape[0])
        step[m] = 0.01
        fd = (model(own.site_delta + step) - model(own.site_delta - step)) / 0.02
        assert np.abs(fd).max() > 0
        assert np.abs(cols[m] - fd).max() < 0.01 * np.abs(fd).max(), m


def test_the_kinematic_columns_are_the_model_s_derivative_in_shift_and_speed_scale(zone):
    """`kinematic_columns` against the model re-made with the axles placed at a shift or
    speed scale a step either side of the solution's (its loads and speeds held, as in the
    refinement's Gauss-Newton step), a central difference: the same within the basis's
    tabulated slopes against its values (measured 1.4 % of the shift column's peak, the
    same at steps of 0.1-10 mm; 0.2 % of the speed scale's)."""
    basis, _ = zone
    p = field.simulate_passage("fra-class-5", 1, 20.0, TRAIN, False)  # (model a: quick)
    y = p.samples(field.record(p, "real", np.random.default_rng(1)), 10)
    ax, sp = field._kinematics(p, np.random.default_rng(3), 10, y.shape[1])
    own = solve(y, ax, sp, basis, "best")
    cols = kinematic_columns(ax, sp, basis, own)
    assert cols.shape == (2, *y.shape)
    x_ref = float(np.mean(basis.channel_x_m))

    def model(shift_m: float, scale: float) -> np.ndarray:
        return basis.windows(ax.adjusted(shift_m, scale, x_ref),
                             sp * own.speed_scale).combine(own.loads_n)

    for col, (dx, ds) in zip(cols, ((1e-3, 0.0), (0.0, 1e-4)), strict=True):
        h = dx + ds
        fd = (model(own.shift_m + dx, own.speed_scale + ds)
              - model(own.shift_m - dx, own.speed_scale - ds)) / (2.0 * h)
        assert np.abs(fd).max() > 0
        assert np.abs(col - fd).max() < 0.02 * np.abs(fd).max()


def test_an_untaught_train_s_profile_fit_refits_the_site_and_leaves_the_bounce_out(zone):
    """A fast train at a site that has learnt nothing (class 5, 20 m/s, realistic cells,
    development sites 1-4): its own site fit takes part of the bounce for the track; the
    profile fit that fits the stiffnesses again with the rail (`add_profile` with the
    sensitivity) weighs the vehicles nearer their static loads than the profile fit on
    the own site fit (measured here: vehicle mass rms alone / joint / learnt, after a 5
    m/s train taught the site, printed)."""
    basis, sens = zone
    vehicles = TRAIN.vehicles
    errs: dict[str, list[np.ndarray]] = {"alone": [], "joint": [], "learnt": []}
    for s in range(1, 5):
        learning = SiteLearning()
        site_solve(*_passage(s, 0, 5.0), basis, sens, learning, "left")
        y, ax, sp = _passage(s, 1, 20.0)
        own = solve(y, ax, sp, basis, "best", sensitivity=sens)
        taught = site_solve(y, ax, sp, basis, sens, learning, "left")
        st = static_loads(y, ax, sp, basis, own, vehicles, TRAIN.vehicle_index,
                          np.arange(y.shape[1]) * field.DT_S)
        for name, fit, on, joint in (("alone", own, basis, None), ("joint", own, basis, sens),
                                     ("learnt", taught.solution, taught.basis, None)):
            got, _ = add_profile(st, ax, sp, on, fit, vehicles, TRAIN.vehicle_index,
                                 sensitivity=joint)
            mass = np.bincount(TRAIN.vehicle_index, got.profile_loads_n)
            errs[name].append(mass / np.bincount(TRAIN.vehicle_index, STATIC_N) - 1.0)
    rms = {k: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) * 100 for k, v in errs.items()}
    print("vehicle mass rms %:", rms)
    assert rms["joint"] < 0.7 * rms["alone"]
