"""`wim-bench`: one command for every benchmark; each prints what it measured.

    wim-bench speed [--json]       simulator real-time factors and memory (wim_sim.bench)
    wim-bench accuracy [--json]    estimator errors on the seed's benchmark
    wim-bench field [--json]       estimator errors on bouncing model-(e) traffic, real rails
    wim-bench pipeline [--json]    ROS chain CPU, speed-up with /clock, latency
    wim-bench recorder [--json]    MCAP recorder throughput, replay timing
    wim-bench fleet [--json]       sites -> zenoh -> PostgreSQL: lost, doubled, ingest, queries
    wim-bench flats [--json]       wheel-flat detection, localisation, sizing (ROC)
    wim-bench soak [--json]        N trains, random faults, a CPU hog: every train accounted for
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Sequence

from wim_msgs_py.cli_io import pipe_safe

# Subcommand -> "module:function"; each function takes argv and returns an exit code.
_COMMANDS = {
    "speed": "wim_sim.bench:main",
    "accuracy": "wim_estimator.bench.accuracy:main",
    "field": "wim_estimator.bench.field:main",
    "pipeline": "wim_estimator.bench.pipeline:main",
    "recorder": "wim_msgs_py.bench:main",
    "fleet": "wim_fleet.bench:main",
    "flats": "wim_estimator.bench.flats:main",
    "soak": "wim_estimator.bench.soak:main",
}


def _resolve(target: str) -> Callable[[Sequence[str]], int]:
    module, func = target.split(":")
    return getattr(importlib.import_module(module), func)


@pipe_safe
def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help") or args[0] not in _COMMANDS:
        print(__doc__, file=sys.stderr if args and args[0] not in ("-h", "--help") else sys.stdout)
        return 0 if args and args[0] in ("-h", "--help") else 2
    return int(_resolve(_COMMANDS[args[0]])(args[1:]) or 0)


if __name__ == "__main__":
    sys.exit(main())
