"""`wim-pipeline`: the whole chain (simulator, conditioning, estimator) as separate processes.

    wim-pipeline SCENARIO [--once] [--json] [--realtime] [--params FILE]
                 [--namespace NS] [--trains N] [--seed S] [--timeout S] [--record BAG]

Each node runs as its own process (``python -m <module> --ros-args ...``) in its own
process group, killed with the launcher if the launcher dies (PR_SET_PDEATHSIG).
On exit (end of the run, Ctrl-C or SIGTERM) every group gets SIGINT, then SIGKILL
after a grace period: no orphans.

The launcher itself listens on the site's topics: without ``--json`` it prints, for
each passage, the per-axle table against the simulator's ground truth; with
``--json`` one JSON line per passage report on stdout. ``--once`` runs the
scenario (``--trains N`` trains) once, as fast as possible unless ``--realtime``,
and exits 0 when every train's report has arrived; without it the simulator keeps
sending trains (a day of traffic of random compositions on the scenario's site)
until Ctrl-C. With ``--namespace`` every topic of the site is in that namespace,
``/clock`` included (remapped to ``NS/clock``), so several sites, simulated or
not, share one DDS domain. ``--record BAG`` also runs ``wim-record`` on every topic
of the site, started before the simulator and stopped after the other nodes, so the
bag holds the whole run from the latched site info to the last report.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from wim_estimator.cli import format_report
from wim_msgs_py import convert, topics
from wim_msgs_py.cli_io import HelpFormatter, pipe_safe
from wim_msgs_py.records import PassageReport, TrainTruth, truth_in

NODES = {
    "sim": "wim_sim.node",
    "conditioning": "wim_estimator.conditioning_node",
    "estimator": "wim_estimator.estimator_node",
    "record": "wim_msgs_py.recorder",
}
STOP_GRACE_S = 5.0
TAIL_LINES = 15  # a failed node's last lines, shown with the failure
DISCOVERY_TIMEOUT_S = 30.0
_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """In the child, before exec: get SIGTERM when the launcher dies, however it dies."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


@dataclass
class Chain:
    """The node processes of one site, started and stopped together.

    ``ros_args`` are the ROS arguments given to every node (``--params-file``,
    ``-r __ns:=...``); ``node_args`` adds per-node ``-p name:=value`` overrides.
    """

    ros_args: list[str]
    node_args: dict[str, list[str]] = field(default_factory=dict)
    cli_args: dict[str, list[str]] = field(default_factory=dict)
    env: dict[str, str] | None = None
    log_dir: Path | None = None
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)
    tails: dict[str, deque[str]] = field(default_factory=dict)

    def command(self, name: str) -> list[str]:
        extra = [a for kv in self.node_args.get(name, []) for a in ("-p", kv)]
        return [sys.executable, "-m", NODES[name], *self.cli_args.get(name, []),
                "--ros-args", *self.ros_args, *extra]

    def start(self, names: Sequence[str] = ("sim", "conditioning", "estimator")) -> None:
        for name in names:
            out = None
            if self.log_dir is not None:
                out = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 (closed below)
            # Without a log file the nodes' output goes on to the launcher's stderr (its
            # stdout carries only the reports, --json lines), its last lines kept.
            self.procs[name] = subprocess.Popen(
                self.command(name), env=self.env, stdout=out or subprocess.PIPE,
                stderr=subprocess.STDOUT, start_new_session=True,
                preexec_fn=_die_with_parent,
            )
            if out is not None:
                out.close()
            else:
                self.tails[name] = deque(maxlen=TAIL_LINES)
                threading.Thread(target=_forward, args=(self.procs[name].stdout,
                                                        self.tails[name]), daemon=True).start()

    def last_lines(self, name: str) -> list[str]:
        """The last lines a node wrote (its log file's, with ``log_dir``)."""
        if self.log_dir is not None:
            path = self.log_dir / f"{name}.log"
            text = path.read_text(errors="replace") if path.exists() else ""
            return text.splitlines()[-TAIL_LINES:]
        return list(self.tails.get(name, ()))

    def pids(self) -> dict[str, int]:
        return {name: p.pid for name, p in self.procs.items()}

    def poll(self) -> dict[str, int | None]:
        return {name: p.poll() for name, p in self.procs.items()}

    def stop(self, grace_s: float = STOP_GRACE_S, last: Sequence[str] = ("record",)
             ) -> dict[str, int]:
        """SIGINT every group, wait up to ``grace_s``, SIGKILL what is left; exit codes.

        The processes named in ``last`` (the recorder) are stopped after the others
        have exited, so they still record what the others sent on their way out.
        """
        first = {n: p for n, p in self.procs.items() if n not in last}
        rest = {n: p for n, p in self.procs.items() if n in last}
        codes = self._stop(first, grace_s)
        codes.update(self._stop(rest, grace_s))
        self.procs.clear()
        return codes

    @staticmethod
    def _stop(procs: dict[str, subprocess.Popen], grace_s: float) -> dict[str, int]:
        for p in procs.values():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGINT)
        deadline = time.monotonic() + grace_s
        codes = {}
        for name, p in procs.items():
            try:
                codes[name] = p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                codes[name] = p.wait()
        return codes


