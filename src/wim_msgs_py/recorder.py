"""``wim-record``: record topics into a rosbag2 MCAP bag; ``info`` and ``repair`` of a bag.

    wim-record [--all-wim | -a/--all | --topics T ...] -o/--out BAG [--namespace NS]
               [--split-size MB] [-d/--split-duration S] [--compression zstd|lz4|none]
               [--chunk-size KB] [--flush-interval S] [--duration S] [--ros-args ...]
    wim-record info BAG
    wim-record repair BAG

The short flags are those of ``ros2 bag record`` that mean the same (``-a``, ``-o``,
``-d`` = ``--max-bag-duration``, ``-s mcap``); ``--namespace NS`` records the
contract's topics of a site running in that namespace (``NS/wim/...``, its clock
``NS/clock``, as ``wim-pipeline --namespace`` remaps it). ``info`` prints what
``ros2 bag info`` prints: files, size, duration, start and end, messages, and per
topic its type, count and serialization format.

The recorder node subscribes raw (serialized CDR, no deserialization) to each
wanted topic as soon as a publisher of it is discovered, with a QoS every
publisher serves (reliable / transient-local only when all offer it, as rosbag2
adapts), and records each publisher's offered QoS and the type hash in the bag.
Discovery runs on a timer, so late-joining topics are picked up. Log times are
the node clock at reception (sim time with ``use_sim_time``). The open chunk is
written out every ``--flush-interval`` so a crash loses at most that much.
SIGINT/SIGTERM finalise the bag; a full disk stops recording with an error
naming the file and keeps what was written (exit code 1).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from wim_msgs_py.bag import BagError, BagWriteError, BagWriter, qos_profile, repair_bag
from wim_msgs_py.bag.errors import TypeDefinitionError
from wim_msgs_py.bag.typesys import type_hash
from wim_msgs_py.cli_io import HelpFormatter, pipe_safe
from wim_msgs_py.topics import TOPICS, message_class

# Topics every ROS node has: recorded only when named explicitly.
_HOUSEKEEPING = ("/rosout", "/parameter_events")
# History of the recorder's subscriptions: deep, so bursts (fast replays) are not dropped.
REQUEST_DEPTH = 1000


def qos_to_dict(profile: Any) -> dict[str, Any]:
    """An ``rclpy.qos.QoSProfile`` as a rosbag2 v9 profile dict."""

    def duration(d: Any) -> dict[str, int]:
        ns = int(d.nanoseconds)
        return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}

    return qos_profile(
        history=profile.history.name.lower(),
        depth=int(profile.depth),
        reliability=profile.reliability.name.lower(),
        durability=profile.durability.name.lower(),
        deadline=duration(profile.deadline),
        lifespan=duration(profile.lifespan),
        liveliness=profile.liveliness.name.lower(),
        liveliness_lease_duration=duration(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def request_qos(offers: Sequence[dict[str, Any]], depth: int = REQUEST_DEPTH) -> Any:
    """The subscription QoS that matches every offer (rosbag2's ``adapt_request_to_offers``)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    all_reliable = bool(offers) and all(o["reliability"] == "reliable" for o in offers)
    all_latched = bool(offers) and all(o["durability"] == "transient_local" for o in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if all_reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=(
            DurabilityPolicy.TRANSIENT_LOCAL if all_latched else DurabilityPolicy.VOLATILE
        ),
    )


class Recorder:
    """Subscribe raw to topics as publishers appear and write what arrives.

    ``wanted`` are fully qualified topic names, or None for every topic seen.
    ``on_error`` is called once with the ``BagWriteError`` that stopped recording.
    """

    def __init__(
        self,
        node: Any,
        writer: BagWriter,
        wanted: Sequence[str] | None,
        *,
        on_error: Callable[[BagWriteError], None] | None = None,
    ) -> None:
        self.node = node
        self.writer = writer
        self.wanted = None if wanted is None else tuple(wanted)
        self.counts: dict[str, int] = {}
        self.error: BagWriteError | None = None
        self._on_error = on_error
        self._subs: dict[str, Any] = {}
        self._clock = node.get_clock()

    def discover(self) -> list[str]:
        """Subscribe to the wanted topics that have publishers now; returns the new ones."""
        if self.wanted is None:
            names = [n for n, _ in self.node.get_topic_names_and_types()
                     if n not in _HOUSEKEEPING]
        else:
            names = list(self.wanted)
        new = []
        for name in names:
            if name in self._subs or self.error is not None:
                continue
            infos = self.node.get_publishers_info_by_topic(name)
            if not infos:
                continue
            msg_type = infos[0].topic_type
            offers = [qos_to_dict(i.qos_profile) for i in infos]
            try:
                digest = type_hash(msg_type)
            except TypeDefinitionError:
                digest = str(infos[0].topic_type_hash)
            self.writer.add_topic(name, msg_type, offers, type_description_hash=digest)
            self._subs[name] = self.node.create_subscription(
                message_class(msg_type), name, self._callback(name), request_qos(offers),
                raw=True,
            )
            self.counts[name] = 0
            new.append(name)
        return new

    def _callback(self, name: str) -> Callable[[bytes], None]:
        # (msg) only: (msg, info) callbacks crash rclpy's EventsExecutor.
        def on_message(data: bytes) -> None:
            if self.error is not None:
                return
            try:
                self.writer.write(name, data, self._clock.now().nanoseconds)
            except BagWriteError as exc:
                self.error = exc
                if self._on_error is not None:
                    self._on_error(exc)
                return
            self.counts[name] += 1

        return on_message

    def flush(self) -> None:
        if self.error is None:
            try:
                self.writer.flush()
            except BagWriteError as exc:
                self.error = exc


def _parse(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="wim-record",
        description="Record topics into a rosbag2 MCAP bag directory "
        "(`wim-record info BAG` describes one, `wim-record repair BAG` recovers a damaged "
        "one).", formatter_class=HelpFormatter,
    )
    which = p.add_mutually_exclusive_group()
    which.add_argument("--all-wim", action="store_true",
                       help="every topic of the WIM contract (the default)")
    which.add_argument("-a", "--all", action="store_true", help="every topic discovered")
    which.add_argument("--topics", nargs="+", metavar="T", help="these topics")
    p.add_argument("-o", "--out", "--output", required=True, type=Path,
                   help="bag directory to create")
    p.add_argument("--namespace", default="", metavar="NS",
                   help="the site's ROS namespace, e.g. /site_a (its topics and NS/clock)")
    p.add_argument("-s", "--storage", choices=("mcap",), default="mcap",
                   help="storage plugin (as ros2 bag; only mcap)")
    p.add_argument("--split-size", type=float, metavar="MB", help="new file every MB (MiB)")
    p.add_argument("-d", "--split-duration", "--max-bag-duration", type=float, metavar="S",
                   help="new file every S s")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd",
                   help="chunk compression")
    p.add_argument("--chunk-size", type=float, default=1024, metavar="KB",
                   help="chunk size in KiB")
    p.add_argument("--flush-interval", type=float, default=1.0, metavar="S",
                   help="write the open chunk out at least every S s")
    p.add_argument("--discovery-interval", type=float, default=0.5, metavar="S",
                   help="look for new publishers every S s")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S s")
    p.add_argument("--executor", choices=("events", "single"), default="events",
                   help="rclpy executor of the recorder node")
    return p.parse_args(argv)


