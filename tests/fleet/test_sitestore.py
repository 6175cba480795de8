"""The site store: idempotent, ordered, durable (kill -9 of a real writer), pruning
only what the central holds, tolerant of newer report schemas, strict on what it needs."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
from dataclasses import replace

import pytest

from wim_fleet import Retention, SiteStore, passage_entry, project
from wim_fleet.rows import G_MPS2, health_entry
from wim_fleet.schema import MIGRATIONS
from wim_fleet.traffic import make_fleet, site_traffic
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import HealthStatus

FLEET = make_fleet(60, seed=3)


@pytest.fixture
def traffic() -> list[str]:
    return [doc for doc, _ in site_traffic("site_a", 6, FLEET, seed=5, wagons_per_train=(2, 4))]


def test_idempotent_and_projected(tmp_path, traffic):
    store = SiteStore(tmp_path / "s.db", "site_a")
    seqs = [store.add(passage_entry(t)) for t in traffic]
    assert seqs == list(range(1, len(traffic) + 1))
    assert [store.add(passage_entry(t)) for t in traffic] == [None] * len(traffic)
    status = HealthStatus("wim/site_a/x", "ok", "fine")
    assert store.add(health_entry(status, "site_a", 1)) == len(traffic) + 1  # no gap
    assert store.count("passages") == len(traffic)
    # The projection against an independent sum over the document itself.
    doc = json.loads(traffic[0])
    axle_sum_kg = sum(a["load_n"] for a in doc["axles"]) / G_MPS2
    row = store.conn.execute("SELECT train_mass_kg, n_axles, decoded FROM passages "
                             "WHERE passage_id = ?", (doc["passage_id"],)).fetchone()
    assert row["train_mass_kg"] == pytest.approx(axle_sum_kg, rel=1e-12)
    assert row["n_axles"] == len(doc["axles"]) and row["decoded"] == "strict"
    body = store.conn.execute("SELECT body FROM journal WHERE key = ?",
                              (doc["passage_id"],)).fetchone()[0]
    assert body == traffic[0]  # kept exactly as received
    n_axles = sum(len(json.loads(t)["axles"]) for t in traffic)
    assert store.count("axles") == n_axles


def test_newer_schema_is_kept_tolerantly(tmp_path, traffic):
    doc = json.loads(traffic[0])
    doc["schema"] = "wim/passage_report/2"
    doc["status"], doc["reason"] = "not_weighed", "speed_out_of_range"
    for a in doc["axles"]:
        a["wheels"] = [{"side": "left"}]  # a field the v1 codec does not know
    store = SiteStore(tmp_path / "s.db", "site_a")
    assert store.add(passage_entry(json.dumps(doc))) == 1
    row = store.conn.execute("SELECT status, reason, decoded, n_axles FROM passages").fetchone()
    assert tuple(row) == ("not_weighed", "speed_out_of_range", "tolerant", len(doc["axles"]))


@pytest.mark.parametrize("text, field", [
    ("[" * 100_000 + "]" * 100_000, "passage_report"),
    ('{"passage_id": "", "site_id": "site_a", "start_ns": 1}', "passage_id"),
    ('{"passage_id": "p", "site_id": "site_a", "start_ns": -5}', "start_ns"),
    ('{"passage_id": "p", "site_id": "site_a", "start_ns": 1e300}', "start_ns"),
    ("not json", "passage_report"),
])
def test_unusable_documents_are_refused_naming_the_field(text, field):
    with pytest.raises(RecordError) as err:
        passage_entry(text)
    assert field in err.value.field


def test_non_finite_values_are_stored_as_null(tmp_path, traffic):
    doc = json.loads(traffic[0])
    doc["axles"][0]["load_n"] = "NaN"
    store = SiteStore(tmp_path / "s.db", "site_a")
    store.add(passage_entry(json.dumps(doc)))
    assert store.conn.execute("SELECT load_n FROM axles WHERE axle_index = 0").fetchone()[0] \
        is None


def test_another_sites_entry_is_refused(tmp_path, traffic):
    store = SiteStore(tmp_path / "s.db", "site_b")
    with pytest.raises(ValueError, match="site_a"):
        store.add(passage_entry(traffic[0]))
    assert store.count() == 0


def test_prune_keeps_what_the_central_does_not_hold(tmp_path, traffic):
    store = SiteStore(tmp_path / "s.db", "site_a")
    for t in traffic:
        store.add(passage_entry(t))
    far_future = 2**62
    assert store.prune(far_future, Retention(max_age_s=1.0)) == 0  # nothing delivered
    # A central asking ahead of what it has written acknowledges only what it wrote.
    assert [e.seq for e in store.entries_after(4, 2, acknowledged=1)] == [5, 6]
    assert store.prune(far_future, Retention(max_age_s=1.0)) == 1
    store.entries_after(2)  # the central holds 1..2
    assert store.prune(far_future, Retention(max_age_s=1.0)) == 1
    assert store.count() == len(traffic) - 2
    assert store.conn.execute("SELECT min(seq) FROM passages").fetchone()[0] == 3
    assert store.prune(0, Retention(max_age_s=None, max_count=1)) == 0  # 3.. not delivered
    store.entries_after(len(traffic))
    assert store.prune(0, Retention(max_age_s=None, max_count=1)) == len(traffic) - 3
    # Sequences are never reused after pruning.
    store.add(health_entry(HealthStatus("wim/site_a/x", "ok", "fine"), "site_a", 5))
    assert store.head() == len(traffic) + 1


def test_acknowledging_the_future_acknowledges_only_what_exists(tmp_path, traffic):
    store = SiteStore(tmp_path / "s.db", "site_a")
    store.add(passage_entry(traffic[0]))
    store.entries_after(10**6)
    assert store.delivered() == 1


def test_migrations_are_recorded_and_applied_once(tmp_path):
    SiteStore(tmp_path / "s.db", "site_a").close()
    store = SiteStore(tmp_path / "s.db", "site_a")
    versions = [r[0] for r in store.conn.execute("SELECT version FROM schema_migrations")]
    assert versions == list(range(1, len(MIGRATIONS["sqlite"]) + 1))
    assert store.conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert store.conn.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL


_WRITER = """
import sys
from wim_fleet import SiteStore, passage_entry
from wim_fleet.traffic import make_fleet, site_traffic
store = SiteStore(sys.argv[1], "site_k")
for doc, _ in site_traffic("site_k", 400, make_fleet(40), seed=1, wagons_per_train=(2, 3)):
    pid = passage_entry(doc).key
    store.add(passage_entry(doc))
    print(pid, flush=True)  # printed only once the commit returned