def _forward(stream: IO[bytes], tail: deque[str]) -> None:
    """Copy a node's output to our stderr line by line, keeping the last ones."""
    for raw in iter(stream.readline, b""):
        line = raw.decode(errors="replace").rstrip("\n")
        tail.append(line)
        print(line, file=sys.stderr, flush=True)
    stream.close()


def failed_nodes(state: dict[str, int | None], finished_ok: Sequence[str] = ("sim",)
                 ) -> dict[str, int]:
    """The nodes that have ended and should not have: any exit but the simulator's 0
    (it ends by itself after its last train)."""
    return {n: c for n, c in state.items()
            if c is not None and not (c == 0 and n in finished_ok)}


def report_failure(chain: Chain, failed: dict[str, int]) -> None:
    for name, code in failed.items():
        print(f"wim-pipeline: node {name} ({NODES[name]}) exited with {code}; its last lines:",
              file=sys.stderr)
        for line in chain.last_lines(name) or ["(nothing)"]:
            print(f"  {name}| {line}", file=sys.stderr)


def domain_is_quiet(domain_id: int, listen_s: float = 0.5) -> bool:
    """True when no ROS node shows up on ``domain_id`` within ``listen_s``."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        node = rclpy.create_node("wim_domain_probe", context=context)
        deadline = time.monotonic() + listen_s
        while time.monotonic() < deadline:
            if [n for n in node.get_node_names() if n != "wim_domain_probe"]:
                return False
            time.sleep(0.05)
        return True
    finally:
        context.try_shutdown()


def quiet_domain_id(seed: int, tries: int = 20) -> int:
    """A ROS domain id in 1..200 where no node is seen now, drawn at random from ``seed``.

    For tests and benchmarks that must not hear anyone else's nodes (Fast DDS allows
    ids up to 232; parallel runs draw theirs the same way).
    """
    rng = random.Random(seed)
    for _ in range(tries):
        candidate = rng.randint(1, 200)
        if domain_is_quiet(candidate):
            return candidate
    raise RuntimeError(f"no quiet ROS domain in {tries} draws")


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="wim-pipeline", description=__doc__.split("\n\n")[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("scenario", help="shipped scenario name (e.g. paper-8) or YAML path")
    ap.add_argument("--once", action="store_true", help="run the trains once, then exit")
    ap.add_argument("--json", action="store_true", help="one JSON line per passage report")
    ap.add_argument("--realtime", action="store_true", help="wall-clock paced (else /clock)")
    ap.add_argument("--params", type=Path, help="ROS parameter YAML for all nodes")
    ap.add_argument("--namespace", default="", help="ROS namespace of the site, e.g. /site_a")
    ap.add_argument("--trains", type=int, default=1, help="trains per run (traffic if > 1)")
    ap.add_argument("--seed", type=int, default=-1, help="seed override (-1: scenario's)")
    ap.add_argument("--timeout", type=float, default=600.0,
                    help="--once: give up after S seconds")
    ap.add_argument("--verbose", action="store_true", help="the nodes log at info level")
    ap.add_argument("--record", type=Path, metavar="BAG",
                    help="also record every topic of the site into this new bag directory")
    return ap.parse_args(argv)


def node_arguments(args: argparse.Namespace) -> dict[str, list[str]]:
    """The per-node ``name:=value`` parameters of a ``wim-pipeline`` run."""
    trains = args.trains if args.once else 0
    rec = 1 if args.record else 0  # the recorder is one more subscriber of each
    sim = [f"scenario:={args.scenario}", f"trains:={trains}",
           f"realtime:={str(args.realtime).lower()}", f"seed:={args.seed}",
           f"wait_for_subscribers.raw_blocks:={1 + rec}",
           f"wait_for_subscribers.axle_counter:={2 + rec}",
           f"wait_for_subscribers.train_info:={1 + rec}",
           f"wait_for_subscribers.truth:={1 + rec}",
           # the estimator takes the impact channels (at a site that has none, the
           # sim node's topic stays empty but is matched all the same)
           f"wait_for_subscribers.rail_strain:={1 + rec}"]
    sim_time = [] if args.realtime else ["use_sim_time:=true"]
    return {"sim": sim, "conditioning": [*sim_time, "wait_for_subscribers:=1"],
            "estimator": sim_time}


@pipe_safe
def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``wim-pipeline``."""
    args = parse_args(argv)
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from wim_msgs_py.nodes import params_file_problem

    ros_args = [] if args.verbose else ["--log-level", "warn"]
    if args.namespace:
        # /clock is absolute by convention; each site's simulated time is its own.
        ros_args += ["-r", f"__ns:={args.namespace}",
                     "-r", f"/clock:={args.namespace.rstrip('/')}/clock"]
    if args.params:
        ros_args += ["--params-file", str(args.params)]
        problem = params_file_problem(ros_args)
        if problem:
            print(f"wim-pipeline: --params: {problem}", file=sys.stderr)
            return 2
    chain = Chain(ros_args, node_arguments(args),
                  cli_args={"record": ["--all-wim", "--out", str(args.record)]})
    from wim_msgs_py.nodes import init_with_stop_flag

    stopped = init_with_stop_flag([])  # Ctrl-C: stop the chain, no traceback anywhere
    node = rclpy.create_node("wim_pipeline", namespace=args.namespace or "")
    reports: list[PassageReport] = []
    truths: list[TrainTruth] = []

    def on_report(msg: object) -> None:
        report = convert.report_from_msg(msg)
        reports.append(report)
        if args.json:
            print(json.dumps(json.loads(msg.data)), flush=True)
        else:
            print(format_report(report, truth_in(truths, report.start_ns, report.end_ns)) + "\n",
                  flush=True)

    node.create_subscription(topics.TRUTH.msg_class(), topics.TRUTH.name,
                             lambda m: truths.append(convert.truth_from_msg(m)),
                             topics.TRUTH.qos_profile())
    node.create_subscription(topics.PASSAGES.msg_class(), topics.PASSAGES.name, on_report,
                             topics.PASSAGES.qos_profile())
    code = 0
    try:
        # The simulator last, once this launcher hears the estimator (a report sent
        # before that match would be lost; the simulator itself waits for the rest).
        chain.start(["conditioning", "estimator", *(["record"] if args.record else [])])
        heard_by = time.monotonic() + DISCOVERY_TIMEOUT_S
        failed: dict[str, int] = {}
        while (node.count_publishers(topics.PASSAGES.name) < 1
               and time.monotonic() < heard_by and not failed and not stopped()):
            rclpy.spin_once(node, timeout_sec=0.05)
            failed = failed_nodes(chain.poll())
        if not failed and not stopped():
            chain.start(["sim"])
        deadline = time.monotonic() + (args.timeout if args.once else math.inf)
        sim_done_at = None
        while time.monotonic() < deadline:
            if stopped():
                break
            if not failed:
                rclpy.spin_once(node, timeout_sec=0.1)
                state = chain.poll()
                failed = failed_nodes(state)
            if failed:
                time.sleep(0.2)  # the forwarding threads read the node's last words
                report_failure(chain, failed)
                code = 1
                break
            if state["sim"] == 0:
                sim_done_at = sim_done_at or time.monotonic()
                if len(reports) >= len(truths) or time.monotonic() - sim_done_at > 30.0:
                    break
        else:
            print(f"wim-pipeline: timed out after {args.timeout} s", file=sys.stderr)
            code = 1
        if args.once and len(reports) != len(truths) and not stopped():
            print(f"wim-pipeline: {len(reports)} report(s) for {len(truths)} train(s)",
                  file=sys.stderr)
            code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        chain.stop()
        node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
