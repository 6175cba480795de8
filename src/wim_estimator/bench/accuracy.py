"""`wim-bench accuracy`: the seed's Table 3 and Figure 18, for the paper, best and calibrated modes.

    wim-bench accuracy [--runs N] [--map-runs K] [--json] [--out DIR] [--no-map] [--no-speed]
                       [--no-robustness] [--no-traffic] [--workers N] [--scheduler ADDRESS]

The sites run as a Dask campaign (`wim_estimator.bench.campaign`): a local
cluster of ``--workers`` processes, or an existing cluster at ``--scheduler``.

Conditions (Table 3, as docs/estimator.md defines the benchmark): train paper-8
at 20 m/s, 10 load cells on the left rail, 20 Hz second-order G(s) (zeta 0.7),
1 kHz, 100 kN range, noise uniform in +-5 % of range, bias 0.2 % of range with
random sign per channel, every beam and support element of the "true" track perturbed by 1 +- u,
u ~ U[5 %, 10 %], random sign; a different site (perturbation seed) and noise
for every run. The estimator uses the NOMINAL track (its basis) and the axle
positions fitted by `fit_kinematics` to simulated axle-counter detections
(heads at -10 m and 15.4 m, 0.1 ms jitter).

Vehicle model: (a), travelling forces, by exact superposition: the track is
linear and time-invariant, so the response to the train is the sum of the
response to ONE unit force crossing the perturbed track, delayed per axle and
scaled by its static wheel load (seed eqs. 3-6); G(s) is applied to that unit
response on the simulation step, then sampled. The seed found (e) close to the
sum of delayed (a) forces; the dynamic vehicle (e) is exercised by
``wim-sim run`` / ``wim-estimate``, not here (each run would take ~100 x longer).

Calibrated mode: per site, 5 reference passages of a DIFFERENT train (two
loaded Shimmns and one empty, 12 axles) at 10, 15, 20, 25, 30 m/s with their own
noise seeds, then `best` with the corrected basis. Learned mode: the same 5
passages as traffic (loads unknown): `best` learns the sleeper stiffnesses from
them (`SiteLearning`, as the estimator node does), then weighs the train.

Floor: `best` on sites that ARE the nominal track (no perturbation), same
noise, bias, bandwidth and counter: what the noise alone leaves. The
uncalibrated goals are judged against it (it is the least-squares bound for
this noise; only an estimator exploiting the uniform noise's hard bounds could
go below it, and real load cells do not have them).

Errors are relative to the static axle load, in percent (axle = 2 x the left
wheel: balanced loads). The ideal twin: nominal track, infinite bandwidth, no
noise, bias or counter jitter. Figure 18: the largest axle error over
``--map-runs`` sites per cell, speeds 5-40 m/s x bandwidths 20-100 Hz.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import tracemalloc
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from wim_estimator.alarms import AlarmLimits, evaluate
from wim_estimator.basis import (
    DEFAULT_SPEEDS_MPS,
    Basis,
    BasisConfig,
    RigidAxles,
    get_basis,
    unit_response,
)
from wim_estimator.bench.campaign import Campaign
from wim_estimator.calibration import ReferencePassage, calibrated_basis, fit_calibration
from wim_estimator.kinematics import fit_kinematics
from wim_estimator.learnt_site import learn_from
from wim_estimator.sensitivity import SiteLearning, SiteSensitivity, get_sensitivity
from wim_estimator.solver import Solution, SolverOptions, group_std, solve
from wim_model.sensor import apply_bandwidth
from wim_model.simulate import Motion
from wim_model.track import build_track, track_preset
from wim_model.vehicles import Train, paper8_train, shimmns
from wim_msgs_py import progress
from wim_msgs_py.cli_io import HelpFormatter, json_text
from wim_msgs_py.records import AxleDetection, SensorDynamics
from wim_msgs_py.vocabulary import AlarmKind, Severity
from wim_sim.detectors import axle_counter
from wim_sim.sensors import LoadCellSpec, disturb

CHANNEL_X_M = tuple(0.6 * k for k in range(10))
HEADS_X_M = {"entry": -10.0, "exit": 15.4}
RATE_HZ = 1000.0
MAP_SPEEDS_MPS = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0)
MAP_BANDWIDTHS_HZ = (20.0, 40.0, 60.0, 80.0, 100.0)
CAL_SPEEDS_MPS = (10.0, 15.0, 20.0, 25.0, 30.0)
INFLUENCE_M, PRE_ROLL_S, MARGIN_S = 4.0, 0.5, 0.25  # PassageBuffer's defaults
MODES = ("paper", "best", "calibrated", "learned")
KNOWN_SITE = SolverOptions(site_fit=False, conservation_scale=False)


@dataclass(frozen=True)
class Conditions:
    """One benchmark condition (defaults: seed Table 3)."""

    speed_mps: float = 20.0
    bandwidth_hz: float | None = 20.0
    zeta: float = 0.7
    noise_pct: float = 5.0
    noise: str = "uniform"
    bias_pct: float = 0.2
    perturb: tuple[float, float] | None = (0.05, 0.10)
    jitter_s: float = 1e-4

    @property
    def dynamics(self) -> SensorDynamics:
        return SensorDynamics(self.bandwidth_hz, self.zeta)


IDEAL = Conditions(bandwidth_hz=None, noise_pct=0.0, bias_pct=0.0, perturb=None, jitter_s=0.0)


@dataclass(frozen=True)
class TrainDef:
    """What the benchmark needs of a train: axle offsets, wheel loads, vehicle of each axle."""

    offsets_m: np.ndarray
    wheel_n: np.ndarray
    axle_n: np.ndarray
    vehicle: np.ndarray

    @classmethod
    def of(cls, train: Train) -> TrainDef:
        return cls(train.axle_offsets_m, train.static_wheel_loads_n("left"),
                   train.static_axle_loads_n, train.vehicle_index)


def paper8() -> TrainDef:
    return TrainDef.of(paper8_train())


def calibration_train() -> TrainDef:
    return TrainDef.of(Train((shimmns("loaded", "ref-1"), shimmns("loaded", "ref-2"),
                              shimmns("empty", "ref-3"))))


def basis_config(bandwidth_hz: float | None, zeta: float = 0.7,
                 speeds_mps: tuple[float, ...] = DEFAULT_SPEEDS_MPS) -> BasisConfig:
    return BasisConfig(track_preset("paper"), CHANNEL_X_M, RATE_HZ,
                       SensorDynamics(bandwidth_hz, zeta),
                       speeds_mps=speeds_mps)


# --- simulation: model (a) by superposition of one unit-load response ----------------------


def sim_step_s(speed_mps: float) -> float:
    """Simulation step dividing the sample period, <= 2.5 mm of travel."""
    return 1.0 / RATE_HZ / max(1, math.ceil(speed_mps / RATE_HZ / 0.0025))


@lru_cache(maxsize=16)
def site_response(site_seed: int, perturb: tuple[float, float] | None, speed_mps: float
                  ) -> tuple[float, float, np.ndarray]:
    """(x0, dt, R (n_ch, n_t)): unit-force load-cell response of one (true) site, the
    force being at x0 + v k dt at step k."""
    track = build_track(track_preset("paper"), perturb=perturb,
                        seed=site_seed if perturb else None)
    dt = sim_step_s(speed_mps)
    x_load, resp = unit_response(track, speed_mps, np.asarray(CHANNEL_X_M), dt)
    return float(x_load[0]), dt, resp


@dataclass(frozen=True, eq=False)
class SimPassage:
    samples: np.ndarray
    t_s: np.ndarray
    detections: tuple[AxleDetection, ...]


def simulate_passage(train: TrainDef, cond: Conditions, site_seed: int,
                     rng: np.random.Generator) -> SimPassage:
    """Recorded samples and counter detections of ``train`` over site ``site_seed``."""
    v = cond.speed_mps
    x_start, dt, resp = site_response(site_seed, cond.perturb, v)
    resp = apply_bandwidth(resp, dt, cond.dynamics)
    # the window `PassageBuffer` cuts: from PRE_ROLL_S before the first axle is INFLUENCE_M
    # ahead of the first channel to MARGIN_S after the last is INFLUENCE_M past the last one
    x_front0 = CHANNEL_X_M[0] - INFLUENCE_M - PRE_ROLL_S * v + train.offsets_m[0]
    x_end = CHANNEL_X_M[-1] + INFLUENCE_M + MARGIN_S * v
    n_s = int((x_end - x_front0 + train.offsets_m[-1]) / v * RATE_HZ)
    t = np.arange(n_s) / RATE_HZ
    true = np.zeros((len(CHANNEL_X_M), n_s))
    t_resp = np.arange(resp.shape[1]) * dt
    for d, a in zip(train.offsets_m, train.wheel_n, strict=True):
        lag = (x_start - (x_front0 - d)) / v  # when this axle is where the unit force starts
        tau = t - lag
        for j in range(true.shape[0]):
            true[j] += a * np.interp(tau, t_resp, resp[j], left=0.0, right=0.0)
    spec = LoadCellSpec(dynamics=cond.dynamics, noise_pct=cond.noise_pct, noise=cond.noise,
                        bias_pct=cond.bias_pct, sample_rate_hz=RATE_HZ, range_n=100e3)
    samples = disturb(true, spec, rng)
    motion = Motion(v, 0.0, x_front0)
    dets = axle_counter(train.offsets_m, motion, HEADS_X_M, jitter_s=cond.jitter_s, rng=rng)
    return SimPassage(samples, t, tuple(dets))


def axle_positions(sim: SimPassage, train: TrainDef) -> tuple[RigidAxles, np.ndarray]:
    """(axle positions, speeds (n_axles,)) from the counter (RFID offsets known)."""
    kin = fit_kinematics(sim.detections, HEADS_X_M, axle_offsets_m=train.offsets_m, t0_ns=0,
                         section_x_m=0.5 * (CHANNEL_X_M[0] + CHANNEL_X_M[-1]))
    return RigidAxles(kin.x_ref_m(sim.t_s), kin.offsets_m), kin.axle_speeds_mps(kin.section_x_m)


# --- one run: a site, every mode ---------------------------------------------------------


def _errors(est_wheel_n: np.ndarray, train: TrainDef, sol: Solution | None = None
            ) -> dict[str, object]:
    """|errors| (%) of axles, wagons and train; with ``sol``, each error over its reported
    standard error (``z_axle``, ``z_train``)."""
    axle = 2.0 * est_wheel_n
    e_axle = (axle / train.axle_n - 1.0) * 100.0
    n_veh = int(train.vehicle.max()) + 1
    wagon = [(axle[train.vehicle == k].sum() / train.axle_n[train.vehicle == k].sum() - 1) * 100
             for k in range(n_veh)]
    out = {"axle": np.abs(e_axle).tolist(), "wagon": np.abs(wagon).tolist(),
           "train": abs((axle.sum() / train.axle_n.sum() - 1) * 100)}
    if sol is not None:
        out["z_axle"] = np.abs((est_wheel_n - train.wheel_n) / sol.std_n).tolist()
        out["z_train"] = abs(float(est_wheel_n.sum() - train.wheel_n.sum()) / sol.train_std_n)
    return out


def reference_runs(site_seed: int, cond: Conditions
                   ) -> list[tuple[SimPassage, RigidAxles, np.ndarray]]:
    """The calibration train over the site at `CAL_SPEEDS_MPS`, each with its own noise:
    (passage, axle positions, speeds)."""
    ref_train = calibration_train()
    out = []
    for k, v in enumerate(CAL_SPEEDS_MPS):
        rng = np.random.default_rng([site_seed, 2, k])
        sim = simulate_passage(ref_train, replace(cond, speed_mps=v), site_seed, rng)
        out.append((sim, *axle_positions(sim, ref_train)))
    return out


def calibrate(site_seed: int, cond: Conditions, basis: Basis, config: BasisConfig) -> Basis:
    """The site's calibrated basis from those passages, their loads known."""
    loads = calibration_train().wheel_n
    refs = [ReferencePassage(sim.samples, ax, sp, loads)
            for sim, ax, sp in reference_runs(site_seed, cond)]
    return calibrated_basis(basis, fit_calibration(refs, basis, config), config)


