"""Sites to the central through a real zenoh router over TLS into PostgreSQL: every
entry arrives once, a cut link and a restarted central catch up, and a site cannot
write another site's data."""

from __future__ import annotations

import json
import time

import psycopg
import zenoh

from wim_fleet import security
from wim_fleet.central import CentralStore
from wim_fleet.delivery import Collector, SiteLink, wait_caught_up
from wim_fleet.links import router_config
from wim_fleet.rows import passage_entry
from wim_fleet.sitestore import SiteStore
from wim_fleet.traffic import make_fleet, site_traffic

FLEET = make_fleet(80, seed=4)
SITES = ("site_a", "site_b")


def _traffic(site: str, n: int, seed: int) -> list[str]:
    return [d for d, _ in site_traffic(site, n, FLEET, seed=seed, wagons_per_train=(2, 4))]


class Central:
    """The central: router (TLS, mTLS, access control) + collector + PostgreSQL."""

    def __init__(self, ca, dsn: str, endpoint: str) -> None:
        self.router = zenoh.open(router_config(ca.issue("central"), endpoint, SITES))
        self.store = CentralStore(dsn)
        for s in SITES:
            self.store.add_site(s, f"pw-{s}")
        self.collector = Collector(self.store, self.router, list(SITES), batch=7)
        # The collector's thread owns the store's connection (inside its transactions
        # it holds a site's role): the test reads through its own.
        self.reader = psycopg.connect(dsn, autocommit=True)

    def close(self) -> None:
        self.collector.close()
        self.reader.close()
        self.store.close()
        self.router.close()


def _passages(central: Central, site: str) -> list[str]:
    return [r[0] for r in central.reader.execute(
        "SELECT passage_id FROM passages WHERE site_id = %s ORDER BY passage_id", (site,))]


def test_delivery_survives_cut_links_and_a_central_restart(ca, fresh_db, tmp_path, endpoint):
    docs = {s: _traffic(s, 30, seed=i) for i, s in enumerate(SITES)}
    stores = {s: SiteStore(tmp_path / f"{s}.db", s) for s in SITES}
    central = Central(ca, fresh_db, endpoint)
    links = {s: SiteLink(stores[s], ca.issue(s), endpoint, heartbeat_s=0.2) for s in SITES}
    try:
        for s in SITES:
            for d in docs[s][:10]:
                stores[s].add(passage_entry(d))
            links[s].announce()
        assert wait_caught_up(central.collector, 20)
        links["site_a"].cut()  # the link drops; the site goes on storing
        for d in docs["site_a"][10:20]:
            stores["site_a"].add(passage_entry(d))
        central.close()  # the central goes away too
        for d in docs["site_b"][10:30]:
            stores["site_b"].add(passage_entry(d))
        central = Central(ca, fresh_db, endpoint)
        links["site_a"].restore()
        for d in docs["site_a"][20:30]:
            stores["site_a"].add(passage_entry(d))
        deadline = time.monotonic() + 30
        while any(len(_passages(central, s)) < 30 for s in SITES):
            assert time.monotonic() < deadline, "the central did not catch up"
            time.sleep(0.1)
        for s in SITES:
            assert _passages(central, s) == sorted(json.loads(d)["passage_id"]
                                                         for d in docs[s])
            # Journal sequences at the central: exactly the site's, once each.
            seqs = [r[0] for r in central.reader.execute(
                "SELECT seq FROM journal WHERE site_id = %s ORDER BY seq", (s,))]
            assert seqs == list(range(1, stores[s].head() + 1))
            assert stores[s].delivered() >= 30 - 7  # acknowledged: the site may prune
        # Reports are kept as received, byte for byte.
        body = central.reader.execute("SELECT body FROM journal WHERE key = %s",
                                          (json.loads(docs["site_a"][0])["passage_id"],))
        assert body.fetchone()[0] == docs["site_a"][0]
    finally:
        for link in links.values():
            link.close()
        central.close()


def test_a_poison_report_in_a_backlog_is_quarantined_and_the_rest_delivered(
        ca, fresh_db, tmp_path, endpoint):
    docs = _traffic("site_a", 20, seed=3)
    store = SiteStore(tmp_path / "site_a.db", "site_a")
    for d in docs[:9]:
        store.add(passage_entry(d))
    # A report this code refuses at the site (an axle index beyond 32 bits), as a site of
    # older code kept it: in its journal, in the middle of the backlog.
    doc = json.loads(docs[9])
    doc["axles"][1]["index"] = 2**32
    poison = json.dumps(doc)
    store.conn.execute("INSERT INTO journal (site_id, kind, key, stamp_ns, body) "
                       "VALUES ('site_a', 'passage', ?, ?, ?)",
                       (doc["passage_id"], doc["start_ns"], poison))
    for d in docs[10:]:
        store.add(passage_entry(d))
    central = Central(ca, fresh_db, endpoint)
    link = SiteLink(store, ca.issue("site_a"), endpoint, heartbeat_s=0.2)
    try:
        deadline = time.monotonic() + 30
        while central.collector.cursors["site_a"] < store.head():
            assert time.monotonic() < deadline, "the central did not catch up"
            time.sleep(0.1)
        assert _passages(central, "site_a") == sorted(
            json.loads(d)["passage_id"] for k, d in enumerate(docs) if k != 9)
        aside = central.reader.execute("SELECT seq, key, reason, body FROM quarantine").fetchall()
        assert [(seq, key) for seq, key, _, _ in aside] == [(10, doc["passage_id"])]
        assert "passage_report.axles[1].index" in aside[0][2]
        assert bytes(aside[0][3]).decode() == poison
        assert central.collector.counters["quarantined"] == 1
        assert "seq 10" in central.collector.last_problem
        assert central.store.cursor("site_a") == store.head() == 20
        for d in _traffic("site_a", 23, seed=3)[20:]:  # and the stream goes on after it
            store.add(passage_entry(d))
        link.announce()
        deadline = time.monotonic() + 20
        while len(_passages(central, "site_a")) < 22:
            assert time.monotonic() < deadline, "the stream stopped after the poison"
            time.sleep(0.1)
    finally:
        link.close()
        central.close()


def test_every_security_check_passes(pg, ca, endpoint, tmp_path):
    checks = security.run_all(pg, ca, endpoint, tmp_path)
    failed = [c for c in checks if not c.passed]
    assert not failed, failed
    assert len(checks) == 12
