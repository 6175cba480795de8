"""Delivery from the sites to the central over zenoh: at least once, resumable,
idempotent.

A site (``SiteLink``) serves its journal on ``wim/fleet/<site>/journal``: a
query ``?after=N;limit=M`` answers the entries with a sequence above N (and
acknowledges N: the site may prune up to there). It announces its newest
sequence on ``wim/fleet/<site>/head`` after each stored record and every
``heartbeat_s`` seconds. The central (``Collector``) asks each site announcing
a head above what it holds for the rest, checks every entry (the key names
the site, each entry's and each report's ``site_id`` is that site, sequences
follow on from what it holds), and writes them in one transaction as the
site's database role. A site whose link was down, or a central that was
away, catches up from the sequence the central holds: nothing is lost, and
the idempotent writes keyed by passage id double nothing.

The router's access control (``wim_fleet.links``) already stops a site from
publishing or answering under another site's keys; the checks here and the
database's row-level security are two more locks on the same door.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import orjson

from wim_fleet.certs import CertFiles
from wim_fleet.links import client_config, head_key, journal_key, site_of_key
from wim_fleet.rows import ENTRY_KINDS, Entry, Projection, loads, projection
from wim_fleet.sitestore import SiteStore
from wim_msgs_py.errors import RecordError

MAX_REPLY_CHARS = 4_000_000


def _entry_doc(e: Entry) -> dict[str, Any]:
    return {"seq": e.seq, "site_id": e.site_id, "kind": e.kind, "key": e.key,
            "stamp_ns": e.stamp_ns, "body": e.body}


class SiteLink:
    """A site's side of the link: the journal's queryable and the head heartbeat.

    ``cut()`` closes the zenoh session and ``restore()`` opens a new one: what a
    radio link that drops does to a site, used by the benchmark.
    """

    def __init__(self, store: SiteStore, files: CertFiles, connect: str,
                 heartbeat_s: float = 1.0) -> None:
        self.store = store
        self.files = files
        self.connect = connect
        self.heartbeat_s = heartbeat_s
        self.queries = 0
        self._lock = threading.Lock()
        self._session: Any = None
        self._stop = threading.Event()
        self.restore()
        self._beat = threading.Thread(target=self._heartbeat, daemon=True,
                                      name=f"head {store.site_id}")
        self._beat.start()

    @classmethod
    def from_cert_dir(cls, store: SiteStore, cert_dir: Path, connect: str) -> SiteLink:
        """The link of ``store``'s site with ``<cert_dir>/<site_id>.pem/.key`` and ``ca.pem``."""
        name = store.site_id
        return cls(store, CertFiles(cert_dir / f"{name}.pem", cert_dir / f"{name}.key",
                                    cert_dir / "ca.pem"), connect)

    def restore(self) -> None:
        import zenoh

        with self._lock:
            if self._session is not None:
                return
            session = zenoh.open(client_config(self.files, self.connect))
            session.declare_queryable(journal_key(self.store.site_id), self._on_query)
            self._session = session

    def cut(self) -> None:
        with self._lock:
            session, self._session = self._session, None
        if session is not None:
            session.close()

    def close(self) -> None:
        self._stop.set()
        self._beat.join(5)
        self.cut()

    def state(self) -> str:
        with self._lock:
            if self._session is None:
                return "cut"
            return "up" if list(self._session.info.routers_zid()) else "down"

    def announce(self) -> None:
        """Publish the newest sequence (the central asks for what it lacks)."""
        with self._lock:
            if self._session is not None:
                self._session.put(head_key(self.store.site_id), str(self.store.head()))

    def _heartbeat(self) -> None:
        while not self._stop.wait(self.heartbeat_s):
            try:
                self.announce()
            except Exception:  # a session closing under us: the next beat retries
                continue

    def _on_query(self, query: Any) -> None:
        params = query.parameters
        try:
            after = int(params.get("after", "0"))
            acknowledged = min(after, int(params.get("ack", str(after))))
            limit = max(1, min(int(params.get("limit", "500")), 5000))
        except ValueError:
            query.reply_err("after, ack and limit must be integers")
            return
        entries = self.store.entries_after(after, limit, acknowledged)
        out, size = [], 0
        for e in entries:
            size += len(e.body)
            if out and size > MAX_REPLY_CHARS:
                break
            out.append(_entry_doc(e))
        self.queries += 1
        query.reply(journal_key(self.store.site_id),
                    orjson.dumps({"entries": out, "head": self.store.head()}))


