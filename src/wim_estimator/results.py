"""From solver output to a `PassageReport`: per axle, wheel, bogie, vehicle, train.

One `Solution` per instrumented rail: it holds WHEEL loads on that rail. With
both rails, the axle load is the sum of its wheels and the wheel loads are
reported; with one rail the axle load is twice the wheel load (the benchmark's
balanced-load assumption; the report carries flag ``one_rail``).

Standard errors: per axle from the solver; for a bogie or vehicle from the
covariance band of the loads of that rail (correlations of neighbouring axles
included), the rails being independent solves; for the train from the
solver's variance of the sum.

Low-confidence flags (per axle ``AxleResult.flags``, per passage
``PassageReport.flags``): ``high_std`` (standard error above
``max_rel_std`` of the load), ``channel_dropped:<rail>:<j>``, ``poor_fit``
(chi^2 per dof above ``max_quality``), ``speed_refined`` (the counter's speed
was corrected by more than ``speed_refine_tol``), ``non_positive_load``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from wim_estimator.alarms import AlarmLimits, evaluate
from wim_estimator.kinematics import BOGIE_GAP_M, AxleKinematics, TrainLayout
from wim_estimator.solver import COV_BAND, Solution, group_std
from wim_msgs_py.records import AxleResult, GroupResult, PassageReport
from wim_msgs_py.vocabulary import AxleFlag, PassageFlag, channel_dropped, parse_channel_dropped


@dataclass(frozen=True)
class ConfidenceLimits:
    """Thresholds of the low-confidence flags (module doc)."""

    max_rel_std: float = 0.02
    max_quality: float = 4.0
    speed_refine_tol: float = 0.01


@dataclass(frozen=True)
class PassageMeta:
    """Identity and timing of the passage the report is about."""

    passage_id: str
    site_id: str
    start_ns: int
    end_ns: int
    mode: str
    flags: tuple[str, ...] = ()


def _group_var(sol: Solution, axles: np.ndarray) -> float:
    if axles.size and axles.max() - axles.min() <= COV_BAND:
        return group_std(sol.cov_band, axles) ** 2
    return float(np.sum(sol.std_n[axles] ** 2))  # long group: correlations neglected


def _bogies_of(kin: AxleKinematics, layout: TrainLayout | None) -> np.ndarray:
    if layout is not None and layout.n_axles == kin.n_axles:
        return np.asarray(layout.bogie_of_axle)
    gaps = np.diff(kin.offsets_m) >= BOGIE_GAP_M
    return np.concatenate([[0], np.cumsum(gaps)]).astype(int)


def build_report(
    meta: PassageMeta,
    solutions: Mapping[str, Solution],
    kin: AxleKinematics,
    layout: TrainLayout | None,
    *,
    limits: ConfidenceLimits | None = None,
    alarm_limits: AlarmLimits | None = None,
) -> PassageReport:
    """Assemble the report of one passage.

    Parameters
    ----------
    meta : passage identity, window, mode and the passage's own flags.
    solutions : rail (``left``/``right``) -> that rail's solution (wheel loads, N).
    kin : the axle kinematics the solutions used (before their refinement).
    layout : the RFID layout (vehicles, bogies, ids), or None.
    """
    lim = limits or ConfidenceLimits()
    rails = tuple(r for r in ("left", "right") if r in solutions)
    both = len(rails) == 2
    factor = 1.0 if both else 2.0
    n = kin.n_axles
    wheel = {r: solutions[r].loads_n for r in rails}
    load = sum(wheel[r] for r in rails) * factor
    var = sum(solutions[r].std_n ** 2 for r in rails) * factor**2
    std = np.sqrt(var)
    scale = float(np.mean([solutions[r].speed_scale for r in rails]))
    x_mid = kin.section_x_m
    t_mid = kin.time_at_s(x_mid)
    speed = kin.axle_speeds_mps(x_mid) * scale
    flags: list[str] = list(meta.flags)
    if not both:
        flags.append(PassageFlag.ONE_RAIL)
    for r in rails:
        flags += [channel_dropped(r, j) for j in np.nonzero(~solutions[r].channel_used)[0]]
    qs = [solutions[r].quality for r in rails if np.isfinite(solutions[r].quality)]
    quality = max(qs) if qs else float("nan")
    if quality > lim.max_quality:
        flags.append(PassageFlag.POOR_FIT)
    if abs(scale - 1.0) > lim.speed_refine_tol:
        flags.append(PassageFlag.SPEED_REFINED)
    common = tuple(f for f in flags
                   if f == AxleFlag.POOR_FIT or parse_channel_dropped(f) is not None)
    vehicle_of = (np.asarray(layout.vehicle_of_axle) if layout is not None
                  and layout.n_axles == n else np.zeros(n, dtype=int))
    bogie_of = _bogies_of(kin, layout)
    axles = []
    for i in range(n):
        own = list(common)
        if load[i] <= 0:
            own.append(AxleFlag.NON_POSITIVE_LOAD)
        elif std[i] > lim.max_rel_std * load[i]:
            own.append(AxleFlag.HIGH_STD)
        stamp = kin.t0_ns + round(float(t_mid[i]) * 1e9) if np.isfinite(t_mid[i]) else kin.t0_ns
        axles.append(AxleResult(
            index=i, vehicle_index=int(vehicle_of[i]), bogie_index=int(bogie_of[i]),
            load_n=float(load[i]), std_n=float(std[i]), speed_mps=float(speed[i]),
            stamp_ns=int(stamp),
            left_n=float(wheel["left"][i]) if both else None,
            right_n=float(wheel["right"][i]) if both else None,
            flags=tuple(own),
        ))

    def group(kind: str, index: int, vid: str, members: np.ndarray) -> GroupResult:
        gvar = sum(_group_var(solutions[r], members) for r in rails) * factor**2
        return GroupResult(kind=kind, index=index, vehicle_id=vid,
                           axles=tuple(int(k) for k in members),
                           load_n=float(load[members].sum()), std_n=float(np.sqrt(gvar)))

    ids = layout.vehicle_ids if layout is not None and layout.n_axles == n else ()
    bogies = tuple(
        group("bogie", int(b), ids[vehicle_of[np.nonzero(bogie_of == b)[0][0]]] if ids else "",
              np.nonzero(bogie_of == b)[0])
        for b in np.unique(bogie_of)
    )
    vehicles = tuple(group("vehicle", k, vid, np.nonzero(vehicle_of == k)[0])
                     for k, vid in enumerate(ids))
    if not ids:
        flags.append(PassageFlag.NO_VEHICLE_LAYOUT)
    train_var = sum(solutions[r].train_std_n ** 2 for r in rails) * factor**2
    train = GroupResult(kind="train", index=0, vehicle_id="", axles=tuple(range(n)),
                        load_n=float(load.sum()), std_n=float(np.sqrt(train_var)))
    fit_rms = float(np.sqrt(np.mean([solutions[r].fit_rms ** 2 for r in rails])))
    report = PassageReport(
        passage_id=meta.passage_id, site_id=meta.site_id, start_ns=meta.start_ns,
        end_ns=meta.end_ns, mode=meta.mode, speed_mps=float(np.nanmean(speed)),
        axles=tuple(axles), bogies=bogies, vehicles=vehicles, train=train,
        fit_rms_n=fit_rms, fit_quality=quality, flags=tuple(dict.fromkeys(flags)),
    )
    alarms = evaluate(report, alarm_limits, layout.vehicle_types if ids else ())
    return PassageReport(**{**report.__dict__, "alarms": alarms})