def learn_site(site_seed: int, cond: Conditions, basis: Basis, sens: SiteSensitivity
               ) -> SiteLearning:
    """What `best` learns of the site's stiffnesses from the same passages as traffic,
    their loads unknown (`SiteLearning`, as the estimator node does)."""
    learning = SiteLearning()
    for sim, ax, sp in reference_runs(site_seed, cond):
        sol = solve(sim.samples, ax, sp, basis, "best", sensitivity=sens,
                    site_prior=learning.prior("left"))
        learn_from(learning, "left", sol)
    return learning


def run_site(args: tuple[int, Conditions, tuple[str, ...]]) -> dict[str, dict[str, object]]:
    """Errors of every mode on one site (seed) and condition."""
    site_seed, cond, modes = args
    config = basis_config(cond.bandwidth_hz, cond.zeta)
    basis = get_basis(config)
    sens = get_sensitivity(config)
    train = paper8()
    sim = simulate_passage(train, cond, site_seed, np.random.default_rng([site_seed, 1]))
    ax, sp = axle_positions(sim, train)
    out = {}
    for mode in modes:
        if mode == "calibrated":
            b = calibrate(site_seed, cond, basis, config)
            sol = solve(sim.samples, ax, sp, b, "best")
        elif mode == "learned":
            prior = learn_site(site_seed, cond, basis, sens).prior("left")
            sol = solve(sim.samples, ax, sp, basis, "best", sensitivity=sens, site_prior=prior)
        elif mode == "floor":  # the site is known to be the nominal track: nothing to fit
            sol = solve(sim.samples, ax, sp, basis, "best", KNOWN_SITE)
        else:
            sol = solve(sim.samples, ax, sp, basis, mode, sensitivity=sens)
        out[mode] = _errors(sol.loads_n, train, sol)
    return out


