"""The round-wheel limits' training (wim_estimator.bench.flat_limits) on synthetic rows
whose law is known: exponential tails, a planted load exponent, one speed where flats
meet the round wheels."""

import math

import numpy as np
import pytest

from wim_estimator.bench.flat_limits import BUDGET, P_MIN, level, tail, train
from wim_estimator.errors import ConfigError
from wim_estimator.impacts import DetectionLimits

Q_REF = 110e3
LOADS = {"empty": 27.6e3, "loaded": 110e3}


def rows(rng, c_true=0.6, n=4000, speeds=(10.0, 40.0)):
    """Round wheels: z = 0.05 v / 10 + Exp(scale 0.01 v / 10), excess = z (Q_ref / Q)^c;
    flats: z = 3 (far) at 10 m/s, 0.6-1.2 at 40 m/s (some inside the round tail)."""
    out = []
    for v in speeds:
        for i in range(n):
            load = ("empty", "loaded")[i % 2]
            z = 0.005 * v + rng.exponential(0.001 * v)
            out.append({"flat": False, "length_mm": 0, "speed_mps": v, "load": load,
                        "static_load_n": LOADS[load],
                        "own_ratio": 1 + z * (Q_REF / LOADS[load]) ** c_true})
        for i in range(100):
            load = ("empty", "loaded")[i % 2]
            z = 3.0 if v < 20 else rng.uniform(0.6, 1.2) * (0.005 * v + 0.001 * v * 6)
            out.append({"flat": True, "length_mm": 40, "speed_mps": v, "load": load,
                        "static_load_n": LOADS[load],
                        "own_ratio": 1 + z * (Q_REF / LOADS[load]) ** c_true})
    return out


def test_the_exponential_tail_gives_the_level_a_fresh_sample_exceeds_at_p():
    rng = np.random.default_rng(1)
    u, s = tail(2.0 + rng.exponential(0.5, 20_000))
    assert s == pytest.approx(0.5, rel=0.05)  # memoryless: the mean excess is the scale
    z = level(u, s, 1e-3)
    assert z == pytest.approx(2.0 + 0.5 * math.log(1e3), rel=0.02)  # the exact quantile
    fresh = 2.0 + rng.exponential(0.5, 1_000_000)
    assert np.mean(fresh > z) == pytest.approx(1e-3, rel=0.25)


def test_training_recovers_the_load_law_and_spends_the_budget_where_flats_are_close():
    limits, report = train(rows(np.random.default_rng(2)))
    assert limits.load_exponent == pytest.approx(0.6, abs=0.05)
    by_v = {p["speed_mps"]: p for p in report["per_speed"]}
    assert by_v[10.0]["p"] == P_MIN  # the flats are far: the strict level
    assert by_v[40.0]["p"] == pytest.approx(2 * BUDGET - P_MIN)  # the rest of the budget
    # the limit at each speed is the exponential tail's level at its p
    for p in by_v.values():
        assert p["limit_excess"] == pytest.approx(level(p["z_p90"], p["tail_scale"], p["p"]),
                                                  abs=1e-4)
    fresh = rows(np.random.default_rng(3), n=40_000)
    for v in (10.0, 40.0):
        rv = [r for r in fresh if not r["flat"] and r["speed_mps"] == v]
        rate = np.mean([r["own_ratio"] >= limits.detect_ratio(v, r["static_load_n"])
                        for r in rv])
        assert rate < 3 * by_v[v]["p"] + 3 / len(rv)  # what the tail promised, give or take


def test_limits_are_checked_and_interpolate_in_speed():
    lim = DetectionLimits(speeds_mps=(10.0, 20.0), excess=(0.2, 0.4), load_exponent=0.0)
    assert lim.excess_at(5.0) == 0.2 and lim.excess_at(15.0) == pytest.approx(0.3)
    assert lim.excess_at(30.0) == pytest.approx(0.6)  # the last slope on above the table
    with pytest.raises(ConfigError, match=r"limits\.excess"):
        DetectionLimits(speeds_mps=(10.0, 20.0), excess=(0.2,))
    with pytest.raises(ConfigError, match=r"limits\.speeds_mps"):
        DetectionLimits(speeds_mps=(20.0, 10.0), excess=(0.2, 0.3))
