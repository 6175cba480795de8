"""``wim-fleet``: ask a site's store or the central the network's questions.

    wim-fleet --db site.db vehicle "31 80 4003 3"      a vehicle's history
    wim-fleet --db site.db wheels "31 80 4003 3" --summary   its wheels' impact trend
    wim-fleet --dsn "host=... dbname=..." rankings --by type
    wim-fleet --db site.db health site_a --name '%lc_%'
    wim-fleet --db site.db tonnage --period week
    wim-fleet --db site.db trains --limit 20
    wim-fleet --db site.db train PASSAGE_ID
    wim-fleet --db site.db serve --port 8080           the dashboard
    wim-fleet certs DIR site_a site_b ...              a CA and the link certificates
    wim-fleet --dsn ... central --certs DIR site_a ... the central: router + collector

``--db`` is a site's SQLite store, ``--dsn`` the central's PostgreSQL (a libpq
connection string; the dashboard role reads). ``--csv`` writes CSV to stdout.
Times print as UTC (ISO 8601); masses in t; imbalances as |a−b|/(a+b).
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from wim_fleet import queries
from wim_fleet.queries import Db, Table, iso_utc
from wim_msgs_py.cli_io import HelpFormatter, pipe_safe

PERIODS_NS = {"hour": 3600 * 10**9, "day": 86400 * 10**9, "week": 7 * 86400 * 10**9,
              "year": 365 * 86400 * 10**9}


def connect(db: str | None, dsn: str | None) -> Db:
    """A read connection to a site store (``db``, read-only) or the central (``dsn``)."""
    if dsn:
        import psycopg

        return Db(psycopg.connect(dsn, autocommit=True))
    import sqlite3

    path = Path(db or "wim-site.db")
    if not path.exists():
        raise SystemExit(f"wim-fleet: --db {path}: no such store")
    conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True, check_same_thread=False)
    return Db(conn)


def parse_time(text: str | None, default: int) -> int:
    """ns since the epoch of an ISO date/time (UTC if no zone), or ``default``."""
    if not text:
        return default
    try:
        t = dt.datetime.fromisoformat(text)
    except ValueError:
        raise SystemExit(f"wim-fleet: {text!r} is not an ISO date or time") from None
    if t.tzinfo is None:
        t = t.replace(tzinfo=dt.timezone.utc)
    return int(t.timestamp()) * 10**9


def humane(table: Table) -> Table:
    """``*_ns`` time columns as UTC text (named ``*_utc``), floats rounded for reading."""
    cols = tuple(c[:-3] + "_utc" if c.endswith("_ns") else c for c in table.columns)
    rows = tuple(tuple(iso_utc(v) if c.endswith("_ns") else v for c, v in zip(table.columns, r,
                                                                            strict=True))
                 for r in table.rows)
    return Table(cols, rows)


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1e-2 else f"{v:.3f}"
    return str(v)


def write(table: Table, as_csv: bool, out: Any = None) -> None:
    out = out or sys.stdout
    table = humane(table)
    if as_csv:
        w = csv.writer(out)
        w.writerow(table.columns)
        w.writerows(table.rows)
        return
    cells = [list(table.columns)] + [[_cell(v) for v in r] for r in table.rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(table.columns))]
    for r in cells:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip(), file=out)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wim-fleet", description=__doc__,
                                formatter_class=HelpFormatter)
    p.add_argument("--db", help="a site's SQLite store (read-only)")
    p.add_argument("--dsn", help="the central's PostgreSQL connection string")
    p.add_argument("--csv", action="store_true", help="CSV on stdout")
    sub = p.add_subparsers(dest="command", required=True)
    sub_kw = {"formatter_class": HelpFormatter}
    v = sub.add_parser("vehicle", **sub_kw, help="a vehicle's history across the sites")
    v.add_argument("vehicle_id")
    wh = sub.add_parser("wheels", **sub_kw,
                        help="a vehicle's wheel impacts over time (peak force, dynamic ratio)")
    wh.add_argument("vehicle_id")
    wh.add_argument("--axle", type=int, default=-1,
                    help="the axle's place in the vehicle, 0-based (-1: every axle)")
    wh.add_argument("--rail", choices=("", "left", "right"), default="",
                    help="one side only ('': both)")
    wh.add_argument("--summary", action="store_true",
                    help="one row per wheel: ratio first/last/max, its slope per 30 days")
    for s in (v, wh):
        s.add_argument("--since")
        s.add_argument("--until")
    r = sub.add_parser("rankings", **sub_kw, help="overload and imbalance rankings")
    r.add_argument("--by", choices=("type", "vehicle"), default="type")
    r.add_argument("--type", default="", help="only vehicles of this type (--by vehicle)")
    r.add_argument("--since")
    r.add_argument("--until")
    h = sub.add_parser("health", **sub_kw, help="a site's health over time")
    h.add_argument("site_id")
    h.add_argument("--name", default="%", help="SQL LIKE pattern on the status name")
    h.add_argument("--since")
    h.add_argument("--until")
    t = sub.add_parser("tonnage", **sub_kw, help="tonnage per site and period")
    t.add_argument("--period", choices=tuple(PERIODS_NS), default="day")
    t.add_argument("--site", default="")
    t.add_argument("--since")
    t.add_argument("--until")
    tr = sub.add_parser("trains", **sub_kw, help="the latest trains")
    tr.add_argument("--site", default="")
    tr.add_argument("--limit", type=int, default=20)
    one = sub.add_parser("train", **sub_kw, help="one train: passage, vehicles, axles, alarms")
    one.add_argument("passage_id")
    sv = sub.add_parser("serve", **sub_kw, help="the dashboard over HTTP")
    sv.add_argument("--host", default="127.0.0.1")
    sv.add_argument("--port", type=int, default=8080)
    c = sub.add_parser("certs", **sub_kw,
                       help="a CA and certificates for the central and the sites")
    c.add_argument("directory", type=Path)
    c.add_argument("site_ids", nargs="+")
    c.add_argument("--central-host", action="append", default=[],
                   help="a DNS name the sites reach the central by (besides localhost)")
    ce = sub.add_parser("central", **sub_kw,
                        help="the central: zenoh router and collector into --dsn")
    ce.add_argument("--listen", default="tls/0.0.0.0:7447", help="TLS endpoint of the router")
    ce.add_argument("--certs", type=Path, required=True,
                    help="directory holding ca.pem, central.pem, central.key")
    ce.add_argument("site_ids", nargs="+")
    return p


@pipe_safe
def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "certs":
        from wim_fleet.certs import CertAuthority

        ca = CertAuthority(args.directory)
        for name in ("central", *args.site_ids):
            hosts = ("localhost", *args.central_host) if name == "central" else ("localhost",)
            files = ca.issue(name, hosts)
            print(f"{name}: {files.cert} {files.key}")
        print(f"CA: {ca.ca_cert_path}")
        return 0
    if args.command == "central":
        import signal
        import threading

        from wim_fleet.certs import CertFiles
        from wim_fleet.delivery import run_central

        if not args.dsn:
            raise SystemExit("wim-fleet central: --dsn (the central's PostgreSQL) is required")
        stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        signal.signal(signal.SIGINT, lambda *_: stop.set())
        d = args.certs
        print(f"wim-fleet: central on {args.listen} for {len(args.site_ids)} site(s)",
              flush=True)
        run_central(CertFiles(d / "central.pem", d / "central.key", d / "ca.pem"),
                    args.listen, args.dsn, args.site_ids, stop)
        return 0
    db = connect(args.db, args.dsn)
    if args.command == "serve":
        from wim_fleet.dashboard import serve

        serve(db, args.host, args.port)
        return 0
    end = 2**63 - 1
    since = parse_time(getattr(args, "since", None), 0)
    until = parse_time(getattr(args, "until", None), end)
    if args.command == "vehicle":
        write(queries.vehicle_history(db, args.vehicle_id, since, until), args.csv)
    elif args.command == "wheels":
        trend = queries.wheel_trend(db, args.vehicle_id, args.axle, args.rail, since, until)
        write(queries.wheel_summary(trend) if args.summary else trend, args.csv)
    elif args.command == "rankings":
        table = (queries.rankings_by_type(db, since_ns=since, until_ns=until)
                 if args.by == "type" else
                 queries.rankings_by_vehicle(db, vehicle_type=args.type, since_ns=since,
                                             until_ns=until))
        write(table, args.csv)
    elif args.command == "health":
        write(queries.site_health(db, args.site_id, args.name, since, until), args.csv)
    elif args.command == "tonnage":
        write(queries.tonnage(db, PERIODS_NS[args.period], args.site, since, until), args.csv)
    elif args.command == "trains":
        write(queries.latest_trains(db, args.site, args.limit), args.csv)
    else:
        page = queries.train(db, args.passage_id)
        if not page.passage.rows:
            print(f"wim-fleet: no passage {args.passage_id!r}", file=sys.stderr)
            return 1
        for title, table in (("passage", page.passage), ("vehicles", page.vehicles),
                             ("axles", page.axles), ("alarms", page.alarms),
                             ("wheels", page.wheels)):
            if not args.csv:
                print(f"# {title}")
            write(table, args.csv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
