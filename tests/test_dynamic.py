"""Static loads from dynamic forces (`wim_estimator.dynamic`), on signals built from the
estimator's own influence lines with known modal forces: the model holds exactly, so the
static loads must come back where constant-load fitting returns the zone's means."""

import itertools
from dataclasses import replace

import numpy as np
import pytest

from wim_estimator.basis import RigidAxles
from wim_estimator.dynamic import (
    KL_GRID,
    KL_MAX,
    DynamicLearning,
    DynamicPrior,
    DynamicTable,
    Mode,
    StaticSolution,
    ZoneTable,
    _design,
    correlation_samples,
    mode_functions,
    noise_floor,
    static_loads,
    vehicle_kind,
    vehicle_modes,
    weigh_dynamic,
)
from wim_estimator.solver import COV_BAND, Solution, SolverOptions, group_std, solve
from wim_model.vehicles import Train, shimmns
from wim_msgs_py.errors import RecordError
from zone_basis import CH, RATE, tabulated


@pytest.fixture(scope="module")
def basis(tmp_path_factory):
    yield from tabulated(tmp_path_factory)


def _passage(basis, train, v, amp, rng):
    """Samples of ``train`` at ``v`` whose wheel forces are Q + the vehicles' first two
    modes with amplitudes ``amp`` (relative), plus a little noise."""
    offs = train.axle_offsets_m
    q = train.static_wheel_loads_n("left")
    veh = train.vehicle_index
    x0 = CH[0] - 4.0 - 0.5 * v
    n_s = int((CH[-1] + 4.0 + offs[-1] - x0) / v * RATE + 0.25 * RATE)
    t = np.arange(n_s) / RATE
    ax = RigidAxles(x0 + v * t, offs)
    win = basis.windows(ax, np.full(offs.size, v))
    force = np.repeat(q[:, None], n_s, axis=1)
    for k, vehicle in enumerate(train.vehicles):
        for mode in vehicle_modes(vehicle)[:2]:
            a, ph = amp * q[veh == k].mean(), rng.uniform(0, 2 * np.pi)
            force[veh == k] += np.outer(mode.phi, a * np.cos(mode.omega_rad_s * t + ph))
    y = np.zeros((len(CH), n_s))
    for i in range(offs.size):
        y[:, win.k0[i]:win.k1[i]] += win.values[i] * force[i, win.k0[i]:win.k1[i]]
    y += rng.normal(0.0, 20.0, y.shape)
    return y, ax, np.full(offs.size, v), t, q


def _two_wagons(basis, seed, amp):
    """A loaded and an empty Shimmns bouncing at ``amp`` (`_passage`) at 20 m/s, and the
    solver's fit of it (no site fit, no kinematic refinement)."""
    train = Train((shimmns("loaded", "a"), shimmns("empty", "b")))
    y, ax, sp, t, q = _passage(basis, train, 20.0, amp, np.random.default_rng(seed))
    opt = SolverOptions(site_fit=False, conservation_scale=False, refine_kinematics=False)
    return train, y, ax, sp, t, q, solve(y, ax, sp, basis, "best", opt)


def test_modal_fit_recovers_static_loads_that_constant_fitting_misses(basis):
    train, y, ax, sp, t, q, sol = _two_wagons(basis, 4, 0.06)
    # the prior of the amplitudes put in (the shipped one, 1 % for quiet cells, is tuned
    # to the field's misfit, which these signals do not have)
    st = static_loads(y, ax, sp, basis, sol, train.vehicles, train.vehicle_index, t,
                      DynamicPrior(amplitude_rel=0.06, quiet_rel=0.06))
    e_const = np.abs(sol.loads_n / q - 1.0)
    e_modal = np.abs(st.loads_n / q - 1.0)
    assert e_const.max() > 0.01  # the bounce shows in the zone's mean force ...
    assert e_modal.max() < 0.2 * e_const.max()  # ... and the modes take it out
    assert np.all(st.std_n > 0)
    # both vehicles' modes are fitted, and their energy is what was put in: each has 2
    # modes below 4 Hz, both of amplitude 6 % of the mean wheel load, so the mean square
    # of the 4 quadratures over the load squared is 2 x 0.06^2 / 4
    assert st.modal.tolist() == [True, True]
    assert [len(vehicle_modes(v)) for v in train.vehicles] == [2, 2]
    # (the fit's modes are damped, 6-21 % of critical: their prior prefers a drifting
    # amplitude to this fixed sinusoid, and shrinks the energy of the empty wagon's,
    # the more damped, by up to a third)
    np.testing.assert_allclose(st.energy, 0.06**2 / 2, rtol=0.35)


