"""`wim-estimator-node`: passages in, one report per train and its alarms out.

A thin shell over the estimator core: conditioned blocks, axle detections and RFID
reads go into `wim_estimator.passage.PassageBuffer`; each finished passage goes to
`wim_estimator.estimate.report_passage` in a worker thread (so the node keeps
draining its inputs while it solves), and the `PassageReport` (weighed, or not
weighed with its reason: every train the counter saw gets one) goes out on
``wim/passages`` (JSON), its alarms on ``wim/alarms`` (DiagnosticArray). The node's
health (passages, rejected messages by reason, last solve time) goes to
``/diagnostics``.

Basis: as soon as the site (``wim/site``) and the conditioning's filter
(``wim/conditioning``) are known, the worker loads the influence basis from the
disk cache, computing and caching it the first time (start-up, not lazily at the
first train); passages that finish before it is ready wait in the worker's queue.

Inputs reach the buffer in stream-time order through a
`wim_estimator.sequencer.StreamSequencer` (detections and reads held until the
blocks of their time have come; stale, future and duplicated inputs refused;
a block with a jumped stamp believed only when the next continues it), so what a
passage holds does not depend on transport timing. The buffer is polled on every
input and, once blocks have stopped for ``idle_s``, on the node's clock (the
simulator's ``/clock`` with ``use_sim_time``, or the wall clock for live stamps),
so the last train closes even when the data stop (``poll_with_clock``).

Wheels: when the site declares impact channels (``impacts``), the node also takes
``wim/rail_strain/raw`` into a bounded `wim_estimator.wheels.StrainBuffer`
(``strain.max_hold_s``); a closed passage waits for the strain samples up to its end
(at most ``strain.wait_s`` of wall time), then is estimated with its window of them:
its report carries each wheel's result and its ``wheel_flat`` alarms (limits
``flat_alarms.*``, `wim_estimator.alarms.FlatLimits`) go out with the others.
"""

from __future__ import annotations

import inspect
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from wim_estimator import alarms, estimate
from wim_estimator.alarms import tonnes_to_n
from wim_estimator.dynamic import DynamicLearning
from wim_estimator.journal import Journal
from wim_estimator.learnt_site import SITE_LEARN_MAX_SPEED_MPS
from wim_estimator.passage import Passage, PassageBuffer
from wim_estimator.sensitivity import SiteLearning, stiffness_status
from wim_estimator.sequencer import (
    StreamInput,
    StreamItem,
    StreamRestart,
    StreamSequencer,
    stream_time_ns,
)
from wim_estimator.site_state import SiteState
from wim_estimator.solver import SolverOptions
from wim_estimator.streamclock import StreamClock
from wim_estimator.wheels import MAX_STRAIN_BLOCK_S, StrainBuffer, with_strain
from wim_model.track import TrackParams
from wim_msgs_py import convert, topics
from wim_msgs_py.errors import RecordError
from wim_msgs_py.nodes import (
    GuardedNode,
    Param,
    SiteChangeError,
    declare_params,
    max_block_samples,
    refuse_site_change,
    run_node,
)
from wim_msgs_py.records import (
    Alarm,
    FilterSpec,
    HealthStatus,
    PassageReport,
    SampleBlock,
    SiteInfo,
)
from wim_msgs_py.vocabulary import (
    AlarmKind,
    NotWeighedReason,
    PassageFlag,
    PassageStatus,
    Severity,
)

PENDING_INPUTS = 2000
_FLAT = alarms.FlatLimits()
# the core's defaults, so the node's cannot drift from them
_PASSAGE = {k: v.default for k, v in inspect.signature(PassageBuffer).parameters.items()
            if v.kind is inspect.Parameter.KEYWORD_ONLY}
_LIMITS = alarms.AlarmLimits()

