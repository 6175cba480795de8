"""`wim-sim`: run a scenario offline, plot a run, list the shipped scenarios.

    wim-sim run SCENARIO [--out DIR] [--bag DIR] [--seed N] [--set path=value ...] [--quiet]
    wim-sim plot DIR --out DIR_OR_PNG [--kind sleeper|share|all] [--channel NAME]
    wim-sim scenarios

SCENARIO is a YAML path or a shipped name (``wim-sim scenarios``). ``--set`` takes
a dotted scenario path and a YAML value, e.g. ``--set motion.speed_mps=15``.
``run`` writes the run's files (``--out``), a rosbag2 MCAP bag of the pipeline's
topics (``--bag``: raw blocks of 100 samples, axle counter, RFID, site, truth), or both.
Bad input exits with status 2 and a message naming the field.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from wim_msgs_py import progress
from wim_msgs_py.cli_io import HelpFormatter, pipe_safe
from wim_msgs_py.errors import WimError


def _run(args: argparse.Namespace) -> int:
    from wim_sim.io import write_run
    from wim_sim.run import run_scenario
    from wim_sim.scenario import load_scenario, parse_override

    overrides = dict(parse_override(s) for s in args.set)
    if args.seed is not None:
        overrides["seed"] = args.seed
    scenario = load_scenario(args.scenario, overrides)
    progress.enable(not args.quiet)
    bar = progress.fraction(f"wim-sim {scenario.name}")
    t0 = time.perf_counter()
    run = run_scenario(scenario, progress=bar)
    wall = time.perf_counter() - t0
    truth = run.truth
    print(
        f"scenario {scenario.name} (seed {scenario.seed}, model {scenario.model}): "
        f"{len(truth.vehicle_ids)} vehicles, {len(truth.axles)} axles, "
        f"{run.duration_s:.2f} s simulated in {wall:.2f} s "
        f"(real-time factor {run.duration_s / wall:.1f})"
    )
    print(
        f"{len(run.site.channels)} channels x {run.sample_t_s.size} samples at "
        f"{run.site.sample_rate_hz:g} Hz, {len(run.detections)} axle detections, "
        f"{len(run.vehicle_reads)} RFID reads"
    )
    if args.out is not None:
        files = write_run(run, args.out)
        print(f"wrote {len(files)} files to {args.out}: {', '.join(f.name for f in files)}")
    if args.bag is not None:
        from wim_sim.bagexport import write_run_bag

        info = write_run_bag(run, args.bag)
        print(f"wrote bag {args.bag}: {info.message_count} messages on "
              f"{len(info.topics)} topics, {info.duration_ns / 1e9:.2f} s")
    return 0


def _plot(args: argparse.Namespace) -> int:
    from wim_sim.io import read_run
    from wim_sim.plot import plot_run

    for path in plot_run(read_run(args.dir), Path(args.out), args.kind, args.channel):
        print(f"wrote {path}")
    return 0


def _scenarios(_args: argparse.Namespace) -> int:
    from wim_sim.scenario import load_scenario, shipped_scenarios

    for name in shipped_scenarios():
        print(f"{name:20s} {load_scenario(name).description}")
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="wim-sim", description=__doc__, formatter_class=HelpFormatter
    )
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="simulate a scenario and write its files",
                       formatter_class=HelpFormatter)
    r.add_argument("scenario", help="YAML path or shipped scenario name")
    r.add_argument("--out", help="output directory of the run's files")
    r.add_argument("--bag", help="rosbag2 MCAP bag directory to write (with or instead of --out)")
    r.add_argument("--seed", type=int, help="override the scenario seed")
    r.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="PATH=VALUE",
        help="override a scenario field (repeatable)",
    )
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_run)
    q = sub.add_parser("plot", help="draw the seed's figures of a run as PNG",
                       formatter_class=HelpFormatter)
    q.add_argument("dir", help="a directory written by `wim-sim run`")
    q.add_argument("--out", required=True, help="output directory, or a .png for one kind")
    q.add_argument(
        "--kind",
        choices=("sleeper", "share", "all"),
        help="default: all into a directory, sleeper into a .png",
    )
    q.add_argument("--channel", help="channel of the sleeper figure (default: middle cell)")
    q.set_defaults(func=_plot)
    s = sub.add_parser("scenarios", help="list the shipped scenarios")
    s.set_defaults(func=_scenarios)
    return p


@pipe_safe
def main(argv: Sequence[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    if args.command == "run" and args.out is None and args.bag is None:
        p.error("run: give --out DIR, --bag DIR or both")
    try:
        return args.func(args)
    except (WimError, OSError) as e:
        print(f"wim-sim {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