"""


def test_kill_9_of_a_writer_loses_nothing_committed(tmp_path):
    db = tmp_path / "k.db"
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(db)], stdout=subprocess.PIPE,
                            text=True, start_new_session=True)
    committed = []
    try:
        for line in proc.stdout:
            committed.append(line.strip())
            if len(committed) == 150:
                break
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
    committed += [line.strip() for line in proc.stdout]  # printed before the kill landed
    assert proc.returncode == -signal.SIGKILL and len(committed) >= 150
    conn = sqlite3.connect(db)
    assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    stored = {r[0] for r in conn.execute("SELECT passage_id FROM passages")}
    journal = {r[0] for r in conn.execute("SELECT key FROM journal WHERE kind = 'passage'")}
    assert set(committed) <= stored and stored == journal
    # The projection of every kept passage is complete (one transaction per report).
    per_passage = conn.execute("SELECT p.n_axles, count(a.axle_index) FROM passages p JOIN axles a "
                               "USING (passage_id) GROUP BY p.passage_id").fetchall()
    assert all(n == m for n, m in per_passage) and len(per_passage) == len(stored)
    # The store reopens and goes on where it stopped.
    store = SiteStore(db, "site_k")
    assert store.head() == len(stored)


def test_a_report_is_filed_only_under_its_own_site_and_id(traffic):
    entry = passage_entry(traffic[0])
    for forged in (replace(entry, site_id="site_b"), replace(entry, key="another-id")):
        with pytest.raises(RecordError, match=r"passage_report\.site_id"):
            project(forged)


def _poisoned(doc: dict, how: str) -> dict:
    """``doc`` with one field beyond what a column of the central holds."""
    doc = json.loads(json.dumps(doc))
    if how == "axle index beyond 32 bits":
        doc["axles"][1]["index"] = 2**32
    elif how == "vehicle index beyond 32 bits":
        doc["vehicles"][0]["index"] = -(2**31) - 1
    elif how == "axle stamp beyond 64 bits":
        doc["axles"][0]["stamp_ns"] = 2**63
    elif how == "end beyond 64 bits":
        doc["end_ns"] = 2**64 - 1
    elif how == "NUL in a vehicle id":
        doc["vehicles"][0]["vehicle_id"] = "31 80\x00 4000"
    elif how == "lone surrogate in the reason":
        doc["reason"] = "\ud800"
    return doc


@pytest.mark.parametrize("how, field", [
    ("axle index beyond 32 bits", "passage_report.axles[1].index"),
    ("vehicle index beyond 32 bits", "passage_report.vehicles[0].index"),
    ("axle stamp beyond 64 bits", "passage_report.axles[0].stamp_ns"),
    ("end beyond 64 bits", "passage_report.end_ns"),
    ("NUL in a vehicle id", "passage_report.vehicles[0].vehicle_id"),
    ("lone surrogate in the reason", "passage_report.reason"),
])
def test_a_report_the_central_could_not_hold_is_refused_at_the_site(tmp_path, traffic, how,
                                                                     field):
    store = SiteStore(tmp_path / "s.db", "site_a")
    store.add(passage_entry(traffic[0]))
    with pytest.raises(RecordError) as err:
        store.add(passage_entry(json.dumps(_poisoned(json.loads(traffic[1]), how))))
    assert err.value.field == field
    assert store.count() == 1 and store.count("axles") == len(json.loads(traffic[0])["axles"])
    assert store.add(passage_entry(traffic[2])) == 2  # the sequence goes on, no gap


def test_limits_of_the_columns_are_kept_not_refused(tmp_path, traffic):
    doc = json.loads(traffic[0])
    doc["axles"][0]["index"] = 2**31 - 1
    doc["axles"][1]["stamp_ns"] = 2**63 - 1
    doc["axles"][2]["load_n"] = 10**400  # an integer beyond a double: like an infinity
    doc["reason"] = "\\u0000 written out, not a NUL"
    store = SiteStore(tmp_path / "s.db", "site_a")
    assert store.add(passage_entry(json.dumps(doc))) == 1
    rows = store.conn.execute("SELECT axle_index, stamp_ns, load_n FROM axles "
                              "ORDER BY axle_index").fetchall()
    assert (rows[-1][0], rows[0][1], rows[1][2]) == (2**31 - 1, 2**63 - 1, None)
    reason = store.conn.execute("SELECT reason FROM passages").fetchone()[0]
    assert reason == doc["reason"]