def run_false_overload(site_seed: int) -> tuple[int, int, float, float]:
    """The seed's benchmark train on one site, ``best``, through the alarms with the
    default limits (``uncertainty_k`` 4): (axles, axles with an ``axle_overload`` ERROR
    -- every axle is under the limit, so each is false --, the smallest error (% of its
    static load) that would have raised one, the largest |error| (%))."""
    cond = Conditions()
    config = basis_config(cond.bandwidth_hz, cond.zeta)
    basis, sens = get_basis(config), get_sensitivity(config)
    train = paper8()
    sim = simulate_passage(train, cond, site_seed, np.random.default_rng([site_seed, 1]))
    ax, sp = axle_positions(sim, train)
    sol = solve(sim.samples, ax, sp, basis, "best", sensitivity=sens)
    lim = AlarmLimits()
    assert np.all(train.axle_n < lim.axle_load_n)  # conforming: any ERROR is false
    load, std = 2.0 * sol.loads_n, 2.0 * sol.std_n  # one rail: the axle is twice the wheel
    report = SimpleNamespace(passage_id="", bogies=(), vehicles=(), flags=(), axles=[
        SimpleNamespace(index=i, load_n=float(v), std_n=float(e), left_n=None, right_n=None)
        for i, (v, e) in enumerate(zip(load, std, strict=True))])
    errors = sum(1 for a in evaluate(report, lim)
                 if a.kind == AlarmKind.AXLE_OVERLOAD and a.severity == Severity.ERROR)
    need = (lim.axle_load_n + lim.uncertainty_k * std) / train.axle_n - 1.0
    return load.size, errors, float(100 * need.min()), float(
        100 * np.abs(load / train.axle_n - 1).max())


