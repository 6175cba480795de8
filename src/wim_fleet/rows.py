"""Journal entries and the table rows they project to (pure functions, no database).

A journal entry is one record exactly as a site received it (the passage
report's JSON text, an alarm, a health status, an RFID read) with the key that
makes its insertion idempotent. ``project(entry)`` gives the rows of the
query tables, the same for the site store and the central store.

Reports are checked with ``wim_msgs_py.jsoncodec.from_json``; the columns are
read from the JSON tree, tolerantly, so a document that does not pass (a newer
schema with more fields, or an older one) is kept all the same: its
``decoded`` column says ``tolerant`` (``strict`` when it passed). A document without a
usable ``passage_id``, ``site_id`` or start time is refused with the field, and so
is one whose projection a column of the central cannot hold (an integer beyond its
32 or 64 bits, a NUL character or a lone surrogate in a text): stored at a site, such a
report would be refused by the central's database and block that site's delivery.
"""

from __future__ import annotations

import dataclasses
import json
import math
import typing
from dataclasses import dataclass
from typing import Any, Literal

import orjson

from wim_msgs_py.errors import RecordError
from wim_msgs_py.jsoncodec import from_json
from wim_msgs_py.records import Alarm, HealthStatus, PassageReport, VehicleRead
from wim_msgs_py.vocabulary import ImpactStatus

G_MPS2 = 9.80665
MAX_DOCUMENT_CHARS = 8_000_000
MAX_ID_CHARS = 200
INT64_MAX = 2**63 - 1
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
INT64_MIN = -(2**63)
EntryKind = Literal["passage", "alarm", "health", "vehicle"]
ENTRY_KINDS: tuple[str, ...] = typing.get_args(EntryKind)
Row = dict[str, Any]


@dataclass(frozen=True)
class Entry:
    """One journal entry: ``body`` is the document as received (JSON text)."""

    site_id: str
    kind: EntryKind
    key: str
    stamp_ns: int
    body: str
    seq: int = 0  # assigned by the site store; 0 before it is stored


def _finite(value: Any) -> float | None:
    """A float column's value: None for NaN, infinities, integers beyond a double's range
    (1e400 written as an integer: an infinity) and anything not a number."""
    if type(value) is float:  # the common case first: a projection makes ~300 calls
        return value if value - value == 0.0 else None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    try:
        value = float(value)
    except OverflowError:
        return None
    return value if math.isfinite(value) else None


def _ident(value: Any, field: str) -> str:
    if not isinstance(value, str) or not value or len(value) > MAX_ID_CHARS:
        raise RecordError(field, f"must be a non-empty string of at most {MAX_ID_CHARS} "
                          f"characters, got {str(value)[:60]!r}")
    return value