def test_noise_floor_is_the_spread_of_the_fit_on_noise_alone(basis):
    # constant forces and white Gaussian noise: the constant-load bound is the covariance
    # of the least-squares loads, (J^T J)^-1 sigma^2, which the solver's loads (its own
    # sparse fit with estimated weights) must scatter by over independent draws
    rng = np.random.default_rng(7)
    train = Train((shimmns("loaded", "a"), shimmns("empty", "b")))
    sigma = 200.0
    opt = SolverOptions(site_fit=False, conservation_scale=False, refine_kinematics=False)
    loads, modal = [], []
    for _ in range(80):
        y, ax, sp, t, _ = _passage(basis, train, 20.0, 0.0, rng)
        y += rng.normal(0.0, sigma, y.shape)  # on top of the passage's own 20 N
        sol = solve(y, ax, sp, basis, "best", opt)
        loads.append(sol.loads_n)
        modal.append(static_loads(y, ax, sp, basis, sol, train.vehicles,
                                  train.vehicle_index, t).modal_loads_n)
    cov_c, cov_m = noise_floor(y.shape[1], ax, sp, basis, sol, train.vehicles,
                               train.vehicle_index, t, float(np.hypot(sigma, 20.0)))
    spread = np.std(np.array(loads), axis=0, ddof=1)
    # 80 draws: a standard deviation is known to ~8 %
    np.testing.assert_allclose(spread, np.sqrt(np.diag(cov_c)), rtol=0.3)
    assert abs(np.mean(spread / np.sqrt(np.diag(cov_c))) - 1.0) < 0.12
    # the modes' columns and the drifts only add variance; with no bounce in the data the
    # modal fit scatters by less than its posterior, which holds the prior's amplitudes
    assert np.all(np.diag(cov_m) > np.diag(cov_c))
    modal_spread = np.std(np.array(modal), axis=0, ddof=1)
    assert np.all(modal_spread > 0.8 * spread)
    assert np.all(modal_spread < 1.35 * np.sqrt(np.diag(cov_m)))


def test_the_bounces_bayesian_bound_grows_with_its_variance(basis):
    """The modal model's posterior covariance for amplitudes of a given size (``rel`` per
    vehicle): the prior's level reproduces the default; a larger bounce leaves more in
    every load (Loewner order: the posterior precision falls with the prior's), and none
    leaves less than the constant-load bound (the modes and drifts are extra unknowns)."""
    train, y, ax, sp, t, _, sol = _two_wagons(basis, 3, 0.0)
    args = (y.shape[1], ax, sp, basis, sol, train.vehicles, train.vehicle_index, t, 300.0)
    cov_c, cov_m = noise_floor(*args)
    level = DynamicPrior().rel(300.0)
    np.testing.assert_allclose(noise_floor(*args, rel=np.full(2, level))[1], cov_m)
    covs = [noise_floor(*args, rel=np.array(r))[1]
            for r in ((1e-4, 1e-4), (0.005, 0.02), (0.01, 0.02), (0.01, 0.08))]
    for small, large in itertools.pairwise(covs):
        assert np.linalg.eigvalsh(large - small).min() > -1e-6 * np.abs(large).max()
        assert np.trace(large) > np.trace(small)
    assert np.linalg.eigvalsh(covs[0] - cov_c).min() > -1e-6 * np.abs(cov_c).max()