def false_overload(runs: int, camp: Campaign) -> dict[str, object]:
    """False axle-overload ERRORs over ``runs`` sites (`run_false_overload`), with the
    one-sided 95 % upper bound of their rate (Clopper-Pearson: 0 of n gives
    1 - 0.05^(1/n), about 3/n)."""
    from scipy.stats import beta

    res = camp.map(run_false_overload, list(range(1, runs + 1)))
    n = sum(r[0] for r in res)
    k = sum(r[1] for r in res)
    return {"runs": runs, "axles": n, "false_errors": k, "rate_pct": 100.0 * k / n,
            "rate_upper95_pct": float(100.0 * beta.ppf(0.95, k + 1, n - k)),
            "axles_needed_for_0.1pct": math.ceil(math.log(0.05) / math.log(1 - 0.001)),
            "error_needed_pct_min": min(r[2] for r in res),
            "axle_error_pct_max": max(r[3] for r in res),
            "uncertainty_k": AlarmLimits().uncertainty_k}


ROBUSTNESS = ("baseline", "dead_channel", "speed_error_2pct", "bandwidth_error_10pct")


def run_robustness(args: tuple[int, str, tuple[float, ...]]) -> float:
    """Largest axle error (%) of `best` on one site under one robustness case.

    ``dead_channel``: channel 4 records noise only. ``speed_error_2pct``: the
    counter's speed is 2 % high, positions anchored at the entry head (so the
    axles are placed ~0.25 m wrong in the section). ``bandwidth_error_10pct``:
    the basis assumes 22 Hz for the 20 Hz cells.
    """
    site_seed, case, speeds = args
    cond = Conditions()
    bw = 22.0 if case == "bandwidth_error_10pct" else 20.0
    config = basis_config(bw, speeds_mps=speeds)
    basis, sens = get_basis(config), get_sensitivity(config)
    train = paper8()
    rng = np.random.default_rng([site_seed, 1])
    sim = simulate_passage(train, cond, site_seed, rng)
    ax, sp = axle_positions(sim, train)
    samples = sim.samples
    if case == "dead_channel":
        samples = samples.copy()
        samples[4] = rng.uniform(-5e3, 5e3, samples.shape[1])
    if case == "speed_error_2pct":  # right at the entry head, 2 % fast from there on
        ax = ax.adjusted(0.0, 1.02, HEADS_X_M["entry"])
        sp = 1.02 * sp
    sol = solve(samples, ax, sp, basis, "best", sensitivity=sens)
    return float(max(_errors(sol.loads_n, train)["axle"]))


def robustness(runs: int, camp: Campaign, speeds: tuple[float, ...] = DEFAULT_SPEEDS_MPS
               ) -> dict[str, dict[str, float]]:
    """Per case: mean and max over sites of the per-train max axle error (%)."""
    get_basis(basis_config(22.0, speeds_mps=speeds))  # computed once, cached for workers
    get_sensitivity(basis_config(22.0, speeds_mps=speeds))
    items = [(seed, case, speeds) for case in ROBUSTNESS for seed in range(1, runs + 1)]
    errs = camp.map(run_robustness, items)
    out = {}
    for case in ROBUSTNESS:
        e = np.array([x for (_, c, _), x in zip(items, errs, strict=True) if c == case])
        out[case] = {"runs": runs, "train_max_axle_error_pct_mean": float(e.mean()),
                     "train_max_axle_error_pct_max": float(e.max())}
    return out


TRAFFIC_TRAINS, TRAFFIC_WARM = 20, 5


