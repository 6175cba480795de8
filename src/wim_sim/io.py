"""A simulated run on disk: ``.npz`` for numpy users, CSV for spreadsheets, JSON for the site.

``write_run(run, out_dir)`` writes the files below; ``read_run(out_dir)`` reads them
back into an equal ``SimRun`` (arrays from the ``.npz`` files, records from the CSV
files). Every file, column and unit is documented in ``docs/sim-output.md``.

    site.json            SiteInfo (channels, rate, sensor G(s), counter heads, RFID) + start_ns
    scenario.yaml        the scenario as run (overrides applied)
    channels.npz         t_s (n_s,), data (n_ch, n_s), names (n_ch,)   recorded samples
    channels.csv         time_s, stamp_ns, one column per channel       recorded samples
    axle_counter.csv     stamp_ns, time_s, head, axle_index
    rfid.csv             stamp_ns, time_s, vehicle_id, vehicle_type, position, length_m,
                         speed_mps, axle_offsets_m (';'-separated)
    truth.json           the train: train_id, site_id, stamp_ns, speed_mps, accel_mps2,
                         vehicle_ids
    truth_axles.csv      one row per axle: AxleTruth fields + vehicle_id
    truth.npz            t_s, true_channels (n_ch, n_s), axle_x_m (n_axles, n_s),
                         front_x_m (n_s,), axle_offsets_m (n_axles,),
                         contact_force_n (n_rails, n_axles, n_s), contact_rails, names
    truth_channels.csv   time_s, one column per channel: the true (pre-sensor) values
    truth_contact.csv    time_s, axle, rail, x_m, contact_force_n: long form, only the
                         samples while the axle is on the modelled track
    rail_strain.npz      data (n_bridges, n_i), names (n_bridges,): the impact channels
                         (site.impacts), sample k at start_ns + k / impacts.sample_rate_hz;
                         only when the site has shear bridges
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from wim_msgs_py.errors import RecordError
from wim_msgs_py.jsoncodec import from_json, to_json
from wim_msgs_py.records import (
    AxleDetection,
    AxleTruth,
    SiteInfo,
    TrainTruth,
    VehicleRead,
)
from wim_sim.run import SimRun

FILES = (
    "site.json",
    "scenario.yaml",
    "channels.npz",
    "channels.csv",
    "axle_counter.csv",
    "rfid.csv",
    "truth.json",
    "truth_axles.csv",
    "truth.npz",
    "truth_channels.csv",
    "truth_contact.csv",
)
STRAIN_FILE = "rail_strain.npz"
_AXLE_FIELDS = (
    "index",
    "vehicle_index",
    "offset_m",
    "load_n",
    "left_n",
    "right_n",
    "stamp_ns",
    "flat_left_m",
    "flat_right_m",
)


def site_to_dict(site: SiteInfo) -> dict:
    """SiteInfo as plain JSON types: its ``wim/site_info`` document."""
    return json.loads(to_json(site))


def site_from_dict(d: dict) -> SiteInfo:
    """Inverse of ``site_to_dict`` (a run written before the site carried a schema id
    holds a ``wim/site_info/1`` document without it)."""
    return from_json(SiteInfo, json.dumps({"schema": "wim/site_info/1", **d}))


def _write_csv(path: Path, header: list[str], rows: list[list[object]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)


def _read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _write_columns(path: Path, header: list[str], columns: list[np.ndarray]) -> None:
    """CSV of 1-D columns; floats in their shortest exact form (``repr``), ints as ints."""
    text = [
        list(map(repr if np.asarray(c).dtype.kind == "f" else str, np.asarray(c).tolist()))
        for c in columns
    ]
    with path.open("w", encoding="utf-8") as fh:
        fh.write(",".join(header) + "\n")
        fh.writelines(",".join(row) + "\n" for row in zip(*text, strict=True))


def _fmt(value: object) -> str:
    """Exact text of a number: shortest round-trip float, plain int."""
    if isinstance(value, int | np.integer):
        return str(int(value))
    return repr(float(value))


def _time_s(stamp_ns: int, start_ns: int) -> str:
    return _fmt((stamp_ns - start_ns) / 1e9)


def write_run(run: SimRun, out_dir: str | Path) -> list[Path]:
    """Write every file of ``run`` into ``out_dir`` (created); returns the paths written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _write_site(out, run)
    (out / "scenario.yaml").write_text(run.scenario_yaml, encoding="utf-8")
    _write_channels(out, run)
    _write_events(out, run)
    _write_truth(out, run)
    written = [out / f for f in FILES]
    if run.impact_samples is not None and run.site.impacts is not None:
        np.savez_compressed(out / STRAIN_FILE, data=run.impact_samples,
                            names=np.array(run.site.impacts.channel_names))
        written.append(out / STRAIN_FILE)
    return written


