"""`wim-bench field`: weighing real, bouncing trains (model e on real rail profiles).

    wim-bench field [--sites N] [--speeds V,V,...] [--json] [--out DIR]
                    [--workers N] [--scheduler ADDRESS] [--dynamics on|off]
                    [--save-fits FILE] [--fits FILE ...] [--calibrate FILE]

Traffic: every passage is a locomotive (Bo'Bo' 86 t or Co'Co' 126 t, the known
reference loads) and 3 vehicles drawn from Shimmns and Sgns wagons (each loaded,
part-loaded with its payload off the middle, or empty) and passenger coaches;
vehicle model (e), the planar vehicle on its primary and secondary suspension,
coupled to the track through Hertz contact springs, integrated at 1 ms
(`wim_model.simulate`).

Sites (``--sites`` per rail class): the paper track with 30 instrumented
sleepers, every beam and support element perturbed by 5-10 % (random sign); a
rail profile drawn once per site from the FRA class 6 or class 5 vertical PSD
(wavelengths 1-100 m), the same for every train over it. Each site sees one
train at each speed of ``--speeds`` (5-40 m/s), in that order.

Lead-in: the train starts at rest on its suspension (static equilibrium on the
profile under it), which is not the steady random response it has on a real line.
The slowest free decay of the catalogue's vehicles (eigenvalues of their
suspension on fixed wheels, `slowest_decay_s`) has a time constant of 1.74 s
(the Bo'Bo''s body bounce, 10 % of critical damping); the locomotive runs
``LEAD_IN_DECAYS`` = 3 of them (5.2 s, i.e. 26 m at 5 m/s to 209 m at 40 m/s) on the
profile before its first axle reaches the modelled track, so what is left of the
start is below 5 % of the dynamic response (0.05 x a few % of the static load);
every vehicle behind it has run longer.

Load cells (both options on the same physics, their own noise): ``seed``, the
seed's (20 Hz second-order G(s), zeta 0.7, 1 kHz, 100 kN range, noise uniform in
+-5 % of range, bias 0.2 % with random sign); ``real``, a real load cell's (the
same G(s), Gaussian noise 0.05 % of range rms, bias 0.2 %, and a zero drift at a
rate uniform in +-10 N/s per channel). Axle counter heads at -10 m and 15.4 m,
0.1 ms jitter; the estimator knows the RFID offsets and types.

Zones: the first 10 sleepers (the seed's); the first 20 and 30 of the same
simulation as the site-design comparison, with the realistic load cells.

Errors are relative to the STATIC loads (per axle, per wagon = every vehicle
but the locomotive, per train), in %; ``coverage_2sigma`` is the share of axles
whose static load lies within 2 reported standard errors of the estimate;
``physics`` is the time mean of each axle's contact force while it is over the
zone (first to last instrumented sleeper) against its static load: what an
estimator that measures the zone's mean force perfectly would report.

Estimators: ``baseline``, the solver's constant loads, each passage with its own site
fit (the seed benchmark's ``best``); ``best``, the site's track learnt from its slow
trains (<= `learnt_site.SITE_LEARN_MAX_SPEED_MPS`, `site_solve`: the faster ones weighed on it),
each vehicle's suspension modes fitted with the loads (`static_loads`), above that speed
on the 10-sleeper zone the fit with the rail's profile as the train's shared unknown
(`rail_profile.add_profile`), given what the day's other trains told of the site's rail
(`_with_site_rail`: a site in service has weighed its traffic before), per vehicle the one
of the three the dynamic table says is the most accurate, and the dynamic error model
(`weigh_learning`); ``first_trains``, best as a site weighs its first fast trains, before
it knows its rail: the same passages with the profile fits alone and the errors of such
fits (the table's ``profile_alone``, `ZoneTable.common_rel_alone`), the roughness learnt so
far; ``untaught``, the fast passages as a new site weighs them before any slow train has
taught it its track (flagged ``site_not_learnt``): each on its own site fit, its profile fit
alone, and the table's errors of such passages (`ZoneTable.common_rel_untaught`), the
roughness learnt so far (below 10 m/s, best's). The estimators know each vehicle by its
RFID type (the catalogue's vehicle), not its load state.

Bounds (``bounds``, per case): the goal (best's wagon p95 at most half the baseline's)
against what the load cells' white noise alone leaves in a wagon's mass, as a p95:
the Cramér-Rao bound of the constant-load model (the floor of any estimator), the
modal fit's posterior at its prior (the floor of that fit) and the modal model's
posterior for amplitudes of the bounce's own size on that rail (`bounce_rel`: the
Bayesian bound of an estimator that knows the bounce only by its variance);
``--dynamics off`` runs the same sites, trains and noise with model (a) on smooth
rails, the Monte-Carlo check of the first two.
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import pickle
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.optimize import nnls
from scipy.special import erfc

from wim_estimator.basis import Basis, BasisConfig, RigidAxles, get_basis
from wim_estimator.bench.campaign import Campaign
from wim_estimator.bench.resampling import site_bootstrap
from wim_estimator.dynamic import ESTIMATORS as TABLE_ESTIMATORS
from wim_estimator.dynamic import (
    LEVELS,
    REFERENCE_PSD,
    DynamicLearning,
    DynamicPrior,
    DynamicTable,
    StaticSolution,
    ZoneTable,
    band_full,
    choose_estimator,
    noise_floor,
    noise_level_n,
    static_loads,
    unsprung_per_axle_kg,
    vehicle_kind,
    weigh_learning,
)
from wim_estimator.estimate import dynamic_table
from wim_estimator.kinematics import fit_kinematics
from wim_estimator.learnt_site import SITE_LEARN_MAX_SPEED_MPS, site_solve
from wim_estimator.rail_profile import (
    SITE_RAIL_PASSAGES,
    ProfileSolution,
    add_profile,
    knows_rail,
)
from wim_estimator.sensitivity import SiteLearning, SiteSensitivity, get_sensitivity
from wim_estimator.solver import Solution, group_std, solve
from wim_model.dynamics import vehicle_system
from wim_model.irregularity import Profile, psd_function, random_profile
from wim_model.sensor import apply_bandwidth
from wim_model.simulate import Motion, Probes, simulate
from wim_model.track import build_track, track_preset
from wim_model.vehicles import (
    REFERENCE_TYPES,
    Train,
    Vehicle,
    catalogue_vehicle,
    locomotive_bobo,
    locomotive_coco,
    passenger_coach,
    sgns,
    shimmns,
)
from wim_msgs_py.cli_io import json_text
from wim_msgs_py.records import G_MPS2, SensorDynamics
from wim_sim.detectors import axle_counter
from wim_sim.sensors import LoadCellSpec, disturb

FIRST_SITE = 1000  # the benchmark's sites: seeds 1000, 1001, ...
CALIBRATION_FIRST_SITE = 3000  # the dynamic table's: others
RATE_HZ = 1000.0
DT_S = 1.0 / RATE_HZ
N_SLEEPERS_MAX = 30
TRACK = "paper-30"  # the paper track, 30 instrumented sleepers
ZONES = (10, 20, 30)
RAIL_CLASSES = ("fra-class-6", "fra-class-5")
SPEEDS_MPS = (5.0, 10.0, 15.0, 20.0, 30.0, 40.0)
ZONE_LOAD_CELL = "real"  # the zone-length comparison: the realistic load cells
LOAD_CELLS = ("seed", "real")
ESTIMATORS = ("baseline", "best", "first_trains", "untaught")
COMPARED = ESTIMATORS[:2]  # the goals' two: the zone comparison and the plot
COVERAGE_GOAL = (0.90, 0.98)
HEADS_X_M = {"entry": -10.0, "exit": 15.4}
INFLUENCE_M, PRE_ROLL_S, MARGIN_S = 4.0, 0.5, 0.25  # PassageBuffer's defaults
LEAD_IN_DECAYS = 3.0
RANGE_N = 100e3
DRIFT_MAX_N_PER_S = 10.0
SENSOR = SensorDynamics(20.0, 0.7)


def slowest_decay_s(veh: Vehicle) -> float:
    """Time constant (s) of the slowest free decay of ``veh``'s suspension, wheels held
    (the eigenvalues of its model-e equations without the wheel DOFs)."""
    vs = vehicle_system(Train((veh,)), "e", "left")
    free = np.setdiff1d(np.arange(vs.M.shape[0]), vs.wheel_dof)
    m, c, k = (a[np.ix_(free, free)] for a in (vs.M, vs.C, vs.K))
    n = free.size
    a = np.block([[np.zeros((n, n)), np.eye(n)],
                  [-np.linalg.solve(m, k), -np.linalg.solve(m, c)]])
    return float(1.0 / np.min(-np.linalg.eigvals(a).real))


CATALOGUE = (locomotive_bobo(), locomotive_coco(), shimmns("loaded"), shimmns("part"),
             shimmns("empty"), sgns("loaded"), sgns("part"), sgns("empty"), passenger_coach())


@lru_cache(maxsize=1)
def lead_in_s() -> float:
    """`LEAD_IN_DECAYS` times the slowest decay of the catalogue (s)."""
    return LEAD_IN_DECAYS * max(slowest_decay_s(v) for v in CATALOGUE)


PART_LOAD_FRONT_SHARE = (0.36, 0.64)  # of a part-loaded wagon's payload, uniform


def draw_train(rng: np.random.Generator) -> Train:
    """A locomotive and 3 vehicles of the mixed traffic (a part-loaded wagon's payload
    off the middle: `part_loaded`)."""
    loco = locomotive_bobo("loco") if rng.random() < 0.5 else locomotive_coco("loco")
    vehicles: list[Vehicle] = [loco]
    for k in range(3):
        kind = rng.choice(["shimmns", "sgns", "coach"], p=[0.4, 0.35, 0.25])
        load = str(rng.choice(["loaded", "part", "empty"]))
        vid = f"v{k + 1}"
        if kind == "coach":
            vehicles.append(passenger_coach(vid))
            continue
        make = shimmns if kind == "shimmns" else sgns
        vehicles.append(part_loaded(make, vid, float(rng.uniform(*PART_LOAD_FRONT_SHARE)))
                        if load == "part" else make(load, vid))
    return Train(tuple(vehicles))


def part_loaded(make: Callable[..., Vehicle], vehicle_id: str, front_share: float
                ) -> Vehicle:
    """A part-loaded wagon (``make``: `shimmns` or `sgns`; half the payload) whose front
    bogie carries ``front_share`` of the payload and its half of the tare: a load off
    the middle (0.36-0.64 in the traffic: bogie loads up to 1.4 : 1, the seed's
    benchmark wagon 2 has 1.49 : 1); each bogie's two axles equal (a centre pivot). A
    loaded wagon is at its axles' limit, so centred."""
    tare = np.asarray(make("empty").axle_loads_n, dtype=float)
    payload = float(np.sum(make("part").axle_loads_n)) - float(tare.sum())
    share = np.array([front_share, front_share, 1.0 - front_share, 1.0 - front_share])
    return make(tuple(tare + 0.5 * payload * share), vehicle_id)


