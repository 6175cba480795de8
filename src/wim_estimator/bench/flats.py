"""`wim-bench flats`: wheel-flat detection, localisation and sizing from rail shear bridges.

Each case is one Shimmns wagon (empty or loaded) over one site, both rails simulated
(model e), at one speed: the paper track with 6 elements per bay, every rail element and
sleeper perturbed by 5-10 %, a random vertical rail profile of FRA class 5 or 6 (its own
seed per rail). One wheel has a flat of 10-80 mm at a random angle, or (round-only cases)
none. The impact zone: a shear bridge in each of 20 consecutive cribs from x = -1.8 m
(12 m, 4.1 wheel circumferences: a flat strikes four times), gauges 5 cm from the
sleepers, sampled at 10 kHz with Gaussian noise of ``--noise-ue`` microstrain rms per
gauge. The weighing's results are imitated: static wheel loads with a 3 % (1 sigma) error
and axle positions with a 5 mm error (the estimator's own figures are in
``wim-bench accuracy``).

Figures: detection (class not round) per flat length x speed; of every flat >= 30 mm at
each speed, and its minimum over speeds (``detection_rate_ge_30mm_min``; the worst single
length x speed cell apart); false alarms (per speed too) among every round wheel (the
three round wheels of each flat wagon's rail, the other rail's four, and the round-only
wagons); localisation
(among detected flats, the flagged wheel is the flat one: same axle and side, and no
other wheel of that wagon flagged); the flat length error (% of the true length) of
detected flats; ROC (detection of flats >= 30 mm against false alarms, one threshold
for every speed and load) of the statistics of `wim_estimator.impacts`: the detector's
own (the larger of the own peak's and the repeat's excess over its speed- and
load-dependent limit), the bare peak
ratio, cepstrum and wavelet; and the ROC of the seed's 20 Hz load cells alone, per rail
(`load_cell_statistic`).

    wim-bench flats [--json] [--reps N] [--round-wagons N] [--workers N] [--scheduler ADDRESS]
                    [--lengths-mm L ...] [--no-load-cells] [--plot DIR] [--calibrate]

Confidence: besides the point rates, the one-sided 95 % Clopper-Pearson bounds
(``detection_rate_ge_30mm_lower95_min``: the lowest over speeds of the lower bound of the
detection of flats >= 30 mm; ``false_alarm_rate_upper95``). With no miss, the lower bound
reaches 99 % from 299 flats per speed; with no false alarm, the upper bound reaches 0.1 %
from 2995 round wheels. ``--lengths-mm 30 40 50 60 80 --no-load-cells`` spends the
campaign on what those bounds need (the seed load cells' comparison is a second,
model (a) simulation per rail).

``--calibrate`` recomputes the shipped length table (`ImpactTable`, nominal track,
smooth rail, no noise, three flat angles per cell) instead of the benchmark.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from wim_estimator.attribution import WheelTrace, own_force
from wim_estimator.bench.campaign import CampaignStats, run
from wim_estimator.bench.flat_limits import TRAIN_SEED, train
from wim_estimator.impacts import (
    DetectionLimits,
    ImpactSite,
    ImpactTable,
    WheelClass,
    WheelId,
    bridge_forces,
    cepstrum_statistic,
    default_table,
    detect_wheel,
    repeat_ratio,
    table_path,
    wavelet_statistic,
    wheel_force,
)
from wim_model.irregularity import Profile
from wim_model.simulate import Response
from wim_model.track import TrackModel
from wim_model.vehicles import Train
from wim_msgs_py.cli_io import json_text

LENGTHS_MM = (10, 20, 30, 40, 50, 60, 80)
SPEEDS_MPS = (5.0, 10.0, 20.0, 30.0, 40.0)
PSDS = ("fra-class-5", "fra-class-6")
RATE_HZ = 10_000.0
ZONE_FIRST_SLEEPER_M = -1.8
N_CRIBS = 20
INSET_M = 0.05
LOAD_SIGMA = 0.03  # weighing error of a static wheel load (1 sigma)
POSITION_SIGMA_M = 0.005
CELLS_X_M = tuple(0.6 * i for i in range(10))  # the seed's 10 instrumented sleepers
GOALS = {
    "detection_rate_ge_30mm_min": (">=", 0.99),
    "false_alarm_rate": ("<=", 0.001),
    "round_wheels": (">=", 2000),
    "localisation_rate": (">=", 0.995),
    "length_error_pct_median": ("<=", 15.0),
    "length_error_pct_p95": ("<=", 35.0),
}
FLAGGED = (WheelClass.FLAT, WheelClass.OUT_OF_ROUND)  # a detection (not_read is none)
TABLE_LENGTHS_MM = (5, 10, 20, 30, 40, 50, 60, 80, 100)
TABLE_SPEEDS_MPS = SPEEDS_MPS
TABLE_ANGLES = 3
TEST_SEED = 11  # the benchmark's; the training campaign's is flat_limits.TRAIN_SEED


def _track(seed: int | None, perturb: bool) -> TrackModel:
    from wim_model.track import build_track, track_preset

    params = replace(track_preset("paper"), elements_per_bay=6)
    return build_track(params, perturb=(0.05, 0.10) if perturb else None, seed=seed)


def impact_site(track: TrackModel) -> ImpactSite:
    """The benchmark's bridges on ``track`` (its rail's section and damping)."""
    rail = track.params.rail
    return ImpactSite.cribs(
        ZONE_FIRST_SLEEPER_M, N_CRIBS, track.params.sleeper_spacing_m, INSET_M,
        shear_n_per_strain=rail.I_m4 * rail.web_thickness_m * rail.G_pa / rail.first_moment_m3,
        rail_damping_s=rail.beta_s, sample_rate_hz=RATE_HZ)


def _simulate_rail(item: dict, side: str, track: TrackModel, profile: Profile | None
                   ) -> tuple[ImpactSite, Train, Response]:
    """One rail's passage."""
    from wim_model.simulate import Motion, Probes, simulate
    from wim_model.vehicles import WheelFlat, shimmns

    flats = [None] * 4
    if item["length_mm"] > 0 and item["side"] == side:
        flats[item["axle"]] = WheelFlat(item["length_mm"] / 1000.0, item["angle_rad"], side)
    veh = shimmns(item["load"], vehicle_id=f"w{item['case']:04d}", flats=tuple(flats))
    train = Train((veh,))
    site = impact_site(track)
    x_lo, x_hi = site.zone_m
    offsets = train.axle_offsets_m
    x_front0 = x_lo - 1.0 + float(offsets[0])
    v = item["speed_mps"]
    t_end = (x_hi + 0.5 - (x_front0 - float(offsets[-1]))) / v
    motion = Motion(v, 0.0, x_front0)
    resp = simulate(track, train, motion, model="e",
                    probes=Probes(sleeper_x_m=CELLS_X_M, shear_x_m=site.gauge_x_m),
                    dt_s=1.0 / RATE_HZ, step_s=1e-3, t_end_s=t_end, profile=profile,
                    side=side)
    return site, train, resp


