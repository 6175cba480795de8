"""Records <-> JSON documents with a schema id, exact and validated (no ROS).

A document is one JSON object: ``"schema"`` first (e.g. ``wim/site_info/1``),
then every field of the record under its own name (units are in the names).
Nested records are objects, tuples are arrays, ``dict[str, float]`` fields
are objects, ``None`` is ``null``. Floats are written in the shortest form
that reads back to the same double; NaN and infinities, which JSON lacks, are
the strings ``"NaN"``, ``"Infinity"``, ``"-Infinity"``. Integers (ns stamps)
are exact 64-bit values.

Reading is strict: the schema id must match, every key must be present and
no other key may be, every value must have its field's type; the first
violation raises ``RecordError`` naming the field path, e.g.
``passage_report.axles[3].load_n``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import types
import typing
from typing import Any

import numpy as np

from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import FilterSpec, PassageReport, SiteInfo, TrainTruth, VehicleRead

SCHEMAS: dict[type, str] = {
    VehicleRead: "wim/vehicle_read/1",
    SiteInfo: "wim/site_info/1",
    PassageReport: "wim/passage_report/1",
    TrainTruth: "wim/train_truth/1",
    FilterSpec: "wim/filter_spec/1",
}
_NON_FINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


def schema_of(cls: type) -> str:
    """The schema id of a record class that travels as a JSON document."""
    try:
        return SCHEMAS[cls]
    except KeyError:
        raise RecordError("schema", f"{cls.__name__} has no JSON schema") from None


def kind_of(cls: type) -> str:
    """The root of field paths in errors: ``passage_report`` for ``wim/passage_report/1``."""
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
    """Parse and validate a document of ``cls``'s schema into a ``cls`` record."""
    root = kind_of(cls)
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except (ValueError, RecordError) as e:
        raise RecordError(root, f"invalid JSON: {e}") from e
    if not isinstance(doc, dict):
        raise RecordError(root, f"must be a JSON object, got {type(doc).__name__}")
    schema = doc.pop("schema", None)
    if schema != schema_of(cls):
        raise RecordError(f"{root}.schema", f"expected {schema_of(cls)!r}, got {schema!r}")
    return _decode(cls, doc, root)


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
    return float(value)


def _expect(value: Any, tp: type, path: str) -> Any:
    if not isinstance(value, tp):
        names = {list: "an array", dict: "an object", str: "a string"}
        raise RecordError(path, f"must be {names[tp]}, got {value!r}")
    return value
