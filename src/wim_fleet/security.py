"""The network's security checks, run against real servers: a zenoh router with
TLS, mutual authentication and access control, and a PostgreSQL central.

Each check tries something an attacker would and passes when it is refused:
a site writing as another site (with its own valid certificate), a link
without a certificate, with one from another CA, or in plain TCP; a site's
database role reading, changing or deleting, or inserting another site's rows;
the dashboard role writing; a wrong password. ``wim-bench fleet`` counts them;
the tests require every one to pass.
"""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from wim_fleet.central import CentralStore, site_role
from wim_fleet.certs import CertAuthority, CertFiles
from wim_fleet.delivery import Collector
from wim_fleet.links import client_config, head_key, journal_key, router_config
from wim_fleet.pgserver import PostgresServer
from wim_fleet.traffic import make_fleet, site_traffic

VICTIM, INTRUDER = "site_v", "site_i"


@dataclass(frozen=True)
class Check:
    """One attack: its name, whether it was refused (passed), and what happened."""

    name: str
    passed: bool
    detail: str


def _refused(name: str, attempt: Callable[[], object], errors: tuple[type, ...]) -> Check:
    try:
        attempt()
    except errors as exc:
        return Check(name, True, f"refused: {str(exc).splitlines()[0][:120]}")
    return Check(name, False, "accepted")


def link_checks(ca: CertAuthority, endpoint: str, central: CentralStore,
                workdir: Path) -> list[Check]:
    """Attacks on the zenoh links of a router at ``endpoint`` that this starts."""
    import zenoh

    router = zenoh.open(router_config(ca.issue("central"), endpoint, [VICTIM, INTRUDER]))
    collector = Collector(central, router, [VICTIM, INTRUDER])
    forged = site_traffic(VICTIM, 1, make_fleet(5), seed=1, wagons_per_train=(2, 2))[0][0]
    checks = []
    try:
        intruder = zenoh.open(client_config(ca.issue(INTRUDER), endpoint, retry=False))
        try:
            def answer(query: zenoh.Query) -> None:
                entry = {"seq": 1, "site_id": VICTIM, "kind": "passage", "stamp_ns": 1,
                         "key": json.loads(forged)["passage_id"], "body": forged}
                query.reply(journal_key(VICTIM), json.dumps({"entries": [entry], "head": 1}))

            intruder.declare_queryable(journal_key(VICTIM), answer)
            for _ in range(10):
                intruder.put(head_key(VICTIM), "1")
                time.sleep(0.05)
            time.sleep(1.0)
            heard = collector.heads.get(VICTIM)
            checks.append(Check("another site's head is dropped by the router", heard is None,
                                f"central heard head {heard!r} for {VICTIM}"))
            # Even when the central asks, the intruder's answer for the victim is dropped.
            got = collector.fetch_after(VICTIM, 0)
            checks.append(Check("another site's journal reply is dropped by the router",
                                not got, f"central got {len(got or [])} forged entries"))
        finally:
            intruder.close()
        own_ca = ca.ca_cert_path
        rogue = CertAuthority(workdir / "rogue-ca").issue(VICTIM)
        checks.append(_refused("a certificate of another CA is refused", lambda: zenoh.open(
            client_config(CertFiles(rogue.cert, rogue.key, own_ca), endpoint, retry=False)
        ).close(), (zenoh.ZError,)))
        no_cert = {"mode": "peer", "connect": {"endpoints": [endpoint], "timeout_ms": 2000,
                                               "exit_on_failure": True},
                   "listen": {"endpoints": []}, "scouting": {"multicast": {"enabled": False}},
                   "transport": {"link": {"tls": {"root_ca_certificate": str(own_ca)}}}}
        checks.append(_refused("TLS without a client certificate is refused", lambda: zenoh.open(
            zenoh.Config.from_json5(json.dumps(no_cert))).close(), (zenoh.ZError,)))
        plain = endpoint.replace("tls/", "tcp/", 1)
        checks.append(_refused("plain TCP is refused", lambda: zenoh.open(
            client_config(ca.issue(VICTIM), plain, retry=False)).close(), (zenoh.ZError,)))
    finally:
        collector.close()
        router.close()
    return checks


def database_checks(pg: PostgresServer, dbname: str, central: CentralStore) -> list[Check]:
    """Attacks on the central database through the site and dashboard roles."""
    import psycopg

    errors = (psycopg.errors.InsufficientPrivilege,)
    central.add_site(VICTIM, "pw-victim")
    central.add_site(INTRUDER, "pw-intruder")
    central.set_dashboard_password("pw-dashboard")
    checks = []
    row = f"('{VICTIM}', 'n', 1, 1, 'ok', '', '', '[]')"
    with psycopg.connect(pg.dsn(site_role(INTRUDER), "pw-intruder", dbname),
                         autocommit=True) as conn:
        for name, statement in (
                ("a site cannot insert another site's rows", f"INSERT INTO health VALUES {row}"),
                ("a site cannot read", "SELECT count(*) FROM passages"),
                ("a site cannot change rows", "UPDATE passages SET status = 'x'"),
                ("a site cannot delete rows", "DELETE FROM axles"),
                ("a site cannot drop a table", "DROP TABLE alarms")):
            checks.append(_refused(name, lambda s=statement: conn.execute(s), errors))
    with psycopg.connect(pg.dsn("wim_dashboard", "pw-dashboard", dbname),
                         autocommit=True) as conn:
        checks.append(_refused("the dashboard cannot write", lambda: conn.execute(
            f"INSERT INTO health VALUES {row}"), errors))
    checks.append(_refused("a wrong password is refused", lambda: psycopg.connect(
        pg.dsn(site_role(VICTIM), "guess", dbname)), (psycopg.OperationalError,)))
    return checks


def run_all(pg: PostgresServer, ca: CertAuthority, endpoint: str, workdir: Path
            ) -> list[Check]:
    """Every check, on a database of their own in ``pg`` and a router at ``endpoint``."""
    import psycopg

    dbname = f"security_{uuid.uuid4().hex[:10]}"
    with psycopg.connect(pg.dsn(), autocommit=True) as conn:
        conn.execute(f"CREATE DATABASE {dbname}")
    central = CentralStore(pg.dsn(dbname=dbname))
    try:
        return database_checks(pg, dbname, central) + link_checks(ca, endpoint, central,
                                                                  workdir)
    finally:
        central.close()