def _write_site(out: Path, run: SimRun) -> None:
    """site.json: the site document, with the run's start and the modelled rail's ends."""
    doc = {"start_ns": run.start_ns, "track_x_m": list(run.track_x_m), **site_to_dict(run.site)}
    (out / "site.json").write_text(json.dumps(doc, indent=2), encoding="utf-8")


def _write_channels(out: Path, run: SimRun) -> None:
    """channels.npz and channels.csv: the recorded samples, one column per channel."""
    names = run.site.channel_names
    np.savez_compressed(
        out / "channels.npz", t_s=run.sample_t_s, data=run.samples, names=np.array(names)
    )
    stamps = run.start_ns + np.round(run.sample_t_s * 1e9).astype(np.int64)
    _write_columns(
        out / "channels.csv", ["time_s", "stamp_ns", *names], [run.sample_t_s, stamps, *run.samples]
    )


_RFID_COLUMNS = ["stamp_ns", "time_s", "vehicle_id", "vehicle_type", "position", "length_m",
                 "speed_mps", "axle_offsets_m"]


def _write_events(out: Path, run: SimRun) -> None:
    """axle_counter.csv and rfid.csv: the detections and the RFID reads, by time."""
    start = run.start_ns
    _write_csv(
        out / "axle_counter.csv",
        ["stamp_ns", "time_s", "head", "axle_index"],
        [[d.stamp_ns, _time_s(d.stamp_ns, start), d.head, d.axle_index] for d in run.detections],
    )
    _write_csv(out / "rfid.csv", _RFID_COLUMNS, [
        [r.stamp_ns, _time_s(r.stamp_ns, start), r.vehicle_id, r.vehicle_type, r.position,
         _fmt(r.length_m), _fmt(r.speed_mps), ";".join(_fmt(o) for o in r.axle_offsets_m)]
        for r in run.vehicle_reads
    ])


def _write_truth(out: Path, run: SimRun) -> None:
    """truth.json, truth_axles.csv, truth.npz, truth_channels.csv, truth_contact.csv: what
    the simulator knows (the train, each axle, the noise-free channels, contact forces)."""
    t = run.truth
    head = {"train_id": t.train_id, "site_id": t.site_id, "stamp_ns": t.stamp_ns,
            "speed_mps": t.speed_mps, "accel_mps2": t.accel_mps2,
            "vehicle_ids": list(t.vehicle_ids)}
    (out / "truth.json").write_text(json.dumps(head, indent=2), encoding="utf-8")
    _write_csv(
        out / "truth_axles.csv",
        [*_AXLE_FIELDS, "vehicle_id"],
        [
            [_fmt(getattr(a, k)) for k in _AXLE_FIELDS] + [t.vehicle_ids[a.vehicle_index]]
            for a in t.axles
        ],
    )
    names = run.site.channel_names
    np.savez_compressed(
        out / "truth.npz",
        t_s=run.sample_t_s,
        true_channels=run.true_channels,
        axle_x_m=run.axle_x_m,
        front_x_m=run.front_x_m,
        axle_offsets_m=run.axle_offsets_m,
        contact_force_n=run.contact_force_n,
        contact_rails=np.array(run.contact_rails),
        names=np.array(names),
    )
    _write_columns(
        out / "truth_channels.csv", ["time_s", *names], [run.sample_t_s, *run.true_channels]
    )
    _write_contact(out / "truth_contact.csv", run)


