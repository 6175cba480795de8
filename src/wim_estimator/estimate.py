"""One passage in, one `PassageReport` out: kinematics, basis, solver, results, alarms.

``estimate_passage(passage, site, config)`` is what the estimator node and
``wim-estimate`` call. Per instrumented rail it takes that rail's load-cell
channels, drops the samples that are missing (NaN) on any of them, fits the
axle motion to the counter (and RFID) data, gets the basis of that rail's
configuration (disk cache, then memory), applies the site calibration when
one matches (else the sleeper-stiffness tables let ``best`` fit the site),
solves and assembles the report.

Example
-------
The ideal twin of the benchmark train (infinite bandwidth, no noise), replayed
as ``wim-estimate`` does, weighed with a one-speed basis in a fresh cache:

>>> import tempfile
>>> from pathlib import Path
>>> import numpy as np
>>> from wim_estimator.cli import passages_of
>>> from wim_estimator.conditioning import ConditioningConfig
>>> from wim_sim.run import run_scenario
>>> from wim_sim.scenario import load_scenario
>>> run = run_scenario(load_scenario("paper-8-ideal"))
>>> (passage,) = passages_of(run, ConditioningConfig())
>>> config = EstimatorConfig(speeds_mps=(20.0,), cache_dir=Path(tempfile.mkdtemp()))
>>> report = estimate_passage(passage, run.site, config)
>>> true = np.array([a.load_n for a in run.truth.axles])
>>> bool(np.abs(np.array([a.load_n for a in report.axles]) / true - 1).max() < 0.01)
True
>>> len(report.axles), round(report.train.load_n / 9806.65)  # axles, train mass (t)
(8, 142)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from wim_estimator.alarms import AlarmLimits, FlatLimits, wheel_flat_alarms
from wim_estimator.basis import DEFAULT_SPEEDS_MPS, Basis, BasisConfig, RigidAxles, get_basis
from wim_estimator.calibration import (
    ReferencePassage,
    SiteCalibration,
    calibrated_basis,
    fit_calibration,
)
from wim_estimator.dynamic import (
    DynamicLearning,
    DynamicTable,
    noise_level_n,
    static_loads,
    unsprung_per_axle_kg,
    weigh_learning,
)
from wim_estimator.errors import (
    ConfigError,
    CounterMismatchError,
    DataGapError,
    EstimatorError,
    IrregularMotionError,
    KinematicsError,
    SolverError,
)
from wim_estimator.kinematics import AxleKinematics, TrainLayout, reversal
from wim_estimator.learnt_site import SITE_LEARN_MAX_SPEED_MPS, site_solve
from wim_estimator.passage import Passage, passage_kinematics, sound_head
from wim_estimator.rail_profile import (
    SITE_RAIL_PASSAGES,
    ProfileModel,
    add_profile,
    knows_rail,
    learn_rail,
)
from wim_estimator.results import ConfidenceLimits, PassageMeta, build_report
from wim_estimator.sensitivity import SiteLearning, SiteSensitivity, get_sensitivity
from wim_estimator.solver import MODES, Solution, SolverOptions, solve
from wim_estimator.wheels import WheelConfig, passage_wheels
from wim_model.rough_rail import point_stiffness_n_per_m
from wim_model.track import TrackParams
from wim_model.vehicles import REFERENCE_TYPES, catalogue_vehicle
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import G_MPS2, FilterSpec, GroupResult, PassageReport, SiteInfo
from wim_msgs_py.vocabulary import (
    ImpactStatus,
    NotWeighedReason,
    PassageFlag,
    PassageStatus,
    counter_fault,
)


@dataclass(frozen=True)
class EstimatorConfig:
    """How passages are estimated.

    Attributes
    ----------
    mode : ``paper`` (seed eq. 10) or ``best``.
    filter_spec : the filter the conditioning applied to the samples (None: raw).
    calibrations : site calibrations; one whose basis key matches a rail's
        basis is applied to that rail in ``best`` mode (report mode ``calibrated``).
    solver : options of the ``best`` solver.
    confidence, alarms : thresholds of the low-confidence flags and alarm limits.
    speeds_mps : speed grid of the basis.
    cache_dir : basis cache directory (None: ``$WIM_CACHE_DIR`` or ``~/.cache/wim``).
    dynamic_k0 : ``best`` only: weigh the STATIC loads of a bouncing train
        (`wim_estimator.dynamic`: per vehicle, by its RFID type, the constant loads, its
        suspension's modes fitted with them or, above 10 m/s, the fit with the rail's
        profile as the train's shared unknown (`rail_profile`), whichever the shipped
        `DynamicTable` says is the most accurate) and report standard errors that
        include the dynamic part, starting from this rail roughness relative to FRA
        class 5 (class 6 is 0.40; 0.63 lies between) and learning the site's own from
        locomotives of known mass (`DynamicLearning`). None: the loads are the zone's
        mean forces, the errors the noise's and the fit's alone.
    flat_limits, wheels : the ``wheel_flat`` alarm limits and how wheels are judged from
        the site's impact channels (`wim_estimator.wheels`).
    site_learn_max_speed_mps : with site learning (``best``, site fit), the trains at most
        this fast (m/s) teach the site its sleeper stiffnesses and the faster ones are
        weighed on what they taught, without a site fit of their own
        (`wim_estimator.learnt_site`); ``inf``: every train fits and teaches the site.
    """

    mode: str = "best"
    filter_spec: FilterSpec | None = None
    calibrations: tuple[SiteCalibration, ...] = ()
    solver: SolverOptions = field(default_factory=SolverOptions)
    confidence: ConfidenceLimits = field(default_factory=ConfidenceLimits)
    alarms: AlarmLimits = field(default_factory=AlarmLimits)
    speeds_mps: tuple[float, ...] = DEFAULT_SPEEDS_MPS
    cache_dir: Path | None = None
    dynamic_k0: float | None = None
    flat_limits: FlatLimits = field(default_factory=FlatLimits)
    wheels: WheelConfig = field(default_factory=WheelConfig)
    site_learn_max_speed_mps: float = SITE_LEARN_MAX_SPEED_MPS

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError("estimator.mode", f"must be one of {MODES}, got {self.mode!r}")
        k0 = self.dynamic_k0
        if k0 is not None and not (isinstance(k0, (int, float)) and 0 < k0 <= 10):
            raise ConfigError("estimator.dynamic_k0", f"must be in (0, 10], got {k0!r}")
        v = self.site_learn_max_speed_mps
        if isinstance(v, bool) or not (isinstance(v, (int, float)) and v > 0):
            raise ConfigError("estimator.site_learn_max_speed_mps",
                              f"must be a speed > 0 (m/s; inf: every train), got {v!r}")


def rail_channels(site: SiteInfo) -> dict[str, np.ndarray]:
    """rail -> indices (into ``site.channels``) of its load cells, in increasing x."""
    out = {}
    for rail in ("left", "right"):
        idx = [i for i, c in enumerate(site.channels) if c.rail == rail and c.kind == "load_cell"]
        if idx:
            out[rail] = np.array(sorted(idx, key=lambda i: site.channels[i].x_m))
    if not out:
        raise ConfigError("site.channels", "has no load-cell channel to estimate from")
    return out


def basis_config(site: SiteInfo, idx: np.ndarray, config: EstimatorConfig, rail: str
                 ) -> BasisConfig:
    return BasisConfig(
        track=TrackParams.for_site(site),
        channel_x_m=tuple(float(site.channels[i].x_m) for i in idx),
        sample_rate_hz=site.sample_rate_hz,
        sensor=site.sensor,
        filter_spec=config.filter_spec,
        speeds_mps=config.speeds_mps,
        rail=rail,
    )


@dataclass(frozen=True)
class RailModel:
    """What one rail is solved with: its basis, the sleeper-stiffness tables
    (uncalibrated ``best``), and whether a site calibration was applied."""

    basis: Basis
    sensitivity: SiteSensitivity | None
    calibrated: bool


def rail_model(bcfg: BasisConfig, config: EstimatorConfig) -> RailModel:
    """The basis of one rail, calibrated when a site calibration matches, else with its
    sensitivity tables when the ``best`` solver fits the site (both from the disk cache)."""
    basis = get_basis(bcfg, cache=config.cache_dir)
    if config.mode != "best":
        return RailModel(basis, None, False)
    for cal in config.calibrations:
        if cal.basis_key == basis.key:
            return RailModel(calibrated_basis(basis, cal, bcfg), None, True)
    sens = get_sensitivity(bcfg, cache=config.cache_dir) if config.solver.site_fit else None
    return RailModel(basis, sens, False)


@dataclass(frozen=True, eq=False)
class RailFit:
    """What one rail's solve saw and fitted, for a plot of the fit.

    channels : (n_ch,) indices into ``site.channels``; t_s : (n_s,) times of the samples
    used (s from the report's ``start_ns``); samples : (n_ch, n_s) those samples (channel unit);
    solution : the solve (``samples - solution.residual`` is the fitted signal).
    """

    channels: np.ndarray
    t_s: np.ndarray
    samples: np.ndarray
    solution: Solution


@dataclass(frozen=True, eq=False)
class PassageFit:
    """A passage's report and each rail's fit (`RailFit`); ``detail`` says in words
    why a not-weighed passage was not weighed (none: no rail fits)."""

    report: PassageReport
    rails: dict[str, RailFit]
    detail: str = ""


def estimate_passage(
    passage: Passage, site: SiteInfo, config: EstimatorConfig | None = None,
    learning: SiteLearning | None = None, dynamics: dict[str, DynamicLearning] | None = None,
) -> PassageReport:
    """Estimate every axle of one passage (`fit_passage`, its report only)."""
    return fit_passage(passage, site, config, learning, dynamics).report


def fit_passage(
    passage: Passage, site: SiteInfo, config: EstimatorConfig | None = None,
    learning: SiteLearning | None = None, dynamics: dict[str, DynamicLearning] | None = None,
) -> PassageFit:
    """Estimate every axle of one passage; the report and what each rail fitted.

    With ``learning`` (``best`` with the site fit), the site learns its sleeper
    stiffnesses from its slow trains (`wim_estimator.learnt_site.site_solve`): a passage
    at most ``config.site_learn_max_speed_mps`` fast (its mean axle speed over the
    section) starts its site fit from what the earlier slow ones found and, when sound
    (every channel used, at most `learnt_site.MAX_MODEL_ERROR` of the signal
    unexplained), hands its own on; one that contradicts what was learnt
    (`SiteLearning.site_changed`: the track was worked on) is weighed again on its own
    data and the rail learns afresh from it. A faster passage is weighed on the learnt
    site with no site fit of its own, so it neither teaches the site nor can tell that
    it changed; before the first slow train it gets its own site fit, and the flag
    ``site_not_learnt`` (its errors are then larger than its error bars say). With
    ``config.dynamic_k0``, the static loads and their dynamic errors (`weigh_static`, on
    the basis the loads were fitted on); ``dynamics`` (rail -> `DynamicLearning`, filled
    on first use) keeps what the site learns of its dynamics from passage to passage.

    Raises
    ------
    KinematicsError
        when the counter data do not place the axles; `IrregularMotionError` when
        a detection lies more than ``MAX_MOTION_RESIDUAL_M`` off the fitted motion.
    SolverError
        when the system is singular; `DataGapError` when no usable sample is left.
    """
    cfg = config or EstimatorConfig()
    if passage.channels != site.channel_names:
        raise ConfigError("passage.channels", "must be the site's channels in the site's order")
    kin = passage_kinematics(passage, site)
    if kin.residuals_m.size and float(np.max(np.abs(kin.residuals_m))) > MAX_MOTION_RESIDUAL_M:
        raise IrregularMotionError(
            f"a detection {float(np.max(np.abs(kin.residuals_m))):.2f} m off the fitted motion")
    t = passage.t_s()
    speeds = kin.axle_speeds_mps(kin.section_x_m)
    if not np.all(np.isfinite(speeds) & (speeds > 0)):
        raise SolverError("an axle does not cross the section (the train stopped?)")
    x_ref = kin.x_ref_m(t)
    solutions: dict[str, Solution] = {}
    fits: dict[str, RailFit] = {}
    calibrated: list[bool] = []
    flags: list[str] = list(passage.flags)
    stand = standing_samples(kin, t)
    if kin.stops:
        flags.append(PassageFlag.STOP_AND_GO)
    flags += counter_faults(passage, site, kin)
    for rail, idx in rail_channels(site).items():
        y = passage.data[idx]
        keep = np.all(np.isfinite(y), axis=0)
        if keep[~stand].sum() < 10:
            raise DataGapError(f"rail {rail}: fewer than 10 complete samples in the passage")
        if not keep.all():
            flags.append(PassageFlag.SAMPLES_DROPPED)
        keep &= ~stand
        config = basis_config(site, idx, cfg, rail)
        model = rail_model(config, cfg)
        calibrated.append(model.calibrated)
        axles = RigidAxles(x_ref[keep], kin.offsets_m)
        relearnt, untaught = False, False
        if learning is not None and model.sensitivity is not None:
            fit = site_solve(y[:, keep], axles, speeds, model.basis, model.sensitivity,
                             learning, rail, options=cfg.solver,
                             max_speed_mps=cfg.site_learn_max_speed_mps)
            sol, basis, relearnt, untaught = fit.solution, fit.basis, fit.relearnt, fit.untaught
            if untaught and PassageFlag.SITE_NOT_LEARNT not in flags:
                flags.append(PassageFlag.SITE_NOT_LEARNT)
        else:
            sol = solve(y[:, keep], axles, speeds, model.basis, cfg.mode, cfg.solver,
                        model.sensitivity)
            basis = model.basis
        if cfg.dynamic_k0 is not None and cfg.mode == "best":
            dyn = (dynamics if dynamics is not None else {}).setdefault(
                rail, DynamicLearning(k0=cfg.dynamic_k0))
            if relearnt:  # the track was worked on: tamping leaves another rail profile
                dyn.rail = None
            sol = weigh_static(y[:, keep], axles, speeds, basis, sol, passage.layout(),
                               t[keep] - t[keep][0], dyn, rail,
                               ProfileModel(track_k_n_per_m=track_stiffness(config.track)),
                               site_learnt=not untaught, sensitivity=model.sensitivity,
                               site_prior=cfg.solver.site_prior)
        solutions[rail] = sol
        fits[rail] = RailFit(idx, passage.t_s(passage.start_ns)[keep], y[:, keep], sol)
    mode = "calibrated" if calibrated and all(calibrated) else cfg.mode
    if any(calibrated) and not all(calibrated):
        flags.append(PassageFlag.PARTLY_CALIBRATED)
    meta = PassageMeta(passage_id=passage.passage_id, site_id=site.site_id,
                       start_ns=passage.start_ns, end_ns=passage.end_ns, mode=mode,
                       flags=tuple(flags))
    report = build_report(meta, solutions, kin, passage.layout(), limits=cfg.confidence,
                          alarm_limits=cfg.alarms)
    if {PassageFlag.SAMPLES_MISSING, PassageFlag.SAMPLES_DROPPED} & set(flags):
        blind = blind_axles(report)
        if blind:
            raise DataGapError(
                f"axle(s) {', '.join(map(str, blind))}: standard error above "
                f"{MAX_GAP_REL_STD:.0%} of the median axle load from the samples left "
                f"({passage.n_missing_samples} missing)")
    return PassageFit(with_wheels(report, kin, passage, site, cfg), fits)


MAX_GAP_REL_STD = 0.1
"""With samples missing or dropped, an axle whose standard error exceeds this fraction
of the train's median axle load has not been weighed: the samples left cannot tell its
load (the gap covers its crossing), and the passage is reported not weighed,
``data_gap``, rather than with an absurd load (an axle of 5.8 +- 1.6 MN under a gap
of 1.5 s). Sound axles are weighed to a fraction of a percent, so a tenth is far
from them, and an estimate that uncertain could not judge any limit."""


def blind_axles(report: PassageReport) -> list[int]:
    """The axles of ``report`` whose standard error is above `MAX_GAP_REL_STD` of the
    median axle load (or not finite)."""
    loads = [a.load_n for a in report.axles if np.isfinite(a.load_n)]
    if not loads:
        return [a.index for a in report.axles]
    limit = MAX_GAP_REL_STD * abs(float(np.median(loads)))
    return [a.index for a in report.axles if not a.std_n <= limit]


def with_wheels(report: PassageReport, kin: AxleKinematics, passage: Passage, site: SiteInfo,
                config: EstimatorConfig) -> PassageReport:
    """``report`` with its wheels judged from the passage's strain window and their
    ``wheel_flat`` alarms; a fault there costs the wheels (``impact_status`` ``failed``),
    never the loads."""
    try:
        status, wheels = passage_wheels(report, kin, passage.layout(), passage.strain, site,
                                        config.wheels)
    except (EstimatorError, RecordError, ValueError, FloatingPointError):
        status, wheels = ImpactStatus.FAILED, ()
    flat = wheel_flat_alarms(wheels, config.flat_limits, report.passage_id)
    return replace(report, impact_status=status, wheels=wheels, alarms=report.alarms + flat)


STAND_SAMPLES = 2000
"""At most this many samples of a stop-and-go train's stand are solved with (evenly
spaced): the axles do not move, so more repeat the same equations (and a stand of
minutes would cost the solver minutes)."""
STAND_SETTLE_S = 0.5
"""Samples this close to the stop or the moving off are all kept (sensor and filter
settle, s)."""


def standing_samples(kin: AxleKinematics, t_s: np.ndarray) -> np.ndarray:
    """bool (n_s,): the samples at times ``t_s`` (s from ``kin.t0_ns``) of the stand left
    out, all but `STAND_SAMPLES` evenly spaced ones of the middle of the stand."""
    out = np.zeros(t_s.shape, dtype=bool)
    if not kin.stops:
        return out
    middle = np.flatnonzero((t_s > kin.stop_t_s + STAND_SETTLE_S)
                            & (t_s < kin.go_t_s - STAND_SETTLE_S))
    out[middle] = True
    if middle.size:
        out[middle[np.linspace(0, middle.size - 1, min(middle.size, STAND_SAMPLES))
                   .round().astype(int)]] = False
    return out


MAX_MOTION_RESIDUAL_M = 0.3
"""A detection further than this from where the fitted motion puts its axle means the
train did not move as one body at constant acceleration past the heads, nor as one
that braked to a stand and moved off (`wim_estimator.kinematics`): it reversed, or a
head missed or doubled axles; its axles cannot be placed, so it is not weighed. A
sound passage fits to millimetres (counter jitter)."""


def report_passage(
    passage: Passage, site: SiteInfo, config: EstimatorConfig | None = None,
    learning: SiteLearning | None = None, dynamics: dict[str, DynamicLearning] | None = None,
) -> PassageReport:
    """The report of one passage, never an exception for the train's own data: its
    estimate, or a ``not_weighed`` report with the reason (`fit_or_not_weighed`)."""
    return fit_or_not_weighed(passage, site, config, learning, dynamics).report


def fit_or_not_weighed(
    passage: Passage, site: SiteInfo, config: EstimatorConfig | None = None,
    learning: SiteLearning | None = None, dynamics: dict[str, DynamicLearning] | None = None,
) -> PassageFit:
    """`fit_passage`, or (no rail fits) a ``not_weighed`` report with the reason when
    the passage cannot give loads to trust (`not_weighed_reason`) or its estimate
    fails (irregular motion, kinematics, too few samples, solver)."""
    reason, detail = not_weighed_reason(passage, site), "the passage's flags"
    if reason is None:
        try:
            return fit_passage(passage, site, config, learning, dynamics)
        except (EstimatorError, RecordError, np.linalg.LinAlgError,
                FloatingPointError) as exc:
            reason, detail = _reason_of(exc), f"{type(exc).__name__}: {exc}"
    return PassageFit(not_weighed(passage, site, reason), {}, detail)


def _reason_of(exc: Exception) -> NotWeighedReason:
    if isinstance(exc, CounterMismatchError):
        return NotWeighedReason.COUNTER_MISMATCH
    if isinstance(exc, IrregularMotionError):
        return NotWeighedReason.IRREGULAR_MOTION
    if isinstance(exc, KinematicsError):
        return NotWeighedReason.KINEMATICS_FAILURE
    if isinstance(exc, DataGapError):
        return NotWeighedReason.DATA_GAP
    return NotWeighedReason.SOLVER_FAILURE


EDGE_S = 0.05
"""An axle predicted at a head this close to an end of the passage's window may or may
not have been seen in it: not judged (s)."""
MATCH_M = 0.1
"""A detection within this distance of travel (m; at least 5 ms) of where the fitted
motion puts an axle at its head is that axle's; a sound passage fits to millimetres."""


