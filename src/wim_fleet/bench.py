"""``wim-bench fleet``: a network of simulated sites delivering to a central through
real zenoh (TLS, mutual authentication, access control) over loopback into a
real PostgreSQL, with every site's link cut for a random stretch of the run and
the central killed (SIGKILL) and restarted once. Prints what it measured:

- ``passages``: reports the sites stored (``impact_sites`` of the sites have impact
  channels: their reports carry per-wheel results); ``lost``: of those, not at the central;
  ``doubled``: rows at the central beyond one per report (journal entries, passages,
  axle rows), and ``redelivered``: entries sent again and absorbed by the
  idempotent writes;
- ``ingest_per_s``: passages per second the central took in while catching up a
  backlog (query over zenoh, checks, write to PostgreSQL), from the first to the last;
- ``vehicle_history_ms_p95`` and ``train_page_ms_p95``: latencies over a generated
  history of ``--history-axles`` axle rows (a vehicle's history query as the
  dashboard role; the dashboard's train page over HTTP);
- ``security_checks_passed`` / ``security_checks_total`` (``wim_fleet.security``);
- ``central_peak_rss_mb``: the central process's peak resident memory, before it is
  killed and at the end (its second life).

Processes: this one (the orchestrator, PostgreSQL's owner, the clock), the central
(router + collector) and ``--workers`` processes holding the sites (each site an
SQLite store and a zenoh session of its own).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np

from wim_fleet.traffic import make_fleet, site_traffic
from wim_msgs_py.cli_io import HelpFormatter

FLEET_SEED = 42


def _site_ids(n: int) -> list[str]:
    return [f"site_{i:03d}" for i in range(n)]


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ---- the central process -------------------------------------------------------------

def run_central(cfg: dict[str, Any]) -> int:
    from wim_fleet.certs import CertFiles
    from wim_fleet.delivery import run_central as central

    ca = Path(cfg["ca_dir"])
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print("up", flush=True)
    central(CertFiles(ca / "central.pem", ca / "central.key", ca / "ca.pem"), cfg["endpoint"],
            cfg["dsn"] + " application_name=wim-central", cfg["sites"], stop,
            batch=cfg["batch"], on_status=lambda c: print(json.dumps(c), flush=True))
    return 0


# ---- a worker process holding some sites ---------------------------------------------

def run_sites(cfg: dict[str, Any], site_ids: list[str]) -> int:
    from wim_fleet.certs import CertFiles
    from wim_fleet.delivery import SiteLink
    from wim_fleet.rows import passage_entry, vehicle_entry
    from wim_fleet.sitestore import SiteStore

    fleet = make_fleet(cfg["fleet"], seed=FLEET_SEED)
    ca = Path(cfg["ca_dir"])
    work = Path(cfg["workdir"])
    rng = random.Random(hash(tuple(site_ids)) & 0xFFFF)
    stores, links, entries, expected = {}, {}, {}, {}
    for s in site_ids:
        traffic = site_traffic(s, cfg["trains"], fleet, seed=int(s[5:]),
                               impact_channels=s in cfg["impact_sites"])
        entries[s] = [[*(vehicle_entry(r, s) for r in reads), passage_entry(doc)]
                      for doc, reads in traffic]
        expected[s] = {e[-1].key: len(json.loads(e[-1].body)["axles"]) for e in entries[s]}
        stores[s] = SiteStore(work / f"{s}.db", s)
    half = cfg["trains"] // 2
    for s in site_ids:  # the backlog: stored before the central exists
        for group in entries[s][:half]:
            stores[s].add_many(group)
    for s in site_ids:
        links[s] = SiteLink(stores[s], CertFiles(ca / f"{s}.pem", ca / f"{s}.key",
                                                 ca / "ca.pem"), cfg["endpoint"])
    (work / f"expected-{site_ids[0]}.json").write_text(json.dumps(expected))
    print("ready", flush=True)
    sys.stdin.readline()  # "go"
    live_s, frac = cfg["live_s"], cfg["cut_fraction"]
    events: list[tuple[float, int, str, Any]] = []
    for s in site_ids:
        rest = entries[s][half:]
        for k, group in enumerate(rest):
            events.append(((k + rng.random()) * live_s / max(1, len(rest)), 1, s, group))
        cut_at = rng.uniform(0, live_s * (1 - frac))
        events.append((cut_at, 0, s, "cut"))
        events.append((cut_at + frac * live_s, 0, s, "restore"))
    events.sort(key=lambda e: (e[0], e[1]))
    t0 = time.monotonic()
    for at, _, s, what in events:
        time.sleep(max(0.0, t0 + at - time.monotonic()))
        if what == "cut":
            links[s].cut()
        elif what == "restore":
            links[s].restore()
        else:
            stores[s].add_many(what)
            links[s].announce()
    print("done", flush=True)
    sys.stdin.readline()  # "stop"
    for s in site_ids:
        links[s].close()
        stores[s].close()
    return 0


# ---- the orchestrator ----------------------------------------------------------------

def _count(conn: Any, sql: str) -> int:
    return int(conn.execute(sql).fetchone()[0])


def _cpu_s(pids: list[int], reaped: bool = False) -> float:
    """CPU seconds (user + system) the processes ``pids`` have used so far; ``reaped``:
    with their children that exited and were waited for."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += sum(int(f) for f in fields[11:15 if reaped else 13]) / tick
    return total


