"""`wim-estimate --csv/--xlsx`: the tables read back with pandas equal the JSON report's
numbers (two-rail paper-8, so that the wheels table is filled)."""

import contextlib
import functools
import io
import json

import numpy as np
import pandas as pd
import pytest

from wim_estimator import cli
from wim_estimator.estimate import EstimatorConfig
from wim_estimator.export import TABLES, report_tables, stamp_columns
from wim_sim import cli as sim_cli

G = 9.80665


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("export")
    run = tmp / "run"
    assert sim_cli.main(["run", "paper-8", "--out", str(run), "--set", "model=a",
                         "--set", "sensors.layout=two-rail", "--quiet"]) == 0
    fast = functools.partial(EstimatorConfig, speeds_mps=(15.0, 20.0, 25.0),
                             cache_dir=tmp / "cache")
    mp = pytest.MonkeyPatch()
    mp.setattr(cli, "EstimatorConfig", fast)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert cli.main([str(run), "--json", "--csv", str(tmp / "csv"),
                         "--xlsx", str(tmp / "t.xlsx")]) == 0
    mp.undo()
    (report,) = json.loads(out.getvalue())["passages"]
    csv = {t: pd.read_csv(tmp / "csv" / f"{t}.csv") for t in TABLES}
    xlsx = pd.read_excel(tmp / "t.xlsx", sheet_name=None)
    return report, csv, xlsx


def same(got, want, rtol):
    """CSV keeps every digit (rtol 0); a workbook 15 significant digits, as Excel does."""
    got, want = list(got), list(want)
    if rtol == 0:
        return got == want
    return len(got) == len(want) and np.allclose(got, want, rtol=rtol, atol=0)


@pytest.mark.parametrize("source", ["csv", "xlsx"])
def test_tables_read_back_equal_the_json_report(exported, source):
    report, csv, xlsx = exported
    tables = csv if source == "csv" else xlsx
    rtol = 0 if source == "csv" else 5e-15
    assert set(tables) == set(TABLES)
    axles = tables["axles"].sort_values("index")
    assert list(axles["index"]) == [a["index"] for a in report["axles"]] == list(range(8))
    for col in ("load_n", "std_n", "left_n", "right_n", "speed_mps"):
        assert same(axles[col], [a[col] for a in report["axles"]], rtol), col
    # ns stamps are text in a workbook (a cell is a double): exact either way
    assert [int(t) for t in axles["stamp_ns"]] == [a["stamp_ns"] for a in report["axles"]]
    np.testing.assert_allclose(axles["load_t"], axles["load_n"] / (G * 1000), rtol=1e-15)
    np.testing.assert_allclose(axles["load_kn"] * 1000, axles["load_n"], rtol=1e-15)
    np.testing.assert_allclose(axles["speed_kmh"], axles["speed_mps"] * 3.6, rtol=1e-15)
    wheels = tables["wheels"]
    assert len(wheels) == 16
    for a in report["axles"]:
        for side in ("left", "right"):
            row = wheels[(wheels.axle_index == a["index"]) & (wheels.side == side)]
            assert same([row["load_n"].item()], [a[f"{side}_n"]], rtol)
    vehicles = tables["vehicles"]
    assert list(vehicles["vehicle_id"]) == [v["vehicle_id"] for v in report["vehicles"]]
    assert same(vehicles["load_n"], [v["load_n"] for v in report["vehicles"]], rtol)
    assert set(vehicles["vehicle_type"]) == {"shimmns"}
    assert same(tables["bogies"]["std_n"], [b["std_n"] for b in report["bogies"]], rtol)
    (train,) = tables["trains"].to_dict("records")
    assert train["train_id"] == report["passage_id"]
    assert same([train["load_n"], train["std_n"]],
                [report["train"]["load_n"], report["train"]["std_n"]], rtol)
    assert train["n_axles"] == 8 and train["n_alarms"] == len(report["alarms"])
    alarms = tables["alarms"]
    assert list(alarms["message"]) == [al["message"] for al in report["alarms"]]
    assert same(alarms["value"], [al["value"] for al in report["alarms"]], rtol)
    # the alarm on axle i sits on axle i's vehicle
    by_axle = {a["index"]: a["vehicle_index"] for a in report["axles"]}
    for row in alarms.to_dict("records"):
        if row["subject"].startswith("axle "):
            assert row["vehicle_index"] == by_axle[int(row["subject"].split()[1])]


def test_dates_are_utc_and_empty_tables_keep_a_header():
    assert stamp_columns(1767225601466005179) == {"date": "2026-01-01",
                                                  "time_utc": "00:00:01.466005"}
    tables = report_tables([])
    assert all(list(t.columns)[:5] == ["date", "time_utc", "passage", "train_id", "site_id"]
               for t in tables.values())