PARAMS = (
    Param("mode", "best", "solver: 'paper' (seed eq. 10) or 'best'", choices=("paper", "best")),
    Param("site_fit", True, "best: fit the sleepers' support stiffnesses with every passage"),
    Param("site_learning", True, "best: learn the sleepers' stiffnesses from the slow trains, "
          "weigh the faster ones on them"),
    Param("site_learn_max_speed_mps", SITE_LEARN_MAX_SPEED_MPS, "site_learning: trains at most "
          "this fast fit and teach the site, faster ones are weighed on what they taught, "
          "without a site fit (.inf: every train fits and teaches)", minimum=0.1),
    Param("dynamic_k0", 0.0, "best: weigh the STATIC loads of bouncing trains (the vehicles' "
          "dynamics by their RFID types, the site's rail learnt from its traffic) with error "
          "bars that hold the dynamic part, starting from this rail roughness relative to "
          "FRA class 5 (class 6: 0.4; 0: off, the zone's mean forces)", minimum=0.0),
    Param("journal_file", "auto", "keep the passages in progress in this JSON file, so that "
          "a restarted estimator reports them not weighed ('auto': $WIM_STATE_DIR, default "
          "~/.local/state/wim, journal-<domain>-<node>.json; '' : off)"),
    Param("site_state_file", "", "keep what the site learns in this JSON file: the "
          "stiffnesses and, with dynamic_k0, its roughness and rail ('' : in memory only)"),
    Param("passage.influence_m", _PASSAGE["influence_m"],
          "an axle loads a channel up to this far beyond it (m)"),
    Param("passage.margin_s", _PASSAGE["margin_s"],
          "time after the last axle leaves the zone (s)"),
    Param("passage.pre_roll_s", _PASSAGE["pre_roll_s"],
          "samples kept before the first axle enters (s)"),
    Param("passage.timeout_s", _PASSAGE["timeout_s"],
          "an open passage with no detection this long closes (s)"),
    Param("passage.max_stop_s", _PASSAGE["max_stop_s"],
          "... or this long when its train stands between the heads (s)"),
    Param("passage.data_wait_s", _PASSAGE["data_wait_s"],
          "wait this long past the end for missing blocks (s)"),
    Param("alarms.axle_load_t", _LIMITS.axle_load_n / tonnes_to_n(1.0), "axle load limit (t)"),
    Param("alarms.wagon_gross_t", _LIMITS.wagon_gross_n / tonnes_to_n(1.0),
          "vehicle gross load limit (t)"),
    Param("alarms.bogie_ratio", _LIMITS.bogie_ratio, "bogie-to-bogie load ratio limit"),
    Param("alarms.axle_ratio", _LIMITS.axle_ratio, "axle-to-axle ratio limit within a bogie"),
    Param("alarms.lateral_ratio", _LIMITS.lateral_ratio, "wheel-to-wheel ratio limit on an axle"),
    Param("alarms.warn_fraction", _LIMITS.warn_fraction, "warn at this fraction of a limit"),
    Param("alarms.uncertainty_k", _LIMITS.uncertainty_k, "error only when value - k*std > limit"),
    Param("alarms.locomotive_types", list(_LIMITS.locomotive_types),
          "RFID vehicle types that are not wagons (no wagon_overload)"),
    Param("flat_alarms.peak_warn_n", _FLAT.peak_warn_n, "wheel_flat: warn above this peak (N)"),
    Param("flat_alarms.peak_error_n", _FLAT.peak_error_n, "wheel_flat: error above this peak (N)"),
    Param("flat_alarms.length_warn_m", _FLAT.length_warn_m, "wheel_flat: warn above this flat "
          "length (m)"),
    Param("flat_alarms.length_error_m", _FLAT.length_error_m, "wheel_flat: error above this "
          "flat length (m)"),
    Param("flat_alarms.ratio_warn", _FLAT.ratio_warn, "wheel_flat: warn above this dynamic ratio"),
    Param("flat_alarms.ratio_error", _FLAT.ratio_error, "wheel_flat: error above this ratio"),
    Param("strain.max_hold_s", 120.0, "impact channels: hold at most this much of the latest "
          "samples (memory: bridges x rate x 4 B x this)", minimum=1.0),
    Param("strain.wait_s", 2.0, "a closed passage waits this long (wall) for its strain samples",
          minimum=0.0),
    Param("basis_cache", "", "basis cache directory ('' : the core's default)"),
    Param("hold_s", 0.5, "detections/reads wait for the blocks of their time at most this "
          "long on the node's clock once blocks stop (s)"),
    Param("poll_with_clock", True, "close passages on the node's clock once blocks stop"),
    Param("idle_s", 1.0, "blocks have stopped when none came for this long (wall s)"),
    Param("poll_period_s", 0.05, "period of the clock poll (s); a poll 10 periods late "
          "(0.5 s at least) does nothing: the node did not run"),
    Param("diagnostics_period_s", 1.0, "period of the /diagnostics status (s)"),
)