def test_an_undamped_modes_functions_are_its_two_quadratures():
    t = np.linspace(0.0, 1.3, 1300)
    funcs, var = mode_functions(Mode(2 * np.pi * 1.9, np.ones(4), 0.0), t)
    assert funcs.shape[0] == 2
    # cos and sin lie in their span, and their variances make A cos + B sin with A and B
    # of unit variance: the prior's covariance at every time is cos^2 + sin^2 = 1 (to the
    # linear interpolation between the 150 points of the decomposition: 0.1 rad a step)
    for target in (np.cos(2 * np.pi * 1.9 * t), np.sin(2 * np.pi * 1.9 * t)):
        coef, *_ = np.linalg.lstsq(funcs.T, target, rcond=None)
        assert np.max(np.abs(funcs.T @ coef - target)) < 5e-3
    np.testing.assert_allclose(np.einsum("l,lt,lt->t", var, funcs, funcs), 1.0, atol=5e-3)


def test_a_damped_modes_functions_are_the_best_expansion_of_its_response():
    # the stationary response of a damped oscillator to white noise, unit variance:
    # R(tau) = exp(-z w |tau|) (cos w_d tau + z w / w_d sin w_d |tau|); on the
    # decomposition's own points the functions are orthogonal of rms 1, and what they
    # leave of R is what was dropped (Eckart-Young): positive semi-definite and no
    # larger in any direction than the least variance kept
    w, z = 2 * np.pi * 2.7, 0.21
    t = np.linspace(0.0, 1.0, KL_GRID)
    funcs, var = mode_functions(Mode(w, np.ones(4), z), t)
    assert 2 < funcs.shape[0] <= KL_MAX and np.all(np.diff(var) <= 0)
    np.testing.assert_allclose(funcs @ funcs.T / t.size, np.eye(var.size), atol=1e-9)
    tau = np.abs(t[:, None] - t[None, :])
    wd = w * np.sqrt(1 - z * z)
    r = np.exp(-z * w * tau) * (np.cos(wd * tau) + z * w / wd * np.sin(wd * tau))
    left = np.linalg.eigvalsh(r / t.size - (funcs.T * var) @ funcs / t.size)
    assert left.min() > -1e-9 and left.max() <= var.min() + 1e-9
    # a lightly damped mode is nearly its two quadratures: more of it is held by them
    _, var_light = mode_functions(Mode(w, np.ones(4), 0.02), t)
    assert var_light[:2].sum() > var[:2].sum() + 0.2


def test_correlation_time_of_white_and_first_order_noise():
    rng = np.random.default_rng(3)
    used = np.ones(6, dtype=bool)
    assert abs(correlation_samples(rng.normal(0, 1, (6, 4000)), used) - 1.0) < 0.15
    rho, e = 0.9, rng.normal(0, 1, (6, 20000))
    x = np.zeros_like(e)
    for k in range(1, e.shape[1]):
        x[:, k] = rho * x[:, k - 1] + e[:, k]
    # a first-order process: 1 + 2 sum rho^k = (1 + rho) / (1 - rho) = 19
    assert abs(correlation_samples(x, used) / 19.0 - 1.0) < 0.15


def test_the_modal_fit_under_a_prior_is_its_regularised_least_squares(basis):
    # an independent computation: the dense design (loads, modes' functions, offsets and
    # drifts), the data weighed by the noise over the misfit's correlation time, the
    # prior's rows appended, by lstsq; static_loads must give its loads for any prior
    train, y, ax, sp, t, q, sol = _two_wagons(basis, 5, 0.05)
    veh = train.vehicle_index
    cb = _design(ax, sp, basis, sol, train.vehicles, veh, t, 4.0)
    n_ch, n_s = y.shape
    cols = [np.zeros((n_ch, n_s)) for _ in range(sum(b.shape[0] for _, _, b in cb.blocks))]
    j = 0
    for k0, k1, b in cb.blocks:
        for row in b:
            cols[j][:, k0:k1] = row
            j += 1
    drift = (np.arange(n_s) - 0.5 * (n_s - 1)) / n_s
    for c in range(n_ch):
        for f in (np.ones(n_s), drift):
            col = np.zeros((n_ch, n_s))
            col[c] = f
            cols.append(col)
    x = np.array([c.ravel() for c in cols]).T
    w = np.repeat(np.where(sol.channel_used, 1.0 / sol.noise**2, 0.0), n_s)
    n_ax, n_amp = q.size, cb.prior_var.size
    mean = np.array([sol.loads_n[veh == k].mean() for k in cb.amp_vehicle])
    for rel in (0.01, 0.08):
        st = static_loads(y, ax, sp, basis, sol, train.vehicles, veh, t,
                          DynamicPrior(amplitude_rel=rel, quiet_rel=rel))
        tau = st.tau_samples  # the data weigh as 1 / tau white samples
        assert tau >= 1.0
        prior_rows = np.zeros((n_amp, x.shape[1]))
        prior_rows[np.arange(n_amp), n_ax + np.arange(n_amp)] = 1.0 / (
            np.sqrt(cb.prior_var) * rel * mean)
        a = np.vstack([x * np.sqrt(w / tau)[:, None], prior_rows])
        b = np.concatenate([sol.residual.ravel() * np.sqrt(w / tau), np.zeros(n_amp)])
        delta = np.linalg.lstsq(a, b, rcond=None)[0]
        np.testing.assert_allclose(st.modal_loads_n, sol.loads_n + delta[:n_ax], rtol=1e-7)