def _stamp(value: Any, field: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= INT64_MAX:
        raise RecordError(field, f"must be an integer ns stamp in [0, 2^63), got {value!r}")
    return value


def loads(text: str | bytes) -> Any:
    """JSON text to Python: orjson (four times faster than ``json`` on a report), and
    ``json`` for what only it reads (bare ``NaN``, integers beyond 64 bits, lone
    surrogates), so what is accepted is what ``json.loads`` accepts."""
    return _loads(text)[0]


def _loads(text: str | bytes) -> tuple[Any, bool]:
    """``loads``, and whether orjson read it (no lone surrogate then)."""
    try:
        return orjson.loads(text), True
    except orjson.JSONDecodeError:
        return json.loads(text), False


def _parse(text: str, what: str) -> dict[str, Any]:
    if len(text) > MAX_DOCUMENT_CHARS:
        raise RecordError(what, f"document of {len(text)} characters exceeds "
                          f"{MAX_DOCUMENT_CHARS}")
    try:
        doc, by_orjson = _loads(text)
    except RecursionError:
        raise RecordError(what, "JSON nested too deep") from None
    except ValueError as e:
        raise RecordError(what, f"invalid JSON: {e}") from e
    if not isinstance(doc, dict):
        raise RecordError(what, f"must be a JSON object, got {type(doc).__name__}")
    if not by_orjson or "\\u0000" in text:  # a lone surrogate, or a NUL escaped
        _check_texts(doc, what)
    return doc


def _check_texts(doc: Any, what: str) -> None:
    """Refuse a document holding a string no database text column takes: a NUL
    character (PostgreSQL's text cannot hold one) or a lone surrogate (not UTF-8);
    the field is named. Walked without recursion: orjson reads 1024 levels."""
    stack: list[tuple[str, Any]] = [(what, doc)]
    while stack:
        path, node = stack.pop()
        if isinstance(node, dict):
            for key, value in node.items():
                _check_text(key, f"{path} (a key)")
                stack.append((f"{path}.{key}", value))
        elif isinstance(node, list):
            stack.extend((f"{path}[{i}]", v) for i, v in enumerate(node))
        elif isinstance(node, str):
            _check_text(node, path)


def _check_text(text: str, field: str) -> None:
    if "\x00" in text:
        raise RecordError(field, "holds a NUL character (\\u0000), which no text column "
                          "of the central stores")
    try:
        text.encode()
    except UnicodeEncodeError as e:
        raise RecordError(field, f"holds a lone surrogate ({e.reason}): not UTF-8") from None


def passage_entry(text: str) -> Entry:
    """The journal entry of a passage report's JSON text (``RecordError`` if unusable)."""
    doc = _parse(text, "passage_report")
    pid = _ident(doc.get("passage_id"), "passage_report.passage_id")
    site = _ident(doc.get("site_id"), "passage_report.site_id")
    start = _stamp(doc.get("start_ns"), "passage_report.start_ns")
    return Entry(site, "passage", pid, start, text)


def alarm_entry(alarm: Alarm, site_id: str, stamp_ns: int) -> Entry:
    body = json.dumps({**dataclasses.asdict(alarm), "stamp_ns": stamp_ns},
                      allow_nan=True)
    key = f"alarm:{alarm.passage_id}:{alarm.kind}:{alarm.subject}"
    return Entry(site_id, "alarm", key, stamp_ns, body)


def health_entry(status: HealthStatus, site_id: str, stamp_ns: int) -> Entry:
    body = json.dumps({**dataclasses.asdict(status), "stamp_ns": stamp_ns})
    return Entry(site_id, "health", f"health:{status.name}:{stamp_ns}", stamp_ns, body)


def vehicle_entry(read: VehicleRead, site_id: str) -> Entry:
    body = json.dumps({"vehicle_id": read.vehicle_id, "vehicle_type": read.vehicle_type,
                       "stamp_ns": read.stamp_ns})
    return Entry(site_id, "vehicle", f"vehicle:{read.vehicle_id}", read.stamp_ns, body)


def project(entry: Entry, check_schema: bool = True) -> list[tuple[str, Row]]:
    """The (table, row) pairs of one entry, in insertion order.

    ``check_schema``: decode a passage report with the strict codec too (``decoded``
    is then ``strict`` or ``tolerant``, else ``unchecked``). The rows come from the
    JSON tree either way; the central skips the check the site already made (it
    costs 5 ms a report, ten times the rest of the projection).
    """
    if entry.kind == "passage":
        return _passage_rows(entry, check_schema)
    doc = _parse(entry.body, entry.kind)
    base = {"site_id": entry.site_id, "seq": entry.seq}
    if entry.kind == "alarm":
        return [("alarms", {**base, **_alarm_row(doc, entry.stamp_ns)})]
    if entry.kind == "health":
        return [("health", {
            **base, "name": _ident(doc.get("name"), "health.name"), "stamp_ns": entry.stamp_ns,
            "level": str(doc.get("level", "")), "message": str(doc.get("message", "")),
            "hardware_id": str(doc.get("hardware_id", "")),
            "values": json.dumps(doc.get("values", [])),
        })]
    return [("vehicle_types", {
        **base, "vehicle_id": _ident(doc.get("vehicle_id"), "vehicle.vehicle_id"),
        "vehicle_type": str(doc.get("vehicle_type", "")), "stamp_ns": entry.stamp_ns,
    })]


@dataclass(frozen=True)
class Quarantined:
    """An entry the central files aside instead of projecting it, and why."""

    reason: str




Projection = list[tuple[str, Row]] | Quarantined


def projection(entry: Entry) -> Projection:
    """The rows of ``entry`` at the central (its site checked the schema), or why it
    cannot have any (``Quarantined``)."""
    try:
        return project(entry, check_schema=False)
    except Exception as exc:  # whatever the report holds, it is kept aside, not a stop
        return Quarantined(f"{type(exc).__name__}: {exc}")


def _alarm_row(doc: dict[str, Any], stamp_ns: int) -> Row:
    return {
        "passage_id": str(doc.get("passage_id", "")), "kind": str(doc.get("kind", "")),
        "subject": str(doc.get("subject", "")), "severity": str(doc.get("severity", "")),
        "value": _finite(doc.get("value")), "limit_value": _finite(doc.get("limit")),
        "unit": str(doc.get("unit", "")), "message": str(doc.get("message", "")),
        "stamp_ns": stamp_ns,
    }


def _passage_rows(entry: Entry, check_schema: bool) -> list[tuple[str, Row]]:
    doc = _parse(entry.body, "passage_report")
    decoded = "unchecked"
    if check_schema:
        try:
            from_json(PassageReport, entry.body)
            decoded = "strict"
        except RecordError:
            decoded = "tolerant"
    return _rows_of_tree(entry, doc, decoded)


def _items(doc: dict[str, Any], key: str) -> list[dict[str, Any]]:
    value = doc.get(key)
    return [v for v in value if isinstance(v, dict)] if isinstance(value, (list, tuple)) else []


_RANGES = {32: (INT32_MIN, INT32_MAX, "a 32-bit INTEGER column (-2^31..2^31-1)"),
           64: (INT64_MIN, INT64_MAX, "a 64-bit BIGINT column (-2^63..2^63-1)")}


def _int(value: Any, default: int = -1, where: tuple[Any, ...] = (), bits: int = 32) -> int:
    """An integer column's value, ``default`` when it is not an integer (a bool is not).
    Beyond the column's ``bits`` the report is refused, naming the field ``where`` (its
    parts, joined only then): SQLite would keep it and the central's column refuse it."""
    if type(value) is not int:  # JSON gives no other subclass of int than bool
        return default
    low, high, column = _RANGES[bits]
    if low <= value <= high:
        return value
    raise _out_of_range(value, where, column)


def _key(value: Any) -> int:
    """An axle index as a vehicle or a bogie lists it, only matched against the axles'
    own (no column: any integer), -1 when it is not an integer."""
    return value if type(value) is int else -1


def _out_of_range(value: int, where: tuple[Any, ...], column: str) -> RecordError:
    field = "passage_report" + "".join(f"[{p}]" if isinstance(p, int) else f".{p}"
                                       for p in where)
    shown = str(value) if abs(value) < 10**30 else f"an integer of {value.bit_length()} bits"
    return RecordError(field, f"{shown} does not fit {column}")


def _rows_of_tree(entry: Entry, doc: dict[str, Any], decoded: str) -> list[tuple[str, Row]]:
    """Rows from a report's JSON tree; the report must be the entry's (same site and
    passage id: what the central checks before it files a report under a site)."""
    if (doc.get("site_id"), doc.get("passage_id")) != (entry.site_id, entry.key):
        raise RecordError("passage_report.site_id", f"report {doc.get('passage_id')!r} of "
                          f"{doc.get('site_id')!r} in entry {entry.key!r} of {entry.site_id!r}")
    base = {"passage_id": entry.key, "site_id": entry.site_id, "seq": entry.seq}
    axles = _items(doc, "axles")
    vehicles = _items(doc, "vehicles")
    bogies = _items(doc, "bogies")
    train = doc.get("train") if isinstance(doc.get("train"), dict) else {}
    end_ns = _int(doc.get("end_ns"), entry.stamp_ns, ("end_ns",), 64)
    train_load = _finite(train.get("load_n"))
    rows: list[tuple[str, Row]] = [("passages", {
        **base, "start_ns": entry.stamp_ns, "end_ns": end_ns,
        "speed_mps": _finite(doc.get("speed_mps")),
        "train_mass_kg": None if train_load is None else train_load / G_MPS2,
        "n_axles": len(axles), "n_vehicles": len(vehicles),
        "status": str(doc.get("status", "weighed")), "reason": str(doc.get("reason", "")),
        "mode": str(doc.get("mode", "")), "decoded": decoded,
        "impact_status": str(doc.get("impact_status", ImpactStatus.NO_IMPACT_CHANNELS)),
    })]
    vehicle_of_axle: dict[int, str] = {}
    position_of_axle: dict[int, int] = {}  # the axle's vehicle, as a place in ``vehicles``
    for k, v in enumerate(vehicles):
        for a in v.get("axles") or ():
            vehicle_of_axle[_key(a)] = str(v.get("vehicle_id", ""))
            position_of_axle[_key(a)] = k
    bogie_loads = _bogie_loads(bogies, position_of_axle)
    by_index: dict[int, Row] = {}  # the axle rows by index (the last one of an index)
    for k, a in enumerate(axles):
        index = _int(a.get("index"), -1, ("axles", k, "index"))
        row = {
            **base, "axle_index": index,
            "vehicle_index": _int(a.get("vehicle_index"), -1, ("axles", k, "vehicle_index")),
            "vehicle_id": vehicle_of_axle.get(index, ""),
            "load_n": _finite(a.get("load_n")), "std_n": _finite(a.get("std_n")),
            "left_n": _finite(a.get("left_n")), "right_n": _finite(a.get("right_n")),
            "speed_mps": _finite(a.get("speed_mps")),
            "stamp_ns": _int(a.get("stamp_ns"), entry.stamp_ns, ("axles", k, "stamp_ns"), 64),
        }
        rows.append(("axles", row))
        by_index[index] = row
    for k, v in enumerate(vehicles):
        members = [by_index[i] for i in (_key(i) for i in v.get("axles") or ()) if i in by_index]
        mass = _finite(v.get("load_n"))
        std = _finite(v.get("std_n"))
        loads = [a["load_n"] for a in members if a["load_n"] is not None]
        rows.append(("vehicles", {
            **base, "vehicle_index": _int(v.get("index"), -1, ("vehicles", k, "index")),
            "vehicle_id": str(v.get("vehicle_id", "")),
            "vehicle_type": v.get("vehicle_type") if isinstance(v.get("vehicle_type"), str)
            else None,
            "mass_kg": None if mass is None else mass / G_MPS2,
            "std_kg": None if std is None else std / G_MPS2,
            "n_axles": len(members), "max_axle_n": max(loads, default=None),
            "lateral_imbalance": _lateral(members),
            "longitudinal_imbalance": _longitudinal(bogie_loads.get(k, [])),
            "stamp_ns": members[0]["stamp_ns"] if members else entry.stamp_ns,
        }))
    for al in _items(doc, "alarms"):
        rows.append(("alarms", {**base, **_alarm_row(al, end_ns), "passage_id": entry.key}))
    for k, w in enumerate(_items(doc, "wheels")):
        axle = _int(w.get("axle_index"), -1, ("wheels", k, "axle_index"))
        rows.append(("wheels", {
            **base, "axle_index": axle, "rail": str(w.get("rail", "")),
            "vehicle_index": _int(w.get("vehicle_index"), -1, ("wheels", k, "vehicle_index")),
            "vehicle_id": str(w.get("vehicle_id") or vehicle_of_axle.get(axle, "")),
            "vehicle_axle": _int(w.get("vehicle_axle"), -1, ("wheels", k, "vehicle_axle")),
            "wheel_class": str(w.get("wheel_class", "")),
            **{k: _finite(w.get(k)) for k in _WHEEL_FLOATS},
            "n_impacts": _int(w.get("n_impacts"), 0, ("wheels", k, "n_impacts")),
            "stamp_ns": by_index[axle]["stamp_ns"] if axle in by_index else entry.stamp_ns,
        }))
    return rows


_WHEEL_FLOATS = ("peak_force_n", "static_load_n", "dynamic_ratio", "flat_length_m",
                 "flat_length_std_m", "coverage")


def _lateral(axles: list[Row]) -> float | None:
    """Largest |left − right| / (left + right) over the axle rows with both wheel loads."""
    shares = []
    for a in axles:
        left, right = a["left_n"], a["right_n"]
        if left is not None and right is not None and left + right > 0:
            shares.append(abs(left - right) / (left + right))
    return max(shares, default=None)


def _bogie_loads(bogies: list[dict[str, Any]], position_of_axle: dict[int, int]
                 ) -> dict[int, list[float]]:
    """Bogie loads (N) in order, per vehicle (its place): a bogie belongs to the vehicle
    holding all its axles."""
    out: dict[int, list[float]] = {}
    for b in bogies:
        places = {position_of_axle.get(_key(i), -1) for i in b.get("axles") or ()}
        load = _finite(b.get("load_n"))
        if len(places) == 1 and -1 not in places and load is not None:
            out.setdefault(places.pop(), []).append(load)
    return out


def _longitudinal(loads: list[float]) -> float | None:
    """|front − rear| / (front + rear) of a vehicle's first and last bogie loads (N)."""
    if len(loads) < 2 or loads[0] + loads[-1] <= 0:
        return None
    return abs(loads[0] - loads[-1]) / (loads[0] + loads[-1])
