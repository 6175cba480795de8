"""Passage reports as the tables an engineer opens: CSV files or one Excel workbook.

``report_tables(reports, vehicle_types)`` flattens `PassageReport` records into
one pandas table per level: ``trains``, ``vehicles``, ``bogies``, ``axles``,
``wheels`` (the wheel loads), ``impacts`` (a row per wheel the impact channels
measured: `WheelResult`, with ``flat_length_mm``), ``alarms``. Every row starts with
the passage's identity (``date`` and ``time_utc`` of its own stamp, ``passage``: its
number in the export, ``train_id`` = the passage id, ``site_id``);
then every scalar field of the record under its own name, so a field a later
report version adds becomes a column without a change here; then the same
loads in the engineer's units (``*_t`` tonnes with g = 9.80665 m/s^2, ``*_kn``
kN, ``speed_kmh``). Tuples of strings (flags) are joined with ``;``. The SI
columns (``load_n``, ``std_n``, ...) are the report's numbers unrounded: they
read back equal to the JSON report's.

``write_csv(tables, out_dir)`` writes ``<table>.csv`` each; ``write_xlsx(tables,
path)`` one sheet per table (openpyxl).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterable, Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import pandas as pd

from wim_msgs_py.records import G_MPS2, PassageReport

TABLES = ("trains", "vehicles", "bogies", "axles", "wheels", "impacts", "alarms")
# the columns every table starts with
IDENTITY = ("date", "time_utc", "passage", "train_id", "site_id")
_FORCE = re.compile(r"^(.*)_n$")  # load_n, std_n, left_n ... : the fields that are forces (N)


def stamp_columns(stamp_ns: int) -> dict[str, str]:
    """``date`` (YYYY-MM-DD) and ``time_utc`` (HH:MM:SS.ffffff) of an epoch stamp (ns)."""
    t = datetime.fromtimestamp(stamp_ns // 1_000_000_000, tz=timezone.utc).replace(
        microsecond=(stamp_ns % 1_000_000_000) // 1000)
    return {"date": t.strftime("%Y-%m-%d"), "time_utc": t.strftime("%H:%M:%S.%f")}


def scalar_fields(record: Any, skip: Iterable[str] = ()) -> dict[str, Any]:
    """Every scalar field of a dataclass record (strings, numbers, None), tuples of
    strings joined with ``;``; nested records and tuples of records are left out."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(record):
        if f.name in skip:
            continue
        value = getattr(record, f.name)
        if isinstance(value, tuple):
            if all(isinstance(v, str) for v in value):
                out[f.name] = ";".join(value)
            elif all(isinstance(v, int) for v in value):
                out[f.name] = " ".join(str(v) for v in value)
        elif value is None or isinstance(value, (str, int, float, bool)):
            out[f.name] = value
    return out


def engineer_units(row: Mapping[str, Any]) -> dict[str, Any]:
    """Tonnes and kN of every force column (``x_n`` -> ``x_t``, ``x_kn``), km/h of speeds."""
    out: dict[str, Any] = {}
    for name, value in row.items():
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            continue
        m = _FORCE.match(name)
        if m and name != "fit_rms_n":
            out[f"{m.group(1)}_t"] = value / (G_MPS2 * 1000.0)
            out[f"{m.group(1)}_kn"] = value / 1000.0
        elif name == "speed_mps":
            out["speed_kmh"] = value * 3.6
    return out


