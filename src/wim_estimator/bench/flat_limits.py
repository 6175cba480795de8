"""The round-wheel limits (`DetectionLimits`) set on a training campaign of their own.

    wim-bench flats --train [--reps N] [--round-wagons N] [--save-rows F | --rows F]

The training campaign is `wim-bench flats`' design with the seeds drawn from
``TRAIN_SEED`` = 1,000,011 (the benchmark's are drawn from 11): other sites, rail profiles,
flat wheels and angles, noise. Its round wheels set the limits; its flats >= 30 mm decide
only where the false-alarm budget is spent. There are two statistics, each with its
own table: each wheel's own peak excess e = R_own - 1 over its static load
(`wim_estimator.attribution`: without its neighbours' strikes) and the repeat's excess
(`wim_estimator.impacts.repeat_ratio`: the weaker of two strikes a whole number of
revolutions apart), scaled to the reference load: z = e (Q / load_ref)^c; the limit at
speed v is 1 + excess(v) (load_ref / Q)^c, and a wheel over either limit is not round.

1. **Load exponent c.** A round wheel's dynamic excess comes from the rail and its
   unsprung mass, the same on an empty and a loaded wagon, so relative to Q it is
   larger on a light wheel. c is the value in [0, 1] (step 0.01) that makes the 99th
   percentiles of z of the empty and the loaded round wheels equal (least squares of
   their logarithms) at the two highest speeds, where the round wheels' tail reaches
   the flats (below, the limit is far under every flat whatever c).
2. **The tail at each speed.** The upper tail of z (the largest of many rail-driven
   peaks over the zone: a Gumbel-type maximum) is taken as exponential above its 90th
   percentile u: P(z > u + y) = 0.1 exp(-y / s), s the mean excess over u, so the level
   exceeded with probability p is z(p) = u + s ln(0.1 / p); for each statistic apart.
3. **The budget.** The expected false-alarm rate over the speeds is ``BUDGET`` = 5e-4,
   half the goal (0.1 %), for the error of the tail model and for sites that are not the
   training's. Each speed gets p = ``P_MIN`` = 1e-4, half of it to each statistic; the
   speeds where those levels would miss a training flat >= 30 mm (under both) share
   the rest of the budget equally.
4. **The tables.** excess(v) = z(p_v / 2) of each statistic, made non-decreasing in v
   (a round wheel's excess grows with speed).

The printout gives, per speed, the round wheels, their largest z, u, s, p, the limit,
the training false alarms and the detection of the training flats >= 30 mm.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from wim_estimator.impacts import DetectionLimits

TRAIN_SEED = 1_000_011
BUDGET = 5e-4
P_MIN = 1e-4
TAIL_QUANTILE = 0.90


STATISTICS = ("own_ratio", "repeat_ratio")  # the own peak, the repeat (`detect_wheel`)


def _z(rows: Sequence[dict], c: float, load_ref_n: float, key: str = "own_ratio"
       ) -> np.ndarray:
    return np.array([(r[key] - 1.0) * (r["static_load_n"] / load_ref_n) ** c for r in rows])


def load_exponent(rounds: Sequence[dict], load_ref_n: float) -> float:
    """Step 1 of the module doc."""
    speeds = sorted({r["speed_mps"] for r in rounds})[-2:]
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


def tail(z: np.ndarray) -> tuple[float, float]:
    """(u, s) of step 2: the 90th percentile and the mean excess above it."""
    u = float(np.percentile(z, 100 * TAIL_QUANTILE))
    return u, float(np.mean(z[z > u] - u))


def level(u: float, s: float, p: float) -> float:
    """z exceeded with probability ``p`` by the exponential tail (u, s)."""
    return u + s * math.log((1.0 - TAIL_QUANTILE) / p)


def train(rows: Sequence[dict], base: DetectionLimits | None = None
          ) -> tuple[DetectionLimits, dict]:
    """The limits from a training campaign's rows (`wim_estimator.bench.flats.run_case`)
    and the figures behind them; ``base`` gives load_ref_n and the strike settings."""
    base = base or DetectionLimits()
    rounds = [r for r in rows if not r["flat"] and math.isfinite(r["own_ratio"])]
    big = [r for r in rows if r["flat"] and r["length_mm"] >= 30
           and math.isfinite(r["own_ratio"])]
    c = load_exponent(rounds, base.load_ref_n)
    speeds = sorted({r["speed_mps"] for r in rounds})
    z_round = {(k, v): _z([r for r in rounds if r["speed_mps"] == v], c, base.load_ref_n, k)
               for k in STATISTICS for v in speeds}
    z_flat = {(k, v): _z([r for r in big if r["speed_mps"] == v], c, base.load_ref_n, k)
              for k in STATISTICS for v in speeds}
    tails = {kv: tail(z) for kv, z in z_round.items()}

    def caught(v: float, p: float) -> np.ndarray:  # each statistic spends p / 2
        return np.any([z_flat[k, v] >= level(*tails[k, v], p / 2) for k in STATISTICS],
                      axis=0)

    short = [v for v in speeds if not np.all(caught(v, P_MIN))]
    p = {v: P_MIN for v in speeds}
    for v in short:
        p[v] = (len(speeds) * BUDGET - P_MIN * (len(speeds) - len(short))) / len(short)
    tables = {k: tuple(round(float(e), 4) for e in np.maximum.accumulate(
        [level(*tails[k, v], p[v] / 2) for v in speeds])) for k in STATISTICS}
    limits = DetectionLimits(speeds_mps=tuple(float(v) for v in speeds),
                             excess=tables["own_ratio"], repeat_excess=tables["repeat_ratio"],
                             load_ref_n=base.load_ref_n, load_exponent=c,
                             strike_fraction=base.strike_fraction, spacing_tol=base.spacing_tol)
    per_speed = []
    for i, v in enumerate(speeds):
        over = [z_round[k, v] >= tables[k][i] for k in STATISTICS]
        found = np.any([z_flat[k, v] >= tables[k][i] for k in STATISTICS], axis=0)
        stat = {}
        for k, name in zip(STATISTICS, ("peak", "repeat"), strict=True):
            u, s = tails[k, v]
            stat[name] = {"z_max": float(z_round[k, v].max()), "z_p90": u, "tail_scale": s,
                          "limit_excess": tables[k][i],
                          "false_alarms": int(np.sum(z_round[k, v] >= tables[k][i])),
                          "flat_z_min": (float(z_flat[k, v].min()) if z_flat[k, v].size
                                         else math.nan)}
        per_speed.append({
            "speed_mps": float(v), "round_wheels": int(z_round["own_ratio", v].size),
            "p": p[v], **stat, "false_alarms": int(np.sum(np.any(over, axis=0))),
            "flats_ge_30mm": int(found.size), "detected_ge_30mm": int(found.sum())})
    false_alarms = sum(q["false_alarms"] for q in per_speed)
    return limits, {
        "budget": BUDGET, "p_min": P_MIN, "load_exponent": c,
        "round_wheels": len(rounds), "false_alarms": false_alarms,
        "false_alarm_rate": false_alarms / max(1, len(rounds)),
        "flats_ge_30mm": len(big),
        "detected_ge_30mm": sum(q["detected_ge_30mm"] for q in per_speed),
        "per_speed": per_speed,
    }


__all__ = ["BUDGET", "P_MIN", "STATISTICS", "TRAIN_SEED", "level", "load_exponent", "tail",
           "train"]