def run_traffic(site_seed: int) -> list[tuple[float, ...]]:
    """A day at one site: ``TRAFFIC_TRAINS`` trains of 1-3 Shimmns, each loaded or empty,
    at 12-25 m/s, weighed by `best` alone and by `best` learning the site from train to
    train. Per train: (train mass error % single, learned, their reported std %, the
    largest axle error % single, learned)."""
    config = basis_config(20.0)
    basis, sens = get_basis(config), get_sensitivity(config)
    rng = np.random.default_rng([site_seed, 7])
    learning = SiteLearning()
    out = []
    for k in range(TRAFFIC_TRAINS):
        train = TrainDef.of(Train(tuple(
            shimmns(str(rng.choice(["loaded", "empty"])), f"v{i}")
            for i in range(int(rng.integers(1, 4))))))
        cond = replace(Conditions(), speed_mps=float(rng.uniform(12.0, 25.0)))
        sim = simulate_passage(train, cond, site_seed, np.random.default_rng([site_seed, 9, k]))
        ax, sp = axle_positions(sim, train)
        single = solve(sim.samples, ax, sp, basis, "best", sensitivity=sens)
        learned = solve(sim.samples, ax, sp, basis, "best", sensitivity=sens,
                        site_prior=learning.prior("left"))
        learn_from(learning, "left", learned)
        total = float(train.wheel_n.sum())
        out.append(tuple(float(x) for x in (
            (single.loads_n.sum() / total - 1) * 100, (learned.loads_n.sum() / total - 1) * 100,
            single.train_std_n / total * 100, learned.train_std_n / total * 100,
            np.abs(single.loads_n / train.wheel_n - 1).max() * 100,
            np.abs(learned.loads_n / train.wheel_n - 1).max() * 100)))
    return out


def traffic_learning(sites: int, camp: Campaign) -> dict[str, object]:
    """Single-passage `best` against learning over a day of traffic, from the
    (``TRAFFIC_WARM`` + 1)-th train of each site on."""
    get_sensitivity(basis_config(20.0))
    per_site = camp.map(run_traffic, list(range(101, 101 + sites)))
    r = np.array([row for rows in per_site for row in rows[TRAFFIC_WARM:]])
    out: dict[str, object] = {"sites": sites, "trains_per_site": TRAFFIC_TRAINS,
                              "trains_skipped": TRAFFIC_WARM}
    for j, name in enumerate(("single", "learned")):
        out[name] = {
            "train_mass_error_pct_rms": float(np.sqrt(np.mean(r[:, j] ** 2))),
            "train_mass_error_over_std_rms": float(np.sqrt(np.mean((r[:, j] / r[:, 2 + j]) ** 2))),
            "train_max_axle_error_pct_mean": float(r[:, 4 + j].mean()),
            "train_max_axle_error_pct_p95": float(np.percentile(r[:, 4 + j], 95)),
        }
    return out


# --- the three parts --------------------------------------------------------------------


def _summary(results: list[dict], mode: str, ideal_max_pct: float) -> dict[str, object]:
    axle = np.array([r[mode]["axle"] for r in results])  # (runs, n_axles)
    wagon = np.array([r[mode]["wagon"] for r in results])
    train = np.array([r[mode]["train"] for r in results])
    return {
        "runs": len(results),
        "axle_error_pct_median": float(np.median(axle)),
        "axle_error_pct_mean": float(np.mean(axle)),
        "train_max_axle_error_pct_p95": float(np.percentile(axle.max(axis=1), 95)),
        "axle_error_pct_max": float(axle.max()),
        "ideal_axle_error_pct_max": ideal_max_pct,
        "wagon_mass_error_pct_max": float(wagon.max()),
        "train_mass_error_pct_max": float(train.max()),
        "train_mass_error_pct_rms": float(np.sqrt(np.mean(train ** 2))),
        # the share of axle loads (and of train masses) within 2 reported sigma
        "coverage_2sigma": float(np.mean(np.array([r[mode]["z_axle"] for r in results]) <= 2)),
        "train_coverage_2sigma": float(np.mean(np.array([r[mode]["z_train"]
                                                         for r in results]) <= 2)),
        "per_axle_mean_pct": axle.mean(axis=0).tolist(),
        "per_axle_max_pct": axle.max(axis=0).tolist(),
    }


def table3(runs: int, camp: Campaign) -> dict[str, dict[str, object]]:
    """Table 3 for every mode, and ``floor``: `best` where the site IS the nominal track
    (same noise, bias, bandwidth and counter): what the noise alone leaves, the
    bound no estimator of this family gets below on the perturbed sites."""
    items = [(seed, Conditions(), MODES) for seed in range(1, runs + 1)]
    floor_items = [(seed, PERFECT, ("floor",)) for seed in range(1, runs + 1)]
    results = camp.map(run_site, items + floor_items)
    ideal = run_site((0, IDEAL, MODES))
    out = {mode: _summary(results[:runs], mode, float(np.max(ideal[mode]["axle"])))
           for mode in MODES}
    out["floor"] = _summary(results[runs:], "floor", float(np.max(ideal["best"]["axle"])))
    out["floor"]["expected"] = floor_expectation(runs)
    return out


PERFECT = replace(Conditions(), perturb=None)


