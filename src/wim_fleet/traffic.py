"""Generated traffic for a network of sites: passage reports as the estimator
writes them (``wim_msgs_py`` records, alarms from ``wim_estimator.alarms``),
and the RFID reads of their wagons, for the tests, the benchmark and a demo.

A fleet of wagons (ids, types, a nominal load per wagon, some with a lateral
offset of their load, a few with a wheel flat that grows over the year)
circulates over the sites, so one wagon has a history across the network.
Loads scatter with the estimator's typical 0.3 % error. Sites with impact
channels (rail shear bridges) report every wheel (``wim/passage_report/3``);
the others report the wheels as not measured.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from wim_estimator.alarms import evaluate
from wim_msgs_py.jsoncodec import to_json
from wim_msgs_py.records import (
    AxleResult,
    GroupResult,
    PassageReport,
    VehicleRead,
    WheelResult,
)
from wim_msgs_py.vocabulary import ImpactStatus, WheelClass

G_MPS2 = 9.80665
WAGON_TYPES = ("Shimmns", "Eanos", "Sgns", "Habbins")
AXLE_OFFSETS_M = (1.8, 3.6, 10.2, 12.0)  # two bogies of two axles, 13.8 m over buffers
WAGON_LENGTH_M = 13.8
WHEEL_CIRCUMFERENCE_M = 2.89  # R = 0.46 m
FLATS_FROM_NS = 1_767_225_600 * 10**9  # 2026-01-01: a flat's length grows from here


@dataclass(frozen=True)
class Wagon:
    """One wagon of the fleet: RFID id, type, gross mass (kg) and lateral load offset
    (share of the axle load moved from the right wheel to the left, 0..1); a wheel
    flat on the left wheel of its axle ``flat_axle`` (place in the wagon, -1: none)
    ``flat_mm`` long on 2026-01-01, growing by ``flat_growth_mm_per_day``."""

    vehicle_id: str
    vehicle_type: str
    mass_kg: float
    lateral_shift: float
    flat_axle: int = -1
    flat_mm: float = 0.0
    flat_growth_mm_per_day: float = 0.0

    def flat_at_m(self, stamp_ns: int) -> float:
        """The flat's length (m) at ``stamp_ns``, 0 for round wheels."""
        if self.flat_axle < 0:
            return 0.0
        days = max(0.0, (stamp_ns - FLATS_FROM_NS) / 86400e9)
        return (self.flat_mm + self.flat_growth_mm_per_day * days) / 1000.0


def make_fleet(n_wagons: int, seed: int = 0) -> tuple[Wagon, ...]:
    """``n_wagons`` wagons; about 3 % overloaded (gross above 90 t), 5 % off-centre and
    2 % (at least one) with a wheel flat of 10-30 mm growing 0.05-0.3 mm a day."""
    rng = np.random.default_rng(seed)
    flats = np.random.default_rng([seed, 1])  # its own stream: the loads stay as they were
    wagons = []
    for i in range(n_wagons):
        mass = rng.uniform(30e3, 88e3) if rng.random() > 0.03 else rng.uniform(92e3, 100e3)
        shift = rng.uniform(0.15, 0.3) if rng.random() < 0.05 else rng.uniform(0.0, 0.03)
        flat = i == 0 or flats.random() < 0.02
        wagons.append(Wagon(
            f"31 80 {4000 + i:04d} {i % 10}", WAGON_TYPES[i % len(WAGON_TYPES)], float(mass),
            float(shift), int(flats.integers(0, 4)) if flat else -1,
            float(flats.uniform(10, 30)) if flat else 0.0,
            float(flats.uniform(0.05, 0.3)) if flat else 0.0))
    return tuple(wagons)


