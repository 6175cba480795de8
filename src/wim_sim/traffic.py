"""A day of traffic: a seeded sequence of trains, each one run through the simulator core.

``plan_traffic(spec)`` draws, from ``spec.seed`` alone, each train's composition
(vehicles of the catalogue, Shimmns wagons empty, loaded or with random axle
loads, passenger coaches), its speed, its noise seed and the gap before the next
train; it is pure (the same spec gives the same plan). ``run_traffic(base, spec)``
turns the plan into scenario overrides of a base scenario (the site, the sensors,
the vehicle model) and yields one ``SimRun`` per train, lazily, each starting
``gap_s`` after the previous train's recording ended, its truth's ``train_id``
the plan's (the acquisition records
from the approach of a train to its departure, as triggered WIM sites do).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wim_sim.errors import ScenarioError
from wim_sim.run import SimRun, run_scenario
from wim_sim.scenario import FREIGHT_TYPES, VEHICLE_TYPES, load_scenario

FREIGHT_LOAD_KINDS = ("empty", "loaded", "random")
# Random freight axle loads (t): from about the tare share to a little above the
# 22.5 t line limit, so that some trains raise overload alarms.
RANDOM_AXLE_LOAD_T = (5.5, 23.5)
FREIGHT_AXLES = 4
# the default draw (an Sgns only when asked for: the plans drawn before it are kept)
DEFAULT_VEHICLE_TYPES = ("shimmns", "passenger_coach", "loco_bobo", "loco_coco")


@dataclass(frozen=True)
class TrafficSpec:
    """How the trains of a day are drawn.

    Attributes
    ----------
    n_trains : number of trains (>= 1); None: endless.
    seed : the one seed of the whole plan.
    vehicles : (min, max) vehicles per train, inclusive.
    speed_mps : (min, max) speed at the site (m/s), uniform.
    gap_s : (min, max) time between the end of one train's recording and the
        start of the next (s), uniform.
    vehicle_types : catalogue types drawn from, uniformly.
    """

    n_trains: int | None = 50
    seed: int = 0
    vehicles: tuple[int, int] = (1, 4)
    speed_mps: tuple[float, float] = (10.0, 25.0)
    gap_s: tuple[float, float] = (30.0, 300.0)
    vehicle_types: tuple[str, ...] = DEFAULT_VEHICLE_TYPES

    def __post_init__(self) -> None:
        if self.n_trains is not None and self.n_trains < 1:
            raise ScenarioError("traffic.n_trains", f"must be >= 1, got {self.n_trains}")
        for name, (lo, hi), floor in (("vehicles", self.vehicles, 1),
                                      ("speed_mps", self.speed_mps, 0.0),
                                      ("gap_s", self.gap_s, 0.0)):
            if not (math.isfinite(lo) and math.isfinite(hi) and floor <= lo <= hi) or (
                    name == "speed_mps" and lo <= 0):
                raise ScenarioError(f"traffic.{name}", f"must be ({floor} <) min <= max, "
                                    f"got ({lo}, {hi})")
        bad = [t for t in self.vehicle_types if t not in VEHICLE_TYPES]
        if not self.vehicle_types or bad:
            raise ScenarioError("traffic.vehicle_types",
                                f"must be a non-empty subset of {VEHICLE_TYPES}, got {bad or '()'}")


@dataclass(frozen=True)
class TrainPlan:
    """One train of the plan: ``overrides`` of the base scenario, then ``gap_s`` of quiet."""

    index: int
    train_id: str
    overrides: Mapping[str, object]
    gap_s: float


def _vehicle(rng: np.random.Generator, kind: str, vehicle_id: str) -> dict[str, object]:
    if kind not in FREIGHT_TYPES:
        return {"type": kind, "id": vehicle_id}
    load = FREIGHT_LOAD_KINDS[rng.integers(len(FREIGHT_LOAD_KINDS))]
    if load != "random":
        return {"type": kind, "id": vehicle_id, "load": load}
    loads = rng.uniform(*RANDOM_AXLE_LOAD_T, size=FREIGHT_AXLES).round(2)
    return {"type": kind, "id": vehicle_id, "axle_loads_t": [float(x) for x in loads]}


def plan_traffic(spec: TrafficSpec) -> tuple[TrainPlan, ...]:
    """The trains of ``spec`` (finite), drawn from ``spec.seed`` only (pure)."""
    if spec.n_trains is None:
        raise ScenarioError("traffic.n_trains", "an endless plan has no tuple: use iter_plans")
    return tuple(iter_plans(spec))


def iter_plans(spec: TrafficSpec) -> Iterator[TrainPlan]:
    """The trains of ``spec`` one by one (endless when ``n_trains`` is None)."""
    rng = np.random.default_rng(spec.seed)
    for i in itertools.count() if spec.n_trains is None else range(spec.n_trains):
        train_id = f"traffic-{spec.seed}-{i:04d}"
        n_veh = int(rng.integers(spec.vehicles[0], spec.vehicles[1] + 1))
        kinds = [spec.vehicle_types[k] for k in rng.integers(len(spec.vehicle_types), size=n_veh)]
        vehicles = [_vehicle(rng, kind, f"{i:04d}-{k}") for k, kind in enumerate(kinds)]
        overrides = {
            "seed": int(rng.integers(2**31 - 1)),
            "train": {"preset": None, "vehicles": vehicles},
            "motion.speed_mps": round(float(rng.uniform(*spec.speed_mps)), 3),
        }
        yield TrainPlan(i, train_id, overrides, float(rng.uniform(*spec.gap_s)))


def run_end_ns(run: SimRun) -> int:
    """Time just after the last recorded sample of ``run`` (ns)."""
    return run.start_ns + round(float(run.sample_t_s[-1]) * 1e9 + 1e9 / run.site.sample_rate_hz)


def run_traffic(
    base: str | Path, spec: TrafficSpec, overrides: Mapping[str, object] | None = None
) -> Iterator[SimRun]:
    """Simulate the trains of ``iter_plans(spec)`` one after the other, lazily.

    Parameters
    ----------
    base : scenario name or path giving the site, sensors and vehicle model.
    spec : the traffic.
    overrides : dotted overrides applied to the base before each train's own.
    """
    start_ns: int | None = None
    for plan in iter_plans(spec):
        train_over = {**(overrides or {}), **plan.overrides}
        if start_ns is not None:
            train_over["start_ns"] = start_ns
        run = run_scenario(load_scenario(base, train_over))
        # The scenario's name stays the base's (it names the site); the train gets its own.
        yield dataclasses.replace(run, truth=dataclasses.replace(run.truth,
                                                                 train_id=plan.train_id))
        start_ns = run_end_ns(run) + round(plan.gap_s * 1e9)
