"""The central store: PostgreSQL, the same journal and projections as a site's
SQLite store, with a role per site that may only INSERT rows of its own site
(row-level security) and a read-only ``wim_dashboard`` role.

The ingest writes each site's entries as that site's role (``SET LOCAL ROLE``
inside the transaction), so the database itself refuses a row filed under
another site, whatever the code above it does.

One bad entry never blocks a site's stream: an entry whose projection is refused,
or whose rows the database refuses (a value beyond a column), is kept aside in
``quarantine`` with the reason, and the entries after it are written.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from operator import itemgetter
from typing import Any

import psycopg
from psycopg import sql

from wim_fleet.rows import Entry, Projection, Quarantined, projection
from wim_fleet.schema import (
    CREATE_MIGRATIONS,
    TABLES,
    pending,
    record_params,
    record_statement,
)

_JOURNAL_COLUMNS = ("site_id", "seq", "kind", "key", "stamp_ns", "body")
DASHBOARD_ROLE = "wim_dashboard"
MAX_REASON_CHARS = 2000


@dataclass(frozen=True)
class Ingested:
    """What one ``ingest`` did: ``new`` entries written to the journal (those already
    there are skipped), ``quarantined`` the (sequence, reason) of those kept aside."""

    new: int
    quarantined: tuple[tuple[int, str], ...] = ()


# What the database (or the encoding of a row for it) refuses about the data itself: a
# number beyond its column, a text it cannot hold, a constraint. Anything else (the
# connection lost, a privilege) is no entry's fault: the batch is asked for again.
UNSTORABLE = (psycopg.DataError, psycopg.IntegrityError, UnicodeEncodeError, OverflowError)


def _text(value: str, limit: int) -> str:
    """``value`` as a text column takes it: lone surrogates and NUL characters escaped."""
    return value.encode("utf-8", "backslashreplace").decode()[:limit].replace("\x00", "\\x00")


def site_role(site_id: str) -> str:
    """The PostgreSQL role of a site."""
    return f"wim_site_{site_id}"


# The journal's few rows carry whole reports: as JSON strings the server would unescape
# every quote of them, so one binary array a column (text arrays would be quoted in
# Python): 0.18 -> 0.14 ms client and 1.05 -> 0.88 ms server CPU per passage, measured.
_INSERT_JOURNAL = ("INSERT INTO journal (site_id, seq, kind, key, stamp_ns, body) SELECT * "
                   "FROM unnest(%b::text[], %b::bigint[], %b::text[], %b::text[], %b::bigint[],"
                   " %b::text[]) ON CONFLICT DO NOTHING")


_INSERT_QUARANTINE = ("INSERT INTO quarantine (site_id, seq, kind, key, body, reason) "
                      "VALUES (%s, %s, %s, %s, %s, %s) ON CONFLICT DO NOTHING")


def _stage_name(table: str) -> str:
    return f"wim_stage_{table}"


def _create_stages(conn: psycopg.Connection) -> dict[str, dict[str, str]]:
    """A temporary staging table per projection in this session (emptied at each
    commit), its integers widened to bigint: psycopg's binary COPY of an int4 wraps a
    value beyond 32 bits silently (2^40 + 7 is stored as 7), so the integers go as
    int8 and the INSERT ... SELECT's cast refuses what its column cannot hold
    (a DataError: quarantined). COPY cannot write the projections themselves: it
    skips no duplicate and does not pass row-level security. The column types by
    table, for COPY."""
    types: dict[str, dict[str, str]] = {}
    for table in TABLES[1:]:
        columns = conn.execute(
            "SELECT attname, format_type(atttypid, atttypmod) FROM pg_attribute WHERE "
            "attrelid = %s::regclass AND attnum > 0 AND NOT attisdropped ORDER BY attnum",
            (table,)).fetchall()
        types[table] = {c: "bigint" if t in ("integer", "smallint") else t for c, t in columns}
        stage = sql.Identifier(_stage_name(table))
        conn.execute(sql.SQL("CREATE TEMP TABLE {} ({}) ON COMMIT DELETE ROWS").format(
            stage, sql.SQL(", ").join(sql.SQL("{} {}").format(sql.Identifier(c), sql.SQL(t))
                                      for c, t in types[table].items())))
        conn.execute(sql.SQL("GRANT SELECT ON {} TO wim_site_writer").format(stage))
    return types


def migrate_postgres(conn: psycopg.Connection) -> list[int]:
    """Apply the pending migrations, each in its own transaction; the versions applied."""
    with conn.transaction():
        conn.execute(CREATE_MIGRATIONS)
    applied = {r[0] for r in conn.execute("SELECT version FROM schema_migrations")}
    done = []
    for version, name, text in pending(applied, "postgres"):
        with conn.transaction():
            conn.execute(text)  # a whole file: no parameters, so several statements pass
            conn.execute(record_statement("postgres"), record_params(version, name))
        done.append(version)
    return done


class CentralStore:
    """The central database at ``dsn`` (a role that owns the schema). One thread at a
    time: inside ``ingest`` the connection holds a site's role."""

    def __init__(self, dsn: str) -> None:
        self.conn = psycopg.connect(dsn, autocommit=True)
        migrate_postgres(self.conn)
        self._stage_types = _create_stages(self.conn)

    def close(self) -> None:
        self.conn.close()

    def add_site(self, site_id: str, password: str) -> None:
        """Create (or re-key) the login role of ``site_id``: INSERT only, own rows only."""
        role = sql.Identifier(site_role(site_id))
        with self.conn.transaction():
            exists = self.conn.execute("SELECT 1 FROM pg_roles WHERE rolname = %s",
                                       (site_role(site_id),)).fetchone()
            verb = sql.SQL("ALTER") if exists else sql.SQL("CREATE")
            self.conn.execute(sql.SQL("{} ROLE {} LOGIN PASSWORD {}").format(
                verb, role, sql.Literal(password)))
            self.conn.execute(sql.SQL("GRANT wim_site_writer TO {}").format(role))
            self.conn.execute(sql.SQL("GRANT {} TO CURRENT_USER").format(role))
            self.conn.execute("INSERT INTO site_roles (role_name, site_id) VALUES (%s, %s) "
                              "ON CONFLICT DO NOTHING", (site_role(site_id), site_id))

    def set_dashboard_password(self, password: str) -> None:
        self.conn.execute(sql.SQL("ALTER ROLE {} LOGIN PASSWORD {}").format(
            sql.Identifier(DASHBOARD_ROLE), sql.Literal(password)))

    def ingest(self, site_id: str, entries: Sequence[Entry],
               projections: Sequence[Projection] | None = None) -> Ingested:
        """Write ``entries`` of ``site_id`` (sequence numbers set by the site) in one
        transaction as the site's role; entries already there are skipped, entries
        refused (``Quarantined`` projections, or rows the database refuses: then each
        entry is tried alone) are kept aside in ``quarantine``.
        ``projections``: the entries' rows when the caller has them (``projection``)."""
        if not entries:
            return Ingested(0)
        if projections is None:
            projections = [projection(e) for e in entries]
        try:
            return self._write(site_id, entries, projections)
        except UNSTORABLE:
            pass  # which entry: each alone
        new, aside = 0, []
        for e, p in zip(entries, projections, strict=True):
            try:
                done = self._write(site_id, [e], [p])
            except UNSTORABLE as exc:
                done = self._write(site_id, [e], [Quarantined(f"{type(exc).__name__}: {exc}")])
            new += done.new
            aside += done.quarantined
        return Ingested(new, tuple(aside))

    def _write(self, site_id: str, entries: Sequence[Entry],
               projections: Sequence[Projection]) -> Ingested:
        """One transaction: the projections' rows COPied (binary) into the session's
        staging tables, then moved into their tables by one INSERT ... SELECT ... ON
        CONFLICT DO NOTHING each, as the site's role (row-level security applies)."""
        by_key = {e.key: (e, p) for e, p in zip(entries, projections, strict=True)}
        kept = [(e, p) for e, p in by_key.values() if not isinstance(p, Quarantined)]
        aside = [(e, p) for e, p in by_key.values() if isinstance(p, Quarantined)]
        rows: dict[str, list[dict[str, Any]]] = defaultdict(list)
        for _, p in kept:
            for table, row in p:
                rows[table].append(row)
        # Projections of an entry already held are offered again and absorbed by ON
        # CONFLICT: a redelivery is rare, a lookup first was a round trip every batch.
        new = 0
        with self.conn.transaction(), self.conn.cursor() as cur:
            moves = [self._copy(cur, table, batch) for table, batch in rows.items()]
            cur.execute(sql.SQL("SET LOCAL ROLE {}").format(sql.Identifier(site_role(site_id))))
            # Filed under their own site_id: the database refuses a foreign one.
            if kept:
                cur.execute(_INSERT_JOURNAL, [[getattr(e, c) for e, _ in kept]
                                              for c in _JOURNAL_COLUMNS])
                new = cur.rowcount
            if moves:
                cur.execute(sql.SQL("; ").join(moves))  # one round trip, no parameters
            for e, p in aside:
                cur.execute(_INSERT_QUARANTINE, (
                    e.site_id, e.seq, _text(e.kind, 40), _text(e.key, 400),
                    e.body.encode("utf-8", "surrogatepass"), _text(p.reason, MAX_REASON_CHARS)))
        return Ingested(new, tuple((e.seq, p.reason) for e, p in aside))

    def _copy(self, cur: psycopg.Cursor, table: str, batch: list[dict[str, Any]]
              ) -> sql.Composed:
        """COPY ``batch`` into ``table``'s staging table; the statement that moves it on.
        Binary COPY, each row a tuple handed to psycopg's C code: the server's CPU per
        row is half of reading the same rows from one JSON text with
        json_populate_recordset (which hashes every row's keys), the client's the same."""
        columns = tuple(batch[0])
        names = sql.SQL(", ").join(map(sql.Identifier, columns))
        stage = sql.Identifier(_stage_name(table))
        values = itemgetter(*columns)
        with cur.copy(sql.SQL("COPY {} ({}) FROM STDIN (FORMAT BINARY)").format(stage, names)
                      ) as copy:
            copy.set_types([self._stage_types[table][c] for c in columns])
            for row in batch:
                copy.write_row(values(row))
        return sql.SQL("INSERT INTO {t} ({c}) SELECT {c} FROM {s} ON CONFLICT DO NOTHING"
                       ).format(t=sql.Identifier(table), c=names, s=stage)

    def cursor(self, site_id: str) -> int:
        """The last sequence of ``site_id`` held here, in the journal or aside (0 if none):
        the site resends the rest."""
        row = self.conn.execute(
            "SELECT greatest((SELECT max(seq) FROM journal WHERE site_id = %(s)s), "
            "(SELECT max(seq) FROM quarantine WHERE site_id = %(s)s))", {"s": site_id}
        ).fetchone()
        return int(row[0] or 0)

    def sites(self) -> list[str]:
        return [r[0] for r in self.conn.execute("SELECT site_id FROM site_roles ORDER BY 1")]