def _postgres_cpu_s(pg: Any) -> float:
    """CPU seconds of the whole PostgreSQL cluster so far: its postmaster, the backends
    it reaped and those still running."""
    postmaster = int((pg.data / "postmaster.pid").read_text().split()[0])
    children = [int(p.name) for p in Path("/proc").iterdir() if p.name.isdigit()
                and _ppid(int(p.name)) == postmaster]
    return _cpu_s([postmaster], reaped=True) + _cpu_s(children, reaped=True)


def _ppid(pid: int) -> int:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return -1


def _central_pids(conn: Any, central: subprocess.Popen) -> list[int]:
    """The central process and its PostgreSQL backends."""
    backends = [r[0] for r in conn.execute(
        "SELECT pid FROM pg_stat_activity WHERE application_name = 'wim-central'")]
    return [central.pid, *backends]


def _peak_rss_mb(pid: int) -> float:
    """The peak resident memory (VmHWM) of process ``pid`` so far, MB (0 if gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return round(int(line.split()[1]) / 1024, 1)
    except OSError:
        pass
    return 0.0


def _wait(predicate: Any, timeout_s: float, period_s: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period_s)
    return bool(predicate())


def _spawn(role: str, config: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "wim_fleet.bench", role, str(config),
                             *extra], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True, start_new_session=True)


def _read_until(proc: subprocess.Popen, word: str, timeout_s: float) -> None:
    done = threading.Event()

    def reader() -> None:
        for line in proc.stdout:
            if line.strip() == word:
                done.set()
                return

    threading.Thread(target=reader, daemon=True).start()
    if not done.wait(timeout_s):
        raise RuntimeError(f"no {word!r} from {proc.args[3]} within {timeout_s} s")


def _drain(proc: subprocess.Popen) -> None:
    threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()


def history_passage_id(g: int) -> str:
    """The id of generated passage ``g`` (1..n): zero-padded, so the ids grow in the
    order they are written and each lands at the right end of the primary-key index."""
    return f"hist-{g:09d}"


def generate_history(conn: Any, n_axles: int, sites: list[str], fleet_ids: list[str],
                     seed: int = 0) -> int:
    """A year of passages over ``sites``, 20 wagons of 4 axles each, written by SQL
    (generate_series) straight into the projections: ``n_axles`` axle rows, each
    passage's rows together as an ingest writes them. Vacuumed afterwards, as a year
    old database is by autovacuum (the first read of a page freshly written must
    otherwise write it again). Returns the number of passages."""
    n_pass = max(1, n_axles // 80)
    year_ns = 365 * 86400 * 10**9
    params = {"n": n_pass, "sites": sites, "ids": fleet_ids, "t0": 1_735_689_600 * 10**9,
              "dt": year_ns // n_pass, "seed": seed, "ns": len(sites), "nf": len(fleet_ids)}
    pid = "'hist-' || lpad(g::text, 9, '0')"  # history_passage_id
    site = "(%(sites)s::text[])[1 + g %% %(ns)s]"
    wagon = "(%(ids)s::text[])[1 + (((g::bigint * 20 + w) * 7919) %% %(nf)s)::int]"
    t0 = "%(t0)s::bigint + g * %(dt)s::bigint"
    # Bulk load: the secondary indexes are dropped and built again afterwards (one sort
    # instead of ten million insertions), ending in the schema the migrations made.
    indexes = conn.execute(
        "SELECT indexname, indexdef FROM pg_indexes WHERE schemaname = 'public' AND "
        "tablename IN ('passages', 'vehicles', 'axles') AND indexname NOT LIKE '%%_pkey'"
    ).fetchall()
    with conn.transaction():
        for name, _ in indexes:
            conn.execute(f'DROP INDEX "{name}"')
        conn.execute(f"""
            INSERT INTO passages SELECT {pid}, {site}, -g, {t0}, {t0} + 60000000000, 18.0,
                1.2e6, 80, 20, 'weighed', '', 'best', 'unchecked'
            FROM generate_series(1, %(n)s) g""", params)
        conn.execute(f"""
            INSERT INTO vehicles SELECT {pid}, w, {site}, -g, {wagon}, NULL,
                60000 + 30000 * random(), 90 + 30 * random(), 4, 2.2e5 * random(),
                0.05 * random(), 0.01 * random(), {t0} + w * 700000000::bigint
            FROM generate_series(0, 20 * %(n)s::bigint - 1) i,
                LATERAL (SELECT 1 + i / 20 AS g, (i %% 20)::int AS w) x""", params)
        conn.execute(f"""
            INSERT INTO axles SELECT {pid}, a, {site}, -g, w, {wagon},
                1.5e5 + 7e4 * random(), 400.0, NULL, NULL, 18.0,
                {t0} + a * 170000000::bigint
            FROM generate_series(0, 80 * %(n)s::bigint - 1) i,
                LATERAL (SELECT 1 + i / 80 AS g, (i %% 80)::int AS a, (i %% 80)::int / 4 AS w) x
            """, params)
        for _, definition in indexes:
            conn.execute(definition)
    conn.execute("VACUUM (ANALYZE)")
    return n_pass


def _p95_ms(samples: list[float]) -> float:
    return round(float(np.percentile(np.asarray(samples) * 1000.0, 95)), 2)


def run(args: argparse.Namespace) -> dict[str, Any]:
    import resource

    import psycopg

    from wim_fleet import queries, security
    from wim_fleet.central import CentralStore
    from wim_fleet.certs import CertAuthority
    from wim_fleet.dashboard import make_server
    from wim_fleet.pgserver import PostgresServer
    from wim_fleet.queries import Db

    wall0 = time.monotonic()
    work = Path(tempfile.mkdtemp(prefix="wim-fleet-bench-"))
    sites = _site_ids(args.sites)
    ca = CertAuthority(work / "ca")
    for name in ("central", *sites):
        ca.issue(name)
    out: dict[str, Any] = {"sites": args.sites, "trains_per_site": args.trains,
                           "workers": args.workers, "live_s": args.live_s,
                           "cut_fraction": args.cut_fraction,
                           "impact_sites": round(args.sites * args.impact_fraction),
                           "load_average_at_start": round(os.getloadavg()[0], 1)}
    procs: list[subprocess.Popen] = []
    with PostgresServer() as pg:
        with psycopg.connect(pg.dsn(), autocommit=True) as conn:
            conn.execute("CREATE DATABASE fleet")
        dsn = pg.dsn(dbname="fleet")
        owner = CentralStore(dsn)
        for s in sites:
            owner.add_site(s, f"pw-{s}")
        owner.set_dashboard_password("pw-dashboard")
        cfg = {"endpoint": f"tls/localhost:{_free_port()}", "dsn": dsn, "sites": sites,
               "ca_dir": str(work / "ca"), "workdir": str(work), "trains": args.trains,
               "fleet": args.fleet, "live_s": args.live_s, "cut_fraction": args.cut_fraction,
               "impact_sites": sites[:round(args.sites * args.impact_fraction)],
               "batch": args.batch}
        config = work / "config.json"
        config.write_text(json.dumps(cfg))
        groups = [sites[i::args.workers] for i in range(args.workers) if sites[i::args.workers]]
        try:
            workers = [_spawn("sites", config, ",".join(g)) for g in groups]
            procs += workers
            for w in workers:
                _read_until(w, "ready", 600)
            expected: dict[str, int] = {}
            for g in groups:
                for per_site in json.loads((work / f"expected-{g[0]}.json").read_text()
                                           ).values():
                    expected.update(per_site)
            backlog = args.sites * (args.trains // 2)
            central = _spawn("central", config)
            procs.append(central)
            _read_until(central, "up", 60)
            _drain(central)
            reader = owner.conn
            _wait(lambda: _count(reader, "SELECT count(*) FROM passages") > 0, 120, 0.02)
            t_first, n_first = time.monotonic(), _count(reader, "SELECT count(*) FROM passages")
            pids = _central_pids(reader, central)
            cpu_first = _cpu_s(pids)
            _wait(lambda: _count(reader, "SELECT count(*) FROM passages") >= backlog, 600, 0.05)
            t_all, cpu_all = time.monotonic(), _cpu_s(pids)
            out["backlog_passages"] = backlog
            out["ingest_per_s"] = round((backlog - n_first) / max(1e-9, t_all - t_first), 1)
            # The same work per CPU second of the central and its database backends: what
            # the rate would be with a core to themselves (this machine is shared).
            out["ingest_per_cpu_s"] = round((backlog - n_first) / max(1e-9, cpu_all - cpu_first),
                                            1)
            for w in workers:
                w.stdin.write("go\n")
                w.stdin.flush()
            time.sleep(args.live_s / 2)
            out["central_peak_rss_mb"] = [_peak_rss_mb(central.pid)]
            os.killpg(central.pid, signal.SIGKILL)  # the central dies mid-stream
            central.wait(10)
            time.sleep(1.0)
            central = _spawn("central", config)
            procs.append(central)
            _read_until(central, "up", 60)
            _drain(central)
            for w in workers:
                _read_until(w, "done", args.live_s * 3 + 120)
            caught = _wait(lambda: _count(reader, "SELECT count(*) FROM passages")
                           >= len(expected), 300, 0.2)
            out["caught_up"] = caught
            out["central_peak_rss_mb"].append(_peak_rss_mb(central.pid))
            got = {r[0]: r[1] for r in reader.execute(
                "SELECT p.passage_id, count(a.axle_index) FROM passages p "
                "LEFT JOIN axles a USING (passage_id) GROUP BY p.passage_id")}
            journal = _count(reader, "SELECT count(*) FROM journal")
            journal_keys = _count(reader, "SELECT count(DISTINCT (site_id, key)) FROM journal")
            out["passages"] = len(expected)
            out["lost"] = sum(1 for pid in expected if pid not in got)
            passage_rows = _count(reader, "SELECT count(*) FROM passages")
            out["doubled"] = (journal - journal_keys) + (passage_rows - len(got)) + sum(
                max(0, got[pid] - n) for pid, n in expected.items() if pid in got)
            out["journal_entries"] = journal
            print(json.dumps(out), file=sys.stderr, flush=True)  # the delivery's figures, now
        finally:
            for w in procs:
                if w.poll() is None and w.args[3] == "sites":
                    try:
                        w.stdin.write("stop\n")
                        w.stdin.flush()
                    except (BrokenPipeError, OSError):
                        pass
            for w in procs:
                if w.poll() is None and w.args[3] == "central":
                    os.killpg(w.pid, signal.SIGTERM)
            for w in procs:
                try:
                    w.wait(30)
                except subprocess.TimeoutExpired:
                    os.killpg(w.pid, signal.SIGKILL)
                    w.wait(10)
        # Query latencies over a generated year of history (as the dashboard role).
        fleet_ids = [w.vehicle_id for w in make_fleet(args.history_fleet, seed=7)]
        t = time.monotonic()
        n_hist = generate_history(owner.conn, args.history_axles, sites, fleet_ids)
        out["history_axle_rows"] = _count(owner.conn, "SELECT count(*) FROM axles")
        out["history_generate_s"] = round(time.monotonic() - t, 1)
        dash_dsn = pg.dsn("wim_dashboard", "pw-dashboard", "fleet")
        dash = Db(psycopg.connect(dash_dsn, autocommit=True))
        rng = random.Random(1)
        lat, n_rows = [], []
        for vid in rng.sample(fleet_ids, min(200, len(fleet_ids))):
            t = time.perf_counter()
            n_rows.append(len(queries.vehicle_history(dash, vid).rows))
            lat.append(time.perf_counter() - t)
        out["vehicle_history_rows_mean"] = round(float(np.mean(n_rows)), 1)
        out["vehicle_history_ms_p95"] = _p95_ms(lat)
        server = make_server(lambda: Db(psycopg.connect(dash_dsn, autocommit=True)),
                             "127.0.0.1", 0)
        threading.Thread(target=server.serve_forever, daemon=True).start()
        base = f"http://127.0.0.1:{server.server_address[1]}/train/"
        pids = [history_passage_id(rng.randint(1, n_hist)) for _ in range(100)]
        lat = []
        for pid in pids:
            t = time.perf_counter()
            with urllib.request.urlopen(base + pid, timeout=30) as r:
                r.read()
            lat.append(time.perf_counter() - t)
        server.shutdown()
        out["train_page_ms_p95"] = _p95_ms(lat)
        dash.conn.close()
        owner.close()
        checks = security.run_all(pg, ca, f"tls/localhost:{_free_port()}", work)
        out["security_checks_passed"] = sum(c.passed for c in checks)
        out["security_checks_total"] = len(checks)
        out["security_failed"] = [c.name for c in checks if not c.passed]
        out["cpu_s_postgres"] = round(_postgres_cpu_s(pg), 1)
    usage = [resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    out["cpu_s_bench_processes"] = round(sum(u.ru_utime + u.ru_stime for u in usage), 1)
    out["wall_s"] = round(time.monotonic() - wall0, 1)
    out["load_average_at_end"] = round(os.getloadavg()[0], 1)
    shutil.rmtree(work, ignore_errors=True)
    return out


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("central", "sites"):
        cfg = json.loads(Path(argv[1]).read_text())
        return run_central(cfg) if argv[0] == "central" else run_sites(cfg, argv[2].split(","))
    p = argparse.ArgumentParser(prog="wim-bench fleet", description=__doc__,
                                formatter_class=HelpFormatter)
    p.add_argument("--sites", type=int, default=20)
    p.add_argument("--trains", type=int, default=40, help="trains per site")
    p.add_argument("--workers", type=int, default=4, help="processes holding the sites")
    p.add_argument("--live-s", type=float, default=40.0, help="length of the live phase (s)")
    p.add_argument("--cut-fraction", type=float, default=0.1,
                   help="share of the live phase each site's link is cut")
    p.add_argument("--fleet", type=int, default=2000, help="wagons circulating")
    p.add_argument("--impact-fraction", type=float, default=0.1,
                   help="share of the sites with impact channels (their reports carry "
                   "every wheel: 112 more rows for a 56-axle train)")
    p.add_argument("--batch", type=int, default=1000, help="entries per catch-up query")
    p.add_argument("--history-axles", type=int, default=1_000_000)
    p.add_argument("--history-fleet", type=int, default=20_000)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    out = run(args)
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        for k, v in out.items():
            print(f"{k:28s} {v}")
    ok = out["lost"] == 0 and out["doubled"] == 0 and not out["security_failed"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