def load_cell_statistic(track: TrackModel, train: Train, resp: Response,
                        rng: np.random.Generator) -> float:
    """What the seed's load cells alone see: the largest 20 Hz (zeta 0.7) reading of the
    10 instrumented sleepers, sampled at 1 kHz with uniform noise +-5 % of 100 kN, over
    the largest reading the static wheel loads alone would give (model a, same G(s))."""
    from wim_model.sensor import apply_bandwidth
    from wim_model.simulate import Motion, Probes, simulate
    from wim_msgs_py.records import SensorDynamics

    g = SensorDynamics(bandwidth_hz=20.0, zeta=0.7)
    k = round(1e-3 * RATE_HZ)
    measured = apply_bandwidth(resp.sleeper_force_n, 1.0 / RATE_HZ, g)[:, ::k]
    measured = measured + rng.uniform(-5e3, 5e3, measured.shape)
    v = float(np.gradient(resp.front_m).mean() * RATE_HZ)
    static = simulate(track, train, Motion(v, 0.0, float(resp.front_m[0])), model="a",
                      probes=Probes(sleeper_x_m=CELLS_X_M), dt_s=1e-3,
                      t_end_s=float(resp.t_s[-1]))
    expected = apply_bandwidth(static.sleeper_force_n, 1e-3, g)
    return float(measured.max() / expected.max())


