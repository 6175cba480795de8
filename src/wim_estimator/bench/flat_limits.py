"""The round-wheel limits (`DetectionLimits`) set on a training campaign of their own.

    wim-bench flats --train [--reps N] [--round-wagons N] [--save-rows F | --rows F]

The training campaign is `wim-bench flats`' design with the seeds drawn from
``TRAIN_SEED`` = 1,000,011 (the benchmark's are drawn from 11): other sites, rail profiles,
flat wheels and angles, noise. Only its round wheels set the limits; its flats only show
what the limits would detect. The statistic is each wheel's own peak excess
e = R_own - 1 over its static load (`wim_estimator.attribution`: without its neighbours'
strikes), and the limit is 1 + (a + b v)(load_ref / Q)^c:

1. **Load exponent c.** A round wheel's dynamic excess comes from the rail and its
   unsprung mass, the same on an empty and a loaded wagon, so relative to Q it is
   larger on a light wheel. c is the value in [0, 1] (step 0.01) that makes the 99th
   percentiles of z = e (Q / load_ref)^c of the empty and the loaded round wheels
   equal, in the least-squares sense of their logarithms over the speeds.
2. **The tail at each speed.** The upper tail of z (the largest of many rail-driven
   peaks over the zone: a Gumbel-type maximum) is taken as exponential above its 90th
   percentile u: P(z > u + y) = 0.1 exp(-y / s), s the mean excess over u. The level
   exceeded with probability ``target`` per wheel is z_t = u + s ln(0.1 / target);
   ``target`` = 1e-4, a tenth of the goal (0.1 % false alarms), for the error of the tail
   model and for sites that are not the training's.
3. **The line.** a + b v is the line through two of the speeds' z_t that lies on or
   above every z_t with the smallest sum over the speeds (the tightest cover).

The printout gives, per speed, the round wheels, their largest z, z_t, the limit, the
training false alarms and the detection of the training flats >= 30 mm at that limit.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

from wim_estimator.impacts import DetectionLimits

TRAIN_SEED = 1_000_011
TARGET_RATE = 1e-4
TAIL_QUANTILE = 0.90


def _z(rows: Sequence[dict], c: float, load_ref_n: float) -> np.ndarray:
    return np.array([(r["own_ratio"] - 1.0) * (r["static_load_n"] / load_ref_n) ** c
                     for r in rows])


def load_exponent(rounds: Sequence[dict], load_ref_n: float) -> float:
    """Step 1 of the module doc."""
    speeds = sorted({r["speed_mps"] for r in rounds})
    best, best_cost = 0.0, math.inf
    for c in np.round(np.arange(0.0, 1.0001, 0.01), 2):
        cost = 0.0
        for v in speeds:
            q99 = [np.percentile(_z([r for r in rounds if r["speed_mps"] == v
                                     and r["load"] == load], c, load_ref_n), 99)
                   for load in ("empty", "loaded")]
            cost += math.log(max(q99[0], 1e-9) / max(q99[1], 1e-9)) ** 2
        if cost < best_cost:
            best, best_cost = float(c), cost
    return best


def tail_level(z: np.ndarray, target: float = TARGET_RATE) -> tuple[float, float, float]:
    """(u, s, z_t) of step 2: the 90th percentile, the mean excess above it and the level
    exceeded with probability ``target``."""
    u = float(np.percentile(z, 100 * TAIL_QUANTILE))
    s = float(np.mean(z[z > u] - u))
    return u, s, u + s * math.log((1.0 - TAIL_QUANTILE) / target)


def cover_line(v: np.ndarray, z: np.ndarray) -> tuple[float, float]:
    """Step 3: (a, b) of the tightest line a + b v on or above every (v_i, z_i)."""
    best, best_sum = (float(z.max()), 0.0), float(z.max()) * v.size
    for i, j in itertools.combinations(range(v.size), 2):
        b = (z[j] - z[i]) / (v[j] - v[i])
        a = z[i] - b * v[i]
        line = a + b * v
        if np.all(line >= z - 1e-12) and line.sum() < best_sum:
            best, best_sum = (float(a), float(b)), float(line.sum())
    return best


def train(rows: Sequence[dict], target: float = TARGET_RATE,
          base: DetectionLimits | None = None) -> tuple[DetectionLimits, dict]:
    """The limits from a training campaign's rows (`wim_estimator.bench.flats.run_case`)
    and the figures behind them; ``base`` gives load_ref_n and the strike settings."""
    base = base or DetectionLimits()
    rounds = [r for r in rows if not r["flat"] and math.isfinite(r["own_ratio"])]
    big = [r for r in rows if r["flat"] and r["length_mm"] >= 30]
    c = load_exponent(rounds, base.load_ref_n)
    speeds = np.array(sorted({r["speed_mps"] for r in rounds}))
    per_speed = []
    for v in speeds:
        z = _z([r for r in rounds if r["speed_mps"] == v], c, base.load_ref_n)
        u, s, zt = tail_level(z, target)
        per_speed.append({"speed_mps": float(v), "round_wheels": int(z.size),
                          "z_max": float(z.max()), "z_p90": u, "tail_scale": s, "z_t": zt})
    a, b = cover_line(speeds, np.array([p["z_t"] for p in per_speed]))
    limits = DetectionLimits(excess_0=round(a, 4), excess_per_mps=round(b, 5),
                             load_ref_n=base.load_ref_n, load_exponent=c,
                             strike_fraction=base.strike_fraction, spacing_tol=base.spacing_tol)

    def flagged(r: dict) -> bool:
        return r["own_ratio"] >= limits.detect_ratio(r["speed_mps"], r["static_load_n"])

    for p in per_speed:
        v = p["speed_mps"]
        rv = [r for r in rounds if r["speed_mps"] == v]
        fv = [r for r in big if r["speed_mps"] == v]
        p["limit_excess_loaded"] = limits.detect_ratio(v, base.load_ref_n) - 1.0
        p["false_alarms"] = int(sum(flagged(r) for r in rv))
        p["flats_ge_30mm"] = len(fv)
        p["detected_ge_30mm"] = int(sum(flagged(r) for r in fv))
    false_alarms = sum(p["false_alarms"] for p in per_speed)
    return limits, {
        "target_rate": target, "load_exponent": c,
        "excess_0": limits.excess_0, "excess_per_mps": limits.excess_per_mps,
        "round_wheels": len(rounds), "false_alarms": false_alarms,
        "false_alarm_rate": false_alarms / max(1, len(rounds)),
        "flats_ge_30mm": len(big), "detected_ge_30mm": int(sum(flagged(r) for r in big)),
        "per_speed": per_speed,
    }


__all__ = ["TARGET_RATE", "TRAIN_SEED", "cover_line", "load_exponent", "tail_level", "train"]