def counter_faults(passage: Passage, site: SiteInfo, kin: AxleKinematics) -> list[str]:
    """``counter_fault:<head>:<n>`` for every head with ``n`` > 0 axles missed or counted
    twice: within the passage's window, crossings of the fitted motion (the sound head's
    with the RFID) without a detection of that head, and detections without a crossing."""
    out = []
    lo_s = (passage.start_ns - kin.t0_ns) * 1e-9 + EDGE_S
    hi_s = (passage.end_ns - kin.t0_ns) * 1e-9 - EDGE_S
    for head, dets in sorted(passage.detections.items()):
        t = kin.time_at_s(site.counter_heads_x_m[head])
        t = t[np.isfinite(t)]
        tol = np.maximum(MATCH_M / np.maximum(np.abs(kin.speed_mps(t)), 1e-3), 5e-3)
        seen = kin.t_s(np.array([d.stamp_ns for d in dets], dtype=np.int64))
        seen = seen[(seen >= lo_s) & (seen <= hi_s)]
        # a detection judged is matched against every crossing, the ones just outside
        # the judged part too (its axle's fitted crossing can fall a jitter beyond it);
        # only the crossings inside are judged for a missing detection
        near = np.abs(seen[None, :] - t[:, None]) <= tol[:, None]  # (crossing, detection)
        stray = near.sum(axis=0) == 0
        if t.size and np.any(stray & (seen > t.max())):
            raise CounterMismatchError(
                f"head {head} saw axles after the train's last (RFID) axle passed it: "
                "the train is longer than its RFID reads say")
        judged = (t >= lo_s) & (t <= hi_s)
        wrong = int(np.sum(near[judged].sum(axis=1) != 1)) + int(np.sum(stray))
        if wrong:
            out.append(counter_fault(head, wrong))
    return out


