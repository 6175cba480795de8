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
    """Round wheels: peak z = 0.05 v / 10 + Exp(scale 0.01 v / 10), repeat z = 0.04 v / 10
    + Exp(0.008 v / 10) (independent), excess = z (Q_ref / Q)^c; flats: z = 3 (far) at
    10 m/s, at 40 m/s 0.6-1.2 x the round tail's level of each (some inside both)."""
    out = []
    for v in speeds:
        for flat, count in ((False, n), (True, 100)):
            for i in range(count):
                load = ("empty", "loaded")[i % 2]
                scale = (Q_REF / LOADS[load]) ** c_true
                if not flat:
                    z = 0.005 * v + rng.exponential(0.001 * v)
                    zr = 0.004 * v + rng.exponential(0.0008 * v)
                elif v < 20:
                    z = zr = 3.0
                else:
                    z = rng.uniform(0.6, 1.2) * (0.005 * v + 0.001 * v * 6)
                    zr = rng.uniform(0.6, 1.2) * (0.004 * v + 0.0008 * v * 6)
                out.append({"flat": flat, "length_mm": 40 if flat else 0, "speed_mps": v,
                            "load": load, "static_load_n": LOADS[load],
                            "own_ratio": 1 + z * scale, "repeat_ratio": 1 + zr * scale})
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
    # each statistic's limit at each speed is its exponential tail's level at half its p
    for p in by_v.values():
        for name in ("peak", "repeat"):
            q = p[name]
            assert q["limit_excess"] == pytest.approx(
                level(q["z_p90"], q["tail_scale"], p["p"] / 2), abs=1e-4)
    fresh = rows(np.random.default_rng(3), n=40_000)
    for v in (10.0, 40.0):
        rv = [r for r in fresh if not r["flat"] and r["speed_mps"] == v]
        over = [(r["own_ratio"] >= limits.detect_ratio(v, r["static_load_n"]),
                 r["repeat_ratio"] >= limits.repeat_limit(v, r["static_load_n"])) for r in rv]
        for k in (0, 1):  # each statistic spends half the speed's p, give or take
            assert np.mean([o[k] for o in over]) < 1.5 * by_v[v]["p"] + 3 / len(rv)
        assert np.mean([any(o) for o in over]) < 3 * by_v[v]["p"] + 3 / len(rv)


def test_limits_are_checked_and_interpolate_in_speed():
    lim = DetectionLimits(speeds_mps=(10.0, 20.0), excess=(0.2, 0.4),
                          repeat_excess=(0.1, 0.3), load_exponent=0.5, load_ref_n=100e3)
    assert lim.excess_at(5.0) == 0.2 and lim.excess_at(15.0) == pytest.approx(0.3)
    assert lim.excess_at(30.0) == pytest.approx(0.6)  # the last slope on above the table
    assert lim.repeat_limit(15.0, 25e3) == pytest.approx(1 + 0.2 * 2)  # (100/25)^0.5 = 2
    assert lim.detect_ratio(15.0, 25e3) == pytest.approx(1 + 0.3 * 2)
    assert DetectionLimits(speeds_mps=(10.0,), excess=(0.2,),
                           repeat_excess=None).repeat_limit(10.0, 1e5) == math.inf
    with pytest.raises(ConfigError, match=r"limits\.excess"):
        DetectionLimits(speeds_mps=(10.0, 20.0), excess=(0.2,), repeat_excess=None)
    with pytest.raises(ConfigError, match=r"limits\.speeds_mps"):
        DetectionLimits(speeds_mps=(20.0, 10.0), excess=(0.2, 0.3), repeat_excess=None)
    with pytest.raises(ConfigError, match=r"limits\.repeat_excess"):
        DetectionLimits(speeds_mps=(10.0, 20.0), excess=(0.2, 0.3), repeat_excess=(0.1, -1))
