"""Whose impact is it: a strike echoed by the neighbours is the striking wheel's, a
wheel's own strikes stay its own (wim_estimator.attribution)."""

import math

import numpy as np
import pytest

from wim_estimator.attribution import ShakeRule, WheelTrace, own_force
from wim_estimator.bench.flats import _simulate_rail, _track
from wim_estimator.errors import ConfigError
from wim_estimator.impacts import (
    DetectionLimits,
    WheelClass,
    WheelId,
    bridge_forces,
    detect_wheel,
    wheel_force,
)

RATE_HZ = 10_000.0
V_MPS = 20.0
R_M = 0.46
PERIOD_S = 2 * math.pi * R_M / V_MPS  # one revolution, 0.1445 s
Q_N = 100e3
T_S = np.arange(round(0.5 * RATE_HZ)) / RATE_HZ


def pulses(times_s, excess, width_s=1e-3):
    """Q (1 + excess at each time, Gaussian pulses of ``width_s``)."""
    e = sum(excess * np.exp(-0.5 * ((T_S - t) / width_s) ** 2) for t in times_s)
    return Q_N * (1.0 + e)


def trace(force, place_m):
    return WheelTrace(0, force, Q_N, place_m, V_MPS, R_M)


STRIKES_S = 0.08 + PERIOD_S * np.arange(3)  # 0.080, 0.2245, 0.369 s


def test_the_echo_of_a_strike_is_the_striking_wheels_even_where_it_was_not_read():
    flat = pulses(STRIKES_S, 2.0)
    flat[T_S > 0.3] = np.nan  # its third strike falls where no bridge reads it alone
    # the bogie neighbour 1.8 m behind: 3 % of each strike 0.5 ms later, and a bump of
    # its own from the rail (0.05 Q) at another moment
    echo = pulses(STRIKES_S + 5e-4, 0.06) + pulses([0.03], 0.05) - Q_N
    far = pulses(STRIKES_S + 5e-4, 0.06)  # the same echo on a wheel 7 m away
    own_flat, own_nb, own_far = own_force(
        [trace(flat, 0.0), trace(echo, 1.8), trace(far, 7.0)], RATE_HZ)
    np.testing.assert_array_equal(own_flat, flat)  # nothing near is stronger
    for t in STRIKES_S:  # every echo gone, the predicted third one too
        near = np.abs(T_S - t) < 1e-3
        assert np.isnan(own_nb[near]).all()
    assert np.nanmax(own_nb) == pytest.approx(1.05 * Q_N, rel=1e-3)  # its own bump stays
    mine = np.abs(T_S - 0.03) < 2e-3
    np.testing.assert_array_equal(own_nb[mine], echo[mine])
    np.testing.assert_array_equal(own_far, far)  # beyond reach: the other bogie


def test_two_flats_out_of_phase_keep_their_own_strikes():
    a = pulses(STRIKES_S, 2.0)
    b = pulses(STRIKES_S + PERIOD_S / 3, 0.8) + pulses(STRIKES_S + 5e-4, 0.06) - Q_N
    own_a, own_b = own_force([trace(a, 0.0), trace(b, 1.8)], RATE_HZ)
    at_a = np.min(np.abs(T_S[:, None] - STRIKES_S[None, :]), axis=1) < 2e-3
    np.testing.assert_array_equal(own_a[at_a], a[at_a])
    assert np.nanmax(own_b) == pytest.approx(1.8 * Q_N, rel=1e-3)
    limits = DetectionLimits(speeds_mps=(1.0,), excess=(0.3,), load_exponent=0.0,
                             repeat_excess=None)
    res = detect_wheel(b, V_MPS * T_S, Q_N, R_M, V_MPS, table=None,
                       wheel=WheelId(1, 0, "w", 1, "left"), limits=limits, own_n=own_b)
    assert res.wheel_class is WheelClass.FLAT and res.n_impacts == 3
    assert res.impact_spacing_m == pytest.approx(2 * math.pi * R_M, rel=1e-3)