def _size(n_bytes: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n_bytes < 1024 or unit == "GiB":
            return f"{n_bytes:.0f} {unit}" if unit == "B" else f"{n_bytes:.1f} {unit}"
        n_bytes /= 1024
    return ""


def bag_info_text(path: Path) -> str:
    """What ``ros2 bag info`` prints of a bag (directory or bare ``.mcap``), from its files."""
    from datetime import datetime, timezone

    from wim_msgs_py.bag import BagReader

    reader = BagReader(path, lenient=True)
    info = reader.info()

    def stamp(ns: int) -> str:
        t = datetime.fromtimestamp(ns / 1e9, tz=timezone.utc)
        return f"{t.strftime('%b %d %Y %H:%M:%S.%f')[:-3]} UTC ({ns / 1e9:.9f})"

    size = sum(f.stat().st_size for f in reader.files)
    meta = reader.metadata
    lines = [
        f"Files:             {', '.join(f.name for f in reader.files)}",
        f"Bag size:          {_size(size)}",
        "Storage id:        mcap",
        f"ROS Distro:        {meta.ros_distro if meta else info.ros_distro}",
        f"Duration:          {info.duration_ns / 1e9:.9f}s",
        f"Start:             {stamp(info.starting_time_ns)}",
        f"End:               {stamp(info.end_time_ns)}",
        f"Messages:          {info.message_count}",
        f"Topic information: {len(info.topics)} topics",
    ]
    width = max((len(t.name) for t in info.topics), default=0)
    type_width = max((len(t.type) for t in info.topics), default=0)
    for t in sorted(info.topics, key=lambda t: t.name):
        lines.append(f"    Topic: {t.name:<{width}} | Type: {t.type:<{type_width}} | "
                     f"Count: {t.message_count} | Serialization Format: "
                     f"{t.serialization_format}")
    lines += [f"Problem:           {p}" for p in reader.problems]
    return "\n".join(lines)


def _info(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(prog="wim-record info",
                                description="describe a bag, as `ros2 bag info` does")
    p.add_argument("bag", type=Path, help="bag directory or .mcap file")
    args = p.parse_args(argv)
    try:
        print(bag_info_text(args.bag))
    except BagError as exc:
        print(f"wim-record info: {exc}", file=sys.stderr)
        return 1 if args.bag.exists() else 2
    return 0


def _repair(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(prog="wim-record repair",
                                description="recover the complete chunks of a damaged bag")
    p.add_argument("bag", type=Path)
    args = p.parse_args(argv)
    try:
        info, reports = repair_bag(args.bag)
    except BagError as exc:
        print(f"wim-record repair: {exc}", file=sys.stderr)
        return 1
    for r in reports:
        if r.problem is None:
            print(f"{r.path}: intact, {r.messages} messages")
        else:
            print(f"{r.path}: {r.problem}; kept {r.messages} messages in {r.chunks} chunks "
                  f"(original kept as {r.kept_original})")
    if info is not None:
        print(f"{args.bag}/metadata.yaml: {info.message_count} messages, "
              f"{len(info.topics)} topics, {info.duration_ns / 1e9:.3f} s")
    return 0


@pipe_safe
def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``wim-record``; returns the exit code."""
    import rclpy
    from rclpy.utilities import remove_ros_args

    from wim_msgs_py.nodes import init_stoppable

    full = list(sys.argv[1:] if argv is None else argv)
    own = remove_ros_args(["wim-record", *full])[1:]
    if own[:1] == ["repair"]:
        return _repair(own[1:])
    if own[:1] == ["info"]:
        return _info(own[1:])
    args = _parse(own)
    if args.namespace:
        ns = "/" + args.namespace.strip("/")
        # as wim-pipeline --namespace runs a site: its topics under NS, its clock NS/clock
        full += ["--ros-args", "-r", f"__ns:={ns}", "-r", f"/clock:={ns}/clock"]
    try:
        writer = BagWriter(
            args.out, compression=args.compression,
            chunk_size_b=int(args.chunk_size * 1024),
            split_size_b=None if args.split_size is None else int(args.split_size * 2**20),
            split_duration_s=args.split_duration,
        )
    except BagError as exc:
        print(f"wim-record: {exc}", file=sys.stderr)
        return 2

    node, stopped = init_stoppable("wim-record", full, "wim_recorder")
    if args.topics:
        wanted: list[str] | None = [node.resolve_topic_name(t) for t in args.topics]
    elif args.all:
        wanted = None
    else:
        wanted = [node.resolve_topic_name(t.name) for t in TOPICS]
    recorder = Recorder(node, writer, wanted)
    if args.executor == "events":
        from rclpy.experimental import EventsExecutor

        executor = EventsExecutor()
    else:
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor()
    executor.add_node(node)

    def discover() -> None:
        for name in recorder.discover():
            print(f"wim-record: recording {name}", flush=True)

    node.create_timer(args.discovery_interval, discover)
    node.create_timer(args.flush_interval, recorder.flush)
    discover()
    print(f"wim-record: writing {args.out}", flush=True)
    t_end = None if args.duration is None else time.monotonic() + args.duration
    code = 0
    try:
        while not stopped() and recorder.error is None:
            executor.spin_once(timeout_sec=0.1)
            if t_end is not None and time.monotonic() >= t_end:
                break
    finally:
        if recorder.error is not None:
            print(f"wim-record: {recorder.error}", file=sys.stderr, flush=True)
            code = 1
        else:
            try:
                info = writer.close()
                print(f"wim-record: {args.out}: {info.message_count} messages in "
                      f"{len(info.files)} file(s): "
                      + ", ".join(f"{n} {c}" for n, c in recorder.counts.items()), flush=True)
            except BagWriteError as exc:
                print(f"wim-record: {exc}", file=sys.stderr, flush=True)
                code = 1
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
