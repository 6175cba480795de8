"""Records <-> JSON documents with a schema id, exact and validated (no ROS).

A document is one JSON object: ``"schema"`` first (e.g. ``wim/site_info/3``),
then every field of the record under its own name (units are in the names).
Nested records are objects, tuples are arrays, ``dict[str, float]`` fields
are objects, ``None`` is ``null``. Floats are written in the shortest form
that reads back to the same double; NaN and infinities, which JSON lacks, are
the strings ``"NaN"``, ``"Infinity"``, ``"-Infinity"``. Integers (ns stamps)
are exact 64-bit values.

Reading is strict: the schema id must be a documented version of the
record's kind, every key must be present and no other key may be, every value
must have its field's type; the first violation raises ``RecordError`` naming
the field path, e.g. ``passage_report.axles[3].load_n``.

Versions: a writer writes the newest version (``SCHEMAS``); a reader accepts
every documented version, each older one being upgraded step by step
(``UPGRADES``: old id -> the next id and the function that turns an old
document into that version's) before it is validated as the newest. Bumping
a kind is one line in ``SCHEMAS`` and one in ``UPGRADES``.

Limits, checked before the document is believed: at most
``MAX_DOCUMENT_CHARS`` characters and ``MAX_DEPTH`` levels of nesting (a
deeper document is refused without being parsed, so no reader recurses on
it); integers within 64 bits.

Example
-------
>>> from wim_msgs_py.records import ChannelInfo, SiteInfo
>>> site = SiteInfo("km_1", (ChannelInfo("lc_l_00", 0.0),), 1000.0)
>>> text = to_json(site)
>>> text[:60]
'{"schema":"wim/site_info/3","site_id":"km_1","channels":[{"n'
>>> from_json(SiteInfo, text) == site
True
>>> old = text.replace("site_info/3", "site_info/1").replace(',"track":null,"impacts":null', "")
>>> from_json(SiteInfo, old) == site   # an older version is upgraded
True
>>> from_json(SiteInfo, "[" * 100_000)
Traceback (most recent call last):
...
wim_msgs_py.errors.RecordError: site_info: nests 100000 levels deep, more than the limit of 16
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import re
import types
import typing
from collections.abc import Callable
from typing import Any

import numpy as np

from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import FilterSpec, PassageReport, SiteInfo, TrainTruth, VehicleRead

SCHEMAS: dict[type, str] = {  # the version every writer writes: the newest
    VehicleRead: "wim/vehicle_read/1",
    SiteInfo: "wim/site_info/3",
    PassageReport: "wim/passage_report/3",
    TrainTruth: "wim/train_truth/1",
    FilterSpec: "wim/filter_spec/1",
}
MAX_DOCUMENT_CHARS = 8_000_000  # a 1000-axle report is ~0.4 MB
MAX_DEPTH = 16  # the deepest document (a report's axles' flags) nests 3 levels
_NON_FINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}
_INT64 = (-(2**63), 2**63 - 1)


def _site_info_1_to_2(doc: dict) -> dict:
    """site_info/1 named its track by preset only (``track_preset``, always given)."""
    if "track" in doc:
        raise RecordError("site_info.track", "is not a key of wim/site_info/1")
    return {**doc, "track": None}


def _site_info_2_to_3(doc: dict) -> dict:
    """site_info/2 had no impact channels (``impacts``)."""
    if "impacts" in doc:
        raise RecordError("site_info.impacts", "is not a key of wim/site_info/2")
    return {**doc, "impacts": None}


def _passage_report_1_to_2(doc: dict) -> dict:
    """passage_report/1 only reported weighed trains (no ``status``, ``reason``)."""
    for key in ("status", "reason"):
        if key in doc:
            raise RecordError(f"passage_report.{key}", "is not a key of wim/passage_report/1")
    return {**doc, "status": "weighed", "reason": ""}


def _passage_report_2_to_3(doc: dict) -> dict:
    """passage_report/2 had no impact channels: its wheels were not measured."""
    for key in ("impact_status", "wheels"):
        if key in doc:
            raise RecordError(f"passage_report.{key}", "is not a key of wim/passage_report/2")
    return {**doc, "impact_status": "no_impact_channels", "wheels": []}


# Every documented older version: -> (the next version, old document -> that version's).
UPGRADES: dict[str, tuple[str, Callable[[dict], dict]]] = {
    "wim/site_info/1": ("wim/site_info/2", _site_info_1_to_2),
    "wim/site_info/2": ("wim/site_info/3", _site_info_2_to_3),
    "wim/passage_report/1": ("wim/passage_report/2", _passage_report_1_to_2),
    "wim/passage_report/2": ("wim/passage_report/3", _passage_report_2_to_3),
}


def accepted_schemas(cls: type) -> tuple[str, ...]:
    """Every schema id a reader of ``cls`` accepts, oldest first, the newest last."""
    newest = schema_of(cls)
    older = [old for old in UPGRADES if _upgrade_path(old)[-1] == newest]
    return (*sorted(older, key=lambda old: -len(_upgrade_path(old))), newest)


def _upgrade_path(schema: str) -> list[str]:
    path = [schema]
    while path[-1] in UPGRADES:
        path.append(UPGRADES[path[-1]][0])
    return path


def schema_of(cls: type) -> str:
    """The schema id of a record class that travels as a JSON document."""
    try:
        return SCHEMAS[cls]
    except KeyError:
        raise RecordError("schema", f"{cls.__name__} has no JSON schema") from None


def kind_of(cls: type) -> str:
    """The root of field paths in errors: ``passage_report`` for ``wim/passage_report/2``."""
    return schema_of(cls).split("/")[1]


def to_json(record: Any) -> str:
    """The JSON document of ``record`` (compact, schema first).

    The document is checked as a reader would check it, so a record holding a
    wrongly typed value (say a string in a float field) fails here, at the
    writer, with the field path.
    """
    cls = type(record)
    fields = _encode(record)
    _decode(cls, fields, kind_of(cls))
    return json.dumps({"schema": schema_of(cls), **fields}, separators=(",", ":"))


def from_json(cls: type, text: str) -> Any:
    """Parse and validate a document of one of ``cls``'s schema versions into a ``cls``
    record (older versions upgraded to the newest)."""
    root = kind_of(cls)
    if not isinstance(text, str):
        raise RecordError(root, f"must be JSON text, got {type(text).__name__}")
    if len(text) > MAX_DOCUMENT_CHARS:
        raise RecordError(root, f"document of {len(text)} characters exceeds the limit "
                                f"of {MAX_DOCUMENT_CHARS}")
    depth = nesting_depth(text)
    if depth > MAX_DEPTH:
        raise RecordError(root, f"nests {depth} levels deep, more than the limit of {MAX_DEPTH}")
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except (ValueError, RecordError) as e:
        raise RecordError(root, f"invalid JSON: {e}") from e
    if not isinstance(doc, dict):
        raise RecordError(root, f"must be a JSON object, got {type(doc).__name__}")
    schema = doc.pop("schema", None)
    accepted = accepted_schemas(cls)
    if schema not in accepted:
        raise RecordError(f"{root}.schema", f"expected one of {list(accepted)}, got {schema!r}")
    while schema != accepted[-1]:
        schema, upgrade = UPGRADES[schema]
        doc = upgrade(doc)
    return _decode(cls, doc, root)


_STRING_OR_BRACKET = re.compile(r'"(?:[^"\\]|\\.)*"|[\[\]{}]')


def nesting_depth(text: str) -> int:
    """The deepest nesting of arrays and objects in JSON ``text`` (brackets inside
    strings ignored), found without parsing, so without recursion."""
    depth = deepest = 0
    for m in _STRING_OR_BRACKET.finditer(text):
        c = m.group()
        if c in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif c in "]}":
            depth -= 1
    return deepest


REPORT_LIST_SCHEMA = "wim/passage_reports/1"


def reports_to_json(reports: typing.Iterable[PassageReport], *, indent: int | None = None
                    ) -> str:
    """A list of reports as one document: ``{"schema": "wim/passage_reports/1",
    "passages": [<wim/passage_report document>, ...]}`` (what ``wim-estimate --json``
    prints)."""
    docs = [json.loads(to_json(r)) for r in reports]
    return json.dumps({"schema": REPORT_LIST_SCHEMA, "passages": docs}, indent=indent)


def reports_from_json(text: str) -> tuple[PassageReport, ...]:
    """Inverse of `reports_to_json`, every report validated."""
    root = "passage_reports"
    if len(text) > MAX_DOCUMENT_CHARS * 100:
        raise RecordError(root, "document exceeds 100 reports of the size limit")
    if nesting_depth(text) > MAX_DEPTH:
        raise RecordError(root, f"nests deeper than the limit of {MAX_DEPTH}")
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except (ValueError, RecordError) as e:
        raise RecordError(root, f"invalid JSON: {e}") from e
    if not isinstance(doc, dict) or sorted(doc) != ["passages", "schema"]:
        raise RecordError(root, "must be an object with exactly the keys schema, passages")
    if doc["schema"] != REPORT_LIST_SCHEMA:
        raise RecordError(f"{root}.schema", f"expected {REPORT_LIST_SCHEMA!r}, got "
                                            f"{doc['schema']!r}")
    passages = _expect(doc["passages"], list, f"{root}.passages")
    out = []
    for i, p in enumerate(passages):
        try:
            out.append(from_json(PassageReport, json.dumps(p)))
        except RecordError as e:
            raise RecordError(f"{root}.passages[{i}]", f"{e.field}: {e.reason}") from e
    return tuple(out)


def _reject_constant(token: str) -> None:
    raise RecordError("json", f"bare {token} is not JSON; write it as the string {token!r}")


def _encode(value: Any) -> Any:
    if isinstance(value, np.generic):  # numpy scalars from the cores
        return _encode(value.item())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _encode(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple):
        return [_encode(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _encode(v) for k, v in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    return value


def _decode(tp: Any, value: Any, path: str) -> Any:
    """``value`` (parsed JSON) as an instance of the type annotation ``tp``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _decode(inner, value, path)
    if origin is tuple:  # the records only use tuple[T, ...]
        items = _expect(value, list, path)
        item_tp = typing.get_args(tp)[0]
        return tuple(_decode(item_tp, v, f"{path}[{i}]") for i, v in enumerate(items))
    if origin is dict:
        _, val_tp = typing.get_args(tp)
        obj = _expect(value, dict, path)
        return {k: _decode(val_tp, v, f"{path}.{k}") for k, v in obj.items()}
    if dataclasses.is_dataclass(tp):
        return _decode_record(tp, _expect(value, dict, path), path)
    if tp is float:
        return _decode_float(value, path)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise RecordError(path, f"must be an integer, got {value!r}")
        if not _INT64[0] <= value <= _INT64[1]:
            raise RecordError(path, f"must fit in 64 bits, got {value}")
        return value
    if tp is str:
        return _expect(value, str, path)
    raise RecordError(path, f"has a type the codec does not know: {tp!r}")


