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
(the model leaves more than ``max_model_error`` of the signal under the axles
unexplained, `Solution.model_error`; where that is not known, chi^2 per dof above
``max_quality``), ``speed_refined`` (the counter's speed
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
    """Thresholds of the low-confidence flags (module doc).

    ``max_model_error``: 10 % of the signal under the axles unexplained. Not the fit
    quality (chi^2 per dof against the quiet samples' noise): with quiet load cells
    (0.05 % of range) every sound passage has a model error many times the noise
    (quality 6-1000 on the field benchmark's traffic), so a gate of 4 flagged all of
    them. Sound traffic leaves 0-9 % at 5-20 m/s and up to 16 % at 30-40 m/s on FRA
    class 5 rails (constant loads of a bouncing train); a counter or RFID fault 10-117 %
    (`learnt_site`): the flag says the loads are not what the model explains, which at
    line speed on a rough rail is true of sound trains too."""

    max_rel_std: float = 0.02
    max_model_error: float = 0.10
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


@dataclass(frozen=True, eq=False)
class _Rails:
    """The rails' solutions as axle loads: the sum of the wheels with both rails, twice
    the wheel with one (``factor``); variances add over the independent rail solves."""

    solutions: Mapping[str, Solution]
    rails: tuple[str, ...]

    @classmethod
    def of(cls, solutions: Mapping[str, Solution]) -> _Rails:
        return cls(solutions, tuple(r for r in ("left", "right") if r in solutions))

    @property
    def both(self) -> bool:
        return len(self.rails) == 2

    @property
    def factor(self) -> float:
        return 1.0 if self.both else 2.0

    def wheel(self, rail: str) -> np.ndarray:
        return self.solutions[rail].loads_n

    @property
    def load_n(self) -> np.ndarray:
        return sum(self.wheel(r) for r in self.rails) * self.factor

    @property
    def std_n(self) -> np.ndarray:
        return np.sqrt(sum(self.solutions[r].std_n ** 2 for r in self.rails) * self.factor**2)

    def group_std_n(self, members: np.ndarray) -> float:
        return float(np.sqrt(sum(_group_var(self.solutions[r], members) for r in self.rails)
                             * self.factor**2))

    @property
    def train_std_n(self) -> float:
        return float(np.sqrt(sum(self.solutions[r].train_std_n ** 2 for r in self.rails)
                             * self.factor**2))

    @property
    def speed_scale(self) -> float:
        return float(np.mean([self.solutions[r].speed_scale for r in self.rails]))

    def _worst(self, figure: str) -> float:
        """The rails' largest finite ``figure`` of their solutions; NaN when none is."""
        xs = [x for x in (getattr(self.solutions[r], figure) for r in self.rails)
              if np.isfinite(x)]
        return max(xs) if xs else float("nan")

    @property
    def quality(self) -> float:
        return self._worst("quality")

    @property
    def model_error(self) -> float:
        return self._worst("model_error")

    @property
    def fit_rms_n(self) -> float:
        return float(np.sqrt(np.mean([self.solutions[r].fit_rms ** 2 for r in self.rails])))


def _passage_flags(meta: PassageMeta, rs: _Rails, lim: ConfidenceLimits) -> list[str]:
    """The passage's own flags, one rail, dropped channels, poor fit, refined speed."""
    flags: list[str] = list(meta.flags)
    if not rs.both:
        flags.append(PassageFlag.ONE_RAIL)
    for r in rs.rails:
        flags += [channel_dropped(r, j) for j in np.nonzero(~rs.solutions[r].channel_used)[0]]
    error = rs.model_error
    if (error > lim.max_model_error if np.isfinite(error) else rs.quality > lim.max_quality):
        flags.append(PassageFlag.POOR_FIT)
    if abs(rs.speed_scale - 1.0) > lim.speed_refine_tol:
        flags.append(PassageFlag.SPEED_REFINED)
    return flags


def _axle_results(rs: _Rails, kin: AxleKinematics, vehicle_of: np.ndarray,
                  bogie_of: np.ndarray, flags: list[str], lim: ConfidenceLimits
                  ) -> tuple[tuple[AxleResult, ...], np.ndarray]:
    """Every axle's result (the passage's fit flags shared by all), and the speeds."""
    load, std = rs.load_n, rs.std_n
    t_mid = kin.time_at_s(kin.section_x_m)
    speed = kin.axle_speeds_mps(kin.section_x_m) * rs.speed_scale
    common = tuple(f for f in flags
                   if f == AxleFlag.POOR_FIT or parse_channel_dropped(f) is not None)
    axles = []
    for i in range(kin.n_axles):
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
            left_n=float(rs.wheel("left")[i]) if rs.both else None,
            right_n=float(rs.wheel("right")[i]) if rs.both else None,
            flags=tuple(own),
        ))
    return tuple(axles), speed


def _group(rs: _Rails, kind: str, index: int, vid: str, members: np.ndarray) -> GroupResult:
    return GroupResult(kind=kind, index=index, vehicle_id=vid,
                       axles=tuple(int(k) for k in members),
                       load_n=float(rs.load_n[members].sum()), std_n=rs.group_std_n(members))


def _groups(rs: _Rails, ids: tuple[str, ...], vehicle_of: np.ndarray, bogie_of: np.ndarray
            ) -> tuple[tuple[GroupResult, ...], tuple[GroupResult, ...], GroupResult]:
    """Bogies, vehicles (with their RFID ids) and the train."""
    bogies = tuple(
        _group(rs, "bogie", int(b),
               ids[vehicle_of[np.nonzero(bogie_of == b)[0][0]]] if ids else "",
               np.nonzero(bogie_of == b)[0])
        for b in np.unique(bogie_of)
    )
    vehicles = tuple(_group(rs, "vehicle", k, vid, np.nonzero(vehicle_of == k)[0])
                     for k, vid in enumerate(ids))
    n = vehicle_of.size
    train = GroupResult(kind="train", index=0, vehicle_id="", axles=tuple(range(n)),
                        load_n=float(rs.load_n.sum()), std_n=rs.train_std_n)
    return bogies, vehicles, train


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
    rs = _Rails.of(solutions)
    n = kin.n_axles
    has_layout = layout is not None and layout.n_axles == n
    vehicle_of = (np.asarray(layout.vehicle_of_axle) if has_layout
                  else np.zeros(n, dtype=int))
    bogie_of = _bogies_of(kin, layout)
    flags = _passage_flags(meta, rs, lim)
    axles, speed = _axle_results(rs, kin, vehicle_of, bogie_of, flags, lim)
    ids = layout.vehicle_ids if has_layout else ()
    if not ids:
        flags.append(PassageFlag.NO_VEHICLE_LAYOUT)
    bogies, vehicles, train = _groups(rs, ids, vehicle_of, bogie_of)
    report = PassageReport(
        passage_id=meta.passage_id, site_id=meta.site_id, start_ns=meta.start_ns,
        end_ns=meta.end_ns, mode=meta.mode, speed_mps=float(np.nanmean(speed)),
        axles=axles, bogies=bogies, vehicles=vehicles, train=train,
        fit_rms_n=rs.fit_rms_n, fit_quality=rs.quality, flags=tuple(dict.fromkeys(flags)),
    )
    alarms = evaluate(report, alarm_limits, layout.vehicle_types if ids else ())
    return PassageReport(**{**report.__dict__, "alarms": alarms})
