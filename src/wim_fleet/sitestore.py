"""The site store: an SQLite file in WAL mode with ``synchronous=FULL``, so a
passage whose ``add`` returned is on disk and survives ``kill -9`` or a power
cut.

Every record enters the journal (as received, with a sequence number that
only grows and is never reused) and its projections in one transaction; an
entry whose key is already there is ignored (idempotent). The central asks
for the entries after the last sequence it holds (``entries_after``), which
also tells the site what has been delivered: ``prune`` never deletes an entry
the central has not acknowledged.
"""

from __future__ import annotations

import contextlib
import sqlite3
import threading
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

from wim_fleet.rows import Entry, project
from wim_fleet.schema import (
    CREATE_MIGRATIONS,
    TABLES,
    insert_statement,
    pending,
    record_params,
    record_statement,
)

_JOURNAL_COLUMNS = ("site_id", "kind", "key", "stamp_ns", "body")


@dataclass(frozen=True)
class Retention:
    """Keep entries younger than ``max_age_s`` and the newest ``max_count``
    (None: no limit). Undelivered entries are kept whatever their age."""

    max_age_s: float | None = 365 * 86400.0
    max_count: int | None = None


def open_sqlite(path: Path | str) -> sqlite3.Connection:
    """A connection in autocommit mode (transactions are explicit), WAL, fsync on commit."""
    conn = sqlite3.connect(str(path), isolation_level=None, check_same_thread=False,
                           timeout=30.0)
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=FULL")
    conn.execute("PRAGMA busy_timeout=30000")
    conn.row_factory = sqlite3.Row
    return conn


def migrate_sqlite(conn: sqlite3.Connection) -> list[int]:
    """Apply the pending migrations; the versions applied."""
    conn.execute(CREATE_MIGRATIONS)
    applied = {r[0] for r in conn.execute("SELECT version FROM schema_migrations")}
    done = []
    for version, name, text in pending(applied, "sqlite"):
        with _transaction(conn):
            for statement in _statements(text):
                conn.execute(statement)
            conn.execute(record_statement("sqlite"), record_params(version, name))
        done.append(version)
    return done


def _statements(text: str) -> list[str]:
    """The statements of a migration file (no ';' inside the SQL of these files' statements
    but in comments, which are dropped)."""
    lines = [line.split("--", 1)[0] for line in text.splitlines()]
    return [s.strip() for s in "\n".join(lines).split(";") if s.strip()]


class SiteStore:
    """The store of site ``site_id`` in the SQLite file ``path`` (created if absent).

    Thread-safe: the node's callbacks and the link's queryable share one connection,
    and a lock keeps their explicit transactions from interleaving.
    """

    def __init__(self, path: Path | str, site_id: str) -> None:
        self.path = Path(path)
        self.site_id = site_id
        self.conn = open_sqlite(self.path)
        migrate_sqlite(self.conn)
        self.lock = threading.RLock()

    def close(self) -> None:
        with self.lock:
            self.conn.close()

    def add(self, entry: Entry) -> int | None:
        """Store one entry; its sequence number, or None if its key was already stored."""
        stored = self.add_many([entry])
        return stored[0] if stored else None

    def add_many(self, entries: list[Entry]) -> list[int]:
        """Store entries in one transaction (one fsync); the sequences of the new ones."""
        for e in entries:
            if e.site_id != self.site_id:
                raise ValueError(f"entry {e.key!r} is for site {e.site_id!r}, "
                                 f"this store is {self.site_id!r}")
        with self.lock, _transaction(self.conn):
            seqs = []
            for e in entries:
                # Looked up first: an ignored INSERT would still use up an AUTOINCREMENT
                # value, and the central takes a gap in the sequence for a lost entry.
                if self.conn.execute("SELECT 1 FROM journal WHERE key = ?",
                                     (e.key,)).fetchone():
                    continue
                cur = self.conn.execute(insert_statement("journal", _JOURNAL_COLUMNS, "sqlite"),
                                        {c: getattr(e, c) for c in _JOURNAL_COLUMNS})
                seq = int(cur.lastrowid)
                for table, row in project(replace(e, seq=seq)):
                    self.conn.execute(insert_statement(table, tuple(row), "sqlite"), row)
                seqs.append(seq)
            return seqs

    def head(self) -> int:
        """The newest sequence number (0 for an empty store)."""
        with self.lock:
            found = self.conn.execute(
                "SELECT seq FROM sqlite_sequence WHERE name = 'journal'").fetchone()
        return int(found[0]) if found else 0

    def entries_after(self, seq: int, limit: int = 500, acknowledged: int | None = None
                      ) -> list[Entry]:
        """Entries with a sequence above ``seq``, oldest first. The central holds
        everything up to ``acknowledged`` (``seq`` if None: a central asks ahead of
        what it has written), which this records as delivered."""
        with self.lock:
            self.mark_delivered(seq if acknowledged is None else min(seq, acknowledged))
            rows = self.conn.execute(
                "SELECT seq, site_id, kind, key, stamp_ns, body FROM journal WHERE seq > ? "
                "ORDER BY seq LIMIT ?", (seq, limit)).fetchall()
        return [Entry(r["site_id"], r["kind"], r["key"], r["stamp_ns"], r["body"], r["seq"])
                for r in rows]

    def mark_delivered(self, seq: int) -> None:
        with self.lock:
            seq = max(0, min(seq, self.head()))  # nobody acknowledges what does not exist
            self.conn.execute(
                "INSERT INTO delivery (site_id, delivered_seq) VALUES (?, ?) "
                "ON CONFLICT(site_id) DO UPDATE "
                "SET delivered_seq = max(delivered_seq, excluded.delivered_seq)",
                (self.site_id, seq))

    def delivered(self) -> int:
        with self.lock:
            row = self.conn.execute("SELECT delivered_seq FROM delivery WHERE site_id = ?",
                                    (self.site_id,)).fetchone()
        return int(row[0]) if row else 0

    def count(self, table: str = "journal") -> int:
        if table not in TABLES:
            raise ValueError(f"no table {table!r}")
        with self.lock:
            return int(self.conn.execute(f"SELECT count(*) FROM {table}").fetchone()[0])

    def prune(self, now_ns: int, retention: Retention) -> int:
        """Delete the delivered entries older than the retention keeps, and their rows;
        the number of journal entries deleted."""
        with self.lock:
            params: dict[str, int] = {"delivered": self.delivered()}
            reasons = []
            if retention.max_age_s is not None:
                reasons.append("stamp_ns < :oldest")
                params["oldest"] = now_ns - int(retention.max_age_s * 1e9)
            if retention.max_count is not None:
                reasons.append("seq <= :beyond")
                params["beyond"] = self.head() - retention.max_count
            if not reasons:
                return 0
            doomed = (f"SELECT seq FROM journal WHERE seq <= :delivered AND "
                      f"({' OR '.join(reasons)})")
            with _transaction(self.conn):
                for table in TABLES[1:]:
                    self.conn.execute(f"DELETE FROM {table} WHERE seq IN ({doomed})", params)
                return int(self.conn.execute(f"DELETE FROM journal WHERE seq IN ({doomed})",
                                             params).rowcount)


@contextlib.contextmanager
def _transaction(conn: sqlite3.Connection) -> Iterator[None]:
    """BEGIN IMMEDIATE ... COMMIT, rolled back on any exception."""
    conn.execute("BEGIN IMMEDIATE")
    try:
        yield
    except BaseException:
        conn.execute("ROLLBACK")
        raise
    conn.execute("COMMIT")