def test_report_counts_by_vehicle_type(capsys, tmp_path):
    """wim-report over the traffic bag and the paper-8 bag: the counts equal those taken
    from the JSON reports of the same bags (wim-estimate --json)."""
    from pathlib import Path

    from wim_estimator import summary

    bags = [str(Path(__file__).resolve().parents[1] / "bags" / b)
            for b in ("traffic-3", "paper-8")]
    reports = []
    for bag in bags:
        assert cli.main([bag, "--json"]) == 0
        reports += json.loads(capsys.readouterr().out)["passages"]
    assert summary.main([*bags, "--csv", str(tmp_path / "s.csv")]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"{len(reports)} passages from 2 data items")
    skipped = sum(r["status"] != "weighed" for r in reports)
    assert f"{skipped} not weighed" in out
    table = pd.read_csv(tmp_path / "s.csv").set_index("vehicle_type")
    vehicles = [v for r in reports for v in r["vehicles"]]
    assert table.loc["all", "vehicles"] == len(vehicles)
    assert table.loc["all", "axles"] == sum(len(r["axles"]) for r in reports)
    assert table.loc["all", "trains"] == len(reports)
    # overloads: vehicles with an alarm on themselves or one of their axles, by severity
    over = {"error": set(), "warn": set()}
    for n, r in enumerate(reports):
        axle_veh = {a["index"]: a["vehicle_index"] for a in r["axles"]}
        vid = {v["vehicle_id"]: v["index"] for v in r["vehicles"]}
        for al in r["alarms"]:
            if al["kind"] in ("axle_overload", "wagon_overload"):
                kind, name = al["subject"].split(" ", 1)
                over[al["severity"]].add((n, axle_veh[int(name)] if kind == "axle"
                                          else vid[name]))
    assert table.loc["all", "overloads"] == len(over["error"])
    assert table.loc["all", "overload_warnings"] == len(over["warn"])
    assert len(over["error"]) + len(over["warn"]) > 0  # the bags' 22 t axles do alarm
    assert table.loc["all", "gross_max_t"] == pytest.approx(
        max(v["load_n"] for v in vehicles) / (G * 1000), abs=1e-12)
    assert set(table.index) == {"shimmns", "passenger_coach", "all"}
    assert table.drop("all")["vehicles"].sum() == len(vehicles)
    assert summary.main(["/no/such/bag"]) == 2
    assert "/no/such/bag: is neither" in capsys.readouterr().err


def test_the_impacts_table_has_a_row_per_measured_wheel_and_names_its_vehicle():
    from wim_estimator.alarms import wheel_flat_alarms
    from wim_estimator.cli import format_wheels
    from wim_msgs_py.records import AxleResult, GroupResult, PassageReport, WheelResult

    nan = float("nan")
    axles = tuple(AxleResult(i, 0, i // 2, 2e5, 1e3, 20.0, 10**18 + i, 1e5, 1e5)
                  for i in range(4))
    wheels = tuple(WheelResult(i, 0, "31 80 4716 001-5", i, side, "round", 1.1e5, 1e5, 1.1, 0,
                               nan, nan, nan, 0.9) for i in range(4) for side in ("left", "right"))
    flat = WheelResult(3, 0, "31 80 4716 001-5", 3, "right", "flat", 4.1e5, 1e5, 4.1, 3, 2.89,
                       0.062, 0.006, 0.9)
    wheels = (*wheels[:7], flat)
    group = GroupResult("vehicle", 0, "31 80 4716 001-5", (0, 1, 2, 3), 8e5, 2e3)
    rep = PassageReport("p", "s", 10**18, 10**18 + 10**9, "best", 20.0, axles, (), (group,),
                        GroupResult("train", 0, "", (0, 1, 2, 3), 8e5, 2e3), 1.0, 1.0,
                        alarms=wheel_flat_alarms([flat]), impact_status="measured",
                        wheels=wheels)
    tables = report_tables([rep], {"31 80 4716 001-5": "Shimmns"})
    imp = tables["impacts"]
    assert len(imp) == 8 and set(imp["vehicle_type"]) == {"Shimmns"}
    row = imp[imp.wheel_class == "flat"].iloc[0]
    assert (row["axle_index"], row["rail"], row["flat_length_mm"]) == (3, "right", 62.0)
    assert row["peak_force_kn"] == pytest.approx(410.0)
    assert list(tables["alarms"]["vehicle_index"]) == [0]  # the wheel's subject names it
    lines = format_wheels(rep)
    assert lines[0] == "wheels: 7 round, 1 flat, 0 out_of_round, 0 not_read"
    assert "62.0 +-  6.0" in lines[-1] and "right" in lines[-1]
    bare = PassageReport(**{**rep.__dict__, "impact_status": "no_impact_channels", "wheels": ()})
    assert format_wheels(bare) == ["wheels: not measured (no impact channels at this site)"]