Checked = list[tuple[Entry, Projection]]  # entries with their projections


class Collector:
    """The central's side: subscribes to the sites' heads and pulls what it lacks.

    ``store`` is a ``CentralStore``; ``session`` a zenoh session that reaches the
    sites (the central's router itself); ``site_ids`` the sites it accepts.

    Two threads, so that the sites, the network, this process's checks and the
    database work at the same time: the fetcher asks a site for the next batch
    before it checks and projects the one it has, and hands checked batches to the
    writer, which owns the database connection and alone moves the cursors (what is
    committed). A query acknowledges only what is committed (``ack``), not what is
    in flight.
    """

    def __init__(self, store: Any, session: Any, site_ids: list[str], batch: int = 1000,
                 query_timeout_s: float = 10.0) -> None:
        self.store = store
        self.session = session
        self.site_ids = set(site_ids)
        self.batch = batch
        self.query_timeout_s = query_timeout_s
        self.counters: Counter[str] = Counter()
        self.cursors = {s: store.cursor(s) for s in sorted(self.site_ids)}
        self.heads: dict[str, int] = {}
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._checked: queue.Queue[tuple[str, Checked] | None] = queue.Queue(maxsize=2)
        self.last_problem = ""
        self._sub = session.declare_subscriber("wim/fleet/*/head", self._on_head)
        self._writer = threading.Thread(target=self._write, daemon=True, name="writer")
        self._writer.start()
        self._worker = threading.Thread(target=self._run, daemon=True, name="collector")
        self._worker.start()

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self._worker.join(30)
        self._checked.put(None)
        self._writer.join(30)
        self._sub.undeclare()

    def _reject(self, reason: str, detail: str) -> None:
        with self._lock:
            self.counters[f"rejected.{reason}"] += 1
            self.last_problem = f"{reason}: {detail}"

    def _on_head(self, sample: Any) -> None:
        site = site_of_key(str(sample.key_expr))
        if site not in self.site_ids:
            self._reject("unknown_site", str(sample.key_expr))
            return
        try:
            head = int(sample.payload.to_string())
        except ValueError:
            self._reject("head", f"{site}: {sample.payload.to_string()[:40]!r}")
            return
        with self._lock:
            self.heads[site] = max(head, self.heads.get(site, 0))
        self._wake.set()

    def behind(self) -> dict[str, int]:
        """Sites whose announced head is beyond what the central holds: entries missing."""
        with self._lock:
            return {s: h - self.cursors[s] for s, h in self.heads.items()
                    if h > self.cursors[s]}

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(0.5)
            self._wake.clear()
            sites = sorted(self.behind())
            while sites and not self._stop.is_set():
                handed = {s: self._pull_guarded(s) for s in sites}
                self._checked.join()  # all written (or failed) before asking again
                # Once more for each site that sent something: that query acknowledges
                # what was written, and takes what came meanwhile.
                sites = [s for s in sites if handed[s]]

    def _pull_guarded(self, site: str) -> int:
        try:
            return self.pull(site)
        except Exception as exc:  # a link hiccup: retried at the next head
            self._reject("pull", f"{site}: {exc!r}")
            return 0

    def pull(self, site: str) -> int:
        """Ask ``site`` for the entries after the central's cursor until it has no more,
        handing each checked batch to the writer; the number of entries handed."""
        after = self.cursors[site]
        replies = self._query(site, after)
        handed = 0
        while replies is not None and not self._stop.is_set():
            checked = self._receive(site, after, replies)
            if not checked:
                break
            after = checked[-1][0].seq
            more = len(checked) >= self.batch or after < self.heads.get(site, 0)
            replies = self._query(site, after) if more else None  # the site works on it now
            self._checked.put((site, checked))
            handed += len(checked)
        return handed

    def _write(self) -> None:
        while (item := self._checked.get()) is not None:
            site, checked = item
            try:
                entries = [e for e, _ in checked]
                # A batch that does not follow on from the cursor comes after one that
                # failed: dropped, and asked for again from the cursor.
                if entries[0].seq != self.cursors[site] + 1:
                    self.counters["out_of_order"] += 1
                    continue
                done = self.store.ingest(site, entries, [rows for _, rows in checked])
                with self._lock:
                    self.cursors[site] = entries[-1].seq
                    self.counters["entries"] += len(entries)
                    for seq, reason in done.quarantined:
                        self.counters["quarantined"] += 1
                        self.last_problem = f"quarantined: {site} seq {seq}: {reason[:300]}"
            except Exception as exc:  # a database hiccup: asked again at the next head
                self._reject("ingest", f"{site}: {exc!r}")
            finally:
                self._checked.task_done()
        self._checked.task_done()

    def _query(self, site: str, after: int) -> Any:
        """Send the query for the entries of ``site`` after ``after``: its replies, to
        iterate (``_receive``). It acknowledges what is committed, not ``after``."""
        ack = min(after, self.cursors[site])
        return self.session.get(f"{journal_key(site)}?after={after};ack={ack};"
                                f"limit={self.batch}", timeout=self.query_timeout_s)

    def _receive(self, site: str, after: int, replies: Any) -> Checked | None:
        """The checked entries of the first reply from ``site`` itself, or None when no
        site answered."""
        for reply in replies:
            if reply.ok is None:
                self._reject("reply", f"{site}: {reply.err.payload.to_string()[:200]}")
                continue
            if str(reply.ok.key_expr) != journal_key(site):
                self._reject("forged", f"reply on {reply.ok.key_expr} to a query of {site}")
                continue
            return self._check(site, after, reply.ok.payload.to_bytes())
        self.counters["no_reply"] += 1
        return None

    def fetch_after(self, site: str, cursor: int) -> Checked | None:
        """One query for the entries of ``site`` after ``cursor``: the checked ones with
        their rows, or None when no site answered."""
        return self._receive(site, cursor, self._query(site, cursor))

    def _check(self, site: str, cursor: int, text: bytes) -> Checked:
        """The entries of a reply that are ``site``'s and follow on from ``cursor``, each
        with its projection (``rows.projection``: one that cannot be projected, e.g.
        a report not naming the entry's site and passage id, is quarantined by the
        writer, and the entries after it go on); the rest of a reply after the first
        entry that is not the site's or out of sequence is dropped (asked again later)."""
        try:
            docs = loads(text)["entries"]
        except (ValueError, KeyError, TypeError) as exc:
            self._reject("reply", f"{site}: {exc!r}")
            return []
        good: Checked = []
        for d in docs:
            try:
                e = Entry(d["site_id"], d["kind"], d["key"], int(d["stamp_ns"]), d["body"],
                          int(d["seq"]))
                if e.site_id != site:
                    raise RecordError("site_id", f"entry of {e.site_id!r} from site {site!r}")
                if e.seq != cursor + len(good) + 1:
                    raise RecordError("seq", f"{e.seq} does not follow {cursor + len(good)}")
                if e.kind not in ENTRY_KINDS:
                    raise RecordError("kind", f"unknown entry kind {e.kind!r}")
                if not isinstance(e.body, str) or not isinstance(e.key, str):
                    raise RecordError("body", "key and body must be strings")
            except (KeyError, TypeError, ValueError, RecordError) as exc:
                self._reject("entry", f"{site}: {exc}")
                break
            good.append((e, projection(e)))
        return good