def _solution(q: np.ndarray, std_n: float) -> Solution:
    """A solver's result with independent errors of ``std_n`` on loads ``q``."""
    n = q.size
    band = np.zeros((n, 2 * COV_BAND + 1))
    band[:, COV_BAND] = std_n**2
    return Solution(q.copy(), np.full(n, std_n), band, float(np.sqrt(n) * std_n), np.zeros(3),
                    np.ones(3), np.ones(3, dtype=bool), 1.0, 1.0)


def _levels(axle: tuple[float, float], vehicle: tuple[float, float]) -> dict:
    return {"axle": axle, "vehicle": vehicle}


TABLE = DynamicTable((10.0, 30.0), {10: (ZoneTable(
    {"a": {"constant": _levels((0.02, 0.04), (0.015, 0.03)),
           "modes": _levels((0.01, 0.01), (0.008, 0.008))},
     "b": {"constant": _levels((0.01, 0.02), (0.005, 0.01)),
           "modes": _levels((0.05, 0.05), (0.04, 0.04))}}, 0.8, 50.0, 1.0,
    {"a": {"dynamic": (1e-4, 4e-4), "noise": (0.0, 1e-5)}}),)})


def _static(loads: np.ndarray, std_n: float, modal: list[bool]) -> StaticSolution:
    n = loads.size
    return StaticSolution(loads, np.full(n, std_n), np.eye(n) * std_n**2, np.zeros(0),
                          np.array(modal), np.full(len(modal), np.nan))