def floor_expectation(runs: int, draws: int = 4000) -> dict[str, dict[str, float]]:
    """What a ``runs``-site benchmark can show at best: the statistics of Table 3 drawn
    from the known-site solver's own covariance (Gaussian errors, which the sum of
    ~10^4 uniform noise samples behind every load is), ``draws`` times.

    Per statistic: the median and the 5-95 % range of its value over benchmarks of
    ``runs`` sites, and the share of them meeting the goal.
    """
    train = paper8()
    sim = simulate_passage(train, PERFECT, 1, np.random.default_rng([1, 1]))
    ax, sp = axle_positions(sim, train)
    sol = solve(sim.samples, ax, sp, get_basis(basis_config(20.0)), "best", KNOWN_SITE)
    K = (sol.cov_band.shape[1] - 1) // 2
    n = train.axle_n.size
    cov = np.zeros((n, n))
    for d in range(-K, K + 1):
        i = np.arange(max(0, -d), min(n, n - d))
        cov[i, i + d] = sol.cov_band[i, K + d]
    scale = 2.0 / train.axle_n * 100.0  # wheel N -> % of the axle load
    rng = np.random.default_rng(0)
    err = rng.multivariate_normal(np.zeros(n), cov, (draws, runs)) * scale  # (draws, runs, n)
    axle_w = 2.0 * train.wheel_n
    wagons = [train.vehicle == k for k in range(int(train.vehicle.max()) + 1)]
    wagon = np.stack([np.abs((err[..., m] / 100.0 * axle_w[m]).sum(-1)) / axle_w[m].sum()
                      for m in wagons], axis=-1) * 100.0
    trn = np.abs((err / 100.0 * axle_w).sum(-1)) / axle_w.sum() * 100.0
    stats = {
        "train_max_axle_error_pct_p95": (np.percentile(np.abs(err).max(-1), 95, axis=1), 1.2),
        "wagon_mass_error_pct_max": (wagon.max(axis=(1, 2)), 0.5),
        "train_mass_error_pct_max": (trn.max(axis=1), 0.2),
    }
    out: dict[str, dict[str, float]] = {
        "axle_std_pct": {"min": float((sol.std_n * scale).min()),
                         "max": float((sol.std_n * scale).max())},
        "train_std_pct": {"value": float(sol.train_std_n * 2.0 / train.axle_n.sum() * 100)},
        "wagon_std_pct": {"max": max(group_std(sol.cov_band, np.nonzero(m)[0]) * 2.0
                                     / train.axle_n[m].sum() * 100.0 for m in wagons)},
    }
    for key, (vals, goal) in stats.items():
        lo, med, hi = np.percentile(vals, [5, 50, 95])
        out[key] = {"median": float(med), "p5": float(lo), "p95": float(hi), "goal": goal,
                    "share_meeting_goal": float(np.mean(vals <= goal))}
    return out


def speed_map(map_runs: int, camp: Campaign, modes: Sequence[str] = ("paper", "best")
              ) -> dict[str, dict[str, object]]:
    for bw in MAP_BANDWIDTHS_HZ:
        get_basis(basis_config(bw))  # computed once here, read from the cache by workers
        get_sensitivity(basis_config(bw))
    items = [(seed, Conditions(speed_mps=v, bandwidth_hz=bw), tuple(modes))
             for v in MAP_SPEEDS_MPS for bw in MAP_BANDWIDTHS_HZ
             for seed in range(1, map_runs + 1)]
    results = camp.map(run_site, items)
    out = {}
    for mode in modes:
        grid = np.zeros((len(MAP_SPEEDS_MPS), len(MAP_BANDWIDTHS_HZ)))
        for (seed, cond, _), r in zip(items, results, strict=True):
            del seed
            i = MAP_SPEEDS_MPS.index(cond.speed_mps)
            j = MAP_BANDWIDTHS_HZ.index(cond.bandwidth_hz)
            grid[i, j] = max(grid[i, j], max(r[mode]["axle"]))
        out[mode] = {"speeds_mps": list(MAP_SPEEDS_MPS), "bandwidths_hz": list(MAP_BANDWIDTHS_HZ),
                     "runs_per_cell": map_runs, "max_axle_error_pct": grid.tolist(),
                     "max_pct": float(grid.max())}
    return out


def repeated_train(n_wagons: int) -> TrainDef:
    base = paper8()
    per = 2  # paper-8 has two wagons of 12.04 m
    reps = math.ceil(n_wagons / per)
    offs = np.concatenate([base.offsets_m + 24.08 * r for r in range(reps)])
    take = 4 * n_wagons
    return TrainDef(offs[:take], np.tile(base.wheel_n, reps)[:take],
                    np.tile(base.axle_n, reps)[:take],
                    np.concatenate([base.vehicle + per * r for r in range(reps)])[:take])


