"""The central store in a real PostgreSQL: roles that can only do what they must,
idempotent ingest, and the shared queries giving the same answers on SQLite and
PostgreSQL, checked against sums over the reports themselves."""

from __future__ import annotations

import json
from dataclasses import replace

import psycopg
import pytest

from wim_fleet import queries
from wim_fleet.central import CentralStore
from wim_fleet.queries import Db
from wim_fleet.rows import G_MPS2, Quarantined, passage_entry, project, vehicle_entry
from wim_fleet.schema import MIGRATIONS
from wim_fleet.sitestore import SiteStore
from wim_fleet.traffic import make_fleet, site_traffic

FLEET = make_fleet(40, seed=7)
TRAFFIC = {s: site_traffic(s, 12, FLEET, seed=i, wagons_per_train=(3, 8))
           for i, s in enumerate(("site_a", "site_b"))}


def _entries(site: str) -> list:
    out = []
    for doc, reads in TRAFFIC[site]:
        out += [vehicle_entry(r, site) for r in reads]
        out.append(passage_entry(doc))
    return out


@pytest.fixture
def both(fresh_db, tmp_path):
    """The same traffic in a central (through ingest) and in one SQLite store per site."""
    central = CentralStore(fresh_db)
    sqlite_stores = {}
    for site in TRAFFIC:
        central.add_site(site, f"pw-{site}")
        store = SiteStore(tmp_path / f"{site}.db", site)
        store.add_many(_entries(site))
        entries = store.entries_after(0, 10_000)
        assert central.ingest(site, entries).new == len(entries)
        assert central.ingest(site, entries[:5]).new == 0  # again: nothing doubled
        sqlite_stores[site] = store
    yield central, sqlite_stores
    central.close()


def test_the_ingest_cannot_file_a_report_under_another_site(both):
    central, _ = both
    entry = replace(passage_entry(TRAFFIC["site_b"][0][0]), seq=999)
    with pytest.raises(psycopg.errors.InsufficientPrivilege):
        central.ingest("site_a", [entry])  # site_b's report through site_a's role
    applied = [r[0] for r in central.conn.execute("SELECT version FROM schema_migrations")]
    assert applied == list(range(1, len(MIGRATIONS["postgres"]) + 1))


def test_reports_are_stored_compressed_with_lz4(both):
    central, _ = both
    methods = {r[0] for r in central.conn.execute(
        "SELECT pg_column_compression(body) FROM journal WHERE kind = 'passage'")}
    assert methods == {"lz4"}


def _same(a: queries.Table, b: queries.Table) -> None:
    assert a.columns == b.columns
    assert len(a.rows) == len(b.rows)
    for ra, rb in zip(a.rows, b.rows, strict=True):
        for x, y in zip(ra, rb, strict=True):
            assert x == pytest.approx(y, rel=1e-9) if isinstance(x, float) else x == y


def test_queries_agree_on_both_dialects_and_with_the_reports(both):
    central, stores = both
    pgdb = Db(central.conn)
    docs = {s: [json.loads(d) for d, _ in t] for s, t in TRAFFIC.items()}
    # Tonnage per site: against the sum of axle loads in the documents.
    ton = {r["site_id"]: r for r in queries.tonnage(pgdb, period_ns=10**18).dicts()}
    for site, ds in docs.items():
        tonnes = sum(a["load_n"] for d in ds for a in d["axles"]) / G_MPS2 / 1000
        assert ton[site]["tonnes"] == pytest.approx(tonnes, rel=1e-9)
        assert ton[site]["trains"] == len(ds)
        _same(queries.tonnage(Db(stores[site].conn), 86400 * 10**9),
              queries.tonnage(pgdb, 86400 * 10**9, site_id=site))
    # A wagon's history across sites: its passages in the documents, newest first.
    passes = [(d["site_id"], d["start_ns"], v["vehicle_id"],
               sum(d["axles"][i]["load_n"] for i in v["axles"]))
              for ds in docs.values() for d in ds for v in d["vehicles"]]
    wagon = max({p[2] for p in passes}, key=lambda w: sum(p[2] == w for p in passes))
    seen = sorted((p[0], p[3]) for p in passes if p[2] == wagon)
    hist = queries.vehicle_history(pgdb, wagon).dicts()
    assert len(seen) >= 3 and {h["site_id"] for h in hist} == {"site_a", "site_b"}
    got = sorted((h["site_id"], h["mass_t"] * 1000 * G_MPS2) for h in hist)
    assert [g[0] for g in got] == [s[0] for s in seen]
    assert [g[1] for g in got] == pytest.approx([s[1] for s in seen], rel=1e-12)
    stamps = [h["stamp_ns"] for h in hist]
    assert stamps == sorted(stamps, reverse=True)
    wagon_type = next(w.vehicle_type for w in FLEET if w.vehicle_id == wagon)
    assert all(h["vehicle_type"] == wagon_type for h in hist)
    for site, store in stores.items():
        sdb = Db(store.conn)
        _same(queries.vehicle_history(sdb, wagon),
              queries.Table(*_only_site(queries.vehicle_history(pgdb, wagon), site)))
        _same(queries.latest_trains(sdb, limit=5), queries.latest_trains(pgdb, site, limit=5))
        pid = docs[site][0]["passage_id"]
        for a, b in zip(vars(queries.train(sdb, pid)).values(),
                        vars(queries.train(pgdb, pid)).values(), strict=True):
            if "decoded" not in a.columns:  # the central skips the strict check
                _same(a, b)
    # Rankings: the overloaded wagons of the fleet are the ones ranked.
    heavy = {w.vehicle_id for w in FLEET if w.mass_kg > 90e3}
    seen_ids = {v["vehicle_id"] for ds in docs.values() for d in ds for v in d["vehicles"]}
    ranked = queries.rankings_by_vehicle(pgdb).dicts()
    assert {r["vehicle_id"] for r in ranked if r["overloaded"]} == heavy & seen_ids
    by_type = queries.rankings_by_type(pgdb).dicts()
    assert sum(r["passages"] for r in by_type) == sum(
        len(d["vehicles"]) for ds in docs.values() for d in ds)


