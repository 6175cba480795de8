"""`wim-sim-node`: stream a simulated site over ROS 2 (``python -m wim_sim.node``).

Runs a scenario (or a day of traffic, ``trains`` > 1) through the simulator core
and publishes, each at its own time, the raw load-cell blocks (a block is sent
when its last sample has been acquired), the impact channels' blocks on
``wim/rail_strain/raw`` when the site has shear bridges (``strain_block_s`` each, due
at their end likewise), the axle detections, the RFID reads,
the ground truth of each train (when the train starts) and the site description
(transient-local, once).

Pacing: ``realtime: true`` follows the wall clock (stamps moved to the wall clock
when ``stamps_from_wall``); otherwise the node publishes ``/clock`` and streams
``speedup`` times faster than real time (0: flat out), jumping over the quiet
gaps between trains when ``skip_gaps``; the other nodes then run with
``use_sim_time:=true``. After the last train it keeps the clock running for
``tail_s`` (simulated) so that time-outs downstream can expire, then exits 0
(``exit_when_done``).

Before streaming it waits until every streamed topic has its expected number of
subscribers (``wait_for_subscribers.*``: by default the conditioning on the raw
blocks, the conditioning and the estimator on the axle counter, the estimator on the
RFID reads, up to ``wait_for_subscribers.timeout_s`` = 30 s)
so that nothing is lost at start; streaming without them is said in the log and on
``/diagnostics`` (WARN, ``streamed_without``). Every callback runs under the one
guard (`GuardedNode`): a failure is logged, counted and reported, and a train whose
simulation fails is skipped, counted (``rejected.simulation``). The next train is
simulated in a worker thread while the current one streams.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

from rclpy.parameter import Parameter

from wim_msgs_py import convert, topics
from wim_msgs_py.nodes import GuardedNode, Param, declare_params, run_node
from wim_msgs_py.records import AxleDetection, SampleBlock, TrainTruth, VehicleRead
from wim_sim.run import SimRun, iter_blocks, iter_strain_blocks, run_scenario
from wim_sim.scenario import load_scenario, parse_override
from wim_sim.traffic import TrafficSpec, run_traffic

# Pacing tick (s): an event goes out at most this late; each tick costs CPU.
TICK_S = 0.01
# How many events one tick may publish when streaming flat out (speedup 0), so the
# executor still serves the node's other work between bursts.
MAX_EVENTS_PER_TICK = 50
# Speed-up of the clock's tail when streaming flat out.
FLAT_OUT_TAIL_SPEEDUP = 100.0

PARAMS: tuple[Param, ...] = (
    Param("scenario", "paper-8", "shipped scenario name or YAML path"),
    Param("set", [""], "scenario overrides, 'dotted.path=value' (YAML scalar/list) each"),
    Param("seed", -1, "scenario seed (-1: the scenario's; traffic: the plan's seed)"),
    Param("block_samples", 100, "samples per published block (per channel)", minimum=1),
    Param("strain_block_s", 0.1, "seconds per block of the impact channels", minimum=1e-4),
    Param("realtime", False, "pace on the wall clock; false: publish /clock, run `speedup`x"),
    Param("speedup", 20.0, "simulated s per wall s when not realtime (0: as fast as possible)",
          unit="1", minimum=0.0),
    Param("skip_gaps", True, "not realtime: jump over the quiet time between trains"),
    Param("stamps_from_wall", True, "realtime: move stamps so that the first event is now"),
    Param("trains", 1, "trains to run; > 1 runs traffic.py's day of traffic; 0: endless",
          minimum=0),
    Param("traffic.vehicles", [1, 4], "traffic: min, max vehicles per train"),
    Param("traffic.speed_mps", [10.0, 25.0], "traffic: min, max speed"),
    Param("traffic.gap_s", [30.0, 300.0], "traffic: min, max quiet time between trains"),
    Param("traffic.vehicle_types", ["shimmns", "passenger_coach"], "traffic: catalogue types"),
    Param("wait_for_subscribers.raw_blocks", 1, "subscribers of the raw blocks to wait for"),
    Param("wait_for_subscribers.axle_counter", 2, "subscribers of the axle counter to wait for "
          "(the conditioning's tare and the estimator)"),
    Param("wait_for_subscribers.train_info", 1, "subscribers of the RFID reads to wait for"),
    Param("wait_for_subscribers.truth", 0, "subscribers of the ground truth to wait for"),
    Param("wait_for_subscribers.rail_strain", 0,
          "subscribers of the impact channels to wait for (sites with shear bridges)"),
    Param("wait_for_subscribers.timeout_s", 30.0, "stream anyway after this long",
          minimum=0.0),
    Param("wait_for_subscribers.settle_s", 0.5, "then wait this long for the rest of the graph",
          minimum=0.0),
    Param("tail_s", 3.0, "simulated time the clock runs on after the last train", minimum=0.0),
    Param("exit_when_done", True, "exit 0 after the last train (else idle until shutdown)"),
    Param("diagnostics_period_s", 1.0, "period of the /diagnostics status (s)", minimum=0.01),
)


@dataclass(frozen=True)
class Event:
    """One thing to publish: at ``due_ns`` (stream time), ``kind`` with its ``record``."""

    due_ns: int
    order: int
    kind: str
    record: Any


def train_events(run: SimRun, block_samples: int, strain_block_s: float = 0.1) -> list[Event]:
    """Everything one train publishes, by due time.

    The truth is due first; a block (load cells or impact channels) is due when its last
    sample is taken (its ``end_ns``); detections and reads at their stamps.
    """
    events = [Event(b.end_ns, 1, "block", b) for b in iter_blocks(run, block_samples)]
    events += [Event(b.end_ns, 1, "strain", b) for b in iter_strain_blocks(run, strain_block_s)]
    events += [Event(d.stamp_ns, 2, "detection", d) for d in run.detections if d.stamp_ns >= 0]
    events += [Event(r.stamp_ns, 3, "vehicle", r) for r in run.vehicle_reads]
    events.sort(key=lambda e: (e.due_ns, e.order))
    return [Event(events[0].due_ns, 0, "truth", run.truth), *events]


def shifted(record: Any, offset_ns: int) -> Any:
    """``record`` with every stamp moved by ``offset_ns``."""
    if offset_ns == 0:
        return record
    if isinstance(record, SampleBlock | AxleDetection | VehicleRead):
        return dataclasses.replace(record, stamp_ns=record.stamp_ns + offset_ns)
    if isinstance(record, TrainTruth):
        axles = tuple(dataclasses.replace(a, stamp_ns=a.stamp_ns + offset_ns) if a.stamp_ns >= 0
                      else a for a in record.axles)
        return dataclasses.replace(record, stamp_ns=record.stamp_ns + offset_ns, axles=axles)
    raise TypeError(f"no stamps known in {type(record).__name__}")


class SimNode(GuardedNode):
    """Streams simulated trains; see the module docstring."""

    def __init__(self) -> None:
        super().__init__("wim_sim")
        self.p = declare_params(self, PARAMS)
        if self.get_parameter("use_sim_time").value:
            # This node is the clock: it must not wait for its own /clock.
            self.set_parameters([Parameter("use_sim_time", value=False)])
        streams = {"block": topics.RAW_BLOCKS, "detection": topics.AXLE_COUNTER,
                   "vehicle": topics.TRAIN_INFO, "truth": topics.TRUTH,
                   "strain": topics.RAIL_STRAIN}
        self.pub = {kind: self.create_publisher(t.msg_class(), t.name, t.qos_profile())
                    for kind, t in streams.items()}
        self.site_pub = self.create_publisher(topics.SITE.msg_class(), topics.SITE.name,
                                              topics.SITE.qos_profile())
        self.clock_pub = None
        if not self.p["realtime"]:
            self.clock_pub = self.create_publisher(topics.CLOCK_TOPIC.msg_class(),
                                                   topics.CLOCK_TOPIC.name,
                                                   topics.CLOCK_TOPIC.qos_profile())
        self._runs = self._make_runs()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="wim_sim")
        self._next: Future | None = self._pool.submit(next, self._runs, None)
        self._events: list[Event] = []
        self._i = 0
        self._site = None
        self._offset_ns = 0
        self._anchor: tuple[float, int] | None = None  # (wall s, stream ns) of pacing
        self._now_ns: int | None = None
        self._last_due: int | None = None
        self._tail: tuple[float, int] | None = None  # (wall s, clock ns) at its start
        self._waiting_since: float | None = None
        self._matched_at: float | None = None
        self.trains_sent = 0
        self.events_sent = 0
        self._state = "waiting for subscribers"
        self.diag = self.create_publisher(topics.DIAGNOSTICS.msg_class(), topics.DIAGNOSTICS.name,
                                          topics.DIAGNOSTICS.qos_profile())
        self.create_wall_timer(self.p["diagnostics_period_s"], self._publish_diagnostics)
        self._timer = self.create_timer(TICK_S, self._tick)

    # ------------------------------------------------------------------ set-up
    def _overrides(self) -> dict[str, object]:
        over = dict(parse_override(s) for s in self.p["set"] if s.strip())
        if self.p["seed"] >= 0 and self.p["trains"] == 1:
            over["seed"] = int(self.p["seed"])
        return over

    def _make_runs(self) -> Iterator[SimRun]:
        """The trains to stream, simulated lazily (in the worker thread)."""
        over = self._overrides()
        scenario = load_scenario(self.p["scenario"], over)  # a bad one fails here, clearly
        n = int(self.p["trains"])
        if n == 1:
            return (run_scenario(scenario) for _ in range(1))
        spec = TrafficSpec(
            n_trains=n if n > 0 else None,
            seed=max(0, int(self.p["seed"])),
            vehicles=tuple(int(v) for v in self.p["traffic.vehicles"]),
            speed_mps=tuple(float(v) for v in self.p["traffic.speed_mps"]),
            gap_s=tuple(float(v) for v in self.p["traffic.gap_s"]),
            vehicle_types=tuple(self.p["traffic.vehicle_types"]),
        )
        return run_traffic(self.p["scenario"], spec, over)

    def _subscribers_ready(self) -> bool:
        need = {"block": "raw_blocks", "detection": "axle_counter", "vehicle": "train_info",
                "truth": "truth", "strain": "rail_strain"}
        wanted = {kind: self.p[f"wait_for_subscribers.{key}"] for kind, key in need.items()}
        missing = {kind: n for kind, n in wanted.items()
                   if self.pub[kind].get_subscription_count() < n}
        now = time.monotonic()
        if self._waiting_since is None:
            self._waiting_since = now
        if missing and now - self._waiting_since > self.p["wait_for_subscribers.timeout_s"]:
            self.get_logger().warning(f"streaming without all subscribers: wanted {missing}")
            self.health.values["streamed_without"] = ", ".join(
                f"{kind} ({n} wanted)" for kind, n in missing.items())
            missing = {}
        if missing:
            self._state = "waiting for subscribers: " + ", ".join(sorted(missing))
            return False
        # Matched: give the nodes downstream the same time to find each other.
        self._matched_at = self._matched_at or now
        return now - self._matched_at >= self.p["wait_for_subscribers.settle_s"]

    # --------------------------------------------------------------- streaming
    def _tick(self) -> None:
        if self._i >= len(self._events):
            state = self._next_train()
            if state == "waiting":
                return
            if state == "done":
                self._run_tail()
                return
        assert self._anchor is not None
        wall0, stream0 = self._anchor
        speed = self._speed()
        limit = None if speed <= 0 else stream0 + round((time.monotonic() - wall0) * speed * 1e9)
        sent = 0
        while self._i < len(self._events):
            ev = self._events[self._i]
            if ev.due_ns > (limit if limit is not None else ev.due_ns) or (
                    limit is None and sent >= MAX_EVENTS_PER_TICK):
                break
            self._publish(ev)
            self._i += 1
            sent += 1
        if self.clock_pub is not None and self._last_due is not None:
            # The clock runs on between events (and through kept gaps), never past the next.
            now = self._last_due
            if limit is not None and self._i < len(self._events):
                now = max(now, min(limit, self._events[self._i].due_ns - 1))
            self._set_clock(now + self._offset_ns)

    def _speed(self) -> float:
        """Stream seconds per wall second (0: no limit)."""
        return 1.0 if self.p["realtime"] else float(self.p["speedup"])

    def _next_train(self) -> str:
        """Start streaming the next simulated train: ``streaming``, ``waiting`` or ``done``."""
        if self._next is None:
            return "done"
        if not self._next.done():
            return "waiting"
        try:
            run = self._next.result()
        except Exception as exc:  # this train's simulation failed: the others go on
            self.health.reject("simulation", f"{type(exc).__name__}: {exc}")
            self._next = self._pool.submit(next, self._runs, None)
            return "waiting"
        if run is None:
            self._next = None
            return "done"
        if run.site != self._site:
            # Published before the subscriber wait, so the nodes are set up before data come.
            self._site = run.site
            self.site_pub.publish(convert.site_to_msg(run.site))
        if self.trains_sent == 0 and not self._subscribers_ready():
            return "waiting"
        self._next = self._pool.submit(next, self._runs, None)
        self._events, self._i = train_events(run, int(self.p["block_samples"]),
                                             float(self.p["strain_block_s"])), 0
        first = self._events[0].due_ns
        now_wall = time.monotonic()
        if self.p["realtime"] and self.p["stamps_from_wall"]:
            self._offset_ns = time.time_ns() - first
        keep_gap = self._anchor is not None and (self.p["realtime"] or not self.p["skip_gaps"])
        if keep_gap and self._speed() > 0:
            wall0, stream0 = self._anchor
            # Simulating this train took longer than its gap: start it now.
            keep_gap = wall0 + (first - stream0) * 1e-9 / self._speed() >= now_wall
        if not keep_gap or (self.p["realtime"] and self.p["stamps_from_wall"]):
            self._anchor = (now_wall, first)
        self.trains_sent += 1
        self._state = f"streaming train {self.trains_sent}"
        self.health.count("trains")
        self.get_logger().info(f"train {self.trains_sent}: {run.truth.train_id}, "
                               f"{len(run.truth.axles)} axles, {run.duration_s:.2f} s")
        return "streaming"

    def _publish(self, ev: Event) -> None:
        record = shifted(ev.record, self._offset_ns)
        if ev.kind in ("block", "strain"):
            msg = convert.block_to_msg(record)
        elif ev.kind == "detection":
            msg = convert.detection_to_msg(record)
        elif ev.kind == "vehicle":
            msg = convert.vehicle_to_msg(record)
        else:
            msg = convert.truth_to_msg(record)
        self.pub[ev.kind].publish(msg)
        self.events_sent += 1
        self._last_due = ev.due_ns

    def _set_clock(self, now: int) -> None:
        """Publish ``/clock`` = ``now`` (ns) unless time would stand still or go back."""
        if self._now_ns is None or now > self._now_ns:
            self._now_ns = now
            self.clock_pub.publish(convert.clock_to_msg(now))

    def _run_tail(self) -> None:
        """After the last train: run the clock on for ``tail_s``, then finish."""
        now = time.monotonic()
        if self._tail is None:
            self._tail = (now, self._now_ns or 0)
        speed = self._speed() or FLAT_OUT_TAIL_SPEEDUP
        elapsed_ns = round((now - self._tail[0]) * speed * 1e9)
        tail_ns = round(self.p["tail_s"] * 1e9)
        if self.clock_pub is not None:
            self._set_clock(self._tail[1] + min(elapsed_ns, tail_ns))
        if elapsed_ns < tail_ns:
            return
        self._state = f"done: {self.trains_sent} train(s)"
        self.get_logger().info(f"done: {self.trains_sent} train(s), {self.events_sent} messages")
        self._timer.cancel()
        if self.p["exit_when_done"]:
            raise SystemExit(0)

    def _publish_diagnostics(self) -> None:
        self.health.values["events_sent"] = str(self.events_sent)
        level = "warn" if (self.health.counters["rejected"]
                           or "streamed_without" in self.health.values) else "ok"
        own = self.health.status("wim/sim/node", self.get_fully_qualified_name(), level,
                                 self._state)
        self.diag.publish(convert.health_to_msg([own], self.get_clock().now().nanoseconds))

    def destroy_node(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
        super().destroy_node()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``wim-sim-node``; ROS arguments after ``--ros-args``."""
    return run_node(SimNode, argv, PARAMS, __doc__.split("\n\n")[0])


if __name__ == "__main__":
    sys.exit(main())