def reversed_train(passage: Passage, site: SiteInfo) -> bool:
    """Whether the passage's train came in, stood and backed out (`kinematics.reversal`):
    looked for only when a head's count differs from the RFID's axles."""
    layout = passage.layout()
    if layout is None or all(len(d) == layout.n_axles for d in passage.detections.values()):
        return False
    return reversal(passage.all_detections(), site.counter_heads_x_m, layout.offsets_m) is not None


def not_weighed_reason(passage: Passage, site: SiteInfo) -> NotWeighedReason | None:
    """Why the buffer's own bookkeeping says this passage cannot be weighed, if it does:
    its clock went back, its first axles were not seen, its data ended with the train
    on the section, the counter went quiet with axles between the heads (the train
    stopped), it reversed, or the heads and the RFID disagree on its axles (and no head
    agrees with the RFID)."""
    flags = set(passage.flags)
    heads = sorted(site.counter_heads_x_m, key=site.counter_heads_x_m.__getitem__)
    entry, exit_ = heads[0], heads[-1]
    if PassageFlag.CLOCK_JUMP in flags:
        return NotWeighedReason.CLOCK_JUMP
    if reversed_train(passage, site):
        return NotWeighedReason.REVERSED
    if PassageFlag.PARTIAL_TRAIN in flags:
        return NotWeighedReason.STARTED_MID_TRAIN
    if PassageFlag.FLUSHED in flags:
        return NotWeighedReason.INCOMPLETE
    sound = sound_head(passage.layout(), passage.all_detections())
    if (PassageFlag.TIMEOUT in flags and entry != exit_ and sound != exit_
            and passage.n_axles_counted(exit_) < passage.n_axles_counted(entry)):
        return NotWeighedReason.STOPPED_OVER_SECTION
    if flags & {PassageFlag.AXLE_COUNT_MISMATCH, PassageFlag.RFID_AXLE_COUNT_MISMATCH} and (
            sound is None):
        # (with a head that agrees with the RFID, the train is weighed from those two
        # and the other head flagged: `counter_faults`)
        return NotWeighedReason.COUNTER_MISMATCH
    return None