def speed_figures(n_axles_list: Sequence[int] = (8, 40, 100, 400)) -> list[dict[str, float]]:
    """Solve time and peak traced memory of `best` for trains of growing length."""
    basis, sens = get_basis(basis_config(20.0)), get_sensitivity(basis_config(20.0))
    cond = Conditions()
    out = []
    for n in n_axles_list:
        train = repeated_train(n // 4)
        sim = simulate_passage(train, cond, 1, np.random.default_rng(5))
        ax, sp = axle_positions(sim, train)
        solve(sim.samples, ax, sp, basis, "best", sensitivity=sens)  # warm-up (imports, caches)
        reps = 5 if n <= 40 else 1
        t0 = time.perf_counter()
        for _ in range(reps):
            solve(sim.samples, ax, sp, basis, "best", sensitivity=sens)
        dt = (time.perf_counter() - t0) / reps
        tracemalloc.start()
        solve(sim.samples, ax, sp, basis, "best", sensitivity=sens)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        out.append({"n_axles": n, "n_samples": int(sim.samples.shape[1]),
                    "solve_ms": dt * 1e3, "peak_mb": peak / 1e6})
    return out


# --- output ---------------------------------------------------------------------------------


def write_map(maps: dict[str, dict[str, object]], out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    fig, axes = plt.subplots(1, len(maps), figsize=(5.5 * len(maps), 4.2), squeeze=False)
    # one colour scale for every panel, so that the modes compare by colour too
    vmax = max(float(np.max(m["max_axle_error_pct"])) for m in maps.values())
    for ax, (mode, m) in zip(axes[0], maps.items(), strict=True):
        grid = np.array(m["max_axle_error_pct"])
        csv = out_dir / f"fig18_{mode}.csv"
        lines = ["speed_mps," + ",".join(f"bw_{b:g}_hz" for b in m["bandwidths_hz"])]
        lines += [f"{v:g}," + ",".join(f"{e:.4f}" for e in row)
                  for v, row in zip(m["speeds_mps"], grid, strict=True)]
        csv.write_text("\n".join(lines) + "\n")
        paths.append(csv)
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", vmin=0.0,
                       vmax=vmax, extent=(m["bandwidths_hz"][0] - 10, m["bandwidths_hz"][-1] + 10,
                               m["speeds_mps"][0] - 2.5, m["speeds_mps"][-1] + 2.5))
        for i, v in enumerate(m["speeds_mps"]):
            for j, b in enumerate(m["bandwidths_hz"]):
                ax.text(b, v, f"{grid[i, j]:.1f}", ha="center", va="center", fontsize=7,
                        color="w")
        ax.set_xlabel("load-cell bandwidth (Hz)")
        ax.set_ylabel("speed (m/s)")
        ax.set_title(f"{mode}: max axle error (%)")
    fig.tight_layout()
    fig.colorbar(im, ax=axes[0].tolist(), label="max axle error (%)")
    png = out_dir / "fig18.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return [png, *paths]


def print_report(res: dict[str, object]) -> None:
    t3 = res["table3"]
    print(f"Table 3 conditions (paper-8, 20 m/s, 20 Hz, noise 5 %, bias 0.2 %, perturbation "
          f"5-10 %), {t3['paper']['runs']} sites; axle errors in % of the static load")
    cols = (*MODES, "floor")
    print(f"{'':24s}" + "".join(f"{m:>12s}" for m in cols))
    rows = [("axle error median", "axle_error_pct_median"),
            ("axle error mean", "axle_error_pct_mean"),
            ("per-train max, p95", "train_max_axle_error_pct_p95"),
            ("axle error max", "axle_error_pct_max"),
            ("ideal twin max", "ideal_axle_error_pct_max"),
            ("wagon mass max", "wagon_mass_error_pct_max"),
            ("train mass max", "train_mass_error_pct_max"),
            ("train mass rms", "train_mass_error_pct_rms"),
            ("axles within 2 sigma", "coverage_2sigma"),
            ("trains within 2 sigma", "train_coverage_2sigma")]
    for label, key in rows:
        print(f"{label:24s}" + "".join(f"{t3[m][key]:12.3f}" for m in cols))
    print("(floor: best on sites that are the nominal track, same noise: the noise alone)")
    exp = t3["floor"]["expected"]
    print(f"floor expected from its covariance over {t3['floor']['runs']}-site benchmarks "
          "(median, 5-95 % range, share meeting the goal):")
    for key in ("train_max_axle_error_pct_p95", "wagon_mass_error_pct_max",
                "train_mass_error_pct_max"):
        e = exp[key]
        print(f"  {key:32s} {e['median']:.3f} ({e['p5']:.3f}-{e['p95']:.3f}), "
              f"goal {e['goal']}: {100 * e['share_meeting_goal']:.1f} %")
    f = res["false_overload"]
    print(f"false overload ERRORs (best, uncertainty_k {f['uncertainty_k']:g}, every axle under "
          f"the limit): {f['false_errors']} of {f['axles']} axles ({f['rate_pct']:.3f} %, "
          f"one-sided 95 % bound {f['rate_upper95_pct']:.3f} %); the smallest error that would "
          f"raise one {f['error_needed_pct_min']:.2f} % (largest seen "
          f"{f['axle_error_pct_max']:.2f} %)")
    print("per axle mean / max (%):")
    for i in range(len(t3["paper"]["per_axle_mean_pct"])):
        print(f"  axle {i + 1}" + "".join(
            f"   {m}: {t3[m]['per_axle_mean_pct'][i]:5.2f} / {t3[m]['per_axle_max_pct'][i]:5.2f}"
            for m in MODES))
    for mode, m in res.get("map", {}).items():
        print(f"Figure 18 ({mode}): max axle error (%) over {m['runs_per_cell']} sites per cell")
        print("  v \\ bw " + "".join(f"{b:8g}" for b in m["bandwidths_hz"]))
        for v, row in zip(m["speeds_mps"], m["max_axle_error_pct"], strict=True):
            print(f"  {v:6g} " + "".join(f"{e:8.2f}" for e in row))
    if "traffic" in res:
        t = res["traffic"]
        print(f"a day of traffic ({t['sites']} sites x {t['trains_per_site']} trains of 1-3 "
              f"Shimmns, loaded or empty, 12-25 m/s), from train {t['trains_skipped'] + 1} on:")
        for name in ("single", "learned"):
            m = t[name]
            print(f"  {name:8s} train mass rms {m['train_mass_error_pct_rms']:.3f} %, "
                  f"error/std rms {m['train_mass_error_over_std_rms']:.2f}, per-train max axle "
                  f"mean {m['train_max_axle_error_pct_mean']:.3f} %, "
                  f"p95 {m['train_max_axle_error_pct_p95']:.3f} %")
    for case, r in res.get("robustness", {}).items():
        print(f"robustness {case:24s} per-train max axle error over {r['runs']} sites: "
              f"mean {r['train_max_axle_error_pct_mean']:.2f} %, "
              f"max {r['train_max_axle_error_pct_max']:.2f} %")
    for s in res.get("speed", []):
        print(f"best solve, {s['n_axles']:4d} axles, {s['n_samples']:6d} samples: "
              f"{s['solve_ms']:8.1f} ms, peak {s['peak_mb']:6.1f} MB")


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="wim-bench accuracy", description=__doc__.split("\n")[0],
                                formatter_class=HelpFormatter)
    p.add_argument("--runs", type=int, default=50, help="sites (seeds) for Table 3")
    p.add_argument("--map-runs", type=int, default=3, help="sites per Figure 18 cell")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", type=Path, default=None, help="directory for fig18.png and CSVs")
    p.add_argument("--no-map", action="store_true", help="skip Figure 18")
    p.add_argument("--no-speed", action="store_true", help="skip the solve-time figures")
    p.add_argument("--no-robustness", action="store_true", help="skip the robustness cases")
    p.add_argument("--no-traffic", action="store_true",
                   help="skip the day of traffic (learning the site from train to train)")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                   help="processes of the local Dask cluster (1: in this process)")
    p.add_argument("--scheduler", default=None,
                   help="address of an existing Dask scheduler (tcp://host:port)")
    p.add_argument("--false-overload-runs", type=int, default=None,
                   help="sites for the false-overload rate (default --runs; 375 sites = "
                        "3000 axles show <= 0.1 %% if none errs)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    args = p.parse_args(list(sys.argv[1:] if argv is None else argv))
    progress.enable(not args.quiet)
    if args.runs < 1 or args.map_runs < 1:
        p.error("--runs and --map-runs must be >= 1")
    for bw in (20.0, None):  # computed once here, read from the cache by workers
        get_basis(basis_config(bw))
        get_sensitivity(basis_config(bw))
    t0 = time.perf_counter()
    with Campaign(args.workers, args.scheduler) as camp:
        res: dict[str, object] = {"table3": table3(args.runs, camp)}
        res["false_overload"] = false_overload(args.false_overload_runs or args.runs, camp)
        if not args.no_map:
            res["map"] = speed_map(args.map_runs, camp)
        if not args.no_robustness:
            res["robustness"] = robustness(min(args.runs, 20), camp)
        if not args.no_traffic:
            res["traffic"] = traffic_learning(10, camp)
    if not args.no_speed:
        res["speed"] = speed_figures()
    res["elapsed_s"] = time.perf_counter() - t0
    files = write_map(res["map"], args.out) if (args.out and "map" in res) else []
    if args.json:
        doc = {mode: dict(res["table3"][mode]) for mode in (*MODES, "floor")}
        for mode, m in res.get("map", {}).items():
            doc[mode]["map"] = m
        doc["speed"] = res.get("speed", [])
        doc["robustness"] = res.get("robustness", {})
        doc["traffic_learning"] = res.get("traffic", {})
        doc["false_overload"] = res["false_overload"]
        doc["vehicle_model"] = "a (superposition of one unit-load response)"
        doc["elapsed_s"] = res["elapsed_s"]
        print(json_text(doc, indent=1))
    else:
        print_report(res)
        for f in files:
            print(f"wrote {f}")
        print(f"elapsed {res['elapsed_s']:.0f} s")
    return 0