def make_train(site_id: str, index: int, start_ns: int, wagons: tuple[Wagon, ...],
               rng: np.random.Generator, impact_channels: bool = False
               ) -> tuple[PassageReport, tuple[VehicleRead, ...]]:
    """One passage of ``wagons`` over ``site_id`` at ``start_ns``: report and RFID reads;
    with ``impact_channels`` the report measures every wheel of both rails."""
    speed = float(rng.uniform(12.0, 25.0))
    axles, bogies, vehicles, reads = [], [], [], []
    pid = f"{site_id}-{start_ns}-{index}"
    for v, w in enumerate(wagons):
        first = len(axles)
        t0 = start_ns + round(v * WAGON_LENGTH_M / speed * 1e9)
        for k, off in enumerate(AXLE_OFFSETS_M):
            load = w.mass_kg * G_MPS2 / 4 * (1 + rng.normal(0, 0.003))
            left = load * (0.5 + w.lateral_shift / 2)
            axles.append(AxleResult(
                index=first + k, vehicle_index=v, bogie_index=2 * v + k // 2, load_n=load,
                std_n=0.003 * load, speed_mps=speed, stamp_ns=t0 + round(off / speed * 1e9),
                left_n=left, right_n=load - left))
        for b in range(2):
            members = tuple(range(first + 2 * b, first + 2 * b + 2))
            bogies.append(_group("bogie", 2 * v + b, w.vehicle_id, members, axles))
        vehicles.append(_group("vehicle", v, w.vehicle_id, tuple(range(first, first + 4)), axles))
        reads.append(VehicleRead(t0, w.vehicle_id, w.vehicle_type, v, WAGON_LENGTH_M,
                                 AXLE_OFFSETS_M, speed))
    end_ns = axles[-1].stamp_ns + round(2e9)
    report = PassageReport(
        passage_id=pid, site_id=site_id, start_ns=start_ns, end_ns=end_ns, mode="best",
        speed_mps=speed, axles=tuple(axles), bogies=tuple(bogies), vehicles=tuple(vehicles),
        train=_group("train", 0, "", tuple(range(len(axles))), axles),
        fit_rms_n=2500.0, fit_quality=1.0)
    if impact_channels:
        report = replace(report, impact_status=ImpactStatus.MEASURED, wheels=tuple(
            _wheel(a, wagons[a.vehicle_index], rail, rng) for a in axles
            for rail in ("left", "right")))
    return replace(report, alarms=evaluate(report)), tuple(reads)


def _wheel(axle: AxleResult, wagon: Wagon, rail: str, rng: np.random.Generator
           ) -> WheelResult:
    """A wheel as the impact channels read it: a round wheel's peak 2-15 % above its
    static load; a flat's dynamic ratio 1.1 + 40 per metre of flat (±5 %: 2.3 for a
    30 mm flat, in the range the detector sees), three strikes a circumference apart."""
    static = axle.left_n if rail == "left" else axle.right_n
    place = axle.index % len(AXLE_OFFSETS_M)
    flat_m = wagon.flat_at_m(axle.stamp_ns) if rail == "left" and place == wagon.flat_axle \
        else 0.0
    nan = float("nan")
    if flat_m > 0:
        ratio = 1.1 + 40.0 * flat_m * float(rng.normal(1.0, 0.05))
        cls, strikes, spacing = WheelClass.FLAT, 3, WHEEL_CIRCUMFERENCE_M
        length, length_std = flat_m * float(rng.normal(1.0, 0.05)), 0.1 * flat_m
    else:
        ratio = float(rng.uniform(1.02, 1.15))
        cls, strikes, spacing, length, length_std = WheelClass.ROUND, 0, nan, nan, nan
    return WheelResult(axle.index, axle.vehicle_index, wagon.vehicle_id, place, rail, cls,
                       ratio * static, static, ratio, strikes, spacing, length, length_std,
                       float(rng.uniform(0.6, 1.0)))


def _group(kind: str, index: int, vehicle_id: str, members: tuple[int, ...],
           axles: list[AxleResult]) -> GroupResult:
    load = sum(axles[i].load_n for i in members)
    std = float(np.sqrt(sum(axles[i].std_n ** 2 for i in members)))
    return GroupResult(kind, index, vehicle_id, members, load, std)


def site_traffic(site_id: str, n_trains: int, fleet: tuple[Wagon, ...], *, seed: int,
                 start_ns: int = 1_767_225_600 * 10**9, period_s: float = 1800.0,
                 wagons_per_train: tuple[int, int] = (8, 20), impact_channels: bool = False
                 ) -> list[tuple[str, tuple[VehicleRead, ...]]]:
    """``n_trains`` trains over one site, ``period_s`` apart: (report JSON, RFID reads);
    ``impact_channels``: the site has rail shear bridges (every wheel measured)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n_trains):
        n = int(rng.integers(wagons_per_train[0], wagons_per_train[1] + 1))
        picks = rng.choice(len(fleet), size=min(n, len(fleet)), replace=False)
        t = start_ns + round((i + rng.uniform(0, 0.5)) * period_s * 1e9)
        report, reads = make_train(site_id, i, t, tuple(fleet[j] for j in picks), rng,
                                   impact_channels)
        out.append((to_json(report), reads))
    return out