def _write_contact(path: Path, run: SimRun) -> None:
    on = (run.axle_x_m >= run.track_x_m[0]) & (run.axle_x_m <= run.track_x_m[1])
    axle, k = np.nonzero(on)
    cols = [
        np.tile(run.sample_t_s[k], len(run.contact_rails)),
        np.tile(axle, len(run.contact_rails)),
        np.repeat(np.array(run.contact_rails), axle.size),
        np.tile(run.axle_x_m[axle, k], len(run.contact_rails)),
        run.contact_force_n[:, axle, k].ravel(),
    ]
    _write_columns(path, ["time_s", "axle", "rail", "x_m", "contact_force_n"], cols)


def read_run(out_dir: str | Path) -> SimRun:
    """Read a directory written by ``write_run``."""
    src = Path(out_dir)
    missing = [
        f
        for f in (
            "site.json",
            "scenario.yaml",
            "channels.npz",
            "axle_counter.csv",
            "rfid.csv",
            "truth.json",
            "truth_axles.csv",
            "truth.npz",
        )
        if not (src / f).is_file()
    ]
    if missing:
        raise RecordError(str(src), f"is not a wim-sim run directory (missing {missing})")
    site_d = json.loads((src / "site.json").read_text(encoding="utf-8"))
    start = int(site_d.pop("start_ns"))
    track_x = site_d.pop("track_x_m")
    ch = np.load(src / "channels.npz")
    tr = np.load(src / "truth.npz")
    head = json.loads((src / "truth.json").read_text(encoding="utf-8"))
    axles = tuple(
        AxleTruth(
            **{
                k: (int(row[k]) if k in ("index", "vehicle_index", "stamp_ns") else float(row[k]))
                for k in _AXLE_FIELDS
            }
        )
        for row in _read_csv(src / "truth_axles.csv")
    )
    reads = tuple(
        VehicleRead(
            stamp_ns=int(r["stamp_ns"]),
            vehicle_id=r["vehicle_id"],
            vehicle_type=r["vehicle_type"],
            position=int(r["position"]),
            length_m=float(r["length_m"]),
            speed_mps=float(r["speed_mps"]),
            axle_offsets_m=tuple(float(o) for o in r["axle_offsets_m"].split(";")),
        )
        for r in _read_csv(src / "rfid.csv")
    )
    dets = tuple(
        AxleDetection(stamp_ns=int(r["stamp_ns"]), head=r["head"], axle_index=int(r["axle_index"]))
        for r in _read_csv(src / "axle_counter.csv")
    )
    site = site_from_dict(site_d)
    strain = None
    if site.impacts is not None and (src / STRAIN_FILE).is_file():
        with np.load(src / STRAIN_FILE) as z:
            if tuple(str(n) for n in z["names"]) != site.impacts.channel_names:
                raise RecordError(str(src / STRAIN_FILE), "names are not the site's bridges")
            strain = z["data"]
    return SimRun(
        scenario_yaml=(src / "scenario.yaml").read_text(encoding="utf-8"),
        site=site,
        start_ns=start,
        sample_t_s=ch["t_s"],
        samples=ch["data"],
        detections=dets,
        vehicle_reads=reads,
        truth=TrainTruth(
            train_id=head["train_id"],
            site_id=head["site_id"],
            stamp_ns=int(head["stamp_ns"]),
            speed_mps=float(head["speed_mps"]),
            accel_mps2=float(head["accel_mps2"]),
            vehicle_ids=tuple(head["vehicle_ids"]),
            axles=axles,
        ),
        true_channels=tr["true_channels"],
        front_x_m=tr["front_x_m"],
        axle_offsets_m=tr["axle_offsets_m"],
        contact_rails=tuple(str(r) for r in tr["contact_rails"]),
        contact_force_n=tr["contact_force_n"],
        track_x_m=(float(track_x[0]), float(track_x[1])),
        impact_samples=strain,
    )