def not_weighed(passage: Passage, site: SiteInfo, reason: NotWeighedReason) -> PassageReport:
    """The report of a train seen but not weighed: no loads, the passage's flags, ``reason``."""
    return not_weighed_report(passage.passage_id, site.site_id, passage.start_ns,
                              passage.end_ns, reason, passage.flags)


def not_weighed_report(passage_id: str, site_id: str, start_ns: int, end_ns: int,
                       reason: NotWeighedReason, flags: tuple[str, ...] = ()) -> PassageReport:
    """A not-weighed report from the passage's identity and window (ns) alone."""
    nan = float("nan")
    return PassageReport(
        passage_id=passage_id, site_id=site_id, start_ns=start_ns, end_ns=end_ns, mode="",
        speed_mps=nan, axles=(), bogies=(), vehicles=(),
        train=GroupResult(kind="train", index=0, vehicle_id="", axles=(), load_n=nan,
                          std_n=nan),
        fit_rms_n=nan, fit_quality=nan, flags=flags,
        status=PassageStatus.NOT_WEIGHED, reason=reason, impact_status=ImpactStatus.NOT_WEIGHED)


def weigh_static(y: np.ndarray, axles: RigidAxles, speeds: np.ndarray, basis: Basis,
                 sol: Solution, layout: TrainLayout | None, t_s: np.ndarray,
                 dyn: DynamicLearning, rail: str, profile: ProfileModel | None = None,
                 site_learnt: bool = True, sensitivity: SiteSensitivity | None = None,
                 site_prior: float = SolverOptions.site_prior) -> Solution:
    """``sol`` with the static loads of a bouncing train and errors that include the
    dynamics (`static_loads`, `rail_profile.add_profile` with ``profile`` and what the
    site's earlier passages told of its rail, ``dyn.rail``, `weigh_dynamic`); the site
    learns its roughness from the passage's reference vehicles (locomotives of known
    mass) before the rest is weighed, and its rail from the passage after. Until the site
    knows `SITE_RAIL_PASSAGES` passages' worth of its rail, a profile fit is weighed with
    the table's errors of fits without it (``profile_alone``): larger, as they are. A
    fast train at a site that has learnt nothing yet (not ``site_learnt``: ``sol`` is its
    own site fit, `learnt_site.SiteSolve.untaught`) gets a profile fit that fits the site's
    stiffnesses again with the rail and the loads (``sensitivity``, the nominal basis's;
    ``site_prior`` the solver's prior of each about the nominal track), is weighed with the
    table's train-wide error of such passages (`ZoneTable.common_rel_untaught`), its
    profile fit alone, and teaches neither the rail nor the roughness from its
    locomotives (their errors hold the site fit's too).

    The profile fit runs only for a train with a reference vehicle: the table's errors
    are of the field benchmark's traffic, every train led by a locomotive, and without
    one the fit is less tied (the benchmark's class 5 sites 2004-2006 at 20 m/s, the
    seed's two wagons behind a Bo'Bo' and alone: wagon mass errors at most 1.8 and
    3.1 %, mean 0.7 and 1.7 %).
    """
    n = sol.loads_n.size
    if layout is None or layout.n_axles != n:
        vehicle_of, vehicles = np.zeros(n, dtype=int), [None]
        types: tuple[str, ...] = ("",)
    else:
        vehicle_of = np.asarray(layout.vehicle_of_axle)
        types = layout.vehicle_types
        vehicles = [catalogue_vehicle(vt) for vt in types]
    ref = np.array([types[k] in REFERENCE_TYPES and vehicles[k] is not None
                    and vehicles[k].n_axles == int((vehicle_of == k).sum())
                    for k in vehicle_of])
    st = static_loads(y, axles, speeds, basis, sol, vehicles, vehicle_of, t_s)
    if ref.any():  # (the table's profile errors are of locomotive-led trains: docstring)
        # an untaught passage's profile fit is on its own site fit, not the site's track:
        # it is weighed alone (as the table's were) and tells nothing of the rail
        given = dyn.rail.worth(SITE_RAIL_PASSAGES) if dyn.rail is not None and site_learnt \
            else None
        st, fit = add_profile(st, axles, speeds, basis, sol, vehicles, vehicle_of, profile,
                              rail=given, sensitivity=None if site_learnt else sensitivity,
                              site_prior=site_prior)
        st = replace(st, profile_rail=knows_rail(given))
        if site_learnt:
            dyn.rail = learn_rail(dyn.rail, fit.evidence if fit is not None else None)
    st = replace(st, site_learnt=site_learnt)
    speed = float(np.mean(speeds))
    table = dynamic_table()
    zone = table.zone(basis.n_channels, noise_level_n(sol))
    kinds = [table.kind(zone, vt, 2.0 * float(sol.loads_n[vehicle_of == k].sum())
                        / (G_MPS2 * 1e3)) for k, vt in enumerate(types)]
    known = np.zeros(n)
    for k in np.unique(vehicle_of[ref]):
        known[vehicle_of == k] = vehicles[k].wheel_loads_n(rail)
    return weigh_learning(sol, st, vehicle_of, kinds, speed, table, zone, dyn, ref, known,
                          unsprung_per_axle_kg(vehicles, vehicle_of)).solution


