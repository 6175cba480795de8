"""``wim-replay``: publish a recorded bag with its original timing and QoS.

    wim-replay BAG [-r/--rate R] [-l/--loop] [--topics T ...] [--start-offset S]
               [--clock [HZ]] [--wait-for-subscribers N] [--wait-timeout S]
               [--strict] [--json] [--ros-args ...]

Messages go out as the serialized bytes recorded (``Publisher.publish(bytes)``),
each at ``start + (log_time - t0) / rate`` (wall clock), ``t0`` being the bag's
first log time plus ``--start-offset``. Each topic is offered with the QoS its
publishers offered when recorded (history and depth, which DDS does not
report, from the contract topic or keep-last 100). ``--clock`` publishes
``/clock`` at bag time (HZ, default 100) so other nodes can run with
``use_sim_time``. ``--wait-for-subscribers N`` holds the start until every
publisher has N subscribers (or ``--wait-timeout`` passes). A damaged bag is
played as far as it is readable (``--strict`` refuses it). At the end a report
says what was played: counts per topic, durations, timing errors.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from wim_msgs_py import progress
from wim_msgs_py.bag import BagError, BagReader, TopicInfo
from wim_msgs_py.cli_io import HelpFormatter, pipe_safe
from wim_msgs_py.errors import RecordError
from wim_msgs_py.topics import message_class
from wim_msgs_py.topics import topic as contract_topic

DEFAULT_DEPTH = 100
CLOCK_TOPIC = "/clock"


def offer_qos(info: TopicInfo) -> Any:
    """The ``rclpy.qos.QoSProfile`` to publish a recorded topic with (see module doc)."""
    from rclpy.duration import Duration
    from rclpy.qos import (
        DurabilityPolicy,
        HistoryPolicy,
        LivelinessPolicy,
        QoSProfile,
        ReliabilityPolicy,
    )

    try:
        depth = contract_topic(info.name).qos.depth
    except RecordError:
        depth = DEFAULT_DEPTH
    offers = info.offered_qos_profiles
    same = offers and all(
        (o["reliability"], o["durability"]) == (offers[0]["reliability"], offers[0]["durability"])
        for o in offers
    )
    if not same:  # nothing recorded, or mixed offers: rosbag2 falls back to the default
        return QoSProfile(depth=depth)
    o = offers[0]

    def policy(enum: Any, name: str) -> Any:
        return enum.__members__.get(name.upper(), enum.SYSTEM_DEFAULT)

    def duration(d: dict[str, int]) -> Any:
        return Duration(nanoseconds=d["sec"] * 1_000_000_000 + d["nsec"])

    keep = o["history"] in ("keep_last", "keep_all") and o["depth"] > 0
    return QoSProfile(
        history=policy(HistoryPolicy, o["history"]) if keep else HistoryPolicy.KEEP_LAST,
        depth=o["depth"] if keep else depth,
        reliability=policy(ReliabilityPolicy, o["reliability"]),
        durability=policy(DurabilityPolicy, o["durability"]),
        deadline=duration(o["deadline"]),
        lifespan=duration(o["lifespan"]),
        liveliness=policy(LivelinessPolicy, o["liveliness"]),
        liveliness_lease_duration=duration(o["liveliness_lease_duration"]),
        avoid_ros_namespace_conventions=o["avoid_ros_namespace_conventions"],
    )


@dataclass
class ReplayReport:
    """What a replay did. Timing errors (ms) are publish time minus schedule."""

    bag: str
    rate: float
    loops: int = 0
    messages: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    bag_span_s: float = 0.0
    wall_s: float = 0.0
    timing_error_ms: dict[str, float] = field(default_factory=dict)
    skipped_topics: dict[str, str] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    stopped: bool = False

    def text(self) -> str:
        lines = [
            f"wim-replay: {self.bag}: {self.messages} messages in {self.wall_s:.3f} s wall "
            f"({self.bag_span_s:.3f} s of bag at rate {self.rate:g}, {self.loops} loop(s))"
            + (" - stopped early" if self.stopped else ""),
        ]
        lines += [f"  {name}: {n}" for name, n in sorted(self.counts.items())]
        if self.timing_error_ms:
            t = self.timing_error_ms
            lines.append(f"  timing error ms: median {t['median']:.3f}, p95 {t['p95']:.3f}, "
                         f"max {t['max']:.3f}")
        lines += [f"  skipped {n}: {why}" for n, why in self.skipped_topics.items()]
        lines += [f"  damaged: {p}" for p in self.problems]
        return "\n".join(lines)


def _error_stats(errors_ns: list[int]) -> dict[str, float]:
    if not errors_ns:
        return {}
    ms = sorted(e / 1e6 for e in errors_ns)
    return {
        "median": statistics.median(ms),
        "p95": ms[min(len(ms) - 1, int(0.95 * len(ms)))],
        "max": ms[-1],
        "mean": statistics.fmean(ms),
    }


class Player:
    """Publishers for the chosen topics of a bag on ``node`` and the timed playback loop."""

    def __init__(
        self,
        node: Any,
        reader: BagReader,
        *,
        topics: Sequence[str] | None = None,
        clock_hz: float | None = None,
    ) -> None:
        self.node = node
        self.reader = reader
        self.clock_hz = clock_hz
        self.report_skipped: dict[str, str] = {}
        self.publishers: dict[str, Any] = {}
        chosen = reader.topics if topics is None else {
            n: t for n, t in reader.topics.items() if n in set(topics)
        }
        for missing in set(topics or ()) - set(reader.topics):
            self.report_skipped[missing] = "not in the bag"
        for name, info in chosen.items():
            if clock_hz is not None and name == CLOCK_TOPIC:
                self.report_skipped[name] = "replaced by --clock"
                continue
            try:
                cls = message_class(info.type)
            except RecordError as exc:
                self.report_skipped[name] = str(exc)
                continue
            self.publishers[name] = node.create_publisher(cls, name, offer_qos(info))
        self._clock_pub = None
        if clock_hz is not None:
            from rclpy.qos import QoSProfile, ReliabilityPolicy
            from rosgraph_msgs.msg import Clock

            self._clock_msg = Clock
            self._clock_pub = node.create_publisher(
                Clock, CLOCK_TOPIC, QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
            )

    def wait_for_subscribers(self, count: int, timeout_s: float) -> bool:
        """Wait until every publisher has ``count`` subscribers; False on timeout."""
        deadline = time.monotonic() + timeout_s
        while any(p.get_subscription_count() < count for p in self.publishers.values()):
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True

    def _publish_clock(self, bag_ns: int) -> None:
        from builtin_interfaces.msg import Time

        msg = self._clock_msg(clock=Time(sec=bag_ns // 1_000_000_000,
                                         nanosec=bag_ns % 1_000_000_000))
        self._clock_pub.publish(msg)

    def play(
        self,
        *,
        rate: float = 1.0,
        start_offset_s: float = 0.0,
        loop: bool = False,
        should_stop: Callable[[], bool] = lambda: False,
    ) -> ReplayReport:
        """Publish the bag (once, or until stopped with ``loop``); returns the report."""
        if not rate > 0:
            raise RecordError("rate", f"must be > 0, got {rate}")
        report = ReplayReport(str(self.reader.path), rate, skipped_topics=self.report_skipped)
        t0 = self.reader.start_time_ns + round(start_offset_s * 1e9)
        errors: list[int] = []
        wall0 = time.monotonic_ns()
        last_ns = t0
        clock_step = None if self.clock_hz is None else round(1e9 / self.clock_hz)
        while True:
            start = time.monotonic_ns()
            next_clock = start
            total = sum(self.reader.topics[t].message_count for t in self.publishers)
            for msg in progress.steps(self.reader.messages(topics=list(self.publishers),
                                                           start_ns=t0), "replay", total):
                target = start + round((msg.log_time_ns - t0) / rate)
                while True:
                    now = time.monotonic_ns()
                    if clock_step is not None and next_clock <= min(now, target):
                        self._publish_clock(t0 + round((next_clock - start) * rate))
                        next_clock += clock_step
                        continue
                    wake = target if clock_step is None else min(target, next_clock)
                    if now >= wake or should_stop():
                        break
                    time.sleep(min((wake - now) / 1e9, 0.1))
                if should_stop():
                    report.stopped = True
                    break
                sent = time.monotonic_ns()
                self.publishers[msg.topic].publish(msg.data)
                errors.append(sent - target)
                report.counts[msg.topic] = report.counts.get(msg.topic, 0) + 1
                report.messages += 1
                last_ns = max(last_ns, msg.log_time_ns)
            report.loops += 1
            if not loop or report.stopped or report.messages == 0:
                break
        if clock_step is not None:
            self._publish_clock(last_ns)
        report.wall_s = (time.monotonic_ns() - wall0) / 1e9
        report.bag_span_s = (last_ns - t0) / 1e9
        report.timing_error_ms = _error_stats(errors)
        report.problems = list(self.reader.problems)
        return report

    def wait_all_acked(self, timeout_s: float) -> None:
        """Give reliable subscribers the time to acknowledge what was published."""
        from rclpy.duration import Duration

        for pub in self.publishers.values():
            pub.wait_for_all_acked(Duration(nanoseconds=round(timeout_s * 1e9)))


def _parse(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="wim-replay", formatter_class=HelpFormatter,
        description="Publish a recorded bag with its original timing and QoS (the short "
                    "flags are those of `ros2 bag play`: -r, -l, -s).",
    )
    p.add_argument("bag", type=Path, help="bag directory or .mcap file")
    p.add_argument("-r", "--rate", type=float, default=1.0, help="speed factor")
    p.add_argument("-l", "--loop", action="store_true", help="play again until stopped")
    p.add_argument("--topics", nargs="+", metavar="T",
                   help="only these topics of the bag (the leading / may be left out)")
    p.add_argument("-s", "--storage", choices=("mcap",), default="mcap",
                   help="storage plugin (as ros2 bag; only mcap)")
    p.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                   help="skip the first S s of the bag")
    p.add_argument("--clock", type=float, nargs="?", const=100.0, metavar="HZ",
                   help="publish /clock at bag time, HZ times per s (100 when HZ is left out)")
    p.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                   help="start once every topic has N subscribers")
    p.add_argument("--wait-timeout", type=float, default=10.0, metavar="S",
                   help="give up waiting for subscribers after S s")
    p.add_argument("--strict", action="store_true", help="refuse a damaged bag")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p.parse_args(argv)


def chosen_topics(reader: BagReader, topics: Sequence[str] | None) -> list[str] | None:
    """``--topics`` as the bag's names (``wim/site`` is ``/wim/site``); a name the bag
    does not hold raises `RecordError` listing the bag's topics."""
    if topics is None:
        return None
    names = ["/" + t.lstrip("/") for t in topics]
    missing = [t for t in names if t not in reader.topics]
    if missing:
        raise RecordError("--topics", f"{', '.join(missing)} not in the bag; its topics: "
                                      f"{', '.join(sorted(reader.topics))}")
    return names