def run_case(item: dict) -> list[dict]:
    """Every wheel of one case: truth, the detector's result and the three statistics.

    Both rails run on one time grid (the same motion), so the attribution rule
    (`own_force`) sees all eight wheels at once, as the estimator does."""
    from wim_model.irregularity import random_profile

    rng = np.random.default_rng(item["seed"])
    seeds = rng.integers(0, 2**31, size=4)
    limits = item.get("limits", DetectionLimits())
    read = []
    for r, side in enumerate(("left", "right")):
        track = _track(int(seeds[r]), item["perturb"])
        profile = (None if item["psd"] is None else
                   random_profile(track.x_start_m, track.x_end_m, seed=int(seeds[2 + r]),
                                  psd=item["psd"]))
        site, train, resp = _simulate_rail(item, side, track, profile)
        strain = resp.shear_strain + rng.normal(0.0, item["noise_ue"] * 1e-6,
                                                resp.shear_strain.shape)
        forces = bridge_forces(site, strain, item["speed_mps"])
        x_meas = resp.wheel_x_m + rng.normal(0.0, POSITION_SIGMA_M if item["perturb"] else 0,
                                             (resp.wheel_x_m.shape[0], 1))
        p = wheel_force(site, forces, x_meas)
        lc_stat = (load_cell_statistic(track, train, resp, rng) if item.get("load_cells", True)
                   else math.nan)
        q = [float(q_true) * (1.0 + (LOAD_SIGMA * rng.standard_normal() if item["perturb"]
                                     else 0)) for q_true in resp.static_wheel_load_n]
        read.append((side, site, train, resp, p, q, lc_stat))
    veh = read[0][2].vehicles[0]
    offsets = read[0][2].axle_offsets_m
    own = own_force([WheelTrace(0, p[j], q[j], float(offsets[j]), item["speed_mps"],
                                veh.wheel_radius_m)
                     for _, _, _, _, p, q, _ in read for j in range(p.shape[0])], RATE_HZ)
    rows = []
    for r, (side, site, _, resp, p, q, lc_stat) in enumerate(read):
        noise_n = item["noise_ue"] * 1e-6 * site.shear_n_per_strain * math.sqrt(2)
        rolled = resp.front_m - resp.front_m[0]
        for j in range(p.shape[0]):
            own_j = own[r * p.shape[0] + j]
            res = detect_wheel(p[j], rolled, q[j], veh.wheel_radius_m, item["speed_mps"],
                               table=item.get("table"), limits=limits,
                               wheel=WheelId(j, 0, veh.vehicle_id, j, side), noise_n=noise_n,
                               own_n=own_j)
            own_ratio = float(np.nanmax(own_j) / q[j]) if np.isfinite(own_j).any() else math.nan
            repeat = repeat_ratio(own_j / q[j], rolled, 2 * math.pi * veh.wheel_radius_m,
                                  limits.spacing_tol)
            is_flat = item["length_mm"] > 0 and item["side"] == side and item["axle"] == j
            rows.append({
                "case": item["case"], "side": side, "axle": j, "flat": is_flat,
                "length_mm": item["length_mm"] if is_flat else 0, "speed_mps": item["speed_mps"],
                "load": item["load"], "psd": item["psd"], "static_load_n": q[j],
                "ratio": res.dynamic_ratio, "own_ratio": own_ratio, "repeat_ratio": repeat,
                "class": str(res.wheel_class),
                "n_impacts": res.n_impacts, "spacing_m": res.impact_spacing_m,
                "est_length_mm": res.flat_length_m * 1000.0,
                "est_sigma_mm": res.flat_length_std_m * 1000.0, "coverage": res.coverage,
                "cepstrum": cepstrum_statistic(p[j], q[j], RATE_HZ, item["speed_mps"],
                                               veh.wheel_radius_m),
                "wavelet": wavelet_statistic(p[j], q[j], RATE_HZ),
                "ratio_over_limit": max(
                    (own_ratio - 1.0) / (limits.detect_ratio(item["speed_mps"], q[j]) - 1.0),
                    (repeat - 1.0) / (limits.repeat_limit(item["speed_mps"], q[j]) - 1.0)),
                "load_cell": lc_stat,
            })
    return rows


