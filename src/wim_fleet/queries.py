"""The questions a network of sites is asked, one SQL text each for the site
store (SQLite) and the central (PostgreSQL): the statements are written once
with ``:name`` parameters (``schema.for_dialect``), and use only what both
dialects share (integer division for time buckets, ``COALESCE``, ``LIMIT``).

Every function takes a ``Db`` and returns a ``Table``: column names and rows,
which the CLI prints or writes as CSV and the dashboard draws.
"""

from __future__ import annotations

import datetime as dt
import sqlite3
from dataclasses import dataclass
from typing import Any

from wim_estimator.alarms import AlarmLimits
from wim_fleet.rows import G_MPS2
from wim_fleet.schema import Dialect, for_dialect

NS_PER_DAY = 86_400 * 10**9


def iso_utc(stamp_ns: int | None) -> str:
    """An ns stamp as ISO 8601 UTC to the second (``""`` for None)."""
    if stamp_ns is None:
        return ""
    return dt.datetime.fromtimestamp(stamp_ns / 1e9, dt.timezone.utc).isoformat(
        timespec="seconds").replace("+00:00", "Z")


@dataclass(frozen=True)
class Table:
    """A query's answer: ``columns`` (names) and ``rows`` (tuples in that order)."""

    columns: tuple[str, ...]
    rows: tuple[tuple[Any, ...], ...]

    def dicts(self) -> list[dict[str, Any]]:
        return [dict(zip(self.columns, r, strict=True)) for r in self.rows]


class Db:
    """A connection and its dialect: an ``sqlite3.Connection`` or a ``psycopg.Connection``."""

    def __init__(self, conn: Any) -> None:
        self.conn = conn
        self.dialect: Dialect = "sqlite" if isinstance(conn, sqlite3.Connection) else "postgres"

    def fetch(self, statement: str, params: dict[str, Any] | None = None) -> Table:
        cur = self.conn.execute(for_dialect(statement, self.dialect), params or {})
        columns = tuple(d[0] for d in cur.description)
        rows = tuple(tuple(r) for r in cur.fetchall())
        if self.dialect == "postgres" and not self.conn.autocommit:
            self.conn.rollback()  # a reader holds no transaction open
        return Table(columns, rows)


_VEHICLE_TYPE = "COALESCE(v.vehicle_type, t.vehicle_type, '')"


def vehicle_history(db: Db, vehicle_id: str, since_ns: int = 0,
                    until_ns: int = 2**63 - 1, limit: int = 1000) -> Table:
    """Every passage of one vehicle (newest first) across the sites: gross mass and its
    standard error (t), heaviest axle (t), lateral and longitudinal imbalance (0..1)."""
    return db.fetch(f"""
        SELECT v.stamp_ns, v.site_id, v.passage_id, {_VEHICLE_TYPE} AS vehicle_type,
               v.mass_kg / 1000.0 AS mass_t, v.std_kg / 1000.0 AS std_t,
               v.max_axle_n / {G_MPS2 * 1000.0} AS max_axle_t,
               v.lateral_imbalance, v.longitudinal_imbalance, p.speed_mps, p.status
        FROM vehicles v
        JOIN passages p ON p.passage_id = v.passage_id
        LEFT JOIN vehicle_types t ON t.vehicle_id = v.vehicle_id
        WHERE v.vehicle_id = :vehicle_id AND v.stamp_ns >= :since AND v.stamp_ns < :until
        ORDER BY v.stamp_ns DESC LIMIT :limit""",
        {"vehicle_id": vehicle_id, "since": since_ns, "until": until_ns, "limit": limit})


NOT_MEASURED = "not measured"


