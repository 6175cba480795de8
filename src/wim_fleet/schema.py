"""The two dialects of the stores: versioned SQL migrations and the statements
both share (SQLite for a site, PostgreSQL for the central).

Statements are written once with ``:name`` parameters; ``for_dialect`` turns
them into psycopg's ``%(name)s`` for PostgreSQL. Migrations are plain SQL files
in ``wim_fleet/sql``, applied in order, each in one transaction, and recorded
in ``schema_migrations``.
"""

from __future__ import annotations

import re
import time
from importlib import resources
from typing import Any, Literal

Dialect = Literal["sqlite", "postgres"]

MIGRATIONS: dict[str, tuple[str, ...]] = {
    "sqlite": ("sqlite/0001_base.sql", "projections.sql", "axles_no_vehicle_index.sql",
               "wheels.sql"),
    "postgres": ("postgres/0001_base.sql", "projections.sql", "postgres/0003_roles.sql",
                 "axles_no_vehicle_index.sql", "postgres/0005_journal_lz4.sql", "wheels.sql",
                 "postgres/0007_wheels_roles.sql", "postgres/0008_quarantine.sql",
                 "postgres/0009_journal_no_stamp_index.sql"),
}
TABLES = ("journal", "passages", "axles", "vehicles", "vehicle_types", "alarms", "health",
          "wheels")
_PARAM = re.compile(r"(?<![:\w]):([a-z_][a-z0-9_]*)")


def for_dialect(statement: str, dialect: Dialect) -> str:
    """``statement`` with ``:name`` parameters in ``dialect``'s style."""
    if dialect == "sqlite":
        return statement
    return _PARAM.sub(r"%(\1)s", statement.replace("%", "%%"))


def insert_statement(table: str, columns: tuple[str, ...], dialect: Dialect) -> str:
    """An idempotent insert: a row whose key is already there is left as it is."""
    cols = ", ".join(f'"{c}"' for c in columns)
    values = ", ".join(f":{c}" for c in columns)
    return for_dialect(
        f"INSERT INTO {table} ({cols}) VALUES ({values}) ON CONFLICT DO NOTHING", dialect)


def migration_sql(dialect: Dialect) -> list[tuple[int, str, str]]:
    """(version, file, SQL text) of every migration of ``dialect``."""
    root = resources.files("wim_fleet") / "sql"
    return [(i + 1, name, (root / name).read_text())
            for i, name in enumerate(MIGRATIONS[dialect])]


def pending(applied: set[int], dialect: Dialect) -> list[tuple[int, str, str]]:
    return [m for m in migration_sql(dialect) if m[0] not in applied]


def record_statement(dialect: Dialect) -> str:
    return for_dialect("INSERT INTO schema_migrations (version, name, applied_ns) "
                       "VALUES (:version, :name, :applied_ns)", dialect)


CREATE_MIGRATIONS = ("CREATE TABLE IF NOT EXISTS schema_migrations (version INTEGER PRIMARY "
                     "KEY, name TEXT NOT NULL, applied_ns BIGINT NOT NULL)")


def record_params(version: int, name: str) -> dict[str, Any]:
    return {"version": version, "name": name, "applied_ns": time.time_ns()}
