"""Load limits and the alarms a passage raises against them.

Kinds (``Alarm.kind``) and what they compare:

==========================  =============================================  =========
kind                        value                                          default
==========================  =============================================  =========
``axle_overload``           axle load (N)                                  22.5 t
``wagon_overload``          vehicle gross load (N)                         90 t
``longitudinal_imbalance``  largest / smallest bogie load of one vehicle   3 : 1
``axle_imbalance``          largest / smallest axle load of one bogie      1.5 : 1
``lateral_imbalance``       larger / smaller wheel load of one axle        1.25 : 1
==========================  =============================================  =========

Wheel impacts (``wheel_flat``, `wheel_flat_alarms`, limits `FlatLimits`): per wheel the
peak dynamic force (N), the flat length (m) and the dynamic ratio (peak / static wheel
load) from `wim_estimator.impacts`. Defaults: the US regulator's 2023 safety advisory
(replace a wheel in a shop above 80 kips = 356 kN: ``warn``; remove it from service
above 90 kips = 400 kN: ``error``); the Swedish infrastructure manager's practice
(`FlatLimits.trafikverket`: stop the train above 350 kN, remove a wheel whose tread
damage is longer than 60 mm, both ``error``); 60 mm is also the default length limit
(``error``; ``warn`` from 40 mm) and the dynamic ratio warns above 2 and errs above 3
(our choice: a round wheel on FRA class 5 track stays below 1.5 in ``wim-bench flats``).

Tonnes are converted with g = 9.80665 m/s^2. The 3 : 1 bogie and 1.25 : 1
wheel ratios are the UIC loading guidelines; the 1.5 : 1 axle ratio within a
bogie is our choice (the two axles of a bogie share its pivot load nearly
equally, so 1.5 : 1 already points at a loading or suspension fault).

Vehicle types: ``wagon_overload`` is a wagon's limit; a vehicle whose RFID
``vehicle_type`` is one of ``locomotive_types`` is not a wagon and gets no
``wagon_overload`` (a 126 t Co'Co' locomotive is not a 90 t wagon overloaded);
its axles are held to the axle limit like every other.

Severity: ``error`` when the value exceeds the limit, ``warn`` when it reaches
``warn_fraction`` of the limit (default 95%) without exceeding it. An
exceedance is an ``error`` only when it is sure, ``value - k*std > limit``
(``uncertainty_k = k``); a value above the limit that is not sure is a
``warn``. The default k = 4: a conforming axle exactly at the limit (a loaded
90 t Shimmns carries 22.5 t per axle, the axle limit) raises a false ``error``
with the probability that its error exceeds 4 standard errors, 3.2e-5 for
Gaussian errors of the reported standard error. Lateral imbalance is evaluated
only for axles with both wheel loads.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Protocol

from wim_estimator.errors import ConfigError
from wim_msgs_py.records import G_MPS2, SEVERITIES, Alarm, WheelResult
from wim_msgs_py.vocabulary import AlarmKind, Severity, WheelClass, parse_counter_fault

__all__ = ["AlarmLimits", "FlatLimits", "evaluate", "tonnes_to_n", "wheel_flat_alarms",
           "wheel_subject", "worst_severity"]


def tonnes_to_n(mass_t: float) -> float:
    """Weight (N) of a mass in tonnes, g = 9.80665 m/s^2."""
    return mass_t * 1000.0 * G_MPS2


@dataclass(frozen=True)
class AlarmLimits:
    """Configurable limits (see the module doc for kinds and severities).

    Attributes
    ----------
    axle_load_n : largest permitted axle load (N).
    wagon_gross_n : largest permitted vehicle gross load (N).
    bogie_ratio : largest permitted bogie-to-bogie load ratio within a vehicle (>= 1).
    axle_ratio : largest permitted axle-to-axle load ratio within a bogie (>= 1).
    lateral_ratio : largest permitted wheel-to-wheel load ratio on an axle (>= 1).
    warn_fraction : a value at or above this fraction of its limit warns (0..1].
    uncertainty_k : k of the ``value - k*std > limit`` rule for errors (>= 0).
    locomotive_types : RFID vehicle types that are not wagons (no ``wagon_overload``);
        default the locomotives of the vehicle catalogue (`wim_model.vehicles`).
    """

    axle_load_n: float = tonnes_to_n(22.5)
    wagon_gross_n: float = tonnes_to_n(90.0)
    bogie_ratio: float = 3.0
    axle_ratio: float = 1.5
    lateral_ratio: float = 1.25
    warn_fraction: float = 0.95
    uncertainty_k: float = 4.0
    locomotive_types: tuple[str, ...] = ("loco_bobo", "loco_coco")

    def __post_init__(self) -> None:
        for name in ("axle_load_n", "wagon_gross_n"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"alarms.{name}", f"must be finite and > 0, got {value}")
        for name in ("bogie_ratio", "axle_ratio", "lateral_ratio"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 1):
                raise ConfigError(f"alarms.{name}", f"must be a ratio >= 1, got {value}")
        if not (0 < self.warn_fraction <= 1):
            raise ConfigError(
                "alarms.warn_fraction", f"must be in (0, 1], got {self.warn_fraction}"
            )
        if not (math.isfinite(self.uncertainty_k) and self.uncertainty_k >= 0):
            raise ConfigError("alarms.uncertainty_k", f"must be >= 0, got {self.uncertainty_k}")

    @classmethod
    def from_mapping(cls, values: Mapping[str, float]) -> AlarmLimits:
        """Limits from a parameter mapping (e.g. ROS parameters or YAML).

        Keys are the attribute names, or ``axle_load_t`` / ``wagon_gross_t`` in
        tonnes. Unknown keys raise ``ConfigError`` naming them.
        """
        known = {f.name for f in fields(cls)}
        kwargs: dict[str, object] = {}
        for key, value in values.items():
            if key in ("axle_load_t", "wagon_gross_t"):
                kwargs[key[:-2] + "_n"] = tonnes_to_n(float(value))
            elif key == "locomotive_types":
                kwargs[key] = tuple(str(v) for v in (value or ()))
            elif key in known:
                kwargs[key] = float(value)
            else:
                raise ConfigError(f"alarms.{key}", f"unknown limit, known {sorted(known)}")
        return cls(**kwargs)  # type: ignore[arg-type]


class _Axle(Protocol):
    index: int
    load_n: float
    std_n: float
    left_n: float | None
    right_n: float | None


class _Group(Protocol):
    index: int
    vehicle_id: str
    axles: tuple[int, ...]
    load_n: float
    std_n: float


class ReportLike(Protocol):
    """What `evaluate` reads: a `PassageReport` or anything shaped like it."""

    passage_id: str
    axles: Sequence[_Axle]
    bogies: Sequence[_Group]
    vehicles: Sequence[_Group]
    flags: Sequence[str]


def evaluate(report: ReportLike, limits: AlarmLimits | None = None,
             vehicle_types: Sequence[str] = ()) -> tuple[Alarm, ...]:
    """Every warn or error alarm of a passage, in the order axles, bogies, vehicles, then
    the counter heads its flags name faulty (`counter_alarms`).

    Parameters
    ----------
    report : per axle ``index, load_n, std_n, left_n, right_n``; per bogie and
        vehicle (``GroupResult``) ``index, vehicle_id, axles, load_n, std_n``.
        A bogie belongs to the vehicle whose axles contain its axles. The
        wheel loads' standard errors are taken as ``std_n / sqrt(2)`` each.
    limits : default ``AlarmLimits()``.
    vehicle_types : the RFID type of each vehicle, by vehicle index (empty: unknown,
        every vehicle held to the wagon limits).
    """
    lim = AlarmLimits() if limits is None else limits
    pid = getattr(report, "passage_id", "")
    out: list[Alarm] = []
    by_index = {a.index: a for a in report.axles}

    for a in report.axles:
        out += _check(AlarmKind.AXLE_OVERLOAD, f"axle {a.index}", a.load_n, a.std_n,
                      lim.axle_load_n, "N", lim, pid)
        if a.left_n is not None and a.right_n is not None:
            w_std = a.std_n / math.sqrt(2.0)
            ratio, std = _ratio([a.left_n, a.right_n], [w_std, w_std])
            out += _check(AlarmKind.LATERAL_IMBALANCE, f"axle {a.index}", ratio, std,
                          lim.lateral_ratio, "1", lim, pid)

    for b in report.bogies:
        members = [by_index[i] for i in b.axles if i in by_index]
        if len(members) >= 2:
            ratio, std = _ratio([m.load_n for m in members], [m.std_n for m in members])
            out += _check(AlarmKind.AXLE_IMBALANCE, f"bogie {b.index}", ratio, std,
                          lim.axle_ratio, "1", lim, pid)

    for v in report.vehicles:
        subject = f"vehicle {v.vehicle_id or v.index}"
        vtype = vehicle_types[v.index] if v.index < len(vehicle_types) else ""
        if vtype not in lim.locomotive_types:
            out += _check(AlarmKind.WAGON_OVERLOAD, subject, v.load_n, v.std_n,
                          lim.wagon_gross_n, "N", lim, pid)
        own = [b for b in report.bogies if b.axles and set(b.axles) <= set(v.axles)]
        if len(own) >= 2:
            ratio, std = _ratio([b.load_n for b in own], [b.std_n for b in own])
            out += _check(AlarmKind.LONGITUDINAL_IMBALANCE, subject, ratio, std,
                          lim.bogie_ratio, "1", lim, pid)
    return tuple(out) + counter_alarms(report)


def counter_alarms(report: ReportLike) -> tuple[Alarm, ...]:
    """A warn ``counter_fault`` alarm for every counter head the report's flags name
    (`wim_msgs_py.vocabulary.counter_fault`): weighed from the sound head and the RFID,
    the head wants servicing."""
    out = []
    for flag in getattr(report, "flags", ()):
        fault = parse_counter_fault(flag)
        if fault is not None:
            head, wrong = fault
            out.append(Alarm(
                kind=AlarmKind.COUNTER_FAULT, severity=Severity.WARN,
                subject=f"counter head {head}", value=float(wrong), limit=0.0, unit="1",
                passage_id=getattr(report, "passage_id", ""),
                message=f"counter head {head} missed or doubled {wrong} of the train's "
                        f"{len(report.axles)} axles (against the RFID and the other head); "
                        "weighed without its count"))
    return tuple(out)


def worst_severity(alarms: Sequence[Alarm]) -> str:
    """The highest severity among ``alarms`` (``ok`` when there are none)."""
    return max((a.severity for a in alarms), key=SEVERITIES.index, default="ok")


def _ratio(loads: Sequence[float], stds: Sequence[float]) -> tuple[float, float]:
    """Largest over smallest load and its standard error (first-order propagation).

    A smallest load <= 0 gives an infinite ratio: no plausible load split.
    """
    hi = max(range(len(loads)), key=lambda i: loads[i])
    lo = min(range(len(loads)), key=lambda i: loads[i])
    if loads[lo] <= 0:
        return math.inf, 0.0
    r = loads[hi] / loads[lo]
    rel = math.hypot(stds[hi] / loads[hi], stds[lo] / loads[lo])
    return r, r * rel


def _check(kind: str, subject: str, value: float, std: float, limit: float, unit: str,
           lim: AlarmLimits, passage_id: str) -> list[Alarm]:
    """The alarm (at most one) of ``value`` +- ``std`` against ``limit``."""
    sure = value - lim.uncertainty_k * std > limit
    if value > limit and sure:
        severity, relation = "error", "exceeds"
    elif value >= lim.warn_fraction * limit:
        severity = "warn"
        relation = "may exceed" if value > limit else "is near"
    else:
        return []
    if unit == "N":
        shown = (f"{value / tonnes_to_n(1.0):.2f} t ({value / 1e3:.1f} kN, "
                 f"std {std / 1e3:.1f} kN) {relation} the limit {limit / tonnes_to_n(1.0):.2f} t")
    else:
        shown = f"ratio {value:.3f} : 1 (std {std:.3f}) {relation} the limit {limit:g} : 1"
    return [Alarm(kind=kind, severity=severity, subject=subject, value=float(value),
                  limit=float(limit), unit=unit, message=f"{subject}: {kind}: {shown}",
                  passage_id=passage_id)]


@dataclass(frozen=True)
class FlatLimits:
    """Wheel-impact limits (module doc): each quantity warns above its ``*_warn`` and
    errs above its ``*_error`` limit (N, m, 1)."""

    peak_warn_n: float = 356e3
    peak_error_n: float = 400e3
    length_warn_m: float = 0.040
    length_error_m: float = 0.060
    ratio_warn: float = 2.0
    ratio_error: float = 3.0

    def __post_init__(self) -> None:
        for lo, hi in (("peak_warn_n", "peak_error_n"), ("length_warn_m", "length_error_m"),
                       ("ratio_warn", "ratio_error")):
            a, b = getattr(self, lo), getattr(self, hi)
            if not (math.isfinite(a) and math.isfinite(b) and 0 < a <= b):
                raise ConfigError(f"alarms.{lo}", f"needs 0 < {lo} <= {hi}, got {a}, {b}")

    @classmethod
    def trafikverket(cls) -> FlatLimits:
        """Stop above a 350 kN peak, remove a wheel with tread damage over 60 mm."""
        return cls(peak_warn_n=350e3, peak_error_n=350e3, length_warn_m=0.060,
                   length_error_m=0.060)

    @classmethod
    def from_mapping(cls, values: Mapping[str, float]) -> FlatLimits:
        """Limits from a parameter mapping; unknown keys raise ``ConfigError``."""
        known = {f.name for f in fields(cls)}
        bad = sorted(set(values) - known)
        if bad:
            raise ConfigError(f"alarms.{bad[0]}", f"unknown limit, known {sorted(known)}")
        return cls(**{k: float(v) for k, v in values.items()})


def wheel_flat_alarms(impacts: Sequence[WheelResult], limits: FlatLimits | None = None,
                      passage_id: str = "") -> tuple[Alarm, ...]:
    """One ``wheel_flat`` alarm per wheel that is not round and reaches a limit: the
    worst of its peak force, flat length and dynamic ratio (module doc), naming the
    vehicle, the axle within it and the side (a ``not_read`` wheel raises nothing: its
    report says it was not measured)."""
    lim = FlatLimits() if limits is None else limits
    out = []
    for w in impacts:
        if w.wheel_class in (WheelClass.ROUND, WheelClass.NOT_READ):
            continue
        checks = [(w.peak_force_n, lim.peak_warn_n, lim.peak_error_n, "N", "peak force"),
                  (w.dynamic_ratio, lim.ratio_warn, lim.ratio_error, "1", "dynamic ratio")]
        if math.isfinite(w.flat_length_m):
            checks.append((w.flat_length_m, lim.length_warn_m, lim.length_error_m, "m",
                           "flat length"))
        worst = None
        for value, warn, error, unit, what in checks:
            if not math.isfinite(value):
                continue
            severity = "error" if value > error else "warn" if value > warn else None
            if severity is None:
                continue
            key = (SEVERITIES.index(severity), value / error)
            if worst is None or key > worst[0]:
                worst = (key, severity, value, error, warn, unit, what)
        if worst is None:
            continue
        # .limit is the error limit (docs/interfaces.md); the text names the one crossed
        _, severity, value, limit, warn, unit, what = worst
        crossed = limit if severity == "error" else warn
        shown = "" if unit == "1" else f" {unit}"
        subject = wheel_subject(w)
        length = (f", flat {w.flat_length_m * 1e3:.0f} +- {w.flat_length_std_m * 1e3:.0f} mm"
                  if math.isfinite(w.flat_length_m) else "")
        message = (f"{subject}: {AlarmKind.WHEEL_FLAT} ({w.wheel_class}): {what} "
                   f"{value:g}{shown} over the {severity} limit {crossed:g}{shown}; peak "
                   f"{w.peak_force_n / 1e3:.0f} kN, ratio {w.dynamic_ratio:.2f}, "
                   f"{w.n_impacts} impacts{length}")
        out.append(Alarm(kind=AlarmKind.WHEEL_FLAT, severity=severity, subject=subject,
                         value=float(value), limit=float(limit), unit=unit, message=message,
                         passage_id=passage_id))
    return tuple(out)


def wheel_subject(w: WheelResult) -> str:
    """``vehicle <RFID id> axle <j> <rail> wheel`` (j within the vehicle), or ``axle <i>
    <rail> wheel`` (i in the train) without a vehicle id."""
    if w.vehicle_id:
        return f"vehicle {w.vehicle_id} axle {w.vehicle_axle} {w.rail} wheel"
    return f"axle {w.axle_index} {w.rail} wheel"