def basis_config(n_sleepers: int) -> BasisConfig:
    # the 10-sleeper zone keeps the seed benchmark's basis (and its disk cache)
    return BasisConfig(track_preset("paper" if n_sleepers <= 10 else TRACK),
                       tuple(0.6 * k for k in range(n_sleepers)), RATE_HZ, SENSOR)


@dataclass(frozen=True, eq=False)
class FieldPassage:
    """One simulated passage, noise-free: load-cell outputs through G(s) of the 30
    instrumented sleepers, the window's motion, the train and each axle's mean contact
    force over each zone."""

    true_n: np.ndarray  # (30, n_s) sampled outputs of G(s), from the window start
    motion: Motion  # front buffer at the window's t = 0
    train: Train
    zone_mean_n: dict[int, np.ndarray]  # zone -> (n_axles,) mean wheel force over it
    zone_end: dict[int, int]  # zone -> samples of its window
    contact_n: np.ndarray  # (n_axles, n_s) wheel-rail contact forces, same samples
    wheel_x_m: np.ndarray  # (n_axles, n_s) wheel positions, same samples

    def samples(self, recorded: np.ndarray, n_zone: int) -> np.ndarray:
        """The zone's channels over its window, of ``recorded`` (30, n_s)."""
        return recorded[:n_zone, :self.zone_end[n_zone]]


def simulate_passage(rail_class: str, site_seed: int, speed_mps: float,
                     train: Train, dynamics: bool = True) -> FieldPassage:
    """Model (e) passage of ``train`` over site ``site_seed`` of ``rail_class``; without
    ``dynamics``, model (a) (the static loads as constant moving forces) over the same
    site, its rail smooth: the noise-only check of the same passage."""
    track = build_track(track_preset(TRACK), perturb=(0.05, 0.10), seed=site_seed)
    lead = lead_in_s() * speed_mps
    x0 = track.x_start_m - lead
    profile = _profile(rail_class, site_seed)
    if x0 - train.length_m < PROFILE_X_M[0]:
        raise ValueError(f"lead-in {lead:.0f} m: the profile starts at {PROFILE_X_M[0]} m")
    cells = tuple(0.6 * k for k in range(N_SLEEPERS_MAX))
    resp = simulate(track, train, Motion(speed_mps=speed_mps, x_front0_m=x0),
                    model="e" if dynamics else "a", probes=Probes(sleeper_x_m=cells),
                    profile=profile if dynamics else None, dt_s=DT_S)
    out = apply_bandwidth(resp.sleeper_force_n, DT_S, SENSOR)
    # PassageBuffer's window: from PRE_ROLL_S before the first axle is INFLUENCE_M ahead of
    # the first channel to MARGIN_S after the last axle is INFLUENCE_M past the zone's last
    offs = train.axle_offsets_m
    t_a = (cells[0] - INFLUENCE_M + offs[0] - x0) / speed_mps - PRE_ROLL_S
    k_a = round(t_a / DT_S)
    ends = {n: min(out.shape[1], round(((cells[n - 1] + INFLUENCE_M + offs[-1] - x0)
                                         / speed_mps + MARGIN_S) / DT_S)) - k_a
            for n in ZONES}
    x_w = resp.wheel_x_m
    zone_mean = {}
    for n in ZONES:
        inside = (x_w >= cells[0]) & (x_w <= cells[n - 1])
        zone_mean[n] = ((resp.contact_force_n * inside).sum(axis=1) / inside.sum(axis=1))
    k_b = k_a + max(ends.values())
    return FieldPassage(out[:, k_a:k_b], Motion(speed_mps, 0.0, x0 + speed_mps * k_a * DT_S),
                        train, zone_mean, ends, resp.contact_force_n[:, k_a:k_b],
                        x_w[:, k_a:k_b])


PROFILE_X_M = (-400.0, 60.0)  # the longest lead-in (40 m/s) and train, the whole zone


@lru_cache(maxsize=4)
def _profile(rail_class: str, site_seed: int) -> Profile:
    """The site's rail profile, the same for every train over it."""
    return random_profile(*PROFILE_X_M, seed=site_seed, psd=rail_class)


LOAD_CELL_SPECS = {
    "seed": LoadCellSpec(dynamics=SENSOR, noise_pct=5.0, noise="uniform", bias_pct=0.2,
                         sample_rate_hz=RATE_HZ, range_n=RANGE_N),
    "real": LoadCellSpec(dynamics=SENSOR, noise_pct=0.05, noise="gaussian", bias_pct=0.2,
                         sample_rate_hz=RATE_HZ, range_n=RANGE_N)}


def noise_rms_n(load_cell: str) -> float:
    """The white noise of load-cell option ``load_cell``, N rms per sample (uniform in
    +-a: a / sqrt(3))."""
    spec = LOAD_CELL_SPECS[load_cell]
    amp = spec.noise_pct / 100.0 * RANGE_N
    return amp / math.sqrt(3.0) if spec.noise == "uniform" else amp


def record(p: FieldPassage, load_cell: str, rng: np.random.Generator) -> np.ndarray:
    """(30, n_s) what the load cells record of the passage (option ``load_cell``)."""
    y = disturb(p.true_n, LOAD_CELL_SPECS[load_cell], rng)
    if load_cell == "seed":
        return y
    rate = rng.uniform(-DRIFT_MAX_N_PER_S, DRIFT_MAX_N_PER_S, y.shape[0])
    return y + rate[:, None] * (np.arange(y.shape[1]) * DT_S)[None, :]


def _kinematics(p: FieldPassage, rng: np.random.Generator, n_zone: int, n_s: int
                ) -> tuple[RigidAxles, np.ndarray]:
    """Axle positions over ``n_s`` samples and speeds from the counter (RFID offsets)."""
    offs = p.train.axle_offsets_m
    dets = axle_counter(offs, p.motion, HEADS_X_M, jitter_s=1e-4, rng=rng)
    kin = fit_kinematics(dets, HEADS_X_M, axle_offsets_m=offs, t0_ns=0,
                         section_x_m=0.3 * (n_zone - 1))
    t = np.arange(n_s) * DT_S
    return RigidAxles(kin.x_ref_m(t), kin.offsets_m), kin.axle_speeds_mps(kin.section_x_m)


# --- one site: every speed, load-cell option, zone and estimator ----------------------------


def run_site(args: tuple[str, int, tuple[float, ...]] | tuple[str, int, tuple[float, ...], bool]
             ) -> list[dict[str, object]]:
    """One site's day: a train at each speed, in order (model e; with a 4th item False,
    model a on the site's smooth rail: `simulate_passage`). Per passage and (load cell,
    zone) best's two fits, the solver's constant loads on the site learnt so far
    (`site_solve`) and `static_loads` on them (``fits``), the baseline's (the passage's
    own site fit, ``baseline``), and
    what the load cells' noise alone leaves in each vehicle's mass (``floor``: N, the
    standard errors of `noise_floor`'s two bounds), with the static loads, the zone
    means of the contact forces, every vehicle's type and the vehicle of every axle;
    `weigh_site` turns them into what the estimators report."""
    rail_class, site_seed, speeds = args[:3]
    dynamics = bool(args[3]) if len(args) > 3 else True
    bases = {n: (get_basis(basis_config(n)), get_sensitivity(basis_config(n))) for n in ZONES}
    learnt: dict[tuple[str, int], SiteLearning] = {}  # best's site, per (load cell, zone)
    rails: dict[str, list[tuple[int, ProfileSolution]]] = {lc: [] for lc in LOAD_CELLS}
    out = []
    for k, v in enumerate(speeds):
        rng = np.random.default_rng([site_seed, k, 1])
        train = draw_train(rng)
        p = simulate_passage(rail_class, site_seed, v, train, dynamics)
        loco = np.array([train.vehicles[i].vehicle_type in REFERENCE_TYPES
                         for i in train.vehicle_index])
        # what the estimator knows of each vehicle: its RFID type (the catalogue's), not
        # its load state, suspension or inertia
        known = tuple(catalogue_vehicle(veh.vehicle_type) for veh in train.vehicles)
        rec: dict[str, object] = {
            "rail_class": rail_class, "site": site_seed, "speed_mps": v,
            "static_n": train.static_wheel_loads_n("left"), "vehicle": train.vehicle_index,
            "types": tuple(veh.vehicle_type for veh in train.vehicles), "loco": loco,
            "zone_mean_n": p.zone_mean_n, "fits": {}, "baseline": {}, "floor": {}}
        for lc in LOAD_CELLS:
            recorded = record(p, lc, np.random.default_rng([site_seed, k, 2, LOAD_CELLS.index(lc)]))
            for n in (ZONES if lc == ZONE_LOAD_CELL else ZONES[:1]):
                basis, sens = bases[n]
                y = p.samples(recorded, n)
                ax, sp = _kinematics(p, np.random.default_rng([site_seed, k, 3]), n, y.shape[1])
                base = solve(y, ax, sp, basis, "best", sensitivity=sens)
                fit = site_solve(y, ax, sp, basis, sens, learnt.setdefault(
                    (lc, n), SiteLearning()), "left", speed_mps=v, own_fit=base)
                sol, model = fit.solution, fit.basis
                t_s = np.arange(y.shape[1]) * DT_S
                st = static_loads(y, ax, sp, model, sol, known, train.vehicle_index, t_s)
                st = replace(st, site_learnt=not fit.untaught)
                if n == ZONES[0]:  # (the longer zones, the site-design comparison: as before)
                    st, alone = add_profile(st, ax, sp, model, sol, known, train.vehicle_index,
                                            sensitivity=sens if fit.untaught else None)
                    st = replace(st, profile_rail=False)  # until `_with_site_rail` gives it
                    if alone is not None and not fit.untaught:  # (as `weigh_static`)
                        rails[lc].append((k, alone))
                rec["fits"][lc, n] = (replace(sol, residual=np.zeros((0, 0))), st)
                rec["baseline"][lc, n] = replace(base, residual=np.zeros((0, 0)))
                if n == ZONES[0] and v > SITE_LEARN_MAX_SPEED_MPS:
                    # (a day that starts fast: best's own fit is the untaught one)
                    rec.setdefault("untaught", {})[lc] = rec["fits"][lc, n] if fit.untaught \
                        else _untaught(y, ax, sp, basis, sens, base, known, train.vehicle_index,
                                       t_s)
                if n == ZONES[0]:
                    args = (y.shape[1], ax, sp, model, sol, train.vehicles,
                            train.vehicle_index, t_s, noise_rms_n(lc))
                    covs = noise_floor(*args)
                    rec["floor"][lc, n] = {est: _vehicle_std(c, train.vehicle_index)
                                           for est, c in zip(("constant", "modes"), covs,
                                                             strict=True)}
                    rel = bounce_rel(rail_class, v, train, n, noise_level_n(sol))
                    rec["floor"][lc, n]["bounce"] = _vehicle_std(
                        noise_floor(*args, rel=rel)[1], train.vehicle_index)
        out.append(rec)
    for lc, seen in rails.items():
        _with_site_rail(out, lc, seen)
    return out


