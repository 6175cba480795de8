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


def test_every_security_check_passes(pg, ca, endpoint, tmp_path):
    checks = security.run_all(pg, ca, endpoint, tmp_path)
    failed = [c for c in checks if not c.passed]
    assert not failed, failed
    assert len(checks) == 12