def test_each_vehicle_gets_the_better_estimate_and_the_dynamic_covariance():
    """Closed forms: vehicle 0 (kind a) takes the modal loads, whose table error of the
    mass is smaller; vehicle 1 (kind b) keeps the constant ones; every axle's variance
    is the constant fit's (the noise's, for either estimator) plus (k T Q)^2, a vehicle's
    mass has the fit's plus the table's (k W M)^2,
    two vehicles of one kind are correlated by the table's kind_rho; the speed
    interpolates log-linearly."""
    q = np.full(8, 100e3)
    veh = np.repeat([0, 1], 4)
    sol = _solution(q * 1.01, 200.0)
    st = _static(q * 0.99, 300.0, [True, True])
    zone, k, v = TABLE.zone(10), 0.5, 20.0
    t_b, w_b = np.sqrt(0.01 * 0.02), np.sqrt(0.005 * 0.01)  # log-linear half way
    assert TABLE.rel_std(zone, "b", "constant", v) == pytest.approx(t_b)
    assert TABLE.rel_std(zone, "b", "constant", v, "vehicle") == pytest.approx(w_b)
    w = weigh_dynamic(sol, st, veh, ["a", "b"], v, TABLE, zone, k)
    assert w.estimator == ("modes", "constant")
    np.testing.assert_allclose(w.solution.loads_n, np.r_[st.loads_n[:4], sol.loads_n[4:]])
    d = np.r_[np.full(4, k * 0.01 * 99e3), np.full(4, k * t_b * 101e3)]
    fit = np.full(8, 200.0)  # the constant fit's (the noise's) for either estimator
    np.testing.assert_allclose(w.solution.std_n**2, fit**2 + d**2)
    mass = 4 * 101e3  # the table's mass error is relative to the constant fit's mass
    for m, w_rel in ((np.arange(4), 0.008), (np.arange(4, 8), w_b)):
        want = (fit[m] ** 2).sum() + (k * w_rel * mass) ** 2
        assert group_std(w.solution.cov_band, m) ** 2 == pytest.approx(want)
    same = weigh_dynamic(sol, st, veh, ["a", "a"], v, TABLE, zone, k).solution
    dd = k * 0.01 * 99e3
    # each vehicle's mass variance from the table, plus 0.8 dd^2 for each of the 2 x 16
    # axle pairs across the two vehicles
    want = 8 * 200.0**2 + 2 * (k * 0.008 * mass) ** 2 + 2 * 16 * 0.8 * dd**2
    assert same.train_std_n**2 == pytest.approx(want)
    # a type the table does not know keeps constant loads with the largest error
    unknown = weigh_dynamic(sol, st, veh, [None, "b"], v, TABLE, zone, k)
    assert unknown.estimator[0] == "constant"
    assert unknown.table_rel_std[0] == pytest.approx(np.sqrt(0.02 * 0.04))
    # a vehicle whose modes static_loads did not fit reports the constant loads, and so
    # the constant loads' table error, although the modes' would be the smaller
    gated = weigh_dynamic(sol, _static(sol.loads_n, 200.0, [False, True]), veh, ["a", "b"],
                          v, TABLE, zone, k)
    assert gated.estimator == ("constant", "constant")
    t_a = np.sqrt(0.02 * 0.04)
    np.testing.assert_allclose(gated.solution.std_n[:4] ** 2, 200.0**2 + (k * t_a * 101e3) ** 2)


def test_a_profile_fit_without_the_site_s_rail_is_weighed_with_its_own_errors():
    """The table's profile errors are of fits given the site's rail; a fit without it
    (`StaticSolution.profile_rail` False: a site's first fast trains) reports the same
    loads with the table's ``profile_alone`` errors, and is taken only where those are
    still the smallest; a table without that estimator never takes such a fit."""
    zone_kinds = {"a": {"constant": _levels((0.02, 0.04), (0.015, 0.03)),
                        "modes": _levels((0.01, 0.01), (0.008, 0.008)),
                        "profile": _levels((0.004, 0.004), (0.003, 0.003)),
                        "profile_alone": _levels((0.006, 0.006), (0.005, 0.005))},
                  "b": {"constant": _levels((0.01, 0.02), (0.005, 0.01)),
                        "modes": _levels((0.05, 0.05), (0.04, 0.04)),
                        "profile": _levels((0.004, 0.004), (0.003, 0.003)),
                        "profile_alone": _levels((0.02, 0.02), (0.02, 0.02))}}
    table = DynamicTable((10.0, 30.0), {10: (ZoneTable(zone_kinds, 0.0, 50.0),)})
    q = np.full(8, 100e3)
    veh = np.repeat([0, 1], 4)
    sol = _solution(q * 1.01, 200.0)
    st = replace(_static(q * 0.99, 300.0, [True, True]), profile_loads_n=q * 1.002)
    zone, k, v = table.zone(10), 1.0, 20.0
    warm = weigh_dynamic(sol, st, veh, ["a", "b"], v, table, zone, k)
    cold = weigh_dynamic(sol, replace(st, profile_rail=False), veh, ["a", "b"], v,
                         table, zone, k)
    assert warm.estimator == ("profile", "profile")
    assert cold.estimator == ("profile_alone", "constant")  # b: 0.02 against 0.0071
    np.testing.assert_allclose(cold.solution.loads_n[:4], st.profile_loads_n[:4])
    np.testing.assert_allclose(cold.solution.std_n[:4] ** 2, 200.0**2 + (0.006 * 100.2e3) ** 2)
    np.testing.assert_allclose(warm.solution.std_n[:4] ** 2, 200.0**2 + (0.004 * 100.2e3) ** 2)
    # the shipped tables before it: no profile_alone, so the constant loads or modes
    old = {kind: {e: t for e, t in ests.items() if e != "profile_alone"}
           for kind, ests in zone_kinds.items()}
    table = DynamicTable((10.0, 30.0), {10: (ZoneTable(old, 0.0, 50.0),)})
    was = weigh_dynamic(sol, replace(st, profile_rail=False), veh, ["a", "b"], v,
                        table, table.zone(10), k)
    assert was.estimator == ("modes", "constant")
    # the cold train shares the error of a rail it does not know: C 0.3 % of the fits
    # alone (`ZoneTable.common_rel_alone`) for the 0.1 % of fits given the rail; the axles'
    # and vehicles' variances stay the table's, the two vehicles' covariance is
    # k^2 C^2 (sum Q_a)(sum Q_b)
    table = DynamicTable((10.0, 30.0), {10: (ZoneTable(zone_kinds, 0.0, 50.0), )})
    got = {}
    for c_alone in ((), (0.003, 0.003)):
        t = replace(table, zones={10: (replace(table.zone(10), common_rel=(0.001, 0.001),
                                               common_rel_alone=c_alone),)})
        got[c_alone] = weigh_dynamic(sol, replace(st, profile_rail=False), veh, ["a", "b"],
                                     v, t, t.zone(10), k).solution
    given, alone = got[()], got[(0.003, 0.003)]
    np.testing.assert_allclose(alone.std_n, given.std_n)
    loads = alone.loads_n
    np.testing.assert_allclose(alone.train_std_n**2 - given.train_std_n**2, 2.0 * k**2 * (
        0.003**2 - 0.001**2) * loads[:4].sum() * loads[4:].sum(), rtol=1e-9)


