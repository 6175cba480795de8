"""Static loads from dynamic forces (`wim_estimator.dynamic`), on signals built from the
estimator's own influence lines with known modal forces: the model holds exactly, so the
static loads must come back where constant-load fitting returns the zone's means."""

import numpy as np
import pytest

from wim_estimator import basis as basis_mod
from wim_estimator.basis import BasisConfig, RigidAxles, get_basis
from wim_estimator.dynamic import (
    DynamicLearning,
    StaticSolution,
    static_loads,
    vehicle_modes,
    with_dynamics,
)
from wim_estimator.solver import SolverOptions, group_std, solve
from wim_model.track import track_preset
from wim_model.vehicles import Train, shimmns
from wim_msgs_py.records import SensorDynamics

RATE = 1000.0
CH = tuple(0.6 * k for k in range(10))


@pytest.fixture(scope="module")
def basis(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("WIM_CACHE_DIR", str(tmp_path_factory.mktemp("basis")))
    mp.setattr(basis_mod, "_MEMO", {})
    yield get_basis(BasisConfig(track_preset("paper"), CH, RATE, SensorDynamics(20.0, 0.7),
                                speeds_mps=(15.0, 20.0, 25.0)))
    mp.undo()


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


def test_modal_fit_recovers_static_loads_that_constant_fitting_misses(basis):
    rng = np.random.default_rng(4)
    train = Train((shimmns("loaded", "a"), shimmns("empty", "b")))
    y, ax, sp, t, q = _passage(basis, train, 20.0, 0.06, rng)
    opt = SolverOptions(site_fit=False, conservation_scale=False, refine_kinematics=False)
    sol = solve(y, ax, sp, basis, "best", opt)
    st = static_loads(y, ax, sp, basis, sol, train.vehicles, train.vehicle_index, t)
    e_const = np.abs(sol.loads_n / q - 1.0)
    e_modal = np.abs(st.loads_n / q - 1.0)
    assert e_const.max() > 0.01  # the bounce shows in the zone's mean force ...
    assert e_modal.max() < 0.2 * e_const.max()  # ... and the modes take it out
    assert np.all(st.std_n > 0)


def test_dynamic_covariance_reaches_every_group(basis):
    """with_dynamics: the axle variance gains the dynamic variance; a vehicle's the sum
    over its axles with the within-vehicle correlation; the train's the whole sum."""
    rng = np.random.default_rng(5)
    train = Train((shimmns("loaded", "a"), shimmns("part", "b")))
    y, ax, sp, _, q = _passage(basis, train, 20.0, 0.0, rng)
    sol = solve(y, ax, sp, basis, "best", SolverOptions(site_fit=False))
    n = q.size
    st = StaticSolution(q.copy(), np.full(n, 100.0), np.eye(n) * 100.0**2, np.zeros(0))
    learning = DynamicLearning(k0=0.01)
    d = learning.dynamic_std_n(q, 20.0)
    np.testing.assert_allclose(d, 0.01 * q)  # at the reference speed: k x load
    out = with_dynamics(sol, st, d, train.vehicle_index, rho=0.5)
    np.testing.assert_allclose(out.std_n**2, 100.0**2 + d**2)
    m = np.arange(4)
    want = 4 * 100.0**2 + d[m].sum() ** 2 * 0.5 + 0.5 * (d[m] ** 2).sum()
    assert group_std(out.cov_band, m) ** 2 == pytest.approx(want)
    assert out.train_std_n > group_std(out.cov_band, m)


def test_learning_from_reference_loads_finds_the_sites_dynamic_level():
    rng = np.random.default_rng(6)
    q = np.full(400, 100e3)
    learning = DynamicLearning(k0=0.05, n0=4.0)
    for v in (10.0, 20.0, 30.0):  # errors of 2 % x (v / 20)^1.5: k = 0.02
        est = q * (1.0 + 0.02 * (v / 20.0) ** 1.5 * rng.standard_normal(q.size))
        learning.learn(est, np.zeros(q.size), v, q, np.ones(q.size, dtype=bool))
    assert learning.k == pytest.approx(0.02, rel=0.1)