@functools.cache
def _field_types(cls: type) -> dict[str, Any]:
    """Field name -> resolved annotation, in field order (resolving is slow: once per class)."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _decode_record(cls: type, obj: dict, path: str) -> Any:
    hints = _field_types(cls)
    names = list(hints)
    missing = [n for n in names if n not in obj]
    extra = sorted(set(obj) - set(names))
    if missing:
        raise RecordError(path, f"missing keys {missing}")
    if extra:
        raise RecordError(path, f"unexpected keys {extra}")
    kwargs = {n: _decode(hints[n], obj[n], f"{path}.{n}") for n in names}
    try:
        return cls(**kwargs)
    except RecordError as e:
        raise RecordError(path, f"{e.field}: {e.reason}") from e


def _decode_float(value: Any, path: str) -> float:
    if isinstance(value, str) and value in _NON_FINITE:
        return _NON_FINITE[value]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise RecordError(
            path, f"must be a number (or 'NaN', 'Infinity', '-Infinity'), got {value!r}"
        )
    try:
        return float(value)
    except OverflowError:  # an integer literal of 309 digits or more
        raise RecordError(path, "an integer beyond the range of a double") from None


def _expect(value: Any, tp: type, path: str) -> Any:
    if not isinstance(value, tp):
        names = {list: "an array", dict: "an object", str: "a string"}
        raise RecordError(path, f"must be {names[tp]}, got {value!r}")
    return value