@pipe_safe
def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``wim-replay``; returns the exit code."""
    import rclpy
    from rclpy.utilities import remove_ros_args

    from wim_msgs_py.nodes import init_stoppable

    full = list(sys.argv[1:] if argv is None else argv)
    args = _parse(remove_ros_args(["wim-replay", *full])[1:])
    progress.enable(not args.quiet)
    try:
        reader = BagReader(args.bag, lenient=not args.strict)
        topics = chosen_topics(reader, args.topics)
    except (BagError, RecordError) as exc:
        print(f"wim-replay: {exc}", file=sys.stderr)
        return 2
    for problem in reader.problems:
        print(f"wim-replay: warning: {problem}; playing what is readable", file=sys.stderr)
    node, stopped = init_stoppable("wim-replay", full, "wim_replay")
    try:
        player = Player(node, reader, topics=topics, clock_hz=args.clock)
        if args.wait_for_subscribers > 0 and not player.wait_for_subscribers(
            args.wait_for_subscribers, args.wait_timeout
        ):
            print(f"wim-replay: warning: not every topic has {args.wait_for_subscribers} "
                  f"subscriber(s) after {args.wait_timeout} s; playing anyway", file=sys.stderr)
        report = player.play(rate=args.rate, start_offset_s=args.start_offset, loop=args.loop,
                             should_stop=stopped)
        player.wait_all_acked(2.0)
    except (BagError, RecordError) as exc:
        print(f"wim-replay: {exc}", file=sys.stderr)
        return 2
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print(json.dumps(asdict(report), indent=2) if args.json else report.text(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