@lru_cache(maxsize=8)
def track_stiffness(track: TrackParams) -> float:
    """The site's track's static point stiffness (N/m: `point_stiffness_n_per_m`), the
    rail profile fit's track spring."""
    return point_stiffness_n_per_m(track)


@lru_cache(maxsize=1)
def dynamic_table() -> DynamicTable:
    """The `DynamicTable` shipped with the package."""
    return DynamicTable.load()


def reference_passage(passage: Passage, site: SiteInfo, rail: str,
                      wheel_loads_n: np.ndarray) -> ReferencePassage:
    """One passage of a reference train of known static wheel loads on ``rail`` (N)."""
    idx = rail_channels(site).get(rail)
    if idx is None:
        raise ConfigError("calibration.rail", f"no load cells on rail {rail!r}")
    kin = passage_kinematics(passage, site)
    y = passage.data[idx]
    keep = np.all(np.isfinite(y), axis=0)
    loads = np.asarray(wheel_loads_n, dtype=np.float64)
    if loads.shape != (kin.n_axles,):
        raise ConfigError("calibration.loads", f"need {kin.n_axles} wheel loads, got {loads.shape}")
    return ReferencePassage(y[:, keep], RigidAxles(kin.x_ref_m(passage.t_s())[keep], kin.offsets_m),
                            kin.axle_speeds_mps(kin.section_x_m), loads)


def calibrate_site(refs: Sequence[tuple[Passage, np.ndarray]], site: SiteInfo, rail: str,
                   config: EstimatorConfig | None = None) -> SiteCalibration:
    """Site calibration of one rail from (passage, known wheel loads) pairs (`fit_calibration`)."""
    cfg = config or EstimatorConfig()
    idx = rail_channels(site).get(rail)
    if idx is None:
        raise ConfigError("calibration.rail", f"no load cells on rail {rail!r}")
    bcfg = basis_config(site, idx, cfg, rail)
    basis = get_basis(bcfg, cache=cfg.cache_dir)
    passages = [reference_passage(p, site, rail, loads) for p, loads in refs]
    return fit_calibration(passages, basis, bcfg)


def load_calibrations(paths: Sequence[str | Path]) -> tuple[SiteCalibration, ...]:
    """Read site-calibration files (`SiteCalibration.load`)."""
    return tuple(SiteCalibration.load(p) for p in paths)