def wheel_trend(db: Db, vehicle_id: str, vehicle_axle: int = -1, rail: str = "",
                since_ns: int = 0, until_ns: int = 2**63 - 1, limit: int = 10000) -> Table:
    """A vehicle's wheels passage by passage across the sites (oldest first): per wheel
    (the axle's place in the vehicle, the rail) its class, peak force and static load
    (kN), dynamic ratio, strikes and flat length (mm). A passage with no result for the
    wheels asked (a report of version 2, a site without impact channels, a rail not
    instrumented) is one row with ``wheel_class`` "not measured" and the passage's
    ``impact_status``. ``vehicle_axle`` -1 and ``rail`` "" take every wheel."""
    return db.fetch(f"""
        SELECT v.stamp_ns, v.site_id, v.passage_id, p.impact_status, w.vehicle_axle, w.rail,
               COALESCE(w.wheel_class, '{NOT_MEASURED}') AS wheel_class,
               w.peak_force_n / 1000.0 AS peak_kn, w.static_load_n / 1000.0 AS static_kn,
               w.dynamic_ratio, w.n_impacts, w.flat_length_m * 1000.0 AS flat_mm,
               w.flat_length_std_m * 1000.0 AS flat_std_mm, p.speed_mps
        FROM vehicles v
        JOIN passages p ON p.passage_id = v.passage_id
        LEFT JOIN wheels w ON w.passage_id = v.passage_id AND w.vehicle_index = v.vehicle_index
            AND (:axle < 0 OR w.vehicle_axle = :axle) AND (:rail = '' OR w.rail = :rail)
        WHERE v.vehicle_id = :vehicle_id AND v.stamp_ns >= :since AND v.stamp_ns < :until
        ORDER BY v.stamp_ns, w.vehicle_axle, w.rail LIMIT :limit""",
        {"vehicle_id": vehicle_id, "axle": vehicle_axle, "rail": rail, "since": since_ns,
         "until": until_ns, "limit": limit})


NS_PER_30_DAYS = 30 * NS_PER_DAY


def wheel_summary(trend: Table) -> Table:
    """One row per wheel of a ``wheel_trend``: passages measured, first and last seen,
    the dynamic ratio first, last and largest, its least-squares slope per 30 days
    (None with fewer than two passages), the largest peak (kN), the last class and flat
    length (mm); and one row of the passages not measured (``wheel_class`` "not
    measured", ``measured`` their count)."""
    rows = trend.dicts()
    wheels: dict[tuple[int, str], list[dict[str, Any]]] = {}
    for r in rows:
        if r["wheel_class"] != NOT_MEASURED:
            wheels.setdefault((r["vehicle_axle"], r["rail"]), []).append(r)
    out = []
    for (axle, rail), mine in sorted(wheels.items()):
        ratios = [(r["stamp_ns"], r["dynamic_ratio"]) for r in mine
                  if r["dynamic_ratio"] is not None]
        last = mine[-1]
        out.append((axle, rail, len(mine), mine[0]["stamp_ns"], last["stamp_ns"],
                    ratios[0][1] if ratios else None, ratios[-1][1] if ratios else None,
                    max((x for _, x in ratios), default=None), _slope(ratios, NS_PER_30_DAYS),
                    max((r["peak_kn"] for r in mine if r["peak_kn"] is not None), default=None),
                    last["wheel_class"], last["flat_mm"]))
    missing = [r for r in rows if r["wheel_class"] == NOT_MEASURED]
    if missing:
        out.append((None, None, len(missing), missing[0]["stamp_ns"], missing[-1]["stamp_ns"],
                    None, None, None, None, None, NOT_MEASURED, None))
    return Table(("vehicle_axle", "rail", "measured", "first_ns", "last_ns", "ratio_first",
                  "ratio_last", "ratio_max", "ratio_per_30_days", "peak_max_kn", "wheel_class",
                  "flat_mm"), tuple(out))


def _slope(points: list[tuple[int, float]], per_ns: int) -> float | None:
    """Least-squares slope of (t in ns, y) as y per ``per_ns``; None when undefined."""
    if len(points) < 2:
        return None
    t0 = points[0][0]
    ts = [(t - t0) / per_ns for t, _ in points]
    ys = [y for _, y in points]
    mt, my = sum(ts) / len(ts), sum(ys) / len(ys)
    var = sum((t - mt) ** 2 for t in ts)
    if var == 0:
        return None
    return sum((t - mt) * (y - my) for t, y in zip(ts, ys, strict=True)) / var