def test_a_common_acceleration_correlates_the_axles_of_every_two_vehicles():
    """Closed forms: with the wheelsets' common acceleration (A = 0.2 m/s^2 at 10 m/s,
    0.4 at 30: 0.3 half way, linear) each axle's part c = k A m_u is taken out of its
    vehicle's table error and put back as one rank-one term: every axle's variance and
    every vehicle's mass variance stay the table's, and two vehicles' masses (of
    different kinds: no kind_rho) gain the covariance (sum c)(sum c)."""
    q = np.full(8, 100e3)
    veh = np.repeat([0, 1], 4)
    sol = _solution(q * 1.01, 200.0)
    st = _static(q * 0.99, 300.0, [True, True])
    zone, k, v = TABLE.zone(10), 0.5, 20.0
    mu = np.r_[np.full(4, 1100.0), np.full(4, 700.0)]
    table = replace(TABLE, zones={10: (replace(zone, common=(0.2, 0.4)),)})
    plain = weigh_dynamic(sol, st, veh, ["a", "b"], v, TABLE, zone, k).solution
    w = weigh_dynamic(sol, st, veh, ["a", "b"], v, table, table.zone(10), k, mu).solution
    c = k * 0.3 * mu
    np.testing.assert_allclose(w.std_n, plain.std_n)
    for m in (np.arange(4), np.arange(4, 8)):
        assert group_std(w.cov_band, m) == pytest.approx(group_std(plain.cov_band, m))
    assert w.train_std_n**2 == pytest.approx(plain.train_std_n**2
                                             + 2.0 * c[:4].sum() * c[4:].sum())
    # an axle whose table error is smaller than its common part reports the common part
    light = weigh_dynamic(sol, st, veh, ["a", "b"], v, table, table.zone(10), k,
                          mu * 100.0).solution
    fit = np.full(8, 200.0)  # the constant fit's for either estimator (as above)
    np.testing.assert_allclose(light.std_n**2, fit**2 + (100.0 * c) ** 2)


