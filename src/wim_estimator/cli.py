"""`wim-estimate DATA`: conditioning, passage buffering and estimation over a recorded run.

    wim-estimate DATA... [--mode paper|best] [--calibration FILE ...] [--lowpass HZ] [--json]
    wim-estimate REF_DATA... --make-calibration FILE [--lowpass HZ]

DATA is a directory written by ``wim-sim run``. Its blocks, axle detections and
RFID reads are fed in time order through the conditioning (``--lowpass``: a
4th-order Butterworth the basis then includes) and the passage buffer; each
passage is estimated and printed as a table per axle (estimate, truth when
the run has it, error %), per vehicle and for the train; ``--json`` prints
the document ``wim/passage_reports/1`` instead (``{"schema": ..., "passages":
[<wim/passage_report document>, ...]}``, docs/interfaces.md). ``--make-calibration`` fits a site
calibration from reference runs instead (their ground truth gives the known
wheel loads; one file per instrumented rail, ``FILE`` or ``<stem>-<rail>.json``).
Every passage is reported: weighed, or ``NOT WEIGHED`` with its reason (status
``not_weighed``), and the others go on. Exit codes: 0 every passage weighed, 1 a
passage not weighed (or none found), 2 bad input.
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import sys
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from wim_estimator.conditioning import Conditioner, ConditioningConfig, SectionOccupancy
from wim_estimator.dynamic import DynamicLearning
from wim_estimator.errors import EstimatorError
from wim_estimator.estimate import (
    EstimatorConfig,
    PassageFit,
    calibrate_site,
    fit_or_not_weighed,
    load_calibrations,
    rail_channels,
)
from wim_estimator.learnt_site import SITE_LEARN_MAX_SPEED_MPS
from wim_estimator.passage import Passage, PassageBuffer
from wim_estimator.sensitivity import SiteLearning
from wim_estimator.sequencer import StreamRestart, StreamSequencer, stream_time_ns
from wim_estimator.site_state import SiteState
from wim_estimator.solver import SolverOptions
from wim_estimator.wheels import StrainBuffer, is_strain_block, with_strain
from wim_msgs_py import progress
from wim_msgs_py.bagio import BagRecords, is_bag, read_records_bag
from wim_msgs_py.cli_io import HelpFormatter, pipe_safe
from wim_msgs_py.errors import RecordError
from wim_msgs_py.jsoncodec import reports_to_json
from wim_msgs_py.records import (
    G_MPS2,
    AxleDetection,
    FilterSpec,
    PassageReport,
    SampleBlock,
    SiteInfo,
    TrainTruth,
    truth_in,
)
from wim_msgs_py.vocabulary import ImpactStatus, PassageStatus, WheelClass
from wim_sim.io import read_run
from wim_sim.run import SimRun, iter_blocks, iter_strain_blocks


def passages_of(run: SimRun | BagRecords, conditioning: ConditioningConfig) -> list[Passage]:
    """Replay a run through the stream sequencer, the conditioning and the passage buffer.

    As the live nodes do: the inputs go through one `StreamSequencer` (detections
    and reads fed just before the block that passes their stamp), and the axle
    counter (``SectionOccupancy``) tells the tare when the section is clear, so the
    loads equal the live pipeline's on the same data. An input the sequencer
    refuses (stamped far outside the stream) is left out, as the node leaves it.
    The impact channels' blocks (``wim/rail_strain/raw``), in the same stream-time
    order, go to a `StrainBuffer`, and each passage carries its window of them.
    """
    cond = Conditioner(run.site, conditioning)
    occupancy = SectionOccupancy(run.site)
    buf = PassageBuffer(run.site)
    seq = StreamSequencer()
    imp = run.site.impacts
    strain = StrainBuffer(imp) if imp is not None else None
    if isinstance(run, BagRecords):
        blocks, strain_blocks = run.blocks, run.strain_blocks
    else:
        blocks, strain_blocks = iter_blocks(run), iter_strain_blocks(run)
    events = sorted([*run.detections, *run.vehicle_reads], key=stream_time_ns)
    out: list[Passage] = []
    # in stream time; at equal times the block first, as a live block ends before
    # the detection stamped at its end
    for record in heapq.merge(blocks, strain_blocks if strain else (), events,
                              key=stream_time_ns):
        if strain is not None and is_strain_block(record, imp):
            with contextlib.suppress(RecordError):  # refused: counted, as the node does
                strain.add(record)
            continue
        try:
            items = seq.push(record)
        except RecordError:
            continue
        for item in items:
            if isinstance(item, AxleDetection):
                occupancy.add(item)
            elif isinstance(item, SampleBlock):
                clear = occupancy.clear(item.stamp_ns, item.end_ns)
                item = cond.process(item, section_clear=clear)
            elif isinstance(item, StreamRestart) and strain is not None:
                strain.restart()
            buf.add(item)
            if isinstance(item, SampleBlock):
                out += with_strain(buf.poll(item.end_ns), strain)
    for item in seq.flush():
        buf.add(item)
    return out + with_strain(buf.flush(), strain)


def _t(load_n: float) -> float:
    return load_n / (G_MPS2 * 1000.0)


def format_report(rep: PassageReport, truth: TrainTruth | None) -> str:
    """Human-readable tables of one report (loads in t, errors in % of the truth)."""
    if rep.status == PassageStatus.NOT_WEIGHED:
        flags = f"  flags: {', '.join(rep.flags)}" if rep.flags else ""
        return f"passage {rep.passage_id}  NOT WEIGHED: {rep.reason}{flags}"
    true_axles = {a.index: a.load_n for a in truth.axles} if truth else {}
    lines = [f"passage {rep.passage_id}  mode {rep.mode}  speed {rep.speed_mps:.2f} m/s  "
             f"fit rms {rep.fit_rms_n:.0f} N  chi2/dof {rep.fit_quality:.2f}"]
    if rep.flags:
        lines.append(f"flags: {', '.join(rep.flags)}")
    lines.append(f"{'axle':>4} {'veh':>3} {'bogie':>5} {'est t':>8} {'std t':>7} "
                 f"{'true t':>8} {'err %':>7}  flags")
    for a in rep.axles:
        true = true_axles.get(a.index)
        tcol = f"{_t(true):8.3f} {(a.load_n / true - 1) * 100:7.2f}" if true else f"{'':8} {'':7}"
        lines.append(f"{a.index:4d} {a.vehicle_index:3d} {a.bogie_index:5d} {a.load_t:8.3f} "
                     f"{_t(a.std_n):7.3f} {tcol}  {','.join(a.flags)}")
    for g in (*rep.vehicles, rep.train):
        true = sum(true_axles[i] for i in g.axles if i in true_axles) if true_axles else 0.0
        cmp = f"  true {_t(true):.3f} t  err {(g.load_n / true - 1) * 100:6.2f} %" if true else ""
        name = f"vehicle {g.vehicle_id or g.index}" if g.kind == "vehicle" else "train"
        lines.append(f"{name:>20s} {_t(g.load_n):9.3f} t  std {_t(g.std_n):6.3f}{cmp}")
    lines += format_wheels(rep)
    for al in rep.alarms:
        lines.append(f"ALARM {al.severity}: {al.message}")
    return "\n".join(lines)


def format_wheels(rep: PassageReport) -> list[str]:
    """The impact summary of a weighed report: how many wheels of each class, then a row
    per wheel that is not round (flat, out of round, or not read)."""
    if rep.impact_status != ImpactStatus.MEASURED:
        why = {ImpactStatus.NO_IMPACT_CHANNELS: "no impact channels at this site",
               ImpactStatus.NO_STRAIN_DATA: "no strain data of this train"}
        return [f"wheels: not measured ({why.get(rep.impact_status, rep.impact_status)})"]
    counts = Counter(w.wheel_class for w in rep.wheels)
    lines = ["wheels: " + ", ".join(f"{counts[c]} {c}" for c in WheelClass)]
    odd = [w for w in rep.wheels if w.wheel_class != WheelClass.ROUND]
    if odd:
        lines.append(f"{'axle':>4} {'vehicle':>18} {'ax':>2} {'rail':>5} {'class':>12} "
                     f"{'peak kN':>8} {'ratio':>6} {'hits':>4} {'spacing m':>9} {'flat mm':>12}")
    for w in odd:
        flat = (f"{w.flat_length_m * 1e3:5.1f} +- {w.flat_length_std_m * 1e3:4.1f}"
                if np.isfinite(w.flat_length_m) else "")
        lines.append(f"{w.axle_index:4d} {w.vehicle_id or '-':>18} {w.vehicle_axle:2d} "
                     f"{w.rail:>5} {w.wheel_class:>12} {w.peak_force_n / 1e3:8.1f} "
                     f"{w.dynamic_ratio:6.2f} {w.n_impacts:4d} {w.impact_spacing_m:9.3f} "
                     f"{flat:>12}")
    return lines


def _parse(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="wim-estimate", description=__doc__.split("\n")[0],
                                formatter_class=HelpFormatter)
    p.add_argument("data", type=Path, nargs="+",
                   help="directory written by `wim-sim run`, or a bag (directory or .mcap)")
    p.add_argument("--mode", choices=("paper", "best"), default="best")
    p.add_argument("--no-site-fit", action="store_true",
                   help="best: keep the nominal sleeper stiffnesses (load-conservation scale)")
    p.add_argument("--no-site-learning", action="store_true",
                   help="best: fit each passage's sleeper stiffnesses afresh, not learnt from "
                        "the slow passages (as the estimator node's site_learning)")
    p.add_argument("--site-learn-max-speed", type=float, default=SITE_LEARN_MAX_SPEED_MPS,
                   metavar="MPS",
                   help="site learning: passages at most this fast (m/s) fit and teach the "
                        "site, faster ones are weighed on what they taught, without a site "
                        "fit ('inf': every passage fits and teaches; the node's "
                        "site_learn_max_speed_mps)")
    p.add_argument("--dynamic-k0", type=float, default=None, metavar="K",
                   help="best: weigh the STATIC loads of bouncing trains (the vehicles' "
                        "dynamics by their RFID types, the site's roughness and rail learnt "
                        "from one passage to the next) with error bars that hold the "
                        "dynamic part, starting from rail roughness K relative to FRA "
                        "class 5 (class 6: 0.4); default: the zone's mean forces")
    p.add_argument("--site-state", type=Path, default=None, metavar="FILE",
                   help="start from what the site learnt in FILE (if it exists: the sleepers' "
                        "stiffnesses and, with --dynamic-k0, its roughness and rail), save "
                        "there")
    p.add_argument("--calibration", type=Path, action="append", default=[],
                   help="site calibration file (repeatable, one per rail)")
    p.add_argument("--lowpass", type=float, default=None,
                   help="conditioning low-pass cut-off (Hz), default none")
    p.add_argument("--json", action="store_true", help="print the JSON reports")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar (e.g. while a site's basis tables are built)")
    p.add_argument("--csv", type=Path, metavar="DIR", default=None,
                   help="write the tables (trains, vehicles, bogies, axles, wheels, impacts, "
                        "alarms) "
                        "as DIR/<table>.csv")
    p.add_argument("--xlsx", type=Path, metavar="FILE", default=None,
                   help="write the same tables as one Excel workbook, a sheet each")
    p.add_argument("--plot", type=Path, metavar="DIR", default=None,
                   help="per passage, DIR/<passage>-signals.png (measured and fitted) and "
                        "-loads.png (loads with error bars against the limits)")
    p.add_argument("--make-calibration", type=Path, metavar="FILE", default=None,
                   help="fit a site calibration from these reference runs and write it")
    return p.parse_args(list(argv))


def read_data(data: Path) -> SimRun | BagRecords:
    """A `wim-sim run` directory, or a bag (directory or .mcap) read leniently."""
    if not is_bag(data):
        return read_run(data)
    records = read_records_bag(data)
    for problem in records.problems:
        print(f"wim-estimate: {data}: {problem}", file=sys.stderr)
    return records


def run(data: Path, config: EstimatorConfig, conditioning: ConditioningConfig,
        learning: SiteLearning | None = None,
        on_fit: Callable[[PassageFit, SiteInfo], object] | None = None,
        dynamics: dict[str, DynamicLearning] | None = None,
        ) -> tuple[SimRun | BagRecords, list[PassageReport]]:
    """Read a run and estimate each of its passages in order (learning the site's
    sleeper stiffnesses from one to the next with ``learning``, and with
    ``config.dynamic_k0`` its roughness and rail in ``dynamics``, rail -> what it learnt:
    one dict given to every run of one site); ``on_fit`` sees each passage's fit (e.g. to
    plot it)."""
    sim = read_data(data)
    reports = []
    dynamics = {} if dynamics is None else dynamics
    for p in passages_of(sim, conditioning):
        fit = fit_or_not_weighed(p, sim.site, config, learning, dynamics)
        if on_fit is not None and fit.rails:
            on_fit(fit, sim.site)
        reports.append(fit.report)
    return sim, reports


def make_calibration(data: Sequence[Path], out: Path, config: EstimatorConfig,
                     conditioning: ConditioningConfig) -> list[Path]:
    """Fit and write the site calibration of every rail from reference runs."""
    refs: list[tuple[SimRun, Passage]] = []
    for d in data:
        sim = read_data(d)
        found = passages_of(sim, conditioning)
        if len(found) != 1:
            raise RecordError(str(d), f"a reference run needs one passage, found {len(found)}")
        refs.append((sim, found[0]))
    site = refs[0][0].site
    rails = list(rail_channels(site))
    written = []
    for rail in rails:
        pairs = [(p, np.array([a.left_n if rail == "left" else a.right_n
                               for a in sim.truth.axles])) for sim, p in refs]
        cal = calibrate_site(pairs, site, rail, config)
        path = out if len(rails) == 1 else out.with_name(f"{out.stem}-{rail}.json")
        cal.save(path)
        written.append(path)
    return written


@pipe_safe
def main(argv: Sequence[str] | None = None) -> int:
    args = _parse(sys.argv[1:] if argv is None else argv)
    progress.enable(not args.quiet)
    try:
        for d in args.data:
            if not (d.is_dir() or is_bag(d)):
                raise RecordError(str(d), "is neither a `wim-sim run` directory nor a bag")
        spec = FilterSpec(lowpass_hz=args.lowpass)
        conditioning = ConditioningConfig(filter=spec)
        config = EstimatorConfig(mode=args.mode, filter_spec=spec,
                                 calibrations=load_calibrations(args.calibration),
                                 solver=SolverOptions(site_fit=not args.no_site_fit),
                                 site_learn_max_speed_mps=args.site_learn_max_speed,
                                 dynamic_k0=args.dynamic_k0)
        if args.make_calibration is not None:
            for path in make_calibration(args.data, args.make_calibration, config, conditioning):
                print(f"wrote {path}")
            return 0
        state = (SiteState.load(args.site_state)
                 if args.site_state and args.site_state.exists() else SiteState())
        learning = None if args.no_site_learning else state.learning
        on_fit = None
        if args.plot is not None:
            from wim_estimator.plots import plot_passage

            def on_fit(fit: PassageFit, site: SiteInfo) -> None:
                plot_passage(fit, site, args.plot, config.alarms)

        results = [run(d, config, conditioning, learning, on_fit, state.dynamics)
                   for d in args.data]
        if args.site_state:
            state.save(args.site_state)
    except RecordError as exc:
        print(f"wim-estimate: bad input: {exc}", file=sys.stderr)
        return 2
    except (OSError, ValueError, KeyError) as exc:  # what read_run lets through
        print(f"wim-estimate: bad input: cannot read {args.data}: {exc!r}", file=sys.stderr)
        return 2
    except EstimatorError as exc:
        print(f"wim-estimate: estimate failed: {exc}", file=sys.stderr)
        return 1
    if not any(reports for _, reports in results):
        print("wim-estimate: no complete passage in the data", file=sys.stderr)
        return 1
    if args.csv is not None or args.xlsx is not None:
        write_tables(results, args.csv, args.xlsx)
    failed = sum(r.status == PassageStatus.NOT_WEIGHED for _, reports in results for r in reports)
    if args.json:
        print(reports_to_json((r for _, reports in results for r in reports), indent=1))
    else:
        for sim, reports in results:
            for r in reports:
                print(format_report(r, _truth_of(sim, r)))
    if failed:
        print(f"wim-estimate: {failed} passage(s) not weighed", file=sys.stderr)
        return 1
    return 0


def write_tables(results: Sequence[tuple[SimRun | BagRecords, list[PassageReport]]],
                 csv_dir: Path | None, xlsx: Path | None) -> None:
    """The reports of every run as CSV files and/or a workbook (`wim_estimator.export`)."""
    from wim_estimator.export import report_tables, write_csv, write_xlsx

    types = {r.vehicle_id: r.vehicle_type for sim, _ in results for r in sim.vehicle_reads}
    tables = report_tables([r for _, reports in results for r in reports], types)
    if csv_dir is not None:
        write_csv(tables, csv_dir)
    if xlsx is not None:
        write_xlsx(tables, xlsx)


def _truth_of(sim: SimRun | BagRecords, rep: PassageReport) -> TrainTruth | None:
    """The truth of the train in ``rep``: a bag may hold many; a run holds one."""
    truths = sim.truths if isinstance(sim, BagRecords) else (sim.truth,)
    return truth_in(truths, rep.start_ns, rep.end_ns)


if __name__ == "__main__":
    sys.exit(main())