def _limit_params(limits: AlarmLimits, since_ns: int, until_ns: int) -> dict[str, Any]:
    return {"axle_n": limits.axle_load_n, "gross_kg": limits.wagon_gross_n / G_MPS2,
            "lateral": (limits.lateral_ratio - 1) / (limits.lateral_ratio + 1),
            "longitudinal": (limits.bogie_ratio - 1) / (limits.bogie_ratio + 1),
            "since": since_ns, "until": until_ns}


_COUNTS = """
    count(*) AS passages,
    sum(CASE WHEN v.max_axle_n > :axle_n OR v.mass_kg > :gross_kg THEN 1 ELSE 0 END)
        AS overloaded,
    sum(CASE WHEN v.lateral_imbalance > :lateral OR v.longitudinal_imbalance > :longitudinal
        THEN 1 ELSE 0 END) AS imbalanced,
    max(v.mass_kg) / 1000.0 AS max_mass_t,
    max(v.lateral_imbalance) AS max_lateral, max(v.longitudinal_imbalance) AS max_longitudinal"""


def rankings_by_type(db: Db, limits: AlarmLimits | None = None, since_ns: int = 0,
                     until_ns: int = 2**63 - 1) -> Table:
    """Per vehicle type: passages, how many overloaded (an axle above the axle limit or
    the gross above the wagon limit) or imbalanced (beyond the alarm limits' ratios,
    as shares |a−b|/(a+b)), worst values; most overloaded first."""
    return db.fetch(f"""
        SELECT {_VEHICLE_TYPE} AS vehicle_type, count(DISTINCT v.vehicle_id) AS vehicles,
               {_COUNTS}
        FROM vehicles v LEFT JOIN vehicle_types t ON t.vehicle_id = v.vehicle_id
        WHERE v.stamp_ns >= :since AND v.stamp_ns < :until
        GROUP BY {_VEHICLE_TYPE}
        ORDER BY overloaded DESC, imbalanced DESC, vehicle_type""",
        _limit_params(limits or AlarmLimits(), since_ns, until_ns))


def rankings_by_vehicle(db: Db, limits: AlarmLimits | None = None, vehicle_type: str = "",
                        since_ns: int = 0, until_ns: int = 2**63 - 1, limit: int = 50) -> Table:
    """The vehicles overloaded or imbalanced most often (of one type if given), with the
    number of sites that saw them."""
    params = {**_limit_params(limits or AlarmLimits(), since_ns, until_ns),
              "vtype": vehicle_type, "limit": limit}
    return db.fetch(f"""
        SELECT v.vehicle_id, {_VEHICLE_TYPE} AS vehicle_type,
               count(DISTINCT v.site_id) AS sites, {_COUNTS}
        FROM vehicles v LEFT JOIN vehicle_types t ON t.vehicle_id = v.vehicle_id
        WHERE v.stamp_ns >= :since AND v.stamp_ns < :until
          AND (:vtype = '' OR {_VEHICLE_TYPE} = :vtype)
        GROUP BY v.vehicle_id, {_VEHICLE_TYPE}
        HAVING sum(CASE WHEN v.max_axle_n > :axle_n OR v.mass_kg > :gross_kg
                   OR v.lateral_imbalance > :lateral
                   OR v.longitudinal_imbalance > :longitudinal THEN 1 ELSE 0 END) > 0
        ORDER BY overloaded DESC, imbalanced DESC, v.vehicle_id LIMIT :limit""", params)


def site_health(db: Db, site_id: str, name_like: str = "%", since_ns: int = 0,
                until_ns: int = 2**63 - 1, limit: int = 10000) -> Table:
    """The kept health statuses of one site over time (oldest first): channel health,
    node status, the learnt sleeper stiffnesses, as the nodes reported them."""
    return db.fetch("""
        SELECT stamp_ns, name, level, message, "values" FROM health
        WHERE site_id = :site AND name LIKE :name AND stamp_ns >= :since AND stamp_ns < :until
        ORDER BY stamp_ns, name LIMIT :limit""",
        {"site": site_id, "name": name_like, "since": since_ns, "until": until_ns,
         "limit": limit})