def _untaught(y: np.ndarray, ax: RigidAxles, sp: np.ndarray, basis: Basis,
              sens: SiteSensitivity, own: Solution, known: Sequence[Vehicle | None],
              vehicle_of: np.ndarray, t_s: np.ndarray) -> tuple[Solution, StaticSolution]:
    """The passage as the product weighs a fast train at a site that has learnt nothing
    yet (`SiteSolve.untaught`): its own site fit ``own`` on the nominal ``basis``, the
    modes and the rail profile fit alone on it, the site's stiffnesses fitted again with
    the profile (`weigh_static`)."""
    st = static_loads(y, ax, sp, basis, own, known, vehicle_of, t_s)
    st, _ = add_profile(st, ax, sp, basis, own, known, vehicle_of, sensitivity=sens)
    return replace(own, residual=np.zeros((0, 0))), replace(st, profile_rail=False,
                                                            site_learnt=False)


def _with_site_rail(recs: list[dict[str, object]], load_cell: str,
                    seen: list[tuple[int, ProfileSolution]]) -> None:
    """Refit best's rail profile fit of every passage in ``seen`` (its index in ``recs``
    and its fit) given what the site's other passages with the same load cells told of
    the rail: the rail is the site's, and a site in service has weighed its traffic
    before; the day's other trains stand for it (leave-one-out: no passage is given its
    own data), counted as at most `rail_profile.SITE_RAIL_PASSAGES` passages, as the
    product counts its own (`ProfileSolution.given`: one pass on the fit's design); the fit
    alone is kept (``profile_alone_n``, per load-cell option): the table's errors of a
    site's first fast trains, whose fits had less of its rail. Given fewer than
    `SITE_RAIL_PASSAGES` passages' worth, a fit stays alone (as the product weighs it)."""
    if len(seen) < 2:
        return
    total = seen[0][1].evidence
    for _, fit in seen[1:]:
        total = total + fit.evidence
    for k, fit in seen:
        kept, st = recs[k]["fits"][load_cell, ZONES[0]]
        recs[k].setdefault("profile_alone_n", {})[load_cell] = st.profile_loads_n
        given = (total - fit.evidence).worth(SITE_RAIL_PASSAGES)
        if not knows_rail(given):
            continue
        try:
            refit = fit.given(given)
        except np.linalg.LinAlgError:
            continue  # (as add_profile: the fit alone stands)
        recs[k]["fits"][load_cell, ZONES[0]] = (kept, replace(
            st, profile_loads_n=refit.loads_n, profile_rail=True))


def bounce_rel(rail_class: str, speed_mps: float, train: Train, n_sleepers: int,
               noise_n: float) -> np.ndarray:
    """(n_vehicles,) the rms of each vehicle's modal amplitudes (of its mean wheel load)
    on a rail of ``rail_class`` at ``speed_mps``: a sqrt(D), a the rail's amplitude and
    D the dynamics' part of the kind's modal energy on the reference rail (the shipped
    table's `ZoneTable.energy`, kinds by the static masses), of the quietest load cells'
    table whatever ``noise_n``: the bounce is the vehicle's, and the fitted amplitudes
    it is measured from are shrunk towards 0 by the fit's prior the more, the noisier
    the cells (so D is, if anything, short of the bounce's). A kind the table does not
    know gets the modal fit's prior for cells of ``noise_n`` (`DynamicPrior`). The
    amplitudes' variance of the bounce's Bayesian bound (`bounds`)."""
    table = dynamic_table()
    zone = table.zone(n_sleepers)
    q = train.static_wheel_loads_n("left")
    out = []
    for k, veh in enumerate(train.vehicles):
        parts = table.energy_parts(zone, vehicle_kind(
            veh.vehicle_type, 2.0 * float(q[train.vehicle_index == k].sum()) / (G_MPS2 * 1e3)),
            speed_mps)
        out.append(amplitude(rail_class) * math.sqrt(parts[0]) if parts is not None
                   else DynamicPrior().rel(noise_n))
    return np.array(out)


def _vehicle_std(cov: np.ndarray, vehicle_of: np.ndarray) -> np.ndarray:
    """(n_vehicles,) standard error of each vehicle's sum of loads, of ``cov`` (N^2)."""
    return np.array([np.sqrt(max(float(cov[np.ix_(m, m)].sum()), 0.0))
                     for m in (vehicle_of == k for k in range(vehicle_of.max() + 1))])


def _kinds(table: DynamicTable, zone: ZoneTable, rec: dict[str, object], sol: Solution
           ) -> list[str | None]:
    """Each vehicle's kind, its load class from its estimated mass (one rail: 2 x wheels)."""
    veh = rec["vehicle"]
    return [table.kind(zone, vt, 2.0 * float(sol.loads_n[veh == k].sum()) / (G_MPS2 * 1e3))
            for k, vt in enumerate(rec["types"])]


def weigh_site(recs: list[dict[str, object]], table: DynamicTable) -> None:
    """What the estimators report (``rec["est"]``), train after train at one site in the
    order run: ``baseline`` the solver's constant loads on the passage's own site fit and
    their fit errors; ``best`` per
    vehicle the constant or the static loads (`weigh_dynamic`) with the dynamic error at
    the site's roughness, learnt (`DynamicLearning`) from the locomotives so far and the
    passage's own, whose static loads are known by their type; ``first_trains`` the same
    with the passage's profile fit alone (``profile_alone_n``: the site not knowing its
    rail yet) and a copy of what was learnt (this weighing teaches the site nothing);
    ``untaught`` the same for the fast passages as a site weighs them before it has learnt
    its track from a slow train (``untaught``: each on its own site fit, `_untaught`), the
    others best's."""
    learning: dict[tuple[str, int], DynamicLearning] = {}
    for rec in recs:
        rec["est"] = {}
        veh, q, v = rec["vehicle"], rec["static_n"], rec["speed_mps"]
        ref, mu = rec["loco"], _unsprung(rec)
        for key, (sol, st) in rec["fits"].items():
            zone = table.zone(key[1], noise_level_n(sol))
            kinds = _kinds(table, zone, rec, sol)
            dyn = learning.setdefault(key, DynamicLearning())
            alone = rec.get("profile_alone_n", {}).get(key[0]) if key[1] == ZONES[0] else None
            untaught = rec.get("untaught", {}).get(key[0]) if key[1] == ZONES[0] else None
            # a fit not given the rail is its own alone fit: first_trains is best then
            cold = alone is not None and st.profile_rail
            # what the site knows before this passage, for the weighings that teach nothing
            before = copy.deepcopy(dyn) if cold or untaught is not None else None
            best = weigh_learning(sol, st, veh, kinds, v, table, zone, dyn, ref, q,
                                  mu).solution
            first = weigh_learning(sol, replace(st, profile_loads_n=alone, profile_rail=False),
                                   veh, kinds, v, table, zone,
                                   copy.deepcopy(before) if untaught is not None else before,
                                   ref, q, mu).solution if cold else best
            last = weigh_learning(untaught[0], untaught[1], veh, _kinds(
                table, zone, rec, untaught[0]), v, table, zone, before, ref, q, mu).solution \
                if untaught is not None else best
            # fits saved before best learnt its site have one solution for both
            base = rec.get("baseline", {}).get(key, sol)
            rec["est"][key] = {"baseline": _reported(base, rec), "best": _reported(best, rec),
                               "first_trains": _reported(first, rec),
                               "untaught": _reported(last, rec)}