def test_a_common_relative_error_correlates_every_two_axles_by_their_loads():
    """Closed forms: with a relative error common to the train's loads, C = 0.2 % at
    10 m/s and 0.8 % at 30 on the reference rail (linear: 0.5 % half way) and a gain
    s = 0.1 % at 10 and 0.3 % at 30 on any rail (linear: 0.2 %), each axle's part
    g = sqrt((k C)^2 + s^2) Q is taken out of its vehicle's table error and put back as
    one rank-one term: every axle's and vehicle's variance stay the table's, two
    vehicles' masses (of different kinds: no kind_rho) gain (sum g)(sum g); the gain
    beyond the table's speeds is the nearest one's (it does not grow with the dynamics)."""
    q = np.r_[np.full(4, 100e3), np.full(4, 30e3)]
    veh = np.repeat([0, 1], 4)
    sol = _solution(q * 1.01, 200.0)
    st = _static(q * 0.99, 300.0, [True, True])
    zone, k, v = TABLE.zone(10), 0.5, 20.0
    table = replace(TABLE, zones={10: (replace(zone, common_rel=(0.002, 0.008),
                                               gain=(0.001, 0.003)),)})
    rel = np.hypot(k * 0.005, 0.002)
    assert table.common_rel(table.zone(10), v, k) == pytest.approx(rel)
    assert table.common_rel(table.zone(10), 50.0, 0.0) == pytest.approx(0.003)
    # a site's first fast trains: C of the fits alone where the table has it, else C
    alone = replace(table, zones={10: (replace(table.zone(10), common_rel_alone=(0.004, 0.016)),)})
    assert alone.common_rel(alone.zone(10), v, k, rail_known=False) == pytest.approx(
        np.hypot(k * 0.010, 0.002))
    assert alone.common_rel(alone.zone(10), v, k) == pytest.approx(rel)
    assert table.common_rel(table.zone(10), v, k, rail_known=False) == pytest.approx(rel)
    plain = weigh_dynamic(sol, st, veh, ["a", "b"], v, TABLE, zone, k)
    w = weigh_dynamic(sol, st, veh, ["a", "b"], v, table, table.zone(10), k)
    np.testing.assert_allclose(w.solution.std_n, plain.solution.std_n)
    for m in (np.arange(4), np.arange(4, 8)):
        assert group_std(w.solution.cov_band, m) == pytest.approx(
            group_std(plain.solution.cov_band, m))
    g = rel * w.solution.loads_n
    assert w.solution.train_std_n**2 == pytest.approx(
        plain.solution.train_std_n**2 + 2.0 * g[:4].sum() * g[4:].sum())


def test_learning_finds_the_sites_roughness():
    """Reference axles whose errors are k T x N(0, 1) plus the fit's noise, T varying by
    kind and speed: the learnt k is the site's."""
    rng = np.random.default_rng(6)
    learning = DynamicLearning(k0=0.63, n0=4.0)
    for _ in range(100):
        t = rng.uniform(0.005, 0.05, 5)
        f = np.full(5, 0.002)
        learning.learn(0.3 * t * rng.standard_normal(5) + f * rng.standard_normal(5), f, t)
    assert learning.k == pytest.approx(0.3, rel=0.1)


def test_learning_from_the_vehicles_modal_energies():
    """Vehicles whose modal energies are k^2 D u + N, u log-normal of mean 1 (a bounce of
    random size), D and N from the table by kind and speed (log-linear in D, linear in
    N between the table's speeds): the learnt k is the site's; kinds the table does not
    know teach nothing."""
    rng = np.random.default_rng(3)
    zone = TABLE.zone(10)
    learning = DynamicLearning(k0=0.63, n0=1.0)
    k_site = 0.4
    for _ in range(400):
        v = float(rng.uniform(10.0, 30.0))
        f = (v - 10.0) / 20.0
        d, n = 1e-4 * 4.0**f, 1e-5 * f  # the table's "a" at v, computed apart
        assert TABLE.energy_parts(zone, "a", v) == pytest.approx((d, n))
        u = rng.lognormal(-0.5 * 0.7**2, 0.7)
        learning.learn_energy(np.array([k_site**2 * d * u + n]), np.array([d]), np.array([n]))
    assert learning.k == pytest.approx(k_site, rel=0.08)
    assert TABLE.energy_parts(zone, "b", 20.0) is None
    assert TABLE.energy_parts(zone, "a", 50.0) == TABLE.energy_parts(zone, "a", 30.0)