def tonnage(db: Db, period_ns: int = NS_PER_DAY, site_id: str = "", since_ns: int = 0,
            until_ns: int = 2**63 - 1) -> Table:
    """Weighed tonnage (t) and trains per site and period (periods of ``period_ns``
    from the epoch, ``period_start_ns`` their start)."""
    return db.fetch("""
        SELECT site_id, (start_ns / :period) * :period AS period_start_ns,
               count(*) AS trains, sum(train_mass_kg) / 1000.0 AS tonnes
        FROM passages
        WHERE (:site = '' OR site_id = :site) AND start_ns >= :since AND start_ns < :until
        GROUP BY site_id, period_start_ns
        ORDER BY site_id, period_start_ns""",
        {"period": period_ns, "site": site_id, "since": since_ns, "until": until_ns})


def latest_trains(db: Db, site_id: str = "", limit: int = 50) -> Table:
    """The newest passages (of one site if given)."""
    return db.fetch("""
        SELECT p.start_ns, p.site_id, p.passage_id, p.n_vehicles, p.n_axles, p.speed_mps,
               p.train_mass_kg / 1000.0 AS mass_t, p.status,
               (SELECT count(*) FROM alarms a WHERE a.passage_id = p.passage_id) AS alarms
        FROM passages p WHERE (:site = '' OR p.site_id = :site)
        ORDER BY p.start_ns DESC LIMIT :limit""", {"site": site_id, "limit": limit})


@dataclass(frozen=True)
class TrainPage:
    """One train: its passage row, axles, vehicles, alarms and wheels (impacts)."""

    passage: Table
    axles: Table
    vehicles: Table
    alarms: Table
    wheels: Table


def train(db: Db, passage_id: str) -> TrainPage:
    """Everything about one passage (empty tables when it is not stored)."""
    p = {"pid": passage_id}
    return TrainPage(
        db.fetch("SELECT * FROM passages WHERE passage_id = :pid", p),
        db.fetch(f"""SELECT axle_index, vehicle_index, vehicle_id,
                            load_n / {G_MPS2 * 1000.0} AS load_t,
                            std_n / {G_MPS2 * 1000.0} AS std_t,
                            left_n / {G_MPS2 * 1000.0} AS left_t,
                            right_n / {G_MPS2 * 1000.0} AS right_t, speed_mps, stamp_ns
                     FROM axles WHERE passage_id = :pid ORDER BY axle_index""", p),
        db.fetch(f"""SELECT v.vehicle_index, v.vehicle_id, {_VEHICLE_TYPE} AS vehicle_type,
                            v.mass_kg / 1000.0 AS mass_t, v.std_kg / 1000.0 AS std_t,
                            v.n_axles, v.lateral_imbalance, v.longitudinal_imbalance
                     FROM vehicles v LEFT JOIN vehicle_types t ON t.vehicle_id = v.vehicle_id
                     WHERE v.passage_id = :pid ORDER BY v.vehicle_index""", p),
        db.fetch("""SELECT kind, severity, subject, value, limit_value, unit, message
                    FROM alarms WHERE passage_id = :pid ORDER BY kind, subject""", p),
        db.fetch("""SELECT axle_index, rail, vehicle_id, vehicle_axle, wheel_class,
                           peak_force_n / 1000.0 AS peak_kn, static_load_n / 1000.0 AS static_kn,
                           dynamic_ratio, n_impacts, flat_length_m * 1000.0 AS flat_mm
                    FROM wheels WHERE passage_id = :pid ORDER BY axle_index, rail""", p),
    )


def sites(db: Db) -> Table:
    """Every site with its passage count, newest passage and worst health level now."""
    return db.fetch("""
        SELECT p.site_id, count(*) AS trains, max(p.start_ns) AS last_train_ns,
               sum(p.train_mass_kg) / 1000.0 AS tonnes
        FROM passages p GROUP BY p.site_id ORDER BY p.site_id""")