def _reported(sol: Solution, rec: dict[str, object]
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Wheel loads, their standard errors, each vehicle's and the train's standard error (N)."""
    veh = rec["vehicle"]
    return sol.loads_n, sol.std_n, np.array([
        group_std(sol.cov_band, np.nonzero(veh == k)[0]) for k in range(veh.max() + 1)]), \
        sol.train_std_n


def calibrate(recs: list[dict[str, object]], source: str) -> DynamicTable:
    """The dynamic table from passages whose static loads are known (`run_site`'s): one
    `ZoneTable` per zone and load-cell option the passages were fitted with (the
    10-sleeper zone with both, the longer ones with the realistic cells), each with
    the solver's median noise of its fits (`noise_level_n`: what picks it in use).

    Per kind, speed and estimator, at both levels (axle load, vehicle mass): the mean
    square relative error beyond the fit's variance, each site's errors scaled to the
    reference roughness by its rail's amplitude (`amplitude`), shrunk towards the
    kind's factor times every kind's at that speed (`_shrunk`); the modal estimator's
    only from the vehicles whose modes `static_loads` fitted (the others report the
    constant loads). The errors have heavy tails (a few vehicles near resonance), so a
    root mean square would make 2 sigma cover nearly everything else: each level's
    table is scaled, speed by speed, by the factor that makes 95 % of the calibration's
    axles (vehicles) at that speed lie within 2 sigma of the table, each vehicle with
    the estimator `weigh_dynamic` would take (`_coverage_factor`). Then the correlation
    of the axles' errors between two vehicles of one kind in a train, and the second
    moment of the reference axles' errors on the table's scale (`ZoneTable.ref_ms`)."""
    speeds = tuple(sorted({float(r["speed_mps"]) for r in recs}))
    keys = sorted({key for r in recs for key in r["fits"]}, key=lambda k: (k[1], k[0]))
    zones: dict[int, list[ZoneTable]] = {}
    for key in keys:
        zones.setdefault(key[1], []).append(
            _zone_table([r for r in recs if key in r["fits"]], key, speeds))
    return DynamicTable(speeds, {n: tuple(sorted(z, key=lambda t: t.noise_n))
                                 for n, z in zones.items()}, source=source)


def cross_validate(sites: list[list[dict[str, object]]]) -> None:
    """Weigh every site (`weigh_site`) with a table calibrated on the other sites, of the
    other parity of site seed (2-fold cross-validation): out-of-sample figures from any
    sites, the table's own training sites among them. Each fold's table is made from
    half the sites, so its cells are noisier than a table of all of them.

    Raises SystemExit when a fold would lack a rail class (at least one site of each
    class of each parity is needed)."""
    folds = [[s for s in sites if int(s[0]["site"]) % 2 == par] for par in (0, 1)]
    for par, fold in enumerate(folds):
        have = {s[0]["rail_class"] for s in fold}
        if not set(RAIL_CLASSES) <= have:
            raise SystemExit(f"wim-bench field: --cross-validate: no site of "
                             f"{sorted(set(RAIL_CLASSES) - have)} with an "
                             f"{('even', 'odd')[par]} seed (each fold needs both rails)")
    for par in (0, 1):
        table = calibrate([r for s in folds[1 - par] for r in s], "cross-validation fold")
        for site in folds[par]:
            weigh_site(site, table)


@dataclass(frozen=True, eq=False)
class _Row:
    """One calibration passage: static loads q (N), vehicle of each axle, kinds, speed,
    the rail's amplitude, the reference axles, the vehicles whose modes were fitted, and
    per estimator the axles' relative errors and fit variances, the axles' unsprung
    masses (kg per rail) and the constant fit's covariance (N^2: the noise's, what either
    estimator's errors are reckoned beyond, `weigh_dynamic`)."""

    q: np.ndarray
    veh: np.ndarray
    kinds: list[str]
    v: float
    scale: float
    loco: np.ndarray
    modal: np.ndarray
    profile: np.ndarray
    errs: dict[str, tuple[np.ndarray, np.ndarray]]
    mu: np.ndarray
    fit_cov: np.ndarray

    def chosen(self, k: int, vehicle_table: dict[str, dict[str, tuple[float, ...]]],
               speeds: tuple[float, ...], rail_known: bool = True) -> str:
        """The estimator `weigh_dynamic` takes for vehicle ``k`` at the rail's amplitude:
        the smaller expected mass error (fit variance + table) of those that weighed it
        (`choose_estimator`), the profile fit given the site's rail or, not
        ``rail_known`` (a site's first fast trains), alone."""
        j, m = speeds.index(self.v), self.veh == k
        cost = {e: _mass_error(self.errs[e][0][m], self.errs[e][1][m], self.q[m])[1]
                + (self.scale * vehicle_table[self.kinds[k]][e][j]) ** 2
                if e in vehicle_table[self.kinds[k]] and e in self.errs else math.inf
                for e in TABLE_ESTIMATORS}
        alone = not rail_known or "profile" not in self.errs
        return choose_estimator(cost, bool(self.modal[k]), None if not self.profile[k]
                                else "profile_alone" if alone else "profile")


def _zone_table(recs: list[dict[str, object]], key: tuple[str, int],
                speeds: tuple[float, ...]) -> ZoneTable:
    """`calibrate`'s table of one (load cell, zone) ``key``."""
    acc: dict[str, dict[tuple[str, float, str], list[np.ndarray]]] = {lv: {} for lv in LEVELS}
    rows = []
    noise = []
    energy: dict[tuple[str, float], list[tuple[float, float]]] = {}
    for r in recs:
        sol, st = r["fits"][key]
        noise.append(noise_level_n(sol))
        fits: dict[str, np.ndarray | None] = {}
        if key[1] == ZONES[0]:
            rail = getattr(st, "profile_rail", True)  # (fits saved before it was kept)
            # the fit given the site's rail, and the same fit alone (`_with_site_rail`
            # keeps it; a fit that was not given the rail is its own)
            fits = {"profile": st.profile_loads_n if rail else None,
                    "profile_alone": r.get("profile_alone_n", {}).get(
                        key[0], None if rail else st.profile_loads_n)}
        row = _passage_row(r, sol, st, fits)
        for est, (xs, f2s) in row.errs.items():
            for k, kind in enumerate(row.kinds):
                if est == "modes" and not st.modal[k]:
                    continue
                m = row.veh == k
                x, f2 = xs[m], f2s[m]
                xm, fm2 = _mass_error(x, f2, row.q[m])
                acc["axle"].setdefault((kind, row.v, est), []).append((x**2 - f2) / row.scale**2)
                acc["vehicle"].setdefault((kind, row.v, est), []).append(
                    np.array([(xm**2 - fm2) / row.scale**2]))
        for kind, e in zip(row.kinds, st.energy, strict=True):
            if np.isfinite(e):
                energy.setdefault((kind, row.v), []).append((row.scale**2, float(e)))
        rows.append(row)
    # the same passages weighed as a site's first fast trains before any slow one
    untaught = [_passage_row(r, sol_u, st_u, {"profile_alone": st_u.profile_loads_n})
                for r in recs if key[1] == ZONES[0] and key[0] in r.get("untaught", {})
                for sol_u, st_u in (r["untaught"][key[0]],)]
    levels = {lv: _shrunk(acc[lv], speeds) for lv in LEVELS}
    choice = levels["vehicle"]  # the coverage factors scale every estimator alike
    for lv in LEVELS:
        c = [_coverage_factor([r for r in rows if r.v == v], levels[lv], choice, speeds, lv)
             for v in speeds]
        levels[lv] = {kind: {e: tuple(cj * x for cj, x in zip(c, t, strict=True))
                             for e, t in ests.items()}
                      for kind, ests in levels[lv].items()}
    table = {kind: {e: {lv: levels[lv][kind][e] for lv in LEVELS} for e in TABLE_ESTIMATORS
                    if e in levels["axle"][kind]}
             for kind in levels["axle"]}
    vehicle_table = {k: {e: t["vehicle"] for e, t in ests.items()} for k, ests in table.items()}
    common, common_rel, gain = _common(rows, vehicle_table, speeds)
    return ZoneTable(table, _kind_rho(rows, table, vehicle_table, speeds, common, common_rel,
                                      gain),
                     float(np.median(noise)), _ref_ms(rows, table, vehicle_table, speeds),
                     _energy_table(energy, speeds), common, common_rel, gain,
                     _common_alone(rows, vehicle_table, speeds, common, gain)
                     if key[1] == ZONES[0] else (),
                     *(_common_untaught(untaught, vehicle_table, speeds, common, gain)
                       if untaught else ((), ())))


def _passage_row(rec: dict[str, object], sol: Solution, st: StaticSolution,
                 profile_fits: dict[str, np.ndarray | None]) -> _Row:
    """A calibration passage (``rec``) of the solver's constant loads ``sol``, their modal
    fit ``st`` and its rail profile fits (`Estimator` -> loads; None: ``st``'s own where
    the fit has no other, else the passage has no such fit): each estimator's errors
    beyond the constant fit's variance, the noise's (`weigh_dynamic`); a vehicle the
    profile fit did not weigh, or a passage below its speed, has the constant loads for
    it."""
    scale, veh, q, v = (amplitude(str(rec["rail_class"])), rec["vehicle"], rec["static_n"],
                        float(rec["speed_mps"]))
    kinds = [vehicle_kind(vt, 2.0 * float(sol.loads_n[veh == k].sum()) / (G_MPS2 * 1e3))
             for k, vt in enumerate(rec["types"])]
    f2s = sol.std_n**2 / q**2
    errs = {"constant": (sol.loads_n / q - 1.0, f2s), "modes": (st.loads_n / q - 1.0, f2s)}
    profiled = np.array([st.profile_for(k) for k in range(len(kinds))])
    for est, p in profile_fits.items():
        if p is None and st.profile_loads_n is not None:
            continue  # (this passage has no such fit)
        loads = np.where(profiled[veh], sol.loads_n if p is None else p, sol.loads_n)
        errs[est] = (loads / q - 1.0, f2s)
    return _Row(q, veh, kinds, v, scale, np.asarray(rec["loco"]), st.modal, profiled, errs,
                _unsprung(rec), band_full(sol.cov_band))


def _unsprung(rec: dict[str, object]) -> np.ndarray:
    """(n_axles,) the unsprung mass of each axle on one rail (kg), of its vehicle's type."""
    return unsprung_per_axle_kg([catalogue_vehicle(vt) for vt in rec["types"]], rec["vehicle"])


def _chosen_errors(row: _Row, vehicle_table: dict, speeds: tuple[float, ...],
                   rail_known: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Each axle's error (N) with the estimator `weigh_dynamic` would take for its vehicle
    (`_Row.chosen`), and the fit's covariance of those errors (N^2: the constant fit's,
    `_Row.fit_cov`)."""
    x = np.zeros(row.veh.size)
    for k in range(len(row.kinds)):
        m = row.veh == k
        x[m] = row.errs[row.chosen(k, vehicle_table, speeds, rail_known)][0][m] * row.q[m]
    return x, row.fit_cov


def _pair_products(rows: list[_Row], vehicle_table: dict, speeds: tuple[float, ...], v: float,
                   rail_known: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """At speed ``v``, over every pair of axles of two vehicles of different kinds in one
    train: the regressors of `_common` (m_i m_j a^2 in kg^2, Q_i Q_j a^2 and Q_i Q_j in
    N^2: (n_pairs, 3)) and the products of the axles' errors beyond the fit's covariance
    (N^2, (n_pairs,)), each vehicle with the estimator `_Row.chosen` takes."""
    cols: list[np.ndarray] = [np.zeros((0, 3))]
    prods: list[np.ndarray] = [np.zeros(0)]
    for row in (r for r in rows if r.v == v):
        x, fit = _chosen_errors(row, vehicle_table, speeds, rail_known)
        kind_of = np.array(row.kinds)[row.veh]
        pair = np.triu(kind_of[:, None] != kind_of[None, :], 1)
        qq = np.outer(row.q, row.q)[pair]
        cols.append(np.column_stack([np.outer(row.mu, row.mu)[pair] * row.scale**2,
                                     qq * row.scale**2, qq]))
        prods.append((np.outer(x, x) - fit)[pair])
    return np.concatenate(cols), np.concatenate(prods)


def _common(rows: list[_Row], vehicle_table: dict, speeds: tuple[float, ...]
            ) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """Per speed, what is common to every axle of a train (`ZoneTable`): the rms common
    acceleration of the wheelsets on the reference rail (m/s^2, ``common``), the rms
    relative error common to its loads on the reference rail (1, ``common_rel``) and the
    site model's rms gain error on any rail (1, ``gain``). Every pair of axles of two
    vehicles of different kinds has E[X_i X_j] = m_i m_j (a A)^2 + Q_i Q_j ((a C)^2 + s^2)
    beyond the fit's covariance (X the errors in N, m the unsprung masses, a the rail's
    amplitude, Q the static loads): A^2, C^2 and s^2 are the non-negative least squares
    of those products on the three regressors (`_pair_products`; the two rails'
    amplitudes tell C from s)."""
    parts: list[tuple[float, float, float]] = []
    for v in speeds:
        a, prods = _pair_products(rows, vehicle_table, speeds, v)
        x = _scaled_nnls(a, prods) if a.shape[0] else np.zeros(3)
        parts.append(tuple(float(np.sqrt(max(u, 0.0))) for u in x))
    common, common_rel, gain = zip(*parts, strict=True)
    return common, common_rel, gain


def _scaled_nnls(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Non-negative least squares of ``b`` on the columns of ``a``, each scaled to unit
    norm first: m_i m_j (kg^2) and Q_i Q_j (N^2) columns are 10 orders apart."""
    norm = np.maximum(np.sqrt(np.sum(a**2, axis=0)), 1e-300)
    return nnls(a / norm, b)[0] / norm


def _cold_products(rows: list[_Row], vehicle_table: dict, speeds: tuple[float, ...], j: int,
                   common: tuple[float, ...], gain: tuple[float, ...]
                   ) -> tuple[np.ndarray, np.ndarray]:
    """`_pair_products` at speed ``speeds[j]`` of fits without the site's rail, the
    products less the learnt A (``common``) and s (``gain``) parts: what such fits add."""
    a, prods = _pair_products(rows, vehicle_table, speeds, speeds[j], rail_known=False)
    return a, prods - a[:, 0] * common[j] ** 2 - a[:, 2] * gain[j] ** 2


def _common_alone(rows: list[_Row], vehicle_table: dict, speeds: tuple[float, ...],
                  common: tuple[float, ...], gain: tuple[float, ...]) -> tuple[float, ...]:
    """Per speed, C of a site's first fast trains (``ZoneTable.common_rel_alone``): the
    relative error common to a train's loads when its profile fits had none of the site's
    rail. Not knowing the rail adds an error the rail makes, so ``common`` (A) and
    ``gain`` (s) stay `_common`'s and C^2 is the non-negative least squares of the
    products of those fits' errors, less the A and s parts, on Q_i Q_j a^2."""
    out = []
    for j in range(len(speeds)):
        a, rest = _cold_products(rows, vehicle_table, speeds, j, common, gain)
        den = float(a[:, 1] @ a[:, 1])
        out.append(math.sqrt(max(float(a[:, 1] @ rest) / den, 0.0)) if den > 0 else 0.0)
    return tuple(out)


def _common_untaught(rows: list[_Row], vehicle_table: dict, speeds: tuple[float, ...],
                     common: tuple[float, ...], gain: tuple[float, ...]
                     ) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Per speed, C and s of the fast trains a site weighs before it has learnt its track
    (``ZoneTable.common_rel_untaught``, ``gain_untaught``; ``rows``: such passages, each on
    its own site fit with its profile fit alone): the site fit takes part of the bounce
    for the track, which grows with the rail's roughness, and errs beyond the learnt
    site's on any rail. A (``common``) and the learnt s (``gain``) stay `_common`'s; C^2
    and s^2 are the non-negative least squares of the products of the errors, less
    those parts, on Q_i Q_j a^2 and Q_i Q_j (the two rails' amplitudes tell them apart).
    A speed without such passages (a site learns from its trains there) takes the first
    faster speed's."""
    parts: dict[float, tuple[float, float]] = {}
    for j, v in enumerate(speeds):
        a, rest = _cold_products(rows, vehicle_table, speeds, j, common, gain)
        if not a.shape[0]:
            continue
        x = _scaled_nnls(a[:, 1:], rest)
        parts[v] = (math.sqrt(max(float(x[0]), 0.0)), math.sqrt(max(float(x[1]), 0.0)))
    filled = [parts[min((u for u in parts if u >= v), default=max(parts))] for v in speeds]
    c, g = zip(*filled, strict=True)
    return tuple(c), tuple(g)


def _energy_table(acc: dict[tuple[str, float], list[tuple[float, float]]],
                  speeds: tuple[float, ...]) -> dict[str, dict[str, tuple[float, ...]]]:
    """Per kind and speed, the parts of the modal energy E[e] = a^2 D + N (a the rail's
    amplitude): least squares of the vehicles' energies on a^2 (two or more rails), N
    clipped at 0 (then D the mean of e / a^2); a cell without vehicles takes the
    pooled D and N of every kind at that speed, times the kind's mean ratio to them."""
    def fit(pts: list[tuple[float, float]]) -> tuple[float, float]:
        a2, e = (np.array(x) for x in zip(*pts, strict=True))
        if np.ptp(a2) > 0:
            d, n = np.polyfit(a2, e, 1)
            if d > 0 and n >= 0:
                return float(d), float(n)
        return float(np.mean(e / a2)), 0.0

    kinds = sorted({k for k, _ in acc})
    pooled = {v: fit([x for (k, u), pts in acc.items() if u == v for x in pts]) for v in speeds
              if any(u == v for _, u in acc)}
    out = {}
    for kind in kinds:
        cells = {v: fit(acc[kind, v]) for v in speeds if (kind, v) in acc}
        factor = float(np.exp(np.mean([np.log(cells[v][0] / pooled[v][0]) for v in cells])))
        out[kind] = {"dynamic": tuple(cells[v][0] if v in cells else factor * pooled[v][0]
                                      for v in speeds),
                     "noise": tuple(cells[v][1] if v in cells else factor * pooled[v][1]
                                    for v in speeds)}
    return out


def _standardised(row: _Row, table: dict, vehicle_table: dict, speeds: tuple[float, ...]
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each axle's error over its table error at the rail's amplitude, with the estimator
    `weigh_dynamic` would take, its fit variance on that scale, and that table error
    (`_table_errors`)."""
    t = _table_errors(row, table, vehicle_table, speeds)
    z, f2 = np.zeros(row.veh.size), np.zeros(row.veh.size)
    for k in range(len(row.kinds)):
        m = row.veh == k
        est = row.chosen(k, vehicle_table, speeds)
        z[m], f2[m] = row.errs[est][0][m] / t[m], row.errs[est][1][m] / t[m] ** 2
    return z, f2, t


def _table_errors(row: _Row, table: dict, vehicle_table: dict, speeds: tuple[float, ...],
                  estimator: str | None = None) -> np.ndarray:
    """(n_axles,) each axle's table error at the rail's amplitude (relative), of
    ``estimator`` or, when None, of the one `weigh_dynamic` would take for its vehicle."""
    j = speeds.index(row.v)
    ests = [estimator or row.chosen(k, vehicle_table, speeds) for k in range(len(row.kinds))]
    return np.array([table[row.kinds[k]][ests[k]]["axle"][j] for k in row.veh]) * row.scale


def _ref_ms(rows: list[_Row], table: dict, vehicle_table: dict, speeds: tuple[float, ...]
            ) -> float:
    """Mean of (x^2 - f^2) / (a T)^2 over the reference axles (`ZoneTable.ref_ms`), of their
    constant loads (what `weigh_learning` learns from)."""
    z2 = []
    for row in rows:
        t = _table_errors(row, table, vehicle_table, speeds, "constant")
        x, f2 = row.errs["constant"]
        z2.append(((x**2 - f2) / t**2)[row.loco])
    both = np.concatenate(z2)
    return float(np.clip(both.mean(), 0.1, 10.0)) if both.size else 1.0


def _kind_rho(rows: list[_Row], table: dict, vehicle_table: dict, speeds: tuple[float, ...],
              common: tuple[float, ...], common_rel: tuple[float, ...],
              gain: tuple[float, ...]) -> float:
    """Correlation of the axles' errors between two vehicles of one kind in one train: the
    mean product of their errors, each over its table error, less the train's common
    parts (``common``, ``common_rel``, ``gain``: `_common`), over the mean square beyond
    the fit's variance (the noise is independent between vehicles)."""
    pairs, square = [], []
    for row in rows:
        z, f2, t = _standardised(row, table, vehicle_table, speeds)
        kind_of = np.array(row.kinds)[row.veh]
        other = (row.veh[:, None] != row.veh[None, :]) & (kind_of[:, None] == kind_of[None, :])
        j = speeds.index(row.v)
        c = row.scale * common[j] * row.mu / (row.q * t)
        g = np.hypot(row.scale * common_rel[j], gain[j]) / t
        pairs.append((np.outer(z, z) - np.outer(c, c) - np.outer(g, g))[other])
        square.append(z**2 - f2)
    both = np.concatenate(pairs)
    return float(np.clip(both.mean() / np.concatenate(square).mean(), 0.0, 1.0)) \
        if both.size else 0.0


SHRINK_VEHICLES = 3.0  # the prior of a table cell is worth this many vehicles
TABLE_FLOOR = 5e-4  # no kind is known better than this (relative, the model's floor)


def _shrunk(acc: dict[tuple[str, float, str], list[np.ndarray]], speeds: tuple[float, ...]
            ) -> dict[str, dict[str, tuple[float, ...]]]:
    """Each (kind, speed, estimator) cell's rms error, shrunk towards the kind's factor
    times every kind's mean square at that speed (a cell holds a few vehicles; an empty
    one takes that prior): T^2 = (n ms + n0 s_kind^2 ms_v) / (n + n0), n vehicles."""
    def ms(cells: list[np.ndarray]) -> float:
        return float(np.mean(np.concatenate(cells))) if cells else float("nan")

    kinds = sorted({k for k, _, _ in acc})
    out: dict[str, dict[str, tuple[float, ...]]] = {k: {} for k in kinds}
    for est in (e for e in TABLE_ESTIMATORS if any(x == e for _, _, x in acc)):
        pooled = {v: ms([a for (k, u, e), c in acc.items() if u == v and e == est for a in c])
                  for v in speeds}
        for kind in kinds:
            cells = {v: acc.get((kind, v, est), []) for v in speeds}
            n = {v: len(c) for v, c in cells.items()}
            ratio = [n[v] * ms(cells[v]) / pooled[v] for v in speeds if n[v] and pooled[v] > 0]
            factor = max(sum(ratio) / max(sum(n.values()), 1), 0.0)
            out[kind][est] = tuple(
                float(np.sqrt(max((n[v] * (ms(cells[v]) if n[v] else 0.0)
                                   + SHRINK_VEHICLES * factor * pooled[v])
                                  / (n[v] + SHRINK_VEHICLES), TABLE_FLOOR**2)))
                for v in speeds)
    return out


def _mass_error(x: np.ndarray, f2: np.ndarray, q: np.ndarray) -> tuple[float, float]:
    """A vehicle's relative mass error and fit variance from its axles' (relative)."""
    return float(x @ q / q.sum()), float(f2 @ q**2 / q.sum() ** 2)


def _coverage_factor(rows: list[_Row], level_table: dict[str, dict[str, tuple[float, ...]]],
                     vehicle_table: dict[str, dict[str, tuple[float, ...]]],
                     speeds: tuple[float, ...], level: str) -> float:
    """The factor c on the table after which 95 % of the calibration's axles (or vehicle
    masses) lie within 2 sqrt(fit variance + (c T a)^2) of the truth, a the site's
    amplitude, each vehicle with the estimator `weigh_dynamic` would take (bisection)."""
    x_all, f_all, t_all = [], [], []
    for row in rows:
        j = speeds.index(row.v)
        for k, kind in enumerate(row.kinds):
            est = row.chosen(k, vehicle_table, speeds)
            m = row.veh == k
            x, f2 = row.errs[est][0][m], row.errs[est][1][m]
            if level == "vehicle":
                x, f2 = (np.array([a]) for a in _mass_error(x, f2, row.q[m]))
            x_all.append(x)
            f_all.append(f2)
            t_all.append(np.full(x.size, level_table[kind][est][j] * row.scale))
    x, f2, t = (np.concatenate(a) for a in (x_all, f_all, t_all))
    lo, hi = 0.05, 20.0
    for _ in range(60):
        c = np.sqrt(lo * hi)
        inside = np.mean(np.abs(x) <= 2.0 * np.sqrt(f2 + (c * t) ** 2))
        lo, hi = (c, hi) if inside < 0.95 else (lo, c)
    return float(np.sqrt(lo * hi))


def amplitude(rail_class: str) -> float:
    """A rail's profile amplitude relative to the reference's (same spectral shape)."""
    return float(np.sqrt(psd_function(rail_class)(1.0) / psd_function(REFERENCE_PSD)(1.0)))


# --- statistics -----------------------------------------------------------------------------


def _errors(recs: list[dict[str, object]], key: tuple[str, int], estimator: str
            ) -> dict[str, np.ndarray]:
    """Pooled errors (%) of ``estimator`` on (load cell, zone) ``key`` over ``recs``."""
    axle, wagon, train, inside, phys, w_inside, t_inside = [], [], [], [], [], [], []
    w_site = []
    for r in recs:
        q = r["static_n"]
        est, std, vstd, tstd = r["est"][key][estimator]
        axle.append((est / q - 1.0) * 100.0)
        inside.append(np.abs(est - q) <= 2.0 * std)
        phys.append((r["zone_mean_n"][key[1]] / q - 1.0) * 100.0)
        veh = r["vehicle"]
        for k in np.unique(veh[~r["loco"]]):
            m = veh == k
            wagon.append((est[m].sum() / q[m].sum() - 1.0) * 100.0)
            w_inside.append(abs(est[m].sum() - q[m].sum()) <= 2.0 * vstd[k])
            w_site.append(r["site"])
        train.append((est.sum() / q.sum() - 1.0) * 100.0)
        t_inside.append(abs(est.sum() - q.sum()) <= 2.0 * tstd)
    return {"axle": np.abs(np.concatenate(axle)), "wagon": np.abs(np.array(wagon)),
            "train": np.abs(np.array(train)), "inside": np.concatenate(inside),
            "physics": np.abs(np.concatenate(phys)), "wagon_inside": np.array(w_inside),
            "train_inside": np.array(t_inside), "inside_by_train": inside,
            "wagon_site": np.array(w_site)}


def _stats(e: dict[str, np.ndarray]) -> dict[str, float]:
    return {"axle_error_pct_p95": float(np.percentile(e["axle"], 95)),
            "wagon_mass_error_pct_p95": float(np.percentile(e["wagon"], 95)),
            "train_mass_error_pct_p95": float(np.percentile(e["train"], 95)),
            "coverage_2sigma": float(np.mean(e["inside"])),
            "coverage_2sigma_se": _cluster_se(e["inside_by_train"]),
            "wagon_coverage_2sigma": float(np.mean(e["wagon_inside"])),
            "train_coverage_2sigma": float(np.mean(e["train_inside"])),
            "physics_axle_error_pct_p95": float(np.percentile(e["physics"], 95)),
            "axles": int(e["axle"].size), "wagons": int(e["wagon"].size)}


def _floors(recs: list[dict[str, object]], key: tuple[str, int]) -> dict[str, np.ndarray]:
    """Per wagon (%, of its static mass): the standard errors the noise alone leaves
    (``constant``, ``modes``: `noise_floor`), the modal model's Bayesian bound for the
    bounce's own variance (``bounce``, `bounce_rel`; absent from fits saved before it),
    the error of the modal fit of every vehicle, before the significance gate
    (``modes_all``), and of the rail profile fit where it ran (``profile``)."""
    out: dict[str, list[float]] = {"constant": [], "modes": [], "bounce": [], "modes_all": [],
                                   "profile": []}
    for r in recs:
        q, veh = r["static_n"], r["vehicle"]
        st = r["fits"][key][1]
        for k in np.unique(veh[~r["loco"]]):
            mass = float(q[veh == k].sum())
            for est in ("constant", "modes", "bounce"):
                if est in r["floor"][key]:
                    out[est].append(100.0 * float(r["floor"][key][est][k]) / mass)
            for name, loads in (("modes_all", st.modal_loads_n),
                                ("profile", getattr(st, "profile_loads_n", None))):
                if loads is not None:  # (fits saved before the profile fit have none)
                    out[name].append(100.0 * abs(float(loads[veh == k].sum()) / mass - 1.0))
    return {k: np.array(v) for k, v in out.items()}


def gaussian_p95(std: np.ndarray) -> float:
    """95th percentile of |e| pooled over draws e_i ~ N(0, std_i^2), one per ``std``:
    the x with mean_i P(|e_i| > x) = 0.05 (bisection)."""
    s = np.asarray(std, dtype=float)
    s = s[s > 0]
    if not s.size:
        return 0.0
    lo, hi = 0.0, 4.0 * float(s.max())
    for _ in range(60):
        x = 0.5 * (lo + hi)
        lo, hi = (x, hi) if np.mean(erfc(x / (np.sqrt(2.0) * s))) > 0.05 else (lo, x)
    return 0.5 * (lo + hi)


def bounds(doc: dict[str, dict[str, dict]], recs: list[dict[str, object]],
           speeds: Sequence[float]) -> dict[str, dict[str, object]]:
    """Per case, the goal (best's wagon p95 <= 0.5 x baseline's) against what the load
    cells' noise alone allows: the wagon p95 of the constant-load model's Cramér-Rao
    bound (the floor of any estimator; `noise_floor`), of the modal fit's posterior at
    its prior (the floor of that fit) and of the modal model's posterior for amplitudes
    of the bounce's own size (``bounce``: the Bayesian bound of any estimator that does
    not know the bounce beyond its variance, `bounce_rel`), each the p95 of the wagons'
    Gaussian errors of those standard errors (`gaussian_p95`); and what the modal fit of
    every vehicle (ungated) and the rail profile fit of every vehicle achieved.

    And how sure the case is of its ratio, best's wagon p95 over the baseline's
    (``wagon_p95_ratio``), and of the ratio no linear unbiased estimator goes below, the
    noise floor's p95 over the baseline's (``wagon_p95_ratio_noise_floor``): each with
    its 90 % interval over the case's sites (`resampling.site_bootstrap`; null with
    fewer than 2 sites)."""
    out = {}
    for rc in RAIL_CLASSES:
        for v in speeds:
            sel = [r for r in recs if r["rail_class"] == rc and r["speed_mps"] == v]
            for lc in LOAD_CELLS:
                case = f"{rc}/{v:g}/{lc}"
                f = _floors(sel, (lc, 10))
                base = doc["baseline"][case]["wagon_mass_error_pct_p95"]
                best = doc["best"][case]["wagon_mass_error_pct_p95"]
                floor_c, floor_m = gaussian_p95(f["constant"]), gaussian_p95(f["modes"])
                floor_b = gaussian_p95(f["bounce"]) if f["bounce"].size else float("nan")
                out[case] = {
                    "baseline_wagon_p95": base, "goal_wagon_p95": 0.5 * base,
                    "best_wagon_p95": best,
                    **_ratio_intervals(sel, (lc, 10), f["constant"]),
                    "wagon_noise_floor_pct_p95": floor_c,
                    "wagon_modal_floor_pct_p95": floor_m,
                    "wagon_bounce_floor_pct_p95": floor_b,
                    **{f"{name}_wagon_error_pct_p95": float(np.percentile(f[name], 95))
                       if f[name].size else float("nan") for name in ("modes_all", "profile")},
                    "goal_above_noise_floor": bool(0.5 * base > floor_c),
                    "goal_above_modal_floor": bool(0.5 * base > floor_m),
                    "goal_above_bounce_floor": bool(not 0.5 * base <= floor_b)}
    return out


def _ratio_intervals(recs: list[dict[str, object]], key: tuple[str, int],
                     floor_pct: np.ndarray) -> dict[str, object]:
    """`bounds`' ratios of one case and their site-bootstrap intervals: best's wagon p95
    over the baseline's, and the noise floor's (``floor_pct``, per wagon in `_errors`'
    order, % of its mass) over the baseline's."""
    best, base = _errors(recs, key, "best"), _errors(recs, key, "baseline")
    sites = best["wagon_site"]
    rows = np.column_stack([best["wagon"], base["wagon"], floor_pct]) \
        if floor_pct.size == sites.size else np.empty((0, 3))
    groups = [rows[sites == s] for s in np.unique(sites)] if rows.size else []

    def ratio(x: np.ndarray) -> float:
        return float(np.percentile(x[:, 0], 95) / np.percentile(x[:, 1], 95))

    def floor_ratio(x: np.ndarray) -> float:
        return gaussian_p95(x[:, 2]) / float(np.percentile(x[:, 1], 95))

    return {"wagon_p95_ratio": ratio(rows) if rows.size else float("nan"),
            "wagon_p95_ratio_ci90": list(site_bootstrap(groups, ratio)),
            "wagon_p95_ratio_noise_floor": floor_ratio(rows) if rows.size else float("nan"),
            "wagon_p95_ratio_noise_floor_ci90": list(site_bootstrap(groups, floor_ratio))}


def _cluster_se(inside: list[np.ndarray]) -> float:
    """Standard error of a pooled coverage whose axles come in trains (clusters): the
    axles of one train share its site, speed and vehicles, so they are not independent
    draws (ratio estimator: sqrt(sum n_t^2 (c_t - c)^2) / N)."""
    n = np.array([x.size for x in inside], dtype=float)
    c_t = np.array([x.mean() for x in inside])
    c = float(np.sum(n * c_t) / n.sum())
    return float(np.sqrt(np.sum(n**2 * (c_t - c) ** 2)) / n.sum()) if n.size > 1 else 0.0


def summarise(recs: list[dict[str, object]], speeds: Sequence[float]) -> dict[str, object]:
    """The JSON document: per estimator and case (rail class x speed x load cell, 10
    sleepers) the statistics, a summary and the zone-length comparison."""
    doc: dict[str, object] = {}
    for est in ESTIMATORS:
        cases = {}
        for rc in RAIL_CLASSES:
            for v in speeds:
                sel = [r for r in recs if r["rail_class"] == rc and r["speed_mps"] == v]
                for lc in LOAD_CELLS:
                    s = _stats(_errors(sel, (lc, 10), est))
                    cases[f"{rc}/{v:g}/{lc}"] = {"rail_class": rc, "speed_mps": v,
                                                 "load_cell": lc, "sites": len(sel), **s}
        doc[est] = cases
    ratio = {k: doc["best"][k]["wagon_mass_error_pct_p95"]
             / doc["baseline"][k]["wagon_mass_error_pct_p95"] for k in doc["best"]}
    fast = [k for k in ratio if doc["best"][k]["speed_mps"] >= 15.0]
    doc["bounds"] = bounds(doc, recs, speeds)
    floor = {k: doc["bounds"][k]["wagon_p95_ratio_noise_floor"] for k in fast
             if math.isfinite(doc["bounds"][k]["wagon_p95_ratio_noise_floor"])}
    cov = [c["coverage_2sigma"] for c in doc["best"].values()]
    zones: dict[str, object] = {}
    for n in ZONES:
        zones[str(n)] = {
            est: {rc: _stats(_errors(
                [r for r in recs if r["rail_class"] == rc and r["speed_mps"] >= 15.0],
                (ZONE_LOAD_CELL, n), est)) for rc in RAIL_CLASSES}
            for est in COMPARED}
    first = doc["first_trains"].values()
    # (below the speeds a site learns from every passage is best's)
    untaught = {k: c for k, c in doc["untaught"].items()
                if c["speed_mps"] > SITE_LEARN_MAX_SPEED_MPS}
    doc["summary"] = {
        "wagon_p95_ratio_max": max(ratio[k] for k in fast),
        "wagon_p95_ratio_max_case": max(fast, key=ratio.get),
        # how sure: that case's ratio over resampled sites, and the largest ratio over the
        # cases >= 15 m/s that the load cells' noise leaves to any linear unbiased estimator
        "wagon_p95_ratio_max_ci90": doc["bounds"][max(fast, key=ratio.get)][
            "wagon_p95_ratio_ci90"],
        "wagon_p95_ratio_noise_floor_max": max(floor.values(), default=None),
        "wagon_p95_ratio_noise_floor_max_case": max(floor, key=floor.get, default=None),
        "wagon_p95_ratio_max_all_speeds": max(ratio.values()),
        "wagon_p95_ratio_worst_case": max(ratio, key=ratio.get),
        "coverage_2sigma_min": min(cov), "coverage_2sigma_max": max(cov),
        "coverage_2sigma_cases_in_goal": sum(COVERAGE_GOAL[0] <= c <= COVERAGE_GOAL[1]
                                             for c in cov),
        "cases": len(cov),
        # a calibrated estimator's coverage is 0.95; with so few trains per case, how many
        # cases could it leave outside the goal by chance alone
        "coverage_2sigma_cases_within_2se_of_095": sum(
            abs(c["coverage_2sigma"] - 0.95) <= 2.0 * c["coverage_2sigma_se"]
            for c in doc["best"].values()),
        "coverage_2sigma_se_median": float(np.median([c["coverage_2sigma_se"]
                                                      for c in doc["best"].values()])),
        "wagon_coverage_2sigma_min": min(c["wagon_coverage_2sigma"]
                                         for c in doc["best"].values()),
        "train_coverage_2sigma_min": min(c["train_coverage_2sigma"]
                                         for c in doc["best"].values()),
        "cases_ge_15_worse_than_baseline": sum(ratio[k] > 1.0 for k in fast),
        # where half the baseline is below what the noise alone leaves (`bounds`)
        "goal_below_noise_floor_cases": [k for k in fast
                                         if not doc["bounds"][k]["goal_above_noise_floor"]],
        "goal_below_modal_floor_cases": [k for k in fast
                                         if not doc["bounds"][k]["goal_above_modal_floor"]],
        "goal_below_bounce_floor_cases": [k for k in fast
                                          if not doc["bounds"][k]["goal_above_bounce_floor"]],
        "baseline_coverage_2sigma_min": min(c["coverage_2sigma"]
                                            for c in doc["baseline"].values()),
        # a site's first fast trains (the rail not known yet): do their error bars hold
        "first_trains_coverage_2sigma_min": min(c["coverage_2sigma"] for c in first),
        "first_trains_coverage_2sigma_max": max(c["coverage_2sigma"] for c in first),
        "first_trains_wagon_coverage_2sigma_min": min(c["wagon_coverage_2sigma"] for c in first),
        "first_trains_train_coverage_2sigma_min": min(c["train_coverage_2sigma"] for c in first),
        # a new site's fast trains before any slow one (flagged site_not_learnt)
        # (None without a speed above those a site learns from)
        "untaught_coverage_2sigma_min": min((c["coverage_2sigma"] for c in untaught.values()),
                                            default=None),
        "untaught_coverage_2sigma_max": max((c["coverage_2sigma"] for c in untaught.values()),
                                            default=None),
        "untaught_wagon_coverage_2sigma_min": min(
            (c["wagon_coverage_2sigma"] for c in untaught.values()), default=None),
        "untaught_train_coverage_2sigma_min": min(
            (c["train_coverage_2sigma"] for c in untaught.values()), default=None),
        "untaught_wagon_p95_ratio_to_best_max": max(
            (c["wagon_mass_error_pct_p95"] / doc["best"][k]["wagon_mass_error_pct_p95"]
             for k, c in untaught.items()), default=None),
        "zones_speeds_ge_15": zones,
    }
    return doc


def write_plot(doc: dict[str, object], speeds: Sequence[float], out_dir: Path) -> Path:
    """Wagon-mass and axle p95 against speed, per rail class (10 sleepers)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, metric, title in ((axes[0], "wagon_mass_error_pct_p95", "wagon mass, p95 (%)"),
                              (axes[1], "axle_error_pct_p95", "axle load, p95 (%)")):
        for rc, ls in zip(RAIL_CLASSES, ("-", "--"), strict=True):
            for est, colour in zip(COMPARED, ("tab:red", "tab:blue"), strict=True):
                for lc, marker in zip(LOAD_CELLS, ("o", "s"), strict=True):
                    vals = [doc[est][f"{rc}/{v:g}/{lc}"][metric] for v in speeds]
                    ax.plot(speeds, vals, ls, color=colour, marker=marker, markersize=4,
                            label=f"{est}, {rc.replace('fra-', 'FRA ')}, {lc} cells")
        ax.set_xlabel("speed (m/s)")
        ax.set_ylabel(title)
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=6)
    fig.suptitle("wim-bench field: model (e) traffic on FRA class 6 / 5 rails, 10 sleepers")
    fig.tight_layout()
    path = out_dir / "field-error-vs-speed.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def print_report(doc: dict[str, object], speeds: Sequence[float]) -> None:
    print("wim-bench field: 95th percentiles (%) of |error| against the static loads, "
          "10 sleepers; coverage = share of axles within 2 reported sigma")
    print(f"{'case':28s}{'physics':>9s}" + "".join(
        f"{e + ' ' + m:>16s}" for e in ESTIMATORS for m in ("axle", "wagon", "train", "cov")))
    for key in doc["baseline"]:
        b = doc["baseline"][key]
        print(f"{key:28s}{b['physics_axle_error_pct_p95']:9.2f}" + "".join(
            f"{doc[e][key][m]:16.3f}" for e in ESTIMATORS
            for m in ("axle_error_pct_p95", "wagon_mass_error_pct_p95",
                      "train_mass_error_pct_p95", "coverage_2sigma")))
    s = doc["summary"]
    print(f"wagon p95 best / baseline, max over cases >= 15 m/s: {s['wagon_p95_ratio_max']:.3f} "
          f"({s['wagon_p95_ratio_max_case']}; all speeds "
          f"{s['wagon_p95_ratio_max_all_speeds']:.3f}, {s['wagon_p95_ratio_worst_case']})")
    lo, hi = s["wagon_p95_ratio_max_ci90"]
    floor = s["wagon_p95_ratio_noise_floor_max"]
    print(f"  over resampled sites, 90 %: {lo:.3f} - {hi:.3f}; the noise floor's ratio, max "
          f"over cases >= 15 m/s: {math.nan if floor is None else floor:.3f} "
          f"({s['wagon_p95_ratio_noise_floor_max_case']})")
    print(f"coverage_2sigma of best: {s['coverage_2sigma_min']:.3f} - "
          f"{s['coverage_2sigma_max']:.3f}, {s['coverage_2sigma_cases_in_goal']} of "
          f"{s['cases']} cases in {COVERAGE_GOAL} (baseline min "
          f"{s['baseline_coverage_2sigma_min']:.3f}); wagons min "
          f"{s['wagon_coverage_2sigma_min']:.3f}, trains min "
          f"{s['train_coverage_2sigma_min']:.3f}; cases >= 15 m/s worse than baseline: "
          f"{s['cases_ge_15_worse_than_baseline']}")
    print(f"coverage_2sigma of first_trains (the rail not known yet): "
          f"{s['first_trains_coverage_2sigma_min']:.3f} - "
          f"{s['first_trains_coverage_2sigma_max']:.3f}; wagons min "
          f"{s['first_trains_wagon_coverage_2sigma_min']:.3f}, trains min "
          f"{s['first_trains_train_coverage_2sigma_min']:.3f}")
    if s["untaught_coverage_2sigma_min"] is not None:
        print(f"coverage_2sigma of untaught (a new site's fast trains before any slow one): "
              f"{s['untaught_coverage_2sigma_min']:.3f} - "
              f"{s['untaught_coverage_2sigma_max']:.3f}; wagons min "
              f"{s['untaught_wagon_coverage_2sigma_min']:.3f}, trains min "
              f"{s['untaught_train_coverage_2sigma_min']:.3f}; wagon p95 up to "
              f"{s['untaught_wagon_p95_ratio_to_best_max']:.2f} x best's")
    print("the goal against the noise alone, wagon p95 (%): baseline, 0.5 x baseline, best, "
          "noise floor (constant loads' CRB), modal fit's floor, the bounce's Bayesian bound, "
          "modal fit ungated")
    for key, b in doc["bounds"].items():
        print(f"  {key:28s}" + "".join(f"{b[m]:8.3f}" for m in (
            "baseline_wagon_p95", "goal_wagon_p95", "best_wagon_p95",
            "wagon_noise_floor_pct_p95", "wagon_modal_floor_pct_p95",
            "wagon_bounce_floor_pct_p95", "modes_all_wagon_error_pct_p95")))
    print(f"cases >= 15 m/s whose goal is below the noise floor: "
          f"{s['goal_below_noise_floor_cases']}; below the modal fit's: "
          f"{s['goal_below_modal_floor_cases']}; below the bounce's bound: "
          f"{s['goal_below_bounce_floor_cases']}")
    print(f"zone length ({ZONE_LOAD_CELL} load cells, speeds >= 15 m/s pooled): "
          "wagon p95 / axle p95 (%)")
    for n, z in s["zones_speeds_ge_15"].items():
        print(f"  {n:>2s} sleepers " + "  ".join(
            f"{e} {k}: {z[e][k]['wagon_mass_error_pct_p95']:.2f} / "
            f"{z[e][k]['axle_error_pct_p95']:.2f}" for e in COMPARED for k in z[e]))
    wall = "not run here (--fits)" if s["campaign_s"] is None else f"{s['campaign_s']:.0f} s wall"
    print(f"campaign {wall}, {s['campaign_cpu_s']:.0f} CPU-s "
          f"({s['sites_per_case']} sites per case, {s['workers']})")


FITS_SCHEMA = "wim/field_fits/1"


def save_fits(path: Path, sites: list[list[dict[str, object]]], cpu_s: float, source: str
              ) -> None:
    """`run_site`'s records of every site (pickle), with how they were made."""
    with open(path, "wb") as fh:
        pickle.dump({"schema": FITS_SCHEMA, "source": source, "cpu_s": cpu_s,
                     "sites": sites}, fh, protocol=pickle.HIGHEST_PROTOCOL)


def load_fits(paths: Sequence[Path]) -> tuple[list[list[dict[str, object]]], float, str]:
    """The sites, the CPU seconds that made them and their sources, of `save_fits` files."""
    sites, cpu, sources = [], 0.0, []
    for path in paths:
        try:
            with open(path, "rb") as fh:
                doc = pickle.load(fh)  # the bench's own files: trusted
        except (OSError, pickle.UnpicklingError, EOFError) as exc:
            raise SystemExit(f"wim-bench field: --fits {path}: cannot read ({exc})") from exc
        if not isinstance(doc, dict) or doc.get("schema") != FITS_SCHEMA:
            raise SystemExit(f"wim-bench field: --fits {path}: not a {FITS_SCHEMA} file")
        sites += doc["sites"]
        cpu += float(doc["cpu_s"])
        sources.append(str(doc["source"]))
    return sites, cpu, "; ".join(sources)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="wim-bench field", description=__doc__.split("\n")[0])
    p.add_argument("--sites", type=int, default=20, help="sites per rail class (>= 1)")
    p.add_argument("--speeds", default=",".join(f"{v:g}" for v in SPEEDS_MPS),
                   help="comma-separated speeds (m/s), each site sees one train at each")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", type=Path, default=None, help="directory for the plot")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                   help="processes of the local Dask cluster (1: in this process)")
    p.add_argument("--scheduler", default=None,
                   help="address of an existing Dask scheduler (tcp://host:port)")
    p.add_argument("--first-site", type=int, default=FIRST_SITE,
                   help="seed of the first site (the table's own sites start at "
                        f"{CALIBRATION_FIRST_SITE})")
    p.add_argument("--table", type=Path, default=None,
                   help="dynamic table for `best` (default: the one shipped)")
    p.add_argument("--calibrate", type=Path, default=None, metavar="FILE",
                   help="write the dynamic table of these sites to FILE instead")
    p.add_argument("--dynamics", choices=("on", "off"), default="on",
                   help="off: model (a) on the same sites with smooth rails, the same trains "
                        "and noise (what the noise alone leaves)")
    p.add_argument("--save-fits", type=Path, default=None, metavar="FILE",
                   help="also keep the sites' fits in FILE (pickle), to weigh or calibrate "
                        "again without simulating")
    p.add_argument("--fits", type=Path, nargs="+", default=None, metavar="FILE",
                   help="the sites' fits from --save-fits files (trusted: pickle) instead "
                        "of simulating; --sites, --speeds, --first-site, --dynamics unused")
    p.add_argument("--cross-validate", action="store_true",
                   help="weigh each site with a table calibrated on the sites of the other "
                        "parity of seed, not the shipped one (out-of-sample figures of any "
                        "sites, the table's own among them)")
    args = p.parse_args(list(sys.argv[1:] if argv is None else argv))
    if args.cross_validate and (args.table or args.calibrate):
        p.error("--cross-validate makes its own tables: not with --table or --calibrate")
    if args.cross_validate and not args.fits and args.sites < 2:
        p.error("--cross-validate needs --sites >= 2 (sites of both seed parities)")
    try:
        speeds = tuple(float(v) for v in args.speeds.split(","))
    except ValueError:
        p.error(f"--speeds: not a list of numbers: {args.speeds!r}")
    if args.sites < 1 or not all(math.isfinite(v) and 1.0 <= v <= 45.0 for v in speeds):
        p.error("--sites must be >= 1 and --speeds within 1-45 m/s")
    first = args.first_site
    t0 = time.perf_counter()
    if args.fits:
        sites, cpu, source = load_fits(args.fits)
        speeds = tuple(sorted({float(r["speed_mps"]) for site in sites for r in site}))
    else:
        for n in ZONES:  # computed once here, read from the disk cache by the workers
            get_basis(basis_config(n))
            get_sensitivity(basis_config(n))
        items = [(rc, first + s, speeds, args.dynamics == "on")
                 for rc in RAIL_CLASSES for s in range(args.sites)]
        with Campaign(args.workers, args.scheduler) as camp:
            sites = camp.map(run_site, items)
            cpu = camp.stats.cpu_s
        source = (f"{args.sites} sites per rail class from seed {first}, speeds "
                  f"{args.speeds}, dynamics {args.dynamics}")
        if args.save_fits:
            save_fits(args.save_fits, sites, cpu, source)
    recs = [r for site in sites for r in site]
    if args.calibrate:
        calibrate(recs, f"wim-bench field --calibrate, {source}").save(args.calibrate)
        print(f"wrote {args.calibrate} ({time.perf_counter() - t0:.0f} s, {cpu:.0f} CPU-s)")
        return 0
    if args.cross_validate:
        cross_validate(sites)
    else:
        table = DynamicTable.load(args.table)
        for site in sites:
            weigh_site(site, table)
    doc = summarise(recs, speeds)
    doc["summary"].update({
        # with --fits nothing was simulated here: the CPU-s are the files' own
        "campaign_s": None if args.fits else time.perf_counter() - t0, "campaign_cpu_s": cpu,
        "sites_per_case": len(sites) // len(RAIL_CLASSES), "fits": source,
        "table": "cross-validated (2 folds by site seed parity)" if args.cross_validate
        else str(args.table or "shipped"),
        "workers": args.scheduler or f"{args.workers} local workers",
        "lead_in_s": lead_in_s(),
        "vehicle_model": None if args.fits else "e" if args.dynamics == "on" else "a"})
    if args.out:
        write_plot(doc, speeds, args.out)
    if args.json:
        print(json_text(doc, indent=1))
    else:
        print_report(doc, speeds)
    return 0
