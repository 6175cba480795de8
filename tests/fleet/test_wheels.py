"""A wheel's impact trend across the sites: the per-wheel results of
wim/passage_report/3 projected on both stores, checked against the report documents
themselves; passages of sites without impact channels, and reports of version 2,
say "not measured"."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest

from wim_fleet import queries
from wim_fleet.central import CentralStore
from wim_fleet.cli import main
from wim_fleet.queries import NOT_MEASURED, Db
from wim_fleet.rows import passage_entry, vehicle_entry
from wim_fleet.sitestore import SiteStore
from wim_fleet.traffic import make_fleet, site_traffic

FLEET = make_fleet(6, seed=2)
FLAT = FLEET[0]  # make_fleet gives its first wagon a growing flat
DAY_S = 86400.0
TRAFFIC = {
    "site_a": site_traffic("site_a", 16, FLEET, seed=1, period_s=DAY_S,
                           wagons_per_train=(3, 5), impact_channels=True),
    "site_b": site_traffic("site_b", 8, FLEET, seed=2, period_s=DAY_S, wagons_per_train=(3, 5)),
}


def _as_version_2(doc: str) -> str:
    d = json.loads(doc)
    assert d.pop("impact_status") == "no_impact_channels" and d.pop("wheels") == []
    d["schema"] = "wim/passage_report/2"
    return json.dumps(d)


def _docs(site: str) -> list[str]:
    docs = [d for d, _ in TRAFFIC[site]]
    return [_as_version_2(docs[0]), *docs[1:]] if site == "site_b" else docs


@pytest.fixture
def stores(fresh_db, tmp_path):
    central = CentralStore(fresh_db)
    sites = {}
    for site in TRAFFIC:
        central.add_site(site, f"pw-{site}")
        store = SiteStore(tmp_path / f"{site}.db", site)
        for doc, (_, reads) in zip(_docs(site), TRAFFIC[site], strict=True):
            store.add_many([*(vehicle_entry(r, site) for r in reads), passage_entry(doc)])
        central.ingest(site, store.entries_after(0, 10_000))
        sites[site] = store
    yield central, sites
    central.close()


def _flat_wheel_in_docs() -> list[tuple[int, float, str]]:
    """(axle stamp, dynamic ratio, class) of the flat wheel in site_a's reports, in time
    order: read from the documents, not from a store."""
    out = []
    for doc in _docs("site_a"):
        d = json.loads(doc)
        stamps = {a["index"]: a["stamp_ns"] for a in d["axles"]}
        vehicle_stamp = {v["vehicle_id"]: stamps[v["axles"][0]] for v in d["vehicles"]}
        for w in d["wheels"]:
            if (w["vehicle_id"], w["vehicle_axle"], w["rail"]) == (FLAT.vehicle_id,
                                                                   FLAT.flat_axle, "left"):
                out.append((vehicle_stamp[w["vehicle_id"]], w["dynamic_ratio"],
                            w["wheel_class"]))
    return sorted(out)


def _passages_with(site: str, vehicle_id: str) -> int:
    return sum(any(v["vehicle_id"] == vehicle_id for v in json.loads(d)["vehicles"])
               for d in _docs(site))


def test_a_flat_wheel_trend_matches_the_reports_and_unmeasured_passages_say_so(stores):
    central, sites = stores
    trend = queries.wheel_trend(Db(central.conn), FLAT.vehicle_id, FLAT.flat_axle, "left")
    measured = [r for r in trend.dicts() if r["wheel_class"] != NOT_MEASURED]
    expected = _flat_wheel_in_docs()
    assert len(expected) >= 5
    assert [(r["stamp_ns"], r["dynamic_ratio"], r["wheel_class"]) for r in measured] == expected
    assert {r["site_id"] for r in measured} == {"site_a"}
    missing = [r for r in trend.dicts() if r["wheel_class"] == NOT_MEASURED]
    assert len(missing) == _passages_with("site_b", FLAT.vehicle_id)
    assert {(r["site_id"], r["impact_status"], r["peak_kn"]) for r in missing} == {
        ("site_b", "no_impact_channels", None)}
    # The same answer from the site's own store, for its passages.
    on_site = queries.wheel_trend(Db(sites["site_a"].conn), FLAT.vehicle_id, FLAT.flat_axle,
                                  "left")
    assert on_site.rows == tuple(r for r in trend.rows if r[1] == "site_a")
    # The summary: the flat's growth as a least-squares slope of the reports' ratios.
    summary = {(r["vehicle_axle"], r["rail"]): r for r in queries.wheel_summary(trend).dicts()}
    t = np.array([s for s, _, _ in expected], dtype=float) / (30 * 86400e9)
    slope = np.polyfit(t - t[0], [x for _, x, _ in expected], 1)[0]
    flat = summary[(FLAT.flat_axle, "left")]
    assert flat["ratio_per_30_days"] == pytest.approx(slope, rel=1e-9)
    assert flat["ratio_per_30_days"] > 0 and flat["measured"] == len(expected)
    assert summary[(None, None)]["measured"] == len(missing)


def test_every_wheel_of_a_measured_passage_is_kept_once(stores):
    central, _ = stores
    n_docs = sum(len(json.loads(d)["wheels"]) for d in _docs("site_a"))
    counts = central.conn.execute(
        "SELECT count(*), count(DISTINCT (passage_id, axle_index, rail)) FROM wheels").fetchone()
    assert counts == (n_docs, n_docs)
    statuses = dict(central.conn.execute(
        "SELECT site_id, string_agg(DISTINCT impact_status, ',') FROM passages GROUP BY 1"))
    assert statuses == {"site_a": "measured", "site_b": "no_impact_channels"}


def test_wim_fleet_wheels_prints_the_trend_and_its_summary(stores, capsys):
    _, sites = stores
    db = str(sites["site_a"].path)
    assert main(["--db", db, "--csv", "wheels", FLAT.vehicle_id, "--summary"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    flat = [r for r in rows if r["vehicle_axle"] == str(FLAT.flat_axle) and r["rail"] == "left"]
    assert flat[0]["wheel_class"] == "flat" and float(flat[0]["ratio_per_30_days"]) > 0
    assert len(rows) == 8  # four axles, two rails; no unmeasured passage on this site
    assert main(["--db", db, "wheels", FLAT.vehicle_id, "--rail", "right"]) == 0
    head, *lines = capsys.readouterr().out.splitlines()
    assert head.split()[:2] == ["stamp_utc", "site_id"]
    assert lines and all(" right  round " in line for line in lines)  # the flat is left