def cases(reps: int, round_wagons: int, noise_ue: float, seed: int = TEST_SEED,
          lengths_mm: Sequence[int] = LENGTHS_MM, load_cells: bool = True) -> list[dict]:
    """The benchmark's items: reps per length x speed, then the round-only wagons."""
    rng = np.random.default_rng(seed)
    items = []
    grid = [(length, v) for length in lengths_mm for v in SPEEDS_MPS]
    plan = [(length, v) for _ in range(reps) for length, v in grid]
    plan += [(0, float(SPEEDS_MPS[i % len(SPEEDS_MPS)])) for i in range(round_wagons)]
    for i, (length, v) in enumerate(plan):
        items.append({
            "case": i, "seed": int(rng.integers(0, 2**31)), "length_mm": length,
            "speed_mps": v, "axle": int(rng.integers(0, 4)),
            "side": ("left", "right")[int(rng.integers(0, 2))],
            "angle_rad": float(rng.uniform(0, 2 * math.pi)),
            "load": ("empty", "loaded")[i % 2], "psd": PSDS[(i // 2) % 2],
            "noise_ue": noise_ue, "perturb": True, "load_cells": load_cells,
        })
    return items


def _roc(stat_flat: np.ndarray, stat_round: np.ndarray) -> dict:
    """ROC over every threshold: false-alarm and detection rates, AUC, and the
    detection at the largest threshold with false alarms <= 0.1 %."""
    thr = np.unique(np.concatenate([stat_flat, stat_round]))[::-1]
    fpr = np.array([(stat_round >= t).mean() for t in thr])
    tpr = np.array([(stat_flat >= t).mean() for t in thr])
    fpr = np.concatenate([[0.0], fpr])
    tpr = np.concatenate([[0.0], tpr])
    auc = float(np.trapezoid(tpr, fpr))
    ok = fpr <= 1e-3
    return {"auc": auc, "tpr_at_fpr_0.1pct": float(tpr[ok].max()), "fpr": fpr, "tpr": tpr}


def summarise(rows: list[dict]) -> dict:
    """The benchmark's figures from every wheel's row."""
    flats = [r for r in rows if r["flat"]]
    rounds = [r for r in rows if not r["flat"]]
    detected = {(r["case"]) for r in flats if r["class"] in FLAGGED}
    grid = {}
    lengths = sorted({r["length_mm"] for r in flats})
    for length in lengths:
        for v in SPEEDS_MPS:
            cell = [r for r in flats if r["length_mm"] == length and r["speed_mps"] == v]
            if cell:
                grid[f"{length}mm@{v:g}mps"] = float(np.mean([r["class"] in FLAGGED
                                                              for r in cell]))
    worst_cell = [min(grid[f"{length}mm@{v:g}mps"] for length in lengths if length >= 30)
                  for v in SPEEDS_MPS]
    ge30, ge30_lower, ge30_counts = [], [], []
    for v in SPEEDS_MPS:  # every flat >= 30 mm at the speed together (the goal's rate)
        cell = [r["class"] in FLAGGED for r in flats
                if r["length_mm"] >= 30 and r["speed_mps"] == v]
        ge30.append(sum(cell) / max(1, len(cell)))
        ge30_lower.append(clopper_pearson(sum(cell), len(cell))[0])
        ge30_counts.append([int(sum(cell)), len(cell)])
    speeds = [f"{v:g}" for v in SPEEDS_MPS]
    round_by_speed = {k: [int(sum(r["class"] in FLAGGED for r in rounds if r["speed_mps"] == v)),
                          sum(r["speed_mps"] == v for r in rounds)]
                      for k, v in zip(speeds, SPEEDS_MPS, strict=True)}
    false_alarms = sum(r["class"] in FLAGGED for r in rounds)
    flat_of = {r["case"]: r for r in flats}
    alarmed = [r for r in rounds if r["class"] in FLAGGED]
    neighbour = [r for r in alarmed if r["case"] in flat_of
                 and r["side"] == flat_of[r["case"]]["side"]
                 and r["axle"] // 2 == flat_of[r["case"]]["axle"] // 2]
    missed = [{k: r.get(k) for k in ("case", "length_mm", "speed_mps", "load", "psd", "ratio",
                                     "own_ratio", "repeat_ratio", "ratio_over_limit",
                                     "coverage")}
              for r in flats if r["length_mm"] >= 30 and r["class"] not in FLAGGED]
    flagged_by_case: dict[int, list[dict]] = {}
    for r in rows:
        if r["class"] in FLAGGED:
            flagged_by_case.setdefault(r["case"], []).append(r)
    located = sum(len(flagged_by_case[c]) == 1 for c in detected)
    errs = np.array([abs(r["est_length_mm"] - r["length_mm"]) / r["length_mm"] * 100
                     for r in flats if r["class"] == "flat" and math.isfinite(r["est_length_mm"])])
    z = np.array([(r["est_length_mm"] - r["length_mm"]) / r["est_sigma_mm"]
                  for r in flats if r["class"] == "flat" and r["est_sigma_mm"] > 0])
    big = [r for r in flats if r["length_mm"] >= 30]
    roc = {name: _roc(np.array([r[name] for r in big]), np.array([r[name] for r in rounds]))
           for name in ("ratio_over_limit", "ratio", "cepstrum", "wavelet")}
    rails: dict[tuple[int, str], list[dict]] = {}
    for r in rows:
        rails.setdefault((r["case"], r["side"]), []).append(r)
    lc_flat = np.array([rs[0]["load_cell"] for rs in rails.values()
                        if any(r["flat"] and r["length_mm"] >= 30 for r in rs)])
    lc_round = np.array([rs[0]["load_cell"] for rs in rails.values()
                         if not any(r["flat"] for r in rs)])
    lc_roc = _roc(lc_flat, lc_round) if np.isfinite(lc_flat).all() and lc_flat.size else None
    round_ratio = np.array([r["ratio"] for r in rounds if math.isfinite(r["ratio"])])
    return {
        "detection_rate_ge_30mm_min": float(min(ge30)),
        "detection_rate_ge_30mm_by_speed": dict(zip(speeds, ge30, strict=True)),
        "detected_ge_30mm_by_speed": dict(zip(speeds, ge30_counts, strict=True)),
        "detection_rate_worst_cell_ge_30mm_by_speed": dict(zip(speeds, worst_cell,
                                                               strict=True)),
        "false_alarms_by_speed": round_by_speed,
        "false_alarm_rate": false_alarms / max(1, len(rounds)),
        "detection_rate_ge_30mm_lower95_min": float(min(ge30_lower)),
        "flats_ge_30mm_per_speed": min(sum(r["length_mm"] >= 30 and r["speed_mps"] == v
                                           for r in flats) for v in SPEEDS_MPS),
        "false_alarm_rate_upper95": clopper_pearson(int(false_alarms), len(rounds))[1],
        "false_alarms": int(false_alarms),
        "false_alarms_on_flat_wagons": sum(r["case"] in flat_of for r in alarmed),
        "false_alarms_bogie_neighbour": len(neighbour),
        "false_alarms_round_wagons": sum(r["case"] not in flat_of for r in alarmed),
        "missed_ge_30mm": missed,
        "round_wheels": len(rounds),
        "flat_wheels": len(flats),
        "localisation_rate": located / max(1, len(detected)),
        "length_error_pct_median": float(np.median(errs)) if errs.size else math.nan,
        "length_error_pct_p95": float(np.percentile(errs, 95)) if errs.size else math.nan,
        "length_sigma_coverage_1sigma": float(np.mean(np.abs(z) <= 1)) if z.size else math.nan,
        "round_ratio_max": float(round_ratio.max()),
        "round_ratio_p999": float(np.percentile(round_ratio, 99.9)),
        "detect_ratio_loaded_5_40mps": [DetectionLimits().detect_ratio(v, 110e3)
                                        for v in (5.0, 40.0)],
        "grid": grid,
        "roc": {k: {"auc": v["auc"], "tpr_at_fpr_0.1pct": v["tpr_at_fpr_0.1pct"]}
                for k, v in roc.items()},
        "load_cells_20hz": None if lc_roc is None else {
            "rails_with_flat_ge_30mm": int(lc_flat.size), "round_rails": int(lc_round.size),
            "auc": lc_roc["auc"], "tpr_at_fpr_0.1pct": lc_roc["tpr_at_fpr_0.1pct"],
            "statistic_round_max": float(lc_round.max()),
            "statistic_flat_median": float(np.median(lc_flat))},
        "_roc_curves": {**roc, **({} if lc_roc is None else {"load_cell": lc_roc})},
    }


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """One-sided exact binomial bounds of a rate seen k times in n: (the lower bound,
    the upper bound), each at ``confidence`` on its own side."""
    from scipy.stats import beta

    if n == 0:
        return 0.0, 1.0
    a = 1.0 - confidence
    lower = 0.0 if k == 0 else float(beta.ppf(a, k, n - k + 1))
    upper = 1.0 if k == n else float(beta.ppf(1.0 - a, k + 1, n - k))
    return lower, upper


def calibrate(workers: int, scheduler: str | None = None) -> ImpactTable:
    """The length table on the nominal site (smooth rail, no noise, exact loads)."""
    items = []
    for qi, load in enumerate(("empty", "loaded")):
        for v in TABLE_SPEEDS_MPS:
            for length in TABLE_LENGTHS_MM:
                for a in range(TABLE_ANGLES):
                    items.append({"case": len(items), "seed": 0, "length_mm": length,
                                  "speed_mps": v, "axle": 1, "side": "left",
                                  "angle_rad": 2 * math.pi * a / TABLE_ANGLES, "load": load,
                                  "psd": None, "noise_ue": 0.0, "perturb": False,
                                  "qi": qi})
    out, _ = run(_calibration_case, items, workers=workers, scheduler=scheduler)
    shape = (2, len(TABLE_SPEEDS_MPS), len(TABLE_LENGTHS_MM), TABLE_ANGLES)
    ratios = np.array(out).reshape(shape)
    loads = [float(_static_load(load)) for load in ("empty", "loaded")]
    return ImpactTable(np.array(TABLE_LENGTHS_MM) / 1000.0, np.array(TABLE_SPEEDS_MPS),
                       np.array(loads), np.median(ratios, axis=3), ratios.std(axis=3))


def _static_load(load: str) -> float:
    from wim_model.vehicles import shimmns

    return float(shimmns(load).wheel_loads_n("left")[1])


def _calibration_case(item: dict) -> float:
    """The flat wheel's measured peak ratio in one calibration run (only the left rail)."""
    track = _track(None, False)
    site, _, resp = _simulate_rail(item, "left", track, None)
    p = wheel_force(site, bridge_forces(site, resp.shear_strain, item["speed_mps"]),
                    resp.wheel_x_m)
    return float(np.nanmax(p[item["axle"]]) / resp.static_wheel_load_n[item["axle"]])


def plot(summary: dict, out_dir: Path) -> list[Path]:
    """ROC curves and the detection map (PNG) into ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    for name, label in (("ratio_over_limit", "bridges: detector (own peak, repeat) / limits"),
                        ("ratio", "bridges: peak ratio P/Q"), ("cepstrum", "bridges: cepstrum"),
                        ("wavelet", "bridges: wavelet"),
                        ("load_cell", "20 Hz load cells (per rail)")):
        c = summary["_roc_curves"].get(name)
        if c is None:
            continue
        ax.plot(np.maximum(c["fpr"], 1e-4), c["tpr"], label=f"{label} (AUC {c['auc']:.3f})")
    ax.set_xscale("log")
    ax.set_xlim(1e-4, 1)
    ax.axvline(1e-3, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("false-alarm rate (round wheels)")
    ax.set_ylabel("detection rate (flats >= 30 mm)")
    ax.set_title("Wheel-flat ROC, 5-40 m/s, FRA class 5/6")
    ax.legend(loc="lower right")
    roc_png = out_dir / "flats-roc.png"
    fig.tight_layout()
    fig.savefig(roc_png, dpi=110)
    plt.close(fig)
    lengths = sorted({int(k.split("mm@")[0]) for k in summary["grid"]})
    m = np.array([[summary["grid"][f"{length}mm@{v:g}mps"] for v in SPEEDS_MPS]
                  for length in lengths])
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    im = ax.imshow(m * 100, origin="lower", cmap="RdYlGn", vmin=0, vmax=100, aspect="auto")
    for i in range(m.shape[0]):
        for j in range(m.shape[1]):
            ax.text(j, i, f"{m[i, j] * 100:.0f}", ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(SPEEDS_MPS)), [f"{v:g}" for v in SPEEDS_MPS])
    ax.set_yticks(range(len(lengths)), [str(length) for length in lengths])
    ax.set_xlabel("speed (m/s)")
    ax.set_ylabel("flat length (mm)")
    ax.set_title("Detection rate (%) per flat length x speed")
    fig.colorbar(im, ax=ax)
    map_png = out_dir / "flats-map.png"
    fig.tight_layout()
    fig.savefig(map_png, dpi=110)
    plt.close(fig)
    return [roc_png, map_png]


def _training_text(report: dict) -> str:
    lines = [f"wim-bench flats --train: seed {report['campaign_seed']}, {report['cases']} "
             f"wagons, {report['round_wheels']} round wheels, {report['flats_ge_30mm']} flats "
             f">= 30 mm; load exponent {report['load_exponent']:g}",
             f"limits: {report['limits']}",
             f"{'v m/s':>6} {'round':>6} {'p':>8} | peak: {'z max':>7} {'u p90':>7} "
             f"{'s':>7} {'limit':>7} {'flat min':>8} | repeat: {'z max':>7} {'u p90':>7} "
             f"{'s':>7} {'limit':>7} {'flat min':>8} | {'FA':>4} {'det >=30':>9}"]
    for p in report["per_speed"]:
        cols = [f"{p['speed_mps']:6g} {p['round_wheels']:6d} {p['p']:8.2g}"]
        for name in ("peak", "repeat"):
            q = p[name]
            cols.append(f"{q['z_max']:7.4f} {q['z_p90']:7.4f} {q['tail_scale']:7.4f} "
                        f"{q['limit_excess']:7.4f} {q['flat_z_min']:8.4f}")
        cols.append(f"{p['false_alarms']:4d} {p['detected_ge_30mm']:4d}/{p['flats_ge_30mm']:<4d}")
        lines.append(" | ".join(cols))
    lines.append(f"training false alarms {report['false_alarms']} of {report['round_wheels']}, "
                 f"detection >= 30 mm {report['detected_ge_30mm']} of {report['flats_ge_30mm']}; "
                 f"campaign {report['campaign_s']:.0f} s wall, {report['campaign_cpu_s']:.0f} "
                 f"CPU-s")
    return "\n".join(lines)


def _meets(value: float, goal: tuple[str, float]) -> bool:
    return value >= goal[1] if goal[0] == ">=" else value <= goal[1]


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="wim-bench flats", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--reps", type=int, default=8, help="flat wagons per length x speed")
    p.add_argument("--round-wagons", type=int, default=20, help="wagons with round wheels")
    p.add_argument("--noise-ue", type=float, default=1.0, help="gauge noise, microstrain rms")
    p.add_argument("--workers", type=int, default=2, help="campaign processes")
    p.add_argument("--scheduler", default=None,
                   help="address of an existing Dask scheduler (tcp://host:port)")
    p.add_argument("--lengths-mm", type=int, nargs="+", default=list(LENGTHS_MM),
                   help="flat lengths of the campaign (mm)")
    p.add_argument("--no-load-cells", action="store_true",
                   help="skip the seed load cells' comparison (a model (a) run per rail)")
    p.add_argument("--plot", type=Path, default=None, help="write the ROC and map PNGs here")
    p.add_argument("--calibrate", action="store_true", help="recompute the length table")
    p.add_argument("--train", action="store_true",
                   help="set the round-wheel limits on a training campaign (its own seeds: "
                        "wim_estimator.bench.flat_limits) instead of the benchmark")
    p.add_argument("--seed", type=int, default=None,
                   help=f"the campaign's seed (default {TEST_SEED}; with --train {TRAIN_SEED})")
    p.add_argument("--save-rows", type=Path, default=None, help="write every wheel's row (JSON)")
    p.add_argument("--rows", type=Path, default=None,
                   help="read the rows of an earlier campaign (--save-rows) instead of running")
    args = p.parse_args(argv)
    if args.calibrate:
        table = calibrate(args.workers, args.scheduler)
        table.to_json(table_path())
        print(f"wrote {table_path()}")
        return 0
    seed: int | None = (args.seed if args.seed is not None
                        else TRAIN_SEED if args.train else TEST_SEED)
    if args.rows is not None:
        seed = args.seed  # the rows do not say; --seed can
        rows = json.loads(args.rows.read_text())
        stats = CampaignStats(math.nan, math.nan, len({r["case"] for r in rows}))
    else:
        table = default_table()
        items = [dict(it, table=table) for it in cases(
            args.reps, args.round_wagons, args.noise_ue, seed=seed,
            lengths_mm=args.lengths_mm, load_cells=not (args.no_load_cells or args.train))]
        out, stats = run(run_case, items, workers=args.workers, scheduler=args.scheduler)
        rows = [r for case_rows in out for r in case_rows]
    if args.save_rows is not None:
        args.save_rows.write_text(json.dumps(rows))
    if args.train:
        limits, report = train(rows)
        report.update(campaign_s=stats.wall_s, campaign_cpu_s=stats.cpu_s, cases=stats.cases,
                      campaign_seed=seed, limits=dataclasses.asdict(limits))
        print(json_text(report) if args.json else _training_text(report))
        return 0
    summary = summarise(rows)
    summary["campaign_s"] = stats.wall_s
    summary["campaign_cpu_s"] = stats.cpu_s
    summary["cases"] = stats.cases
    summary["seed"] = seed
    summary["engine"] = (f"Dask campaign ({args.scheduler})" if args.scheduler
                         else f"Dask campaign ({args.workers} workers)" if args.workers > 1
                         else "in-process")
    if args.plot is not None:
        summary["plots"] = [str(x) for x in plot(summary, args.plot)]
    curves = summary.pop("_roc_curves")
    del curves
    met = {k: _meets(summary[k], g) for k, g in GOALS.items()}
    if args.json:
        print(json_text({**summary, "goals": {k: f"{op}{g:g}" for k, (op, g) in GOALS.items()},
                          "met": met}))
    else:
        print(f"wim-bench flats: shear bridges in {N_CRIBS} cribs ({N_CRIBS * 0.6:g} m), "
              "10 kHz, model (e)")
        for k, (op, g) in GOALS.items():
            print(f"{k:32s} {summary[k]:10.4g} {op}{g:g}  {'yes' if met[k] else 'NO'}")
        print("roc:", json.dumps(summary["roc"]))
        print("grid (detection rate):", json.dumps(summary["grid"]))
        print(f"one-sided 95 %: detection >= 30 mm >= "
              f"{summary['detection_rate_ge_30mm_lower95_min']:.4f} (worst speed, "
              f"{summary['flats_ge_30mm_per_speed']} flats each), false alarms <= "
              f"{summary['false_alarm_rate_upper95']:.5f}")
        print(f"campaign {summary['campaign_s']:.0f} s wall, {summary['campaign_cpu_s']:.0f} "
              f"CPU-s, {summary['cases']} cases")
    return 0


if __name__ == "__main__":
    sys.exit(main())