def test_the_rule_only_takes_evidence_away():
    rng = np.random.default_rng(3)
    forces = [Q_N * (1 + 0.05 * rng.standard_normal(T_S.size)) for _ in range(4)]
    forces[2] = forces[2] + pulses(STRIKES_S, 1.5) - Q_N
    own = own_force([trace(f, 1.8 * i) for i, f in enumerate(forces)], RATE_HZ)
    for f, o in zip(forces, own, strict=True):
        kept = np.isfinite(o)
        np.testing.assert_array_equal(o[kept], f[kept])
    window_s = ShakeRule().window_s + ShakeRule().window_m / V_MPS
    away = np.min(np.abs(T_S[:, None] - STRIKES_S[None, :]), axis=1) > window_s + 3e-3
    at = np.min(np.abs(T_S[:, None] - STRIKES_S[None, :]), axis=1) < 1e-3
    np.testing.assert_array_equal(own[2][at], forces[2][at])  # the strikes stay its own
    for i in (0, 1, 3):
        assert np.isnan(own[i][at]).all()  # every neighbour's moment of the strikes goes
        # noise (5 % of Q) on round wheels takes little from each other: only where one's
        # noise is twice the other's and above 2 x floor
        assert np.isfinite(own[i][away]).mean() > 0.95
    with pytest.raises(ConfigError, match=r"shake_rule\.strength"):
        ShakeRule(strength=0.5)
    with pytest.raises(ConfigError, match="rate_hz"):
        own_force([trace(forces[0], 0.0)], math.nan)


def test_a_simulated_flat_shakes_its_bogie_neighbour_and_only_the_flat_is_flagged():
    """Model (e), smooth nominal rail, no noise: an 80 mm flat on axle 1 of an empty
    Shimmns at 10 m/s. The bridges read the bogie neighbour (axle 0) rising with each
    strike (the rail and the bogie carry the blow), the other bogie hardly; with a limit
    low enough to flag that echo, the raw reading flags the neighbour, its own evidence
    does not, and the flat wheel is flagged on its own."""
    v = 10.0
    item = {"case": 0, "length_mm": 80, "speed_mps": v, "axle": 1, "side": "left",
            "angle_rad": 1.0, "load": "empty"}
    site, train, resp = _simulate_rail(item, "left", _track(None, False), None)
    p = wheel_force(site, bridge_forces(site, resp.shear_strain, v), resp.wheel_x_m)
    q = resp.static_wheel_load_n
    excess = np.nanmax(p, axis=1) / q - 1
    assert excess[1] > 5.0  # the flat strikes
    assert excess[0] > 0.1  # its bogie neighbour feels it
    assert max(excess[2], excess[3]) < 0.02  # the other bogie, 7 m on, hardly
    rolled = resp.front_m - resp.front_m[0]
    radius = train.vehicles[0].wheel_radius_m
    offsets = train.axle_offsets_m
    own = own_force([WheelTrace(0, p[j], float(q[j]), float(offsets[j]), v, radius)
                     for j in range(4)], RATE_HZ)
    limits = DetectionLimits(speeds_mps=(1.0,), excess=(0.05,), load_exponent=0.0,
                             repeat_excess=None)

    def judge(j, own_n):
        return detect_wheel(p[j], rolled, float(q[j]), radius, v, table=None,
                            wheel=WheelId(j, 0, "w", j, "left"), limits=limits, own_n=own_n)

    assert judge(0, None).wheel_class is not WheelClass.ROUND  # the raw reading: flagged
    assert judge(0, own[0]).wheel_class is WheelClass.ROUND
    flat = judge(1, own[1])
    assert flat.wheel_class is WheelClass.FLAT and flat.n_impacts >= 1
    assert flat.dynamic_ratio == pytest.approx(excess[1] + 1)
    assert [judge(j, own[j]).wheel_class for j in (2, 3)] == [WheelClass.ROUND] * 2