def _only_site(table: queries.Table, site: str) -> tuple:
    i = table.columns.index("site_id")
    return table.columns, tuple(r for r in table.rows if r[i] == site)


def test_the_generated_history_is_whole_passages_named_as_the_benchmark_asks(fresh_db):
    from wim_fleet.bench import generate_history, history_passage_id

    central = CentralStore(fresh_db)
    n = generate_history(central.conn, 800, ["site_a", "site_b"], ["w1", "w2", "w3"])
    assert n == 10
    page = queries.train(Db(central.conn), history_passage_id(3))
    assert len(page.passage.rows) == 1
    assert [r[0] for r in page.axles.rows] == list(range(80))
    assert [r[0] for r in page.vehicles.rows] == list(range(20))
    counts = central.conn.execute("SELECT (SELECT count(*) FROM axles), "
                                  "(SELECT count(DISTINCT passage_id) FROM axles)").fetchone()
    assert counts == (800, 10)
    central.close()


def _held(central: CentralStore, site: str) -> tuple[list[int], list[tuple[int, str]]]:
    """The sequences of ``site`` in the journal, and (sequence, reason) in quarantine."""
    journal = [r[0] for r in central.conn.execute(
        "SELECT seq FROM journal WHERE site_id = %s ORDER BY seq", (site,))]
    aside = [tuple(r) for r in central.conn.execute(
        "SELECT seq, reason FROM quarantine WHERE site_id = %s ORDER BY seq", (site,))]
    return journal, aside


def test_an_entry_the_database_refuses_is_quarantined_and_the_rest_written(fresh_db, tmp_path):
    central = CentralStore(fresh_db)
    central.add_site("site_a", "pw")
    store = SiteStore(tmp_path / "a.db", "site_a")
    store.add_many(_entries("site_a"))
    entries = store.entries_after(0, 10_000)
    rows = [project(e, check_schema=False) for e in entries]
    # Rows a projection of older code made: an axle index beyond the INTEGER column.
    bad = next(k for k, e in enumerate(entries) if e.kind == "passage" and k > 10)
    rows[bad] = [(t, {**r, "axle_index": 2**40} if t == "axles" else r) for t, r in rows[bad]]
    done = central.ingest("site_a", entries, rows)
    assert done.new == len(entries) - 1
    assert [seq for seq, _ in done.quarantined] == [entries[bad].seq]
    journal, aside = _held(central, "site_a")
    assert journal == [e.seq for k, e in enumerate(entries) if k != bad]
    assert aside[0][0] == entries[bad].seq and "NumericValueOutOfRange" in aside[0][1]
    assert central.cursor("site_a") == entries[-1].seq
    # The report is kept as received; none of its rows were written.
    body = central.conn.execute("SELECT body FROM quarantine").fetchone()[0]
    assert bytes(body).decode() == entries[bad].body
    n_axles = central.conn.execute("SELECT count(*) FROM axles WHERE passage_id = %s",
                                   (entries[bad].key,)).fetchone()[0]
    assert n_axles == 0
    # Sent again (a redelivery): nothing doubled, the entry still aside once.
    assert central.ingest("site_a", entries, rows).new == 0
    assert _held(central, "site_a") == (journal, aside)
    central.close()


def test_a_projection_refused_at_the_central_is_quarantined(fresh_db):
    central = CentralStore(fresh_db)
    central.add_site("site_a", "pw")
    good = [replace(passage_entry(d), seq=k + 1) for k, (d, _) in enumerate(TRAFFIC["site_a"][:3])]
    doc = json.loads(good[1].body)
    doc["axles"][2]["index"] = 2**35  # as a site of older code kept it
    poison = replace(good[1], body=json.dumps(doc))
    done = central.ingest("site_a", [good[0], poison, good[2]])
    assert done.new == 2 and len(done.quarantined) == 1
    assert "passage_report.axles[2].index" in done.quarantined[0][1]
    journal, aside = _held(central, "site_a")
    assert journal == [1, 3] and [a[0] for a in aside] == [2]
    # Given as a Quarantined projection (the collector's check made it): the same.
    assert central.ingest("site_a", [poison], [Quarantined("refused")]).new == 0
    assert _held(central, "site_a") == (journal, aside)
    central.close()