def test_noisy_observations_weigh_less():
    """Closed form: a prior k0 = 0.5 worth 1, one noise-free observation of k^2 = 0.25
    (k stays 0.5), then one of 1.0 whose noise part is 0.75 (3 k^2): its weight is
    (0.25 / (0.25 + 0.75))^2 = 1/16, so k^2 = (0.25 + 0.25 + 1/16) / (2 + 1/16)."""
    learning = DynamicLearning(k0=0.5, n0=1.0)
    learning.learn_energy(np.array([0.25e-4]), np.array([1e-4]), np.array([0.0]))
    assert learning.k == pytest.approx(0.5)
    learning.learn_energy(np.array([1.75e-4]), np.array([1e-4]), np.array([0.75e-4]))
    assert learning.k**2 == pytest.approx((0.5 + 1 / 16) / (2 + 1 / 16))
    # a reference axle: x^2 - f^2 over the table's m T^2 and f^2 / (m T^2) its noise
    ref = DynamicLearning(k0=0.5, n0=1.0)
    ref.learn(np.array([0.02]), np.array([0.0]), np.array([0.02]), ref_ms=4.0)
    assert ref.k**2 == pytest.approx((0.25 + 0.25) / 2)


def test_the_table_of_the_nearest_zone_and_noise():
    quiet, noisy = (ZoneTable({}, 0.5, noise) for noise in (50.0, 3000.0))
    table = DynamicTable((10.0, 30.0), {10: (quiet, noisy), 30: (noisy,)})
    assert table.zone(10) is quiet and table.zone(12, 40.0) is quiet
    assert table.zone(10, 2000.0) is noisy and table.zone(10, 300.0) is quiet
    assert table.zone(25, 50.0) is noisy  # the only table of the nearest zone
    assert table.zone(10, float("nan")) is quiet


def test_table_round_trip_and_bad_tables(tmp_path):
    path = tmp_path / "t.json"
    TABLE.save(path)
    again = DynamicTable.load(path)
    assert again.zone(12).kinds == TABLE.zone(10).kinds and again.zone(10).kind_rho == 0.8
    assert again.zone(10).energy == TABLE.zone(10).energy
    common = replace(TABLE, zones={10: (replace(TABLE.zone(10), common_rel=(0.002, 0.008),
                                                gain=(0.001, 0.0),
                                                common_rel_alone=(0.002, 0.02)),)})
    common.save(path)
    assert DynamicTable.load(path).zone(10) == common.zone(10)
    for where, bad in ((("kinds", "a", "modes", "axle"), [0.01, -1.0]),
                       (("energy", "a", "dynamic"), [1e-4, 0.0]),
                       (("energy", "a", "noise"), [0.0]), (("noise_n",), float("nan")),
                       (("gain",), [0.001, -0.001]), (("common_rel",), [0.001]),
                       (("common_rel_alone",), [0.001, float("inf")])):
        doc = TABLE.to_dict()
        node = doc["zones"]["10"][0]
        for step in where[:-1]:
            node = node[step]
        node[where[-1]] = bad
        with pytest.raises(RecordError, match="dynamic_table"):
            DynamicTable.from_dict(doc)
    assert DynamicTable.load().zone(10).kinds  # the shipped table reads
    assert TABLE.kind(TABLE.zone(10), "shimmns", 80.0) is None
    assert vehicle_kind("shimmns", 80.0) == "shimmns:loaded"
    assert vehicle_kind("sgns", 20.0) == "sgns:empty" and vehicle_kind("coach", 50.0) == "coach"


def test_a_train_wide_part_that_is_zero_at_one_speed_does_not_vanish_between():
    """The calibration may split a train's shared error between A and C with either 0 at
    one speed; between the table's speeds they are linear (0 at 40 m/s and 0.72 % at 30:
    0.18 % at 37.5), not log-linear (which went to ~0), and ∝ v^1.5 beyond."""
    zone = replace(TABLE.zone(10), common=(0.9, 0.0), common_rel=(0.0072, 0.0))
    table = DynamicTable((30.0, 40.0), {10: (zone,)})
    assert table.common_rel(table.zone(10), 37.5, 1.0) == pytest.approx(0.0072 * 0.25)
    assert table.common_mps2(table.zone(10), 32.5) == pytest.approx(0.9 * 0.75)
    assert table.common_mps2(table.zone(10), 20.0) == pytest.approx(0.9 * (20 / 30) ** 1.5)
    assert table.common_rel(table.zone(10), 40.0, 1.0) == 0.0
