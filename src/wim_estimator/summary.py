"""`wim-report DATA...`: a summary over many passages, by vehicle type.

    wim-report DATA... [--recorded] [--mode paper|best] [--csv FILE] [--xlsx FILE]

DATA are bags or `wim-sim run` directories. Their passages are estimated as
``wim-estimate`` does (``--recorded``: the reports recorded in the bags, on
``wim/passages``, as the live estimator published them). Prints one table per
vehicle type (from the RFID reads): vehicles, axles, mean and largest gross
mass, largest axle load, overloads and imbalances (vehicles with an alarm of
that family; errors, then warnings), and the totals; a passage reported as not
weighed, or a data item that could not be read as passages, is listed with its
reason. ``--csv`` writes the summary table,
``--xlsx`` a workbook with the summary and every table of `wim_estimator.export`.
Exit codes: 0 done, 1 nothing was weighed, 2 bad input.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from wim_estimator.errors import EstimatorError
from wim_estimator.export import TABLES, report_tables, write_xlsx
from wim_msgs_py import progress
from wim_msgs_py.cli_io import HelpFormatter, pipe_safe
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import PassageReport

OVERLOADS = ("axle_overload", "wagon_overload")
IMBALANCES = ("longitudinal_imbalance", "axle_imbalance", "lateral_imbalance")
UNKNOWN_TYPE = "(no RFID type)"


def _vehicles_with(alarms: pd.DataFrame, kinds: Sequence[str], severity: str) -> pd.Series:
    """(passage, vehicle_index) pairs with an alarm of ``kinds`` at ``severity``."""
    hit = alarms[alarms["kind"].isin(kinds) & (alarms["severity"] == severity)]
    return hit[["passage", "vehicle_index"]].drop_duplicates()


def by_vehicle_type(tables: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """One row per vehicle type and a total row ``all`` (module doc for the columns)."""
    veh = tables["vehicles"]
    cols = ["vehicle_type", "trains", "vehicles", "axles", "gross_mean_t", "gross_max_t",
            "axle_max_t", "overloads", "overload_warnings", "imbalances",
            "imbalance_warnings"]
    if veh.empty:
        return pd.DataFrame(columns=cols)
    veh = veh.assign(vehicle_type=veh["vehicle_type"].replace("", UNKNOWN_TYPE).fillna(
        UNKNOWN_TYPE))
    axles = tables["axles"]
    alarms = tables["alarms"]
    key = ["passage", "vehicle_index"]
    axle_max = axles.groupby(key)["load_t"].max().rename("axle_max_t") if not axles.empty \
        else pd.Series(dtype=float, name="axle_max_t")
    veh = veh.join(axle_max, on=key)
    for name, kinds, severity in (("overloads", OVERLOADS, "error"),
                                  ("overload_warnings", OVERLOADS, "warn"),
                                  ("imbalances", IMBALANCES, "error"),
                                  ("imbalance_warnings", IMBALANCES, "warn")):
        flagged = set() if alarms.empty else {
            tuple(r) for r in _vehicles_with(alarms, kinds, severity).itertuples(index=False)}
        veh[name] = [(t, v) in flagged for t, v in zip(veh["passage"], veh["vehicle_index"],
                                                         strict=True)]

    def summarise(g: pd.DataFrame, name: str) -> dict:
        return {"vehicle_type": name, "trains": g["passage"].nunique(), "vehicles": len(g),
                "axles": int(g["n_axles"].sum()), "gross_mean_t": g["load_t"].mean(),
                "gross_max_t": g["load_t"].max(), "axle_max_t": g["axle_max_t"].max(),
                **{c: int(g[c].sum()) for c in cols[-4:]}}

    rows = [summarise(g, str(t)) for t, g in veh.groupby("vehicle_type", sort=True)]
    rows.append(summarise(veh, "all"))
    return pd.DataFrame(rows, columns=cols)


def format_summary(summary: pd.DataFrame) -> str:
    """The summary as a Markdown table (pastes into a report), masses to 0.01 t."""
    cells = [[f"{v:.2f}" if isinstance(v, float) else str(v) for v in row]
             for row in summary.itertuples(index=False)]
    lines = ["| " + " | ".join(summary.columns) + " |",
             "|" + "|".join("---" for _ in summary.columns) + "|"]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in cells])


def collect(data: Sequence[Path], recorded: bool, mode: str
            ) -> tuple[list[PassageReport], dict[str, str], list[str]]:
    """Reports, vehicle types (RFID id -> type) and the items not weighed, with why."""
    from wim_estimator import cli
    from wim_estimator.conditioning import ConditioningConfig
    from wim_estimator.estimate import EstimatorConfig
    from wim_estimator.sensitivity import SiteLearning

    reports: list[PassageReport] = []
    types: dict[str, str] = {}
    failed: list[str] = []
    config, learning = EstimatorConfig(mode=mode), SiteLearning()
    for d in progress.steps(data, "data items"):
        if not (d.is_dir() or cli.is_bag(d)):
            raise RecordError(str(d), "is neither a `wim-sim run` directory nor a bag")
        try:
            if recorded:
                sim = cli.read_data(d)
                found = list(getattr(sim, "reports", ()))
                if not found:
                    failed.append(f"{d}: no recorded report (wim/passages) in it")
            else:
                sim, found = cli.run(d, config, ConditioningConfig(), learning)
                if not found:
                    failed.append(f"{d}: no complete passage in the data")
        except EstimatorError as exc:
            failed.append(f"{d}: estimate failed: {exc}")
            continue
        reports += found
        types.update({r.vehicle_id: r.vehicle_type for r in sim.vehicle_reads})
    return reports, types, failed


def _parse(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="wim-report", description=__doc__.split("\n")[0],
                                formatter_class=HelpFormatter)
    p.add_argument("data", type=Path, nargs="+",
                   help="bags (directory or .mcap) or `wim-sim run` directories")
    p.add_argument("--recorded", action="store_true",
                   help="summarise the reports recorded in the bags instead of estimating")
    p.add_argument("--mode", choices=("paper", "best"), default="best")
    p.add_argument("--csv", type=Path, metavar="FILE", default=None,
                   help="write the summary table as CSV")
    p.add_argument("--xlsx", type=Path, metavar="FILE", default=None,
                   help="write a workbook: the summary and every per-level table")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p.parse_args(list(argv))


@pipe_safe
def main(argv: Sequence[str] | None = None) -> int:
    args = _parse(sys.argv[1:] if argv is None else argv)
    progress.enable(not args.quiet)
    try:
        reports, types, failed = collect(args.data, args.recorded, args.mode)
    except RecordError as exc:
        print(f"wim-report: bad input: {exc}", file=sys.stderr)
        return 2
    except (OSError, ValueError, KeyError) as exc:
        print(f"wim-report: bad input: {exc!r}", file=sys.stderr)
        return 2
    tables = report_tables(reports, types)
    summary = by_vehicle_type(tables)
    first, last = (tables["trains"]["date"].min(), tables["trains"]["date"].max()) \
        if reports else ("-", "-")
    skipped = [r for r in reports if r.status != "weighed"]
    print(f"{len(reports)} passages from {len(args.data)} data items, {first} to {last}, "
          f"{len(skipped)} not weighed")
    print(format_summary(summary))
    for r in skipped:
        print(f"not weighed: {r.passage_id}: {r.reason}")
    for line in failed:
        print(f"not weighed: {line}")
    if args.csv is not None:
        args.csv.parent.mkdir(parents=True, exist_ok=True)
        summary.to_csv(args.csv, index=False)
    if args.xlsx is not None:
        write_xlsx({"summary": summary, **{t: tables[t] for t in TABLES}}, args.xlsx)
    return 0 if reports else 1


if __name__ == "__main__":
    sys.exit(main())