def _row(ident: Mapping[str, Any], record: Any, stamp_ns: int, skip: Iterable[str] = (),
         extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    fields = scalar_fields(record, skip)
    row = {**stamp_columns(stamp_ns), **ident, **(extra or {}), **fields}
    return {**row, **engineer_units(row)}


def _subject_vehicle(rep: PassageReport, subject: str) -> int | None:
    """The vehicle index an alarm's subject (``axle 3``, ``bogie 1``, ``vehicle X``,
    ``vehicle X axle 1 left wheel``) is on."""
    kind, _, name = subject.partition(" ")
    if kind == "vehicle":  # "vehicle <id>", or a wheel's "vehicle <id> axle <j> <rail> wheel"
        return next((v.index for v in rep.vehicles
                     if name == (v.vehicle_id or str(v.index))
                     or name.startswith(f"{v.vehicle_id or v.index} axle ")), None)
    if not name.isdigit():
        return None
    if kind == "axle":
        axle = next((a for a in rep.axles if a.index == int(name)), None)
        return axle.vehicle_index if axle else None
    if kind == "bogie":
        bogie = next((b for b in rep.bogies if b.index == int(name)), None)
        if bogie and bogie.axles:
            return _subject_vehicle(rep, f"axle {bogie.axles[0]}")
    return None


def report_tables(reports: Sequence[PassageReport],
                  vehicle_types: Mapping[str, str] | None = None) -> dict[str, pd.DataFrame]:
    """The seven tables of ``reports`` (module doc); ``vehicle_types`` maps an RFID vehicle
    id to its type (``VehicleRead.vehicle_type``), empty when unknown."""
    types = vehicle_types or {}
    rows: dict[str, list[dict[str, Any]]] = {name: [] for name in TABLES}
    for number, rep in enumerate(reports):
        ident = {"passage": number, "train_id": rep.passage_id, "site_id": rep.site_id}
        vehicle_id = {v.index: v.vehicle_id for v in rep.vehicles}

        def on_vehicle(index: int | None, _ids: Mapping[int, str] = vehicle_id
                       ) -> dict[str, Any]:
            vid = _ids.get(index, "") if index is not None else ""
            return {"vehicle_index": index, "vehicle_id": vid,
                    "vehicle_type": types.get(vid, "")}

        train = scalar_fields(rep.train, skip=("kind", "index", "vehicle_id", "axles"))
        severities = [a.severity for a in rep.alarms]
        rows["trains"].append(_row(
            ident, rep, rep.start_ns, skip=("passage_id", "site_id"),
            extra={**train, "n_vehicles": len(rep.vehicles), "n_axles": len(rep.axles),
                   "n_alarms": len(rep.alarms), "n_alarm_errors": severities.count("error")}))
        for v in rep.vehicles:
            stamp = min((a.stamp_ns for a in rep.axles if a.index in v.axles),
                        default=rep.start_ns)
            rows["vehicles"].append(_row(
                ident, v, stamp, skip=("kind", "index", "vehicle_id"),
                extra={**on_vehicle(v.index), "n_axles": len(v.axles),
                       "speed_mps": rep.speed_mps}))
        axle_vehicle = {a.index: a.vehicle_index for a in rep.axles}
        for b in rep.bogies:
            vi = axle_vehicle.get(b.axles[0]) if b.axles else None
            stamp = min((a.stamp_ns for a in rep.axles if a.index in b.axles),
                        default=rep.start_ns)
            rows["bogies"].append(_row(ident, b, stamp, skip=("kind", "vehicle_id"),
                                       extra=on_vehicle(vi)))
        for a in rep.axles:
            rows["axles"].append(_row(ident, a, a.stamp_ns, skip=("vehicle_index",),
                                      extra=on_vehicle(a.vehicle_index)))
            for side in ("left", "right"):
                load = getattr(a, f"{side}_n", None)
                if load is not None:
                    rows["wheels"].append(_row(
                        ident, a, a.stamp_ns,
                        skip=("index", "vehicle_index", "load_n", "std_n", "left_n", "right_n"),
                        extra={**on_vehicle(a.vehicle_index), "axle_index": a.index,
                               "side": side, "load_n": load}))
        for w in rep.wheels:
            stamp = next((a.stamp_ns for a in rep.axles if a.index == w.axle_index),
                         rep.start_ns)
            rows["impacts"].append(_row(
                ident, w, stamp, skip=("vehicle_index", "vehicle_id"),
                extra={**on_vehicle(w.vehicle_index), "flat_length_mm": w.flat_length_m * 1e3,
                       "flat_length_std_mm": w.flat_length_std_m * 1e3}))
        for al in rep.alarms:
            rows["alarms"].append(_row(ident, al, rep.start_ns, skip=("passage_id",),
                                       extra=on_vehicle(_subject_vehicle(rep, al.subject))))
    # an empty table keeps its identity columns: a CSV reader still finds a header
    return {name: pd.DataFrame(r) if r else pd.DataFrame(columns=list(IDENTITY))
            for name, r in rows.items()}


def write_csv(tables: Mapping[str, pd.DataFrame], out_dir: Path) -> list[Path]:
    """``<table>.csv`` per table in ``out_dir`` (created); floats written exactly."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, df in tables.items():
        path = out_dir / f"{name}.csv"
        df.to_csv(path, index=False)
        paths.append(path)
    return paths


def excel_safe(df: pd.DataFrame) -> pd.DataFrame:
    """Integer columns beyond 2^53 (ns stamps) as text: a spreadsheet cell is a double and
    would round them to ~100 ns; the ``date``/``time_utc`` columns are there to compute on."""
    out = df.copy()
    for col in out.columns:
        if pd.api.types.is_integer_dtype(out[col]) and out[col].abs().max() > 2**53:
            out[col] = out[col].astype(str)
    return out


def write_xlsx(tables: Mapping[str, pd.DataFrame], path: Path) -> Path:
    """One workbook, a sheet per table (openpyxl); floats keep Excel's 15 digits."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with pd.ExcelWriter(path, engine="openpyxl") as xl:
        for name, df in tables.items():
            excel_safe(df).to_excel(xl, sheet_name=name, index=False)
    return path