Decoder = Callable[[object, SiteInfo], StreamInput]

# the inputs: topic, name in the counters, decoder (RecordError when it does not fit the site)
INPUTS: tuple[tuple[topics.Topic, str, Decoder], ...] = (
    (topics.AXLE_COUNTER, "detection",
     lambda msg, site: convert.detection_from_msg(msg, heads=site.counter_heads_x_m.keys())),
    (topics.TRAIN_INFO, "vehicle", lambda msg, _site: convert.vehicle_from_msg(msg)),
    (topics.CONDITIONED_BLOCKS, "block",
     lambda msg, site: convert.block_from_msg(
         msg, channels=site.channel_names, rate_hz=site.sample_rate_hz,
         max_samples=max_block_samples(site.sample_rate_hz))),
)


class EstimatorNode(GuardedNode):
    """Weighs every train of one site; see the module docstring."""

    def __init__(self) -> None:
        super().__init__("wim_estimator")
        self.p = declare_params(self, PARAMS)
        self.limits = alarms.AlarmLimits.from_mapping(
            {k.split(".", 1)[1]: v for k, v in self.p.items() if k.startswith("alarms.")})
        self.flat_limits = alarms.FlatLimits.from_mapping(
            {k.split(".", 1)[1]: v for k, v in self.p.items() if k.startswith("flat_alarms.")})
        self.strain: StrainBuffer | None = None
        self._awaiting_strain: list[tuple[Passage, float]] = []  # (passage, wall s closed)
        self.site: SiteInfo | None = None
        self.filter: FilterSpec | None = None
        self.buffer: PassageBuffer | None = None
        self.config: estimate.EstimatorConfig | None = None
        state = self._load_state()
        self._stiffnesses = state.learning  # kept in the file even when not learning
        self.learning = state.learning if self.p["site_learning"] else None
        # rail -> (dynamic_k0) its roughness and profile, learnt from the site's traffic
        # (what the site-state file held, from the first configuration on)
        self.dynamics: dict[str, DynamicLearning] = {}
        self._saved_dynamics = state.dynamics
        self._site_statuses: list[HealthStatus] = []  # of the learnt stiffnesses
        self._pending: deque[tuple[str, Decoder, object]] = deque(maxlen=PENDING_INPUTS)
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="wim_solve")
        self._lock = threading.Lock()
        self._basis_ready = False
        self.sequencer = StreamSequencer()
        self._journal = self._open_journal()
        self._missed: list[tuple[str, int, int, bool]] = []
        # a poll 10 periods late (0.5 s at least) comes from a node that did not run
        self.clock = StreamClock(wall_s=time.monotonic(),
                                 starved_s=max(0.5, 10 * self.p["poll_period_s"]))
        self._unconfigured: list[Passage] = []  # closed before the filter was declared
        self.pub = self.create_publisher(topics.PASSAGES.msg_class(), topics.PASSAGES.name,
                                         topics.PASSAGES.qos_profile())
        self.alarm_pub = self.create_publisher(topics.ALARMS.msg_class(), topics.ALARMS.name,
                                               topics.ALARMS.qos_profile())
        self.diag = self.create_publisher(topics.DIAGNOSTICS.msg_class(), topics.DIAGNOSTICS.name,
                                          topics.DIAGNOSTICS.qos_profile())
        self.create_subscription(topics.SITE.msg_class(), topics.SITE.name, self._on_site,
                                 topics.SITE.qos_profile())
        self.create_subscription(topics.CONDITIONING.msg_class(), topics.CONDITIONING.name,
                                 self._on_filter, topics.CONDITIONING.qos_profile())
        # kept to report how many writers each input has matched (is the RFID reader on?)
        self._inputs = {kind: self.create_subscription(
            t.msg_class(), t.name,
            lambda msg, kind=kind, decode=decode: self._on_input(kind, decode, msg),
            t.qos_profile()) for t, kind, decode in INPUTS}
        self.create_subscription(topics.RAIL_STRAIN.msg_class(), topics.RAIL_STRAIN.name,
                                 self._on_strain, topics.RAIL_STRAIN.qos_profile())
        if self.p["poll_with_clock"]:
            self.create_wall_timer(self.p["poll_period_s"], self._poll_clock)
        self.create_wall_timer(self.p["diagnostics_period_s"], self._publish_diagnostics)

    # ------------------------------------------------------------- set-up
    def _on_site(self, msg: object) -> None:
        try:
            site = convert.site_from_msg(msg)
            if site == self.site:
                return
            refuse_site_change(self.site, site)
            TrackParams.for_site(site)  # an unknown preset, a cell off the sleepers: refused now
            buffer = PassageBuffer(
                site, **{k.split(".", 1)[1]: self.p[k] for k in self.p
                         if k.startswith("passage.")})
        except SiteChangeError as exc:
            self.health.reject("site", str(exc))
            self._alarm(Alarm(kind=AlarmKind.SITE_CHANGED, severity=Severity.ERROR,
                              subject=f"site {self.site.site_id if self.site else '?'}",
                              value=0.0, limit=0.0, unit="1", message=str(exc)))
            return
        except RecordError as exc:
            self.health.reject("site", str(exc))
            return
        self.site, self.buffer = site, buffer
        self.strain = (StrainBuffer(site.impacts, self.p["strain.max_hold_s"])
                       if site.impacts is not None else None)
        self._missed = self._journal.read(site.site_id) if self._journal else []
        self.get_logger().info(f"site {site.site_id}: {len(site.channels)} channels")
        self._configure()
        while self._pending:
            self._on_input(*self._pending.popleft())

    def _on_filter(self, msg: object) -> None:
        try:
            spec = convert.filter_from_msg(msg)
        except RecordError as exc:
            self.health.reject("filter", str(exc))
            return
        if spec != self.filter:
            self.filter = spec
            self._configure()

    def _configure(self) -> None:
        """Once site and filter are known: build the core's config, warm the basis up."""
        if self.site is None or self.filter is None:
            return
        try:
            config = estimate.EstimatorConfig(
                mode=self.p["mode"], filter_spec=self.filter, alarms=self.limits,
                flat_limits=self.flat_limits,
                solver=SolverOptions(site_fit=bool(self.p["site_fit"])),
                site_learn_max_speed_mps=self.p["site_learn_max_speed_mps"],
                cache_dir=Path(self.p["basis_cache"]) if self.p["basis_cache"] else None,
                dynamic_k0=self.p["dynamic_k0"] or None)
        except RecordError as exc:
            self.health.reject("config", str(exc))
            return
        self.config = config
        # learnt afresh for a new site or configuration, the first one from the file
        self.dynamics, self._saved_dynamics = self._saved_dynamics, {}
        self._basis_ready = False
        self._pool.submit(self._warm_up, self.site, config)
        waiting, self._unconfigured = self._unconfigured, []
        self._submit(waiting)  # they have had their wait for strain

    def _warm_up(self, site: SiteInfo, config: estimate.EstimatorConfig) -> None:
        """In the worker: load (or compute once and cache) the basis (and the sleeper
        sensitivity tables) of every rail."""
        t0 = time.perf_counter()
        try:
            for rail, idx in estimate.rail_channels(site).items():
                estimate.rail_model(estimate.basis_config(site, idx, config, rail), config)
        except Exception as exc:  # a bad site must not stop the node: reported
            self.health.reject("basis", f"{type(exc).__name__}: {exc}")
            return
        self._basis_ready = True
        self.health.values["basis_s"] = f"{time.perf_counter() - t0:.3f}"
        self.get_logger().info(f"basis ready in {time.perf_counter() - t0:.2f} s")

    # ------------------------------------------------------------- inputs
    def _on_input(self, kind: str, decode: Decoder, msg: object) -> None:
        """One input message (``kind`` names it in the counters): decoded, judged and
        ordered by the sequencer, then fed to the passage buffer."""
        if self.buffer is None or self.site is None:
            if len(self._pending) == self._pending.maxlen:
                self.health.reject("no_site", f"{kind} dropped: no site description yet")
            self._pending.append((kind, decode, msg))
            return
        try:
            record = decode(msg, self.site)
            self.health.count(f"{kind}s_in")
            items = self.sequencer.push(record)
        except RecordError as exc:
            self.health.reject(kind, str(exc))
            return
        self.clock.saw(block=isinstance(record, SampleBlock), stream_ns=stream_time_ns(record),
                       clock_ns=self.get_clock().now().nanoseconds, wall_s=time.monotonic())
        self._feed(items)

    def _on_strain(self, msg: object) -> None:
        """One block of the impact channels, into the strain buffer (refused: counted)."""
        if self.strain is None:
            if self.site is not None:  # a site without impact channels: not ours to read
                self.health.count("strain_blocks_ignored")
            return
        imp = self.strain.impacts
        try:
            block = convert.block_from_msg(
                msg, channels=imp.channel_names, rate_hz=imp.sample_rate_hz,
                max_samples=max(1, round(MAX_STRAIN_BLOCK_S * imp.sample_rate_hz)))
            self.strain.add(block)
        except RecordError as exc:
            self.health.reject("strain_block", str(exc))
            return
        self.health.count("strain_blocks_in")
        self._release_strain()

    def _release_strain(self, timed_out: bool = False) -> None:
        """Estimate the passages whose strain samples have come (or waited long enough)."""
        if not self._awaiting_strain or self.strain is None:
            return
        end = self.strain.data_end_ns()
        now = time.monotonic()
        ready = [p for p, since in self._awaiting_strain
                 if (end is not None and end >= p.end_ns)
                 or now - since >= self.p["strain.wait_s"] or timed_out]
        if ready:
            self._awaiting_strain = [(p, t) for p, t in self._awaiting_strain if p not in ready]
            self._submit(with_strain(ready, self.strain))

    def _feed(self, items: list[StreamItem]) -> None:
        assert self.buffer is not None
        for item in items:
            if isinstance(item, StreamRestart) and self.strain is not None:
                self.strain.restart()
            try:
                self.buffer.add(item)
            except RecordError as exc:
                self.health.reject(type(item).__name__, str(exc))
        self._hand_over(self.buffer.poll())

    def _poll_clock(self) -> None:
        """With no block for ``idle_s`` (wall): release held inputs and poll on the clock.

        Only then: while blocks flow, the data decide (the node's clock, the
        simulator's ``/clock`` in particular, runs ahead of the conditioned blocks,
        which come one hop later; closing on it would cut passages short). The
        stream's time is the clock less the lag the latest inputs had, and a train is
        declared gone on it only when no input has come for ``passage.timeout_s`` of
        wall time (`wim_estimator.streamclock`).
        """
        if self.buffer is not None:
            poll = self.clock.poll(self.get_clock().now().nanoseconds, time.monotonic(),
                                   idle_s=self.p["idle_s"],
                                   timeout_s=self.p["passage.timeout_s"])
            if poll is not None:
                self._feed(self.sequencer.release_until(
                    poll.now_ns - round(self.p["hold_s"] * 1e9)))
                self._hand_over(self.buffer.poll(poll.now_ns, timeouts=poll.timeouts))
            elif self._missed:
                self._hand_over([])
        self._release_strain()

    def _hand_over(self, passages: list[Passage]) -> None:
        if self._missed and (passages or self._quiet()):
            passages = self._report_missed(passages)
        if self.strain is not None and passages:  # the wheels need the strain up to the end
            now = time.monotonic()
            self._awaiting_strain += [(p, now) for p in passages]
            self._release_strain()
            self._keep_journal()
            return
        self._submit(passages)

    def _submit(self, passages: list[Passage]) -> None:
        """Hand closed passages (with their strain windows) to the worker to estimate."""
        for passage in passages:
            if self.config is None:
                self._unconfigured.append(passage)
                continue
            self.health.count("passages_closed")
            if self._journal:
                with self._lock:
                    self._journal.in_flight[passage.passage_id] = (
                        passage.passage_id, passage.start_ns, passage.end_ns, False)
            self._pool.submit(self._estimate, passage, self.site, self.config, self.learning,
                              self.dynamics)
        self._keep_journal()

    # ------------------------------------------------------------ outputs
    def _estimate(self, passage: Passage, site: SiteInfo, config: estimate.EstimatorConfig,
                  learning: SiteLearning | None, dynamics: dict[str, DynamicLearning]
                  ) -> None:
        """In the worker: solve, publish the report and its alarms (never raises; a train
        whose estimate fails is reported not weighed, never dropped)."""
        t0 = time.perf_counter()
        try:
            fit = estimate.fit_or_not_weighed(passage, site, config, learning, dynamics)
            report: PassageReport = fit.report
            detail = fit.detail
        except Exception as exc:  # a bug: counted, and the train still reported
            detail = f"{type(exc).__name__}: {exc}"
            self.health.reject("passage", f"{passage.passage_id}: {detail}")
            report = estimate.not_weighed(passage, site, NotWeighedReason.SOLVER_FAILURE)
        solve_s = time.perf_counter() - t0
        if learning is not None:
            self._publish_learning(learning)
        self._keep_state(dynamics)
        self.pub.publish(convert.report_to_msg(report))
        if self._journal:
            with self._lock:
                self._journal.in_flight.pop(report.passage_id, None)
            self._keep_journal()
        if report.alarms:  # one array per train with alarms (docs/interfaces.md)
            self.alarm_pub.publish(convert.alarms_to_msg(report.alarms, site_id=site.site_id,
                                                         stamp_ns=report.end_ns))
        with self._lock:
            self.health.count("passages_reported")
            self.health.count(f"passages_{report.status}")
            if report.reason:
                self.health.count(f"passages_not_weighed.{report.reason}")
            self.health.count("alarms", len(report.alarms))
            if report.status == PassageStatus.WEIGHED:  # measured, failed, no_strain_data...
                self.health.count(f"wheels.{report.impact_status}")
            self.health.values["last_solve_s"] = f"{solve_s:.4f}"
            self.health.values["last_passage"] = report.passage_id
        if report.status == PassageStatus.NOT_WEIGHED:
            self.get_logger().warning(f"{report.passage_id}: NOT WEIGHED ({report.reason}: "
                                      f"{detail}), flags {[str(f) for f in report.flags]}")
        else:
            self.get_logger().info(f"{report.passage_id}: {len(report.axles)} axles, "
                                   f"{len(report.alarms)} alarm(s), solved in {solve_s:.3f} s")

    # ------------------------------------------------------------ journal
    def _open_journal(self) -> Journal | None:
        """The journal the parameter names ('auto': one per domain and node, in the state
        directory); None when off or when its directory cannot be made (said once)."""
        path = self.p["journal_file"]
        if not path:
            return None
        if path == "auto":
            path = default_journal_path(self.get_fully_qualified_name())
        try:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            self.get_logger().error(f"journal_file {path}: {exc}; running without a journal")
            return None
        self.get_logger().info(f"journal: {path}")
        return Journal(path)

    def _keep_journal(self) -> None:
        """Write what is in progress (open, closing, being solved), when it changed."""
        if self._journal and self.buffer is not None:
            with self._lock:
                try:
                    self._journal.write(self.site.site_id, self.buffer.pending())
                except OSError as exc:  # a full disk costs the journal, not the reports
                    self.health.reject("journal", f"{type(exc).__name__}: {exc}")

    def _quiet(self) -> bool:
        """Nothing in progress and the blocks stopped: what the journal lists is not coming."""
        idle = self.clock.blocks_idle(time.monotonic(), idle_s=self.p["idle_s"])
        return idle and self.clock.has_blocks and not self.buffer.pending()

    def _report_missed(self, passages: list[Passage]) -> list[Passage]:
        """Report what the journal of the estimator that died lists, not weighed; the rest
        of the train it held open, if that is the first passage now (its first axles
        missed), is that train: one report under the journal's id."""
        missed, self._missed = self._missed, []
        rest = passages[0] if passages and PassageFlag.PARTIAL_TRAIN in passages[0].flags else None
        for pid, start_ns, last_ns, was_open in missed:
            end_ns, flags = last_ns, ()
            if was_open and rest is not None:
                end_ns, flags = rest.end_ns, rest.flags
                passages = passages[1:]
            report = estimate.not_weighed_report(pid, self.site.site_id, start_ns, end_ns,
                                                 NotWeighedReason.ESTIMATOR_RESTARTED, flags)
            self.pub.publish(convert.report_to_msg(report))
            with self._lock:
                self.health.count("passages_reported")
                self.health.count("passages_not_weighed.estimator_restarted")
            self.get_logger().warning(f"{pid}: NOT WEIGHED (estimator_restarted): the "
                                      "estimator before this one died while it held it")
        return passages

    def _alarm(self, alarm: Alarm) -> None:
        """Publish one alarm that no passage carries (about the site or the stream)."""
        self.alarm_pub.publish(convert.alarms_to_msg(
            [alarm], site_id=self.site.site_id if self.site else "?",
            stamp_ns=self.get_clock().now().nanoseconds))

    def _load_state(self) -> SiteState:
        """What earlier runs learnt of the site (``site_state_file``), else a fresh start."""
        path = self.p["site_state_file"]
        if not path or not Path(path).exists():
            return SiteState()
        try:
            state = SiteState.load(path)
        except RecordError as exc:  # a damaged file must not stop the node: start afresh
            self.health.reject("site_state", str(exc))
            return SiteState()
        self.get_logger().info(
            f"site state from {path}: stiffnesses of {sorted(state.learning.rails)}, "
            f"dynamics of {sorted(state.dynamics)}")
        return state

    def _keep_state(self, dynamics: dict[str, DynamicLearning]) -> None:
        """In the worker, after a passage: save what the site learnt, when asked."""
        if not self.p["site_state_file"] or (self.learning is None and not dynamics):
            return
        try:
            SiteState(self._stiffnesses, dynamics).save(self.p["site_state_file"])
        except OSError as exc:  # a full disk costs the file, not the estimates
            self.health.reject("site_state", f"{type(exc).__name__}: {exc}")

    def _publish_learning(self, learning: SiteLearning) -> None:
        """In the worker, after a passage: publish the stiffnesses learnt."""
        site_id = self.site.site_id if self.site else "?"
        statuses = [stiffness_status(f"wim/{site_id}/estimator/site_{rail}", s)
                    for rail, s in sorted(learning.rails.items())]
        with self._lock:
            self._site_statuses = statuses
            self.health.values["site_passages_learnt"] = str(
                max((s.passages for s in learning.rails.values()), default=0))
        # now, not at the next period: with /clock the period may never come (bag ended)
        self.diag.publish(convert.health_to_msg(statuses, self.get_clock().now().nanoseconds))

    def _publish_diagnostics(self) -> None:
        site_id = self.site.site_id if self.site else "?"
        if self.health.counters["rejected"]:
            level, message = "warn", f"{self.health.counters['rejected']} message(s) rejected"
        elif not self._basis_ready:
            level, message = "warn", "waiting for site, filter and basis"
        else:
            level, message = "ok", "estimating"
        self.health.values["basis_ready"] = str(self._basis_ready)
        self.health.values.update({f"publishers.{kind}": str(sub.get_publisher_count())
                                   for kind, sub in self._inputs.items()})
        if self.buffer is not None:
            self.health.values.update(
                {f"buffer.{k}": str(v) for k, v in vars(self.buffer.stats).items()})
            self.health.values.update(
                {f"sequencer.{k}": str(v) for k, v in vars(self.sequencer.stats).items()})
        if self.strain is not None:
            self.health.values.update(
                {f"strain.{k}": str(v) for k, v in vars(self.strain.stats).items()})
        with self._lock:
            own = self.health.status(f"wim/{site_id}/estimator", self.get_fully_qualified_name(),
                                     level, message)
            statuses = [own, *self._site_statuses]
        self.diag.publish(convert.health_to_msg(statuses, self.get_clock().now().nanoseconds))

    def destroy_node(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
        super().destroy_node()


def default_journal_path(node_name: str) -> Path:
    """``$WIM_STATE_DIR`` (default ``~/.local/state/wim``) / ``journal-<ROS_DOMAIN_ID>-<the
    node's fully qualified name, / as _>.json``: two chains on one machine (domains,
    namespaces) never share a journal."""
    root = Path(os.environ.get("WIM_STATE_DIR") or Path.home() / ".local" / "state" / "wim")
    domain = os.environ.get("ROS_DOMAIN_ID") or "0"
    return root / f"journal-{domain}-{node_name.strip('/').replace('/', '_')}.json"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``wim-estimator-node``; ROS arguments after ``--ros-args``."""
    return run_node(EstimatorNode, argv, PARAMS, __doc__.split("\n\n")[0])


if __name__ == "__main__":
    sys.exit(main())