def run_central(files: CertFiles, listen: str, dsn: str, site_ids: list[str],
                stop: threading.Event, batch: int = 1000,
                on_status: Any = None, period_s: float = 0.5) -> None:
    """The central: a zenoh router on ``listen`` (TLS only, mTLS, access control for
    ``site_ids``) and a collector writing into the PostgreSQL at ``dsn`` (a role that
    owns the schema; each site's role is created if missing), until ``stop`` is set.
    ``on_status(counters)`` is called every ``period_s``."""
    import gc
    import secrets

    import zenoh

    from wim_fleet.central import CentralStore
    from wim_fleet.links import router_config

    # A report projects to ~100 dicts, none in a cycle: with the default thresholds the
    # cyclic collector ran every few reports over every batch in flight (a fifth of
    # the collector's time, measured); what is loaded by now is never collected.
    gc.freeze()
    gc.set_threshold(50_000, 20, 100)
    store = CentralStore(dsn)
    for s in site_ids:
        if s not in store.sites():
            store.add_site(s, secrets.token_urlsafe(24))  # the site never logs in itself
    router = zenoh.open(router_config(files, listen, site_ids))
    collector = Collector(store, router, site_ids, batch=batch)
    try:
        while not stop.wait(period_s):
            if on_status is not None:
                on_status(dict(collector.counters))
    finally:
        collector.close()
        store.close()
        router.close()


def wait_caught_up(collector: Collector, timeout_s: float) -> bool:
    """Wait until no site announces more than the central holds (True) or the timeout."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not collector.behind():
            return True
        time.sleep(0.05)
    return False
