"""Wheel flats: impacts grow with speed and flat length and repeat once per revolution."""

import math

import numpy as np
import pytest
from scipy.signal import find_peaks

from wim_model.simulate import DT_FLATS_S, Motion, Probes, simulate
from wim_model.track import build_track, track_preset
from wim_model.vehicles import Train, WheelFlat, shimmns

CELLS = Probes(sleeper_x_m=(0.0, 1.8, 3.6, 5.4))


@pytest.fixture(scope="module")
def track():
    return build_track(track_preset("paper"))


def _run(track, length_m, speed_mps, model="e", run_m=7.0):
    train = Train((shimmns("loaded", flats=(WheelFlat(length_m, 0.5), None, None, None)),))
    return simulate(track, train, Motion(speed_mps, 0.0, -2.0), model=model, probes=CELLS,
                    t_end_s=run_m / speed_mps)


def _impact_factor(r):
    return r.contact_force_n[0].max() / r.static_wheel_load_n[0]


def test_default_step_resolves_impacts(track):
    r = _run(track, 0.05, 20.0, run_m=1.0)
    assert r.t_s[1] == pytest.approx(DT_FLATS_S)


def test_impact_grows_with_speed(track):
    factors = [_impact_factor(_run(track, 0.05, v)) for v in (5.0, 10.0, 20.0)]
    print("impact factor P_max/Q at 5, 10, 20 m/s (50 mm flat):", np.round(factors, 3))
    assert factors[0] > 1.2
    assert np.all(np.diff(factors) > 0)


def test_impact_grows_with_flat_length(track):
    factors = [_impact_factor(_run(track, length, 15.0)) for length in (0.02, 0.04, 0.06)]
    print("impact factor P_max/Q for 20, 40, 60 mm flats at 15 m/s:", np.round(factors, 3))
    assert np.all(np.diff(factors) > 0)


def test_impacts_repeat_once_per_wheel_revolution(track):
    r = _run(track, 0.05, 15.0, run_m=9.0)
    p = r.contact_force_n[0]
    radius = 0.46
    peaks, _ = find_peaks(p, height=1.3 * r.static_wheel_load_n[0],
                          distance=int(0.5 / 15.0 / r.t_s[1]))
    assert peaks.size >= 3
    spacing = np.diff(r.wheel_x_m[0, peaks])
    print("impact spacing (m):", np.round(spacing, 4), "2 pi R =", round(2 * math.pi * radius, 4))
    np.testing.assert_allclose(spacing, 2 * math.pi * radius, rtol=5e-3)
    # the round wheels feel the impacts only through bogie and rail: far less
    q = r.static_wheel_load_n[:, None]
    dyn = np.abs(r.contact_force_n - q).max(axis=1)
    assert np.all(dyn[1:] < 0.1 * dyn[0])
    # the load cells see the impacts too
    smooth = simulate(track, Train((shimmns("loaded"),)), Motion(15.0, 0.0, -2.0), model="e",
                      probes=CELLS, t_end_s=9.0 / 15.0, dt_s=r.t_s[1])
    assert r.sleeper_force_n.max() > 1.2 * smooth.sleeper_force_n.max()


def test_travelling_force_ignores_flats(track):
    r = _run(track, 0.05, 15.0, model="a", run_m=3.0)
    assert np.all(r.contact_force_n == r.static_wheel_load_n[:, None])


def test_step_plan_is_fine_where_asked_and_coarse_elsewhere():
    from wim_model.dynamics import _step_plan

    fine = np.zeros(1001, dtype=bool)
    fine[[5, 437, 999]] = True
    plan = _step_plan(fine.size, 10, fine)
    assert plan[0] == 0 and plan[-1] == fine.size - 1 and np.all(np.diff(plan) > 0)
    spans = np.diff(plan)
    assert set(spans.tolist()) == {1, 10}
    # every fine index is reached by a step of 1, and only their coarse intervals are split
    assert np.all(np.isin(np.flatnonzero(fine), plan[1:][spans == 1]))
    assert (spans == 1).sum() == 30 and plan.size == 1 + 30 + (100 - 3)


def test_fine_step_only_at_strikes_matches_fine_step_everywhere(track):
    """The default (0.1 ms during each strike, 1 ms elsewhere) against 0.1 ms throughout."""
    probes = Probes(sleeper_x_m=(0.0, 1.8), shear_x_m=(0.3, 0.9, 1.5, 2.1), bending_x_m=(1.2,))
    train = Train((shimmns("loaded", flats=(WheelFlat(0.05, 0.5), None, None,
                                            WheelFlat(0.03, 2.0))),))
    motion = Motion(20.0, 0.0, -2.0)
    fast = simulate(track, train, motion, model="e", probes=probes, t_end_s=0.6)
    ref = simulate(track, train, motion, model="e", probes=probes, t_end_s=0.6,
                   dt_s=DT_FLATS_S)
    np.testing.assert_array_equal(fast.t_s, ref.t_s)
    for flat_wheel in (0, 3):
        peak = fast.contact_force_n[flat_wheel].max()
        peak_ref = ref.contact_force_n[flat_wheel].max()
        assert peak > 1.3 * ref.static_wheel_load_n[flat_wheel]
        assert peak == pytest.approx(peak_ref, rel=5e-3)
    for name in ("sleeper_force_n", "shear_strain", "bending_strain"):
        a, b = getattr(fast, name), getattr(ref, name)
        assert np.abs(a - b).max() < 0.01 * np.abs(b).max(), name
