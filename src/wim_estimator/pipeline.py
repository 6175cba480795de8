"""`wim-pipeline`: the whole chain (simulator, conditioning, estimator) as separate processes.

    wim-pipeline SCENARIO [--once] [--json] [--realtime] [--params FILE]
                 [--namespace NS] [--trains N] [--seed S] [--timeout S]

Each node runs as its own process (``python -m <module> --ros-args ...``) in its own
process group, killed with the launcher if the launcher dies (PR_SET_PDEATHSIG).
On exit (end of the run, Ctrl-C or SIGTERM) every group gets SIGINT, then SIGKILL
after a grace period: no orphans.

The launcher itself listens on the site's topics: without ``--json`` it prints, for
each passage, the per-axle table against the simulator's ground truth; with
``--json`` one JSON line per passage report on stdout. ``--once`` runs the scenario
(``--trains N`` trains) once, as fast as possible unless ``--realtime``, and exits
0 when every train's report has arrived; without it the simulator keeps sending
trains (a new seed each) until Ctrl-C.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

NODES = {
    "sim": "wim_sim.node",
    "conditioning": "wim_estimator.conditioning_node",
    "estimator": "wim_estimator.estimator_node",
}
STOP_GRACE_S = 5.0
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
    env: dict[str, str] | None = None
    log_dir: Path | None = None
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)

    def command(self, name: str) -> list[str]:
        extra = [a for kv in self.node_args.get(name, []) for a in ("-p", kv)]
        return [sys.executable, "-m", NODES[name], "--ros-args", *self.ros_args, *extra]

    def start(self, names: Sequence[str] = tuple(NODES)) -> None:
        for name in names:
            out = None
            if self.log_dir is not None:
                out = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 (closed below)
            self.procs[name] = subprocess.Popen(
                self.command(name), env=self.env, stdout=out, stderr=subprocess.STDOUT
                if out else None, start_new_session=True, preexec_fn=_die_with_parent,
            )
            if out is not None:
                out.close()

    def pids(self) -> dict[str, int]:
        return {name: p.pid for name, p in self.procs.items()}

    def poll(self) -> dict[str, int | None]:
        return {name: p.poll() for name, p in self.procs.items()}

    def stop(self, grace_s: float = STOP_GRACE_S) -> dict[str, int]:
        """SIGINT every group, wait up to ``grace_s``, SIGKILL what is left; exit codes."""
        for p in self.procs.values():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGINT)
        deadline = time.monotonic() + grace_s
        codes = {}
        for name, p in self.procs.items():
            try:
                codes[name] = p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                codes[name] = p.wait()
        self.procs.clear()
        return codes


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="wim-pipeline", description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", help="shipped scenario name (e.g. paper-8) or YAML path")
    ap.add_argument("--once", action="store_true", help="run the trains once, then exit")
    ap.add_argument("--json", action="store_true", help="one JSON line per passage report")
    ap.add_argument("--realtime", action="store_true", help="wall-clock paced (else /clock)")
    ap.add_argument("--params", type=Path, help="ROS parameter YAML for all nodes")
    ap.add_argument("--namespace", default="", help="ROS namespace of the site, e.g. /site_a")
    ap.add_argument("--trains", type=int, default=1, help="trains per run (traffic if > 1)")
    ap.add_argument("--seed", type=int, default=-1, help="seed override (-1: scenario's)")
    ap.add_argument("--timeout", type=float, default=600.0, help="give up after S seconds")
    return ap.parse_args(argv)
