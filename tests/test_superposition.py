"""Superposition of moving unit loads (seed eq. 5) and the quasi-static limit."""

import numpy as np
import pytest

from wim_model.dynamics import Scheme, integrate_moving_forces
from wim_model.simulate import Motion, Probes, moving_unit_load_response, simulate, superpose
from wim_model.track import build_track, track_preset
from wim_model.vehicles import paper8_train

PROBES = Probes(sleeper_x_m=(0.0, 1.8, 5.4), bending_x_m=(2.7,), shear_x_m=(3.0,))


@pytest.fixture(scope="module")
def track():
    return build_track(track_preset("paper"), perturb=(0.05, 0.10), seed=11)


def test_multi_axle_direct_integration_equals_sum_of_delayed_unit_responses(track):
    v, dt = 20.0, 1e-3
    unit = moving_unit_load_response(track, v, PROBES, dt)
    x0_unit = float(unit.wheel_x_m[0, 0])
    # axle positions chosen so that every delay is a whole number of steps
    steps_behind = np.array([0, 90, 350, 440, 602, 692, 952, 1042])
    x0 = x0_unit - v * dt * steps_behind
    forces = np.array([1.0e5, 1.1e5, 0.9e5, 1.05e5, 0.5e5, 0.6e5, 0.8e5, 0.85e5])
    n_steps = unit.t_s.size  # the first axle's unit response ends here (tail < 1e-6)
    t = dt * np.arange(n_steps)
    wheel_x = x0[None, :] + v * t[:, None]
    direct = integrate_moving_forces(track, Scheme(dt), wheel_x, forces,
                                     PROBES.operator(track), static_start=True)
    summed = superpose(unit, x0_unit, v, dt, n_steps, x0, forces)
    err = np.abs(direct - summed).max(axis=1) / np.abs(direct).max(axis=1)
    print("direct vs superposition (on-grid delays), relative to peak:", err)
    assert err.max() < 1e-10


@pytest.mark.parametrize("speed_mps", [20.0, 45.0])
def test_off_grid_delays_interpolate_the_unit_response(track, speed_mps):
    """simulate (superposition, any delays) against direct integration at a fine step
    (at 45 m/s the unit response runs at dt/3 so that it moves <= 2 cm per step)."""
    train = paper8_train()
    motion = Motion(speed_mps, 0.0, -13.3337)
    fast = simulate(track, train, motion, model="a", probes=PROBES, dt_s=1e-3)
    t = np.arange(0, fast.t_s[-1] + 1e-12, 2.5e-4)
    wheel_x = motion.front_m(t)[:, None] - train.axle_offsets_m[None, :]
    fine = integrate_moving_forces(track, Scheme(2.5e-4), wheel_x,
                                   train.static_wheel_loads_n("left"), PROBES.operator(track),
                                   static_start=False)[:, ::4]
    got = np.vstack([fast.sleeper_force_n, fast.bending_strain, fast.shear_strain])
    n = min(got.shape[1], fine.shape[1])
    err = np.abs(got[:, :n] - fine[:, :n]).max(axis=1) / np.abs(fine).max(axis=1)
    print("superposition (dt 1 ms, off-grid) vs direct (0.25 ms), % of peak "
          "(cells, bending, shear):", 100 * err)
    assert err[:3].max() < 5e-4  # smooth influence lines
    assert err[3] < 5e-3  # foot bending: a kink smoothed over one element
    # web shear jumps by the load when it crosses the gauge's element: sampled at 1 ms a
    # jump lands anywhere within a step, so one sample may differ by part of a jump
    assert err[4] < 2e-2


def test_unit_response_shapes_and_units(track):
    seen = []
    unit = moving_unit_load_response(track, 15.0, PROBES, 1e-3, progress=seen.append)
    assert seen and all(0 < f <= 1 for f in seen) and seen == sorted(seen)
    n = unit.t_s.size
    assert unit.sleeper_force_n.shape == (3, n)
    assert unit.bending_strain.shape == (1, n) and unit.shear_strain.shape == (1, n)
    assert unit.wheel_x_m.shape == (1, n)
    np.testing.assert_allclose(np.diff(unit.wheel_x_m[0]), 15.0e-3)
    assert unit.wheel_x_m[0, 0] < track.x_start_m <= unit.wheel_x_m[0, 1] + 1e-12
    assert unit.wheel_x_m[0, -1] > track.x_end_m
    # per newton: the nearest sleeper carries ~40 % of the load (Zimmermann)
    assert 0.3 < unit.sleeper_force_n.max() < 0.5
    assert unit.sleeper_force_n[:, 0].max() == 0.0


def test_very_slow_load_reproduces_static_support_forces():
    track = build_track(track_preset("paper"))
    v, dt = 0.25, 2e-3
    unit = moving_unit_load_response(track, v, PROBES, dt)
    x = unit.wheel_x_m[0]
    for x_load in (-0.3, 0.0, 1.5, 2.7, 4.05):
        k = int(np.argmin(np.abs(x - x_load)))
        static = track.static_solve([(float(x[k]), 1.0)])
        j = track.sleeper_index(PROBES.sleeper_x_m)
        np.testing.assert_allclose(unit.sleeper_force_n[:, k], static.support_force_n[j],
                                   atol=2e-3 * 0.41)


def test_a_varying_force_is_the_unit_response_times_the_force(track):
    """The estimator's model of a bouncing wheel, sum_i P_i(t) f(x_i(t)), against the
    track's own dynamics under the varying force (direct integration of the force
    history): the track answers a 2 Hz body bounce quasi-statically (within 2 % of the
    varying part), and departs from it more the faster the force varies (its inertia:
    5-8 % at 30 Hz, the forced response to a short wavelength at 30 m/s)."""
    v, dt = 20.0, 1e-3
    unit = moving_unit_load_response(track, v, PROBES, dt)
    x, t = unit.wheel_x_m[0][:, None], unit.t_s
    op = PROBES.operator(track)
    err = {}
    for f_hz in (2.0, 30.0):
        force = 1e5 * (1.0 + 0.1 * np.sin(2 * np.pi * f_hz * t))
        direct = integrate_moving_forces(track, Scheme(dt), x, force[:, None], op,
                                         static_start=False)
        cells = direct[:3]  # the probes' outputs: the load cells first
        varying = cells - 1e5 * unit.sleeper_force_n
        err[f_hz] = float(np.max(np.abs(cells - unit.sleeper_force_n * force)
                                 / np.abs(varying).max(axis=1, keepdims=True)))
    print("max |direct - P(t) f(x(t))| / max of the varying part, load cells:", err)
    assert err[2.0] < 0.02
    assert 2.0 * err[2.0] < err[30.0] < 0.15
    # a constant force history is model (a) itself, exactly
    const = integrate_moving_forces(track, Scheme(dt), x, np.full((t.size, 1), 1e5), op,
                                    static_start=False)
    np.testing.assert_allclose(const[:3], 1e5 * unit.sleeper_force_n, rtol=0, atol=1e-6)
