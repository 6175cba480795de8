"""A bag written by another library from docs/interfaces.md alone reads and estimates as ours.

The bag is built here with ``rosbags``' writer and serializer, every message
put together by hand from the layout the doc gives (no ``wim_msgs_py.convert``),
from the samples and events of the ideal twin ``paper-8-ideal``: under a
namespace, in blocks of another size, the channel columns in another order,
log times at reception rather than at the stamps, no QoS recorded. The same for a
site of another track, and for ``flat-1``'s impact channels (a wim/site_info/3 with
shear bridges, ``wim/rail_strain/raw`` blocks): the flat wheel the simulator put there
is found as from our own bag. Our own wim/passage_report/3 is then read by a reader
that knows only the page's tables (keys, types, units, words).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from wim_msgs_py.bagio import read_records_bag
from wim_sim.run import SimRun, run_scenario
from wim_sim.scenario import load_scenario

NS = "/km_42"
BLOCK = 250  # samples per block (ours are 100)
LATENCY_NS = 1_500_000  # reception after the stamp, the log time of events
STRAIN_BLOCK = 370  # strain samples per block (ours are 0.1 s: 1000 at 10 kHz)


@pytest.fixture(scope="module")
def ideal() -> SimRun:
    return run_scenario(load_scenario("paper-8-ideal"))


def _stamp(store: object, ns: int) -> object:
    return store.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def _header(store: object, ns: int, frame_id: str) -> object:
    return store.types["std_msgs/msg/Header"](stamp=_stamp(store, ns), frame_id=frame_id)


def site_doc_1(run: SimRun) -> dict:
    """The run's site as a wim/site_info/1 document."""
    s = run.site
    return {
        "schema": "wim/site_info/1", "site_id": "km_42",
        "channels": [{"name": c.name, "x_m": c.x_m, "rail": c.rail, "kind": c.kind,
                      "unit": c.unit, "range": c.range} for c in s.channels],
        "sample_rate_hz": s.sample_rate_hz,
        "sensor": {"bandwidth_hz": s.sensor.bandwidth_hz, "zeta": s.sensor.zeta},
        "counter_heads_x_m": s.counter_heads_x_m, "rfid_x_m": s.rfid_x_m,
        "track_preset": s.track_preset,
    }


def site_json(run: SimRun) -> str:
    return json.dumps(site_doc_1(run))


def truth_json(run: SimRun) -> str:
    t = run.truth
    return json.dumps({
        "schema": "wim/train_truth/1", "train_id": t.train_id, "site_id": "km_42",
        "stamp_ns": t.stamp_ns, "speed_mps": t.speed_mps, "accel_mps2": t.accel_mps2,
        "vehicle_ids": list(t.vehicle_ids),
        "axles": [{"index": a.index, "vehicle_index": a.vehicle_index, "offset_m": a.offset_m,
                   "load_n": a.load_n, "left_n": a.left_n, "right_n": a.right_n,
                   "stamp_ns": a.stamp_ns, "flat_left_m": a.flat_left_m,
                   "flat_right_m": a.flat_right_m} for a in t.axles],
    })


def _clouds(store: object, topic: str, names: list[str], samples: np.ndarray, rate_hz: float,
            start_ns: int, block: int) -> list[tuple[int, str, str, object]]:
    """``samples`` (len(names), n) as PointCloud2 blocks of ``block`` samples, laid out
    as the doc's table says, each logged when its last sample is in."""
    T = store.types
    fields = [T["sensor_msgs/msg/PointField"](name=n, offset=8 * i, datatype=8, count=1)
              for i, n in enumerate(["t", *names])]
    out = []
    for k in range(0, samples.shape[1], block):
        x = samples[:, k : k + block]
        n = x.shape[1]
        rows = np.empty((n, 1 + len(names)), dtype="<f8")
        rows[:, 0] = np.arange(n) / rate_hz
        rows[:, 1:] = x.T
        stamp = start_ns + round(k * 1e9 / rate_hz)
        cloud = T["sensor_msgs/msg/PointCloud2"](
            header=_header(store, stamp, "wim_site"), height=1, width=n, fields=fields,
            is_bigendian=False, point_step=8 * len(fields), row_step=8 * len(fields) * n,
            data=np.frombuffer(rows.tobytes(), dtype=np.uint8), is_dense=True)
        out.append((stamp + round(n * 1e9 / rate_hz), topic, "sensor_msgs/msg/PointCloud2",
                    cloud))
    return out


def foreign_bag(run: SimRun, path: Path, site_text: str | None = None, *,
                strain_block: int = STRAIN_BLOCK) -> Path:
    """The run as another library would write it following docs/interfaces.md (its
    site as ``site_text`` when given, else as a wim/site_info/1 document); a run with
    impact channels also gets its ``wim/rail_strain/raw`` blocks of ``strain_block``
    samples, bridges in reversed order."""
    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    names = list(reversed(run.site.channel_names))  # any column order: readers go by name
    cols = [run.site.channel_names.index(n) for n in names]
    msgs = _clouds(store, "wim/load_cells/raw", names, run.samples[cols],
                   run.site.sample_rate_hz, run.start_ns, BLOCK)
    strain = getattr(run, "impact_samples", None)
    if strain is not None:
        bridges = [b.name for b in run.site.impacts.bridges]
        order = list(reversed(bridges))
        msgs += _clouds(store, "wim/rail_strain/raw", order,
                        strain[[bridges.index(n) for n in order]],
                        run.site.impacts.sample_rate_hz, run.start_ns, strain_block)
    for d in run.detections:
        ref = T["sensor_msgs/msg/TimeReference"](header=_header(store, d.stamp_ns, d.head),
                                                 time_ref=_stamp(store, d.stamp_ns),
                                                 source=str(d.axle_index))
        msgs.append((d.stamp_ns + LATENCY_NS, "wim/axle_counter",
                     "sensor_msgs/msg/TimeReference", ref))
    String = T["std_msgs/msg/String"]
    for v in run.vehicle_reads:
        doc = {"schema": "wim/vehicle_read/1", "stamp_ns": v.stamp_ns,
               "vehicle_id": v.vehicle_id, "vehicle_type": v.vehicle_type,
               "position": v.position, "length_m": v.length_m,
               "axle_offsets_m": list(v.axle_offsets_m), "speed_mps": v.speed_mps}
        msgs.append((v.stamp_ns + LATENCY_NS, "wim/train_info", "std_msgs/msg/String",
                     String(data=json.dumps(doc))))
    msgs.append((run.start_ns, "wim/site", "std_msgs/msg/String",
                 String(data=site_text or site_json(run))))
    if run.truth is not None:
        msgs.append((run.start_ns, "wim/truth", "std_msgs/msg/String",
                     String(data=truth_json(run))))
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {}
        for _t, topic, msgtype, _m in msgs:
            if topic not in conns:
                conns[topic] = writer.add_connection(f"{NS}/{topic}", msgtype, typestore=store)
        for t, topic, msgtype, m in sorted(msgs, key=lambda e: e[0]):
            writer.write(conns[topic], t, store.serialize_cdr(m, msgtype))
    return path


@pytest.fixture(scope="module")
def bag(ideal, tmp_path_factory) -> Path:
    return foreign_bag(ideal, tmp_path_factory.mktemp("foreign") / "bag")


def test_foreign_bag_reads_to_the_records_it_was_made_from(ideal, bag):
    rec = read_records_bag(bag, lenient=False)
    assert rec.problems == () and rec.rejected == {} and rec.namespace == NS
    assert rec.site.channels == ideal.site.channels and rec.site.site_id == "km_42"
    assert rec.site.sensor.bandwidth_hz is None  # JSON null: infinite bandwidth
    assert rec.detections == ideal.detections and rec.vehicle_reads == ideal.vehicle_reads
    assert rec.truth.axles == ideal.truth.axles
    assert all(b.n_samples == BLOCK for b in rec.blocks[:-1])
    assert rec.blocks[0].channels == ideal.site.channel_names  # back in the site's order
    assert np.array_equal(np.concatenate([b.data for b in rec.blocks], axis=1), ideal.samples)


def test_foreign_bag_estimates_as_the_ideal_twin_does(ideal, bag):
    cli = pytest.importorskip("wim_estimator.cli")
    if not hasattr(cli, "read_records_bag"):
        pytest.skip("wim_estimator.cli does not read bags yet (the cli.py change of issue 5)")
    from wim_estimator.conditioning import ConditioningConfig
    from wim_estimator.estimate import EstimatorConfig, estimate_passage

    config, conditioning = EstimatorConfig(), ConditioningConfig()
    (ref,) = [estimate_passage(p, ideal.site, config)
              for p in cli.passages_of(ideal, conditioning)]
    rec, reports = cli.run(bag, config, conditioning)
    (rep,) = reports
    true = np.array([a.load_n for a in rec.truth.axles])
    ref_n = np.array([a.load_n for a in ref.axles])
    got_n = np.array([a.load_n for a in rep.axles])
    assert rec.truth.axles == ideal.truth.axles
    # The ideal twin's accuracy (seed: below 1 % with infinite bandwidth, no disturbance)...
    assert np.abs(ref_n / true - 1).max() < 0.01
    assert np.abs(got_n / true - 1).max() < 0.01
    # ...and the same estimate: the passage window follows the block boundaries, so
    # blocks of 250 samples instead of 100 move the loads by a few 1e-4 at most.
    assert np.abs(got_n - ref_n).max() <= 5e-4 * true.max()


# --- a site whose track is not one of our presets -------------------------------------
#
# UIC 54 (54E1) rail (EN 13674-1: I = 2346 cm^4, A = 69.77 cm^2, 54.77 kg/m, foot section
# modulus 279.2 cm^3), E = 210 GPa, sleepers every 0.65 m on stiffer, lighter supports.
# The data come from wim_model directly (no scenario, no wim_sim), the bag and its site
# document are written by hand from docs/interfaces.md (wim/site_info/2 with "track").

UIC54 = {"E_pa": 210e9, "I_m4": 2346e-8, "A_m2": 69.77e-4, "mass_per_m_kg": 54.77,
         "G_pa": 81e9, "kappa": 0.34, "height_m": 0.159, "foot_distance_m": 2346 / 279.2 / 100,
         "web_thickness_m": 0.016, "first_moment_m3": 2.0e-4, "beam": "euler_bernoulli",
         "alpha_per_s": 20.0, "beta_s": 0.002}
SUPPORT = {"mi_kg": 15.0, "kt_n_per_m": 80e6, "ct_ns_per_m": 200e3, "kp_n_per_m": None,
           "cp_ns_per_m": None}
SPACING_M = 0.65
N_CELLS = 8
RATE_HZ = 1000.0
SPEED_MPS = 20.0
X_FRONT0_M = -40.0
HEADS_X_M = {"entry": -12.5, "exit": 17.9}
RFID_X_M = -30.0


def _custom_site_doc() -> dict:
    return {
        "schema": "wim/site_info/2", "site_id": "km_77",
        "channels": [{"name": f"lc_l_{k:02d}", "x_m": k * SPACING_M, "rail": "left",
                      "kind": "load_cell", "unit": "N", "range": 200e3}
                     for k in range(N_CELLS)],
        "sample_rate_hz": RATE_HZ, "sensor": {"bandwidth_hz": None, "zeta": 0.7},
        "counter_heads_x_m": HEADS_X_M, "rfid_x_m": RFID_X_M, "track_preset": None,
        "track": {"rail": UIC54, "support": SUPPORT, "sleeper_spacing_m": SPACING_M},
    }


def custom_track_recording():
    """(site document, samples (n_cells, n), start_ns, detections, reads, true axle loads)
    of the paper-8 train at constant speed over the UIC 54 track, model (a)."""
    from types import SimpleNamespace

    from wim_model import (
        Motion,
        Probes,
        RailParams,
        SupportParams,
        TrackParams,
        build_track,
        paper8_train,
        simulate,
    )
    from wim_msgs_py.records import AxleDetection, VehicleRead

    params = TrackParams(rail=RailParams(**UIC54), support=SupportParams(**SUPPORT),
                         sleeper_spacing_m=SPACING_M, n_instrumented=N_CELLS)
    train = paper8_train()
    offsets = train.axle_offsets_m
    t_end = (max(HEADS_X_M.values()) - X_FRONT0_M + offsets[-1]) / SPEED_MPS + 1.0
    fine = 10  # integrate at 0.1 ms, sample every 10th step
    resp = simulate(build_track(params), train, Motion(SPEED_MPS, x_front0_m=X_FRONT0_M),
                    model="a", probes=Probes(sleeper_x_m=tuple(SPACING_M * np.arange(N_CELLS))),
                    dt_s=1.0 / (RATE_HZ * fine), t_end_s=t_end)
    samples = resp.sleeper_force_n[:, ::fine]
    start_ns = 1_765_000_000_000_000_000

    def at_ns(x_front_m: float) -> int:
        return start_ns + round((x_front_m - X_FRONT0_M) / SPEED_MPS * 1e9)

    dets = tuple(sorted((AxleDetection(at_ns(x + o), head, i)
                         for head, x in HEADS_X_M.items() for i, o in enumerate(offsets)),
                        key=lambda d: d.stamp_ns))
    fronts = train.vehicle_front_offsets_m
    reads = tuple(VehicleRead(at_ns(RFID_X_M + fronts[k]), v.vehicle_id, v.vehicle_type, k,
                              v.length_m, v.axle_offsets_m, SPEED_MPS)
                  for k, v in enumerate(train.vehicles))
    site = SimpleNamespace(channel_names=tuple(c["name"] for c in _custom_site_doc()["channels"]),
                           sample_rate_hz=RATE_HZ)
    rec = SimpleNamespace(site=site, samples=samples, start_ns=start_ns, detections=dets,
                          vehicle_reads=reads, truth=None)
    return rec, train.static_axle_loads_n


def test_a_site_of_another_track_is_weighed_within_a_thousandth(tmp_path):
    cli = pytest.importorskip("wim_estimator.cli")
    from wim_estimator.conditioning import ConditioningConfig
    from wim_estimator.estimate import EstimatorConfig

    rec, true = custom_track_recording()
    bag = foreign_bag(rec, tmp_path / "bag", site_text=json.dumps(_custom_site_doc()))
    config = EstimatorConfig(speeds_mps=(17.5, 20.0, 22.5), cache_dir=tmp_path / "cache")
    got, (rep,) = cli.run(bag, config, ConditioningConfig())
    assert got.site.track is not None and got.site.track.sleeper_spacing_m == SPACING_M
    assert got.site.track.rail.I_m4 == UIC54["I_m4"]
    loads = np.array([a.load_n for a in rep.axles])
    assert "one_rail" in rep.flags  # one instrumented rail: load_n is twice the wheel load
    assert np.abs(loads / true - 1).max() < 1e-3


# --- the impact channels: a flat wheel, rail shear bridges ---------------------------------
#
# flat-1 (one loaded Shimmns, a 50 mm flat on its axle 2, right wheel; load cells on both
# rails and a shear bridge in each of 20 cribs of each rail at 10 kHz) written by hand:
# the site as a wim/site_info/3 document with "impacts", its track spelt out from the
# doc's row of the `paper` preset (not by the preset's name); the strain blocks of 37 ms
# with the bridges in reversed order. The truth is the simulator's (which wheel is flat);
# the comparison is our own bag of the same run.

PAGE = Path(__file__).resolve().parents[1] / "docs" / "interfaces.md"
PAPER_TRACK = {  # docs/interfaces.md, "The documented presets", row `paper`
    "rail": {"E_pa": 200e9, "I_m4": 3038e-8, "A_m2": 76.70e-4, "mass_per_m_kg": 60.21,
             "G_pa": 77e9, "kappa": 0.34, "height_m": 0.172, "foot_distance_m": 0.0809,
             "web_thickness_m": 16.5e-3, "first_moment_m3": 240e-6,
             "beam": "euler_bernoulli", "alpha_per_s": 30.0, "beta_s": 0.003},
    "support": {"mi_kg": 10.0, "kt_n_per_m": 50e6, "ct_ns_per_m": 250e3,
                "kp_n_per_m": None, "cp_ns_per_m": None},
    "sleeper_spacing_m": 0.6,
}


def impact_site_json(run: SimRun) -> str:
    """Version 3: version 1's keys, the track given, the impact channels."""
    imp = run.site.impacts
    return json.dumps({
        **site_doc_1(run), "schema": "wim/site_info/3", "track_preset": None,
        "track": PAPER_TRACK,
        "impacts": {"bridges": [{"name": b.name, "rail": b.rail, "x_a_m": b.x_a_m,
                                 "x_b_m": b.x_b_m, "range": b.range} for b in imp.bridges],
                    "sample_rate_hz": imp.sample_rate_hz, "bandwidth_hz": imp.bandwidth_hz},
    })


@pytest.fixture(scope="module")
def flat() -> SimRun:
    return run_scenario(load_scenario("flat-1"))


@pytest.fixture(scope="module")
def flat_config(tmp_path_factory):
    """The estimator's configuration for flat-1's speed, one basis cache for the module."""
    from wim_estimator.estimate import EstimatorConfig

    return EstimatorConfig(speeds_mps=(18.0, 20.0, 22.0),
                           cache_dir=tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="module")
def estimate_flat(flat_config):
    """bag -> (its records, its one report)."""
    from wim_estimator.cli import run
    from wim_estimator.conditioning import ConditioningConfig

    config = flat_config

    def estimate(bag: Path) -> tuple[object, object]:
        rec, (rep,) = run(bag, config, ConditioningConfig())
        return rec, rep
    return estimate


@pytest.fixture(scope="module")
def flat_reports(flat, estimate_flat, tmp_path_factory):
    """(records of the foreign bag, its report, our bag's report of the same run)."""
    from wim_sim.bagexport import write_run_bag

    d = tmp_path_factory.mktemp("flat")
    write_run_bag(flat, d / "ours")
    foreign_bag(flat, d / "theirs", site_text=impact_site_json(flat))
    _, ours = estimate_flat(d / "ours")
    rec, theirs = estimate_flat(d / "theirs")
    return rec, theirs, ours


def test_a_foreign_bag_with_impact_channels_reads_as_written(flat, flat_reports):
    rec, _, _ = flat_reports
    assert rec.problems == () and rec.rejected == {}
    assert rec.site.impacts == flat.site.impacts and rec.site.track_preset is None
    from wim_model.track import TrackParams, track_preset

    # the doc's `paper` row is the preset, to the last bit
    assert TrackParams.for_site(rec.site) == TrackParams.for_site(flat.site)
    assert rec.site.track.rail == track_preset("paper").rail
    assert all(b.n_samples == STRAIN_BLOCK for b in rec.strain_blocks[:-1])
    assert rec.strain_blocks[0].channels == flat.site.impacts.channel_names
    got = np.concatenate([b.data for b in rec.strain_blocks], axis=1)
    assert np.array_equal(got, flat.impact_samples)


def _truth_flats(run: SimRun) -> list[tuple[int, int, str, int, str]]:
    """(axle, vehicle, RFID id, axle within the vehicle, rail) of every flat wheel."""
    t, out = run.truth, []
    for a in t.axles:
        j = sum(b.vehicle_index == a.vehicle_index for b in t.axles[:a.index])
        for rail, length in (("left", a.flat_left_m), ("right", a.flat_right_m)):
            if length > 0:
                out.append((a.index, a.vehicle_index, t.vehicle_ids[a.vehicle_index], j, rail))
    return out


def test_a_foreign_bag_with_impact_channels_finds_the_flat_wheel_as_ours(flat, flat_reports):
    _, theirs, ours = flat_reports
    (wheel,) = _truth_flats(flat)
    (flat_m,) = [x for a in flat.truth.axles for x in (a.flat_left_m, a.flat_right_m) if x]
    for rep in (theirs, ours):
        assert rep.status == "weighed" and rep.impact_status == "measured"
        odd = [w for w in rep.wheels if w.wheel_class != "round"]
        assert [(w.axle_index, w.vehicle_index, w.vehicle_id, w.vehicle_axle, w.rail,
                 w.wheel_class) for w in odd] == [(*wheel, "flat")]
        assert abs(odd[0].flat_length_m - flat_m) < 3 * odd[0].flat_length_std_m
        _, _, vid, j, rail = wheel
        assert [a.subject for a in rep.alarms if a.kind == "wheel_flat"] == [
            f"vehicle {vid} axle {j} {rail} wheel"]  # the doc's subject
    # the same judgement of every wheel; numbers as close as the loads they divide
    assert len(theirs.wheels) == len(ours.wheels) == 2 * len(flat.truth.axles)
    for a, b in zip(theirs.wheels, ours.wheels, strict=True):
        assert (a.axle_index, a.rail, a.wheel_class, a.n_impacts) == (
            b.axle_index, b.rail, b.wheel_class, b.n_impacts)
        # the strain grid is the stream's own: other blocks, the same samples read
        assert (a.peak_force_n, a.coverage) == (b.peak_force_n, b.coverage)
        # the loads' passage window follows the load-cell blocks (250 here, 100 ours)
        assert a.static_load_n == pytest.approx(b.static_load_n, rel=1e-4)


# --- our wim/passage_report/3 read by a reader written from the doc alone ------------------
#
# The reader takes the report's layout from the page's table (keys, types, units in the
# meaning) and its words from the page's vocabulary tables; it knows the doc's type
# grammar (int, float with "NaN"/"Infinity"/"-Infinity", str, [T], T | null, the named
# records axle, group, alarm, wheel) and nothing of wim_msgs_py.

UNITS = {"_ns": "ns", "_mps2": "m/s²", "_mps": "m/s", "_hz": "Hz", "_n": "N", "_m": "m",
         "_s": "s"}  # the page's "Conventions", longest suffix first
NON_FINITE = ("NaN", "Infinity", "-Infinity")
# str keys whose words the meaning lists inline (the others name a table "... below")
INLINE_WORDS = {("report", "mode"), ("report", "status"), ("group", "kind"),
                ("alarm", "severity"), ("alarm", "unit"), ("wheel", "rail")}


def _page_table(header_start: str, after: str = "") -> list[list[str]]:
    """The rows (cells, unescaped) of the first table after the line ``after`` whose
    header row starts with ``| header_start |``."""
    lines = PAGE.read_text().splitlines()
    i = lines.index(after) if after else 0
    i = next(k for k in range(i, len(lines)) if lines[k].startswith(f"| {header_start} |"))
    rows = []
    for ln in lines[i + 2:]:
        if not ln.startswith("|"):
            break
        rows.append([c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", ln)[1:-1]])
    return rows


def _table_words(header: str) -> list[str]:
    return [re.fullmatch(r"`([^`]+)`", row[0]).group(1) for row in _page_table(header)]


def report_layout() -> dict[str, dict[str, tuple[str, str]]]:
    """{record: {key: (type, meaning)}} of the page's wim/passage_report/3 table: record
    ``report`` for the top-level keys, ``axle`` for ``axles[].<key>``, and ``group``,
    ``alarm``, ``wheel`` for the rows written ``<record> `.<key>```."""
    out: dict[str, dict[str, tuple[str, str]]] = {}
    for cell, tp, meaning in _page_table(
            "key", "### `wim/passage_report/3` (`wim/passages`, record `PassageReport`)"):
        owner = cell.split(" ")[0] if not cell.startswith("`") else ""
        for name in re.findall(r"`([^`]+)`", cell):
            if owner:
                rec, key = owner, name.removeprefix(".")
            elif "[]." in name:
                plural, key = name.split("[].")
                rec = plural.removesuffix("s")
            else:
                rec, key = "report", name
            assert key not in out.get(rec, {}), f"{rec}.{key} documented twice"
            out.setdefault(rec, {})[key] = (tp, meaning)
    return out


def doc_words(rec: str, key: str, meaning: str) -> set[str] | None:
    """The words the page allows for a str key (None: free text)."""
    inline = {w.replace('""', "") for w in re.findall(r"`([^`]+)`", meaning)}
    table = re.search(r"the ([a-z -]+?)(?:es|s) below", meaning)
    if table:
        words = set(_table_words(table.group(1)))
        return words | ({""} if '""' in meaning else set())
    return inline if (rec, key) in INLINE_WORDS else None


def _known(word: str, words: set[str]) -> bool:
    """``word`` is one of ``words``, a parametrised row ``a:<x>:<y>`` matching any values."""
    return word in words or any(
        "<" in w and re.fullmatch(re.sub(r"<[^>]+>", "[^:]+", re.escape(w).replace(
            r"\<", "<").replace(r"\>", ">")), word) for w in words)


def check_value(value: object, tp: str, path: str, layout: dict, found: list) -> None:
    """``value`` (parsed JSON) has the page's type ``tp``; every str met is recorded in
    ``found`` as (path, value) for the vocabulary check."""
    tp = tp.strip()
    if tp.endswith("| null"):
        if value is None:
            return
        tp = tp.removesuffix("| null").strip()
    assert value is not None, f"{path}: null, the page allows none"
    if tp.startswith("[") and tp.endswith("]"):
        assert isinstance(value, list), f"{path}: not an array"
        for i, v in enumerate(value):
            check_value(v, tp[1:-1], f"{path}[{i}]", layout, found)
    elif tp == "int":
        assert type(value) is int, f"{path}: {value!r} is not a JSON integer"
    elif tp == "float":
        assert type(value) in (int, float) or value in NON_FINITE, f"{path}: {value!r}"
    elif tp == "str":
        assert isinstance(value, str), f"{path}: {value!r} is not a string"
        found.append((path, value))
    elif tp.startswith("{str:") and tp.endswith("}"):
        assert isinstance(value, dict), f"{path}: not an object"
        for k, v in value.items():
            check_value(v, tp[5:-1], f"{path}.{k}", layout, found)
    elif tp in layout:
        assert isinstance(value, dict), f"{path}: not an object"
        keys = layout[tp]
        assert not set(value) - set(keys), f"{path}: keys the page does not list: " \
            f"{sorted(set(value) - set(keys))}"
        assert not set(keys) - set(value), f"{path}: documented keys missing: " \
            f"{sorted(set(keys) - set(value))}"
        for key, (key_tp, _) in keys.items():
            check_value(value[key], key_tp, f"{path}.{key}", layout, found)
    else:
        pytest.fail(f"{path}: the page's type {tp!r} is not of its grammar")


def read_report_as_the_doc_says(text: str) -> dict:
    """A wim/passage_report/3 document, checked against the page's table; returns it."""
    def bare(token: str) -> None:
        pytest.fail(f"bare {token} in the document")

    doc = json.loads(text, parse_constant=bare)
    assert next(iter(doc)) == "schema" and doc.pop("schema") == "wim/passage_report/3"
    layout = report_layout()
    found: list[tuple[str, str]] = []
    check_value(doc, "report", "report", layout, found)
    recs = {"axles": "axle", "bogies": "group", "vehicles": "group", "train": "group",
            "alarms": "alarm", "wheels": "wheel"}
    for path, word in found:
        *head, key = re.sub(r"\[\d+\]", "", path).split(".")
        rec = recs[head[-1]] if len(head) > 1 else "report"
        if key == "flags":  # [str]: the flag tables (a reader accepts others; ours are listed)
            words = set(_table_words("axle flag" if rec == "axle" else "passage flag"))
        else:
            words = doc_words(rec, key, layout[rec][key][1])
        assert words is None or _known(word, words), f"{path}: {word!r} is not among {words}"
    return doc


def test_the_page_states_the_unit_of_every_report_key_that_names_one():
    for rec, keys in report_layout().items():
        for key, (_, meaning) in keys.items():
            unit = next((u for s, u in UNITS.items() if key.endswith(s)), None)
            if unit is not None:
                assert re.search(rf"\((?:[^()]*?[ ,])?{re.escape(unit)}[),;]", meaning), \
                    f"{rec}.{key}: the page does not give its unit {unit}: {meaning}"


def _alarm_units() -> dict[str, set[str]]:
    """Alarm kind -> the units its row of the page's alarm-kind table allows."""
    return {re.fullmatch(r"`([^`]+)`", kind).group(1): set(re.findall(r"[^ ,]+", unit)) - {"or"}
            for kind, _, unit, _ in _page_table("alarm kind")}


def test_our_reports_read_with_a_reader_written_from_the_page(flat, flat_reports, cut_report):
    _, theirs, _ = flat_reports
    from wim_msgs_py.convert import report_to_msg

    doc = read_report_as_the_doc_says(report_to_msg(theirs).data)  # what wim/passages carries
    # what the rows' meanings say, on the measured report
    site = json.loads(impact_site_json(flat))
    rails = [r for r in ("left", "right") if any(b["rail"] == r
                                                 for b in site["impacts"]["bridges"])]
    axles, wheels = doc["axles"], doc["wheels"]
    assert doc["impact_status"] == "measured"
    assert [(w["axle_index"], w["rail"]) for w in wheels] == [
        (a["index"], r) for a in axles for r in rails]
    vehicles = {v["index"]: v["vehicle_id"] for v in doc["vehicles"]}
    for w in wheels:
        a = axles[w["axle_index"]]
        assert w["vehicle_index"] == a["vehicle_index"]
        assert w["vehicle_id"] == vehicles[a["vehicle_index"]]
        assert w["vehicle_axle"] == sum(b["vehicle_index"] == a["vehicle_index"]
                                        for b in axles[:a["index"]])
        assert w["static_load_n"] == a[f"{w['rail']}_n"]
        assert w["dynamic_ratio"] == pytest.approx(w["peak_force_n"] / w["static_load_n"])
        assert 0 <= w["coverage"] <= 1
        if w["wheel_class"] == "round":
            assert w["n_impacts"] == 0 and w["flat_length_m"] == "NaN"
    units = _alarm_units()
    by_subject = {f"vehicle {w['vehicle_id']} axle {w['vehicle_axle']} {w['rail']} wheel": w
                  for w in wheels}
    for a in doc["alarms"]:
        assert a["unit"] in units[a["kind"]], f"{a['kind']}: unit {a['unit']!r}"
        assert a["passage_id"] == doc["passage_id"]
        if a["kind"] == "wheel_flat":  # the value is the wheel's quantity in that unit
            w = by_subject[a["subject"]]
            quantity = {"N": "peak_force_n", "m": "flat_length_m", "1": "dynamic_ratio"}
            assert a["value"] == w[quantity[a["unit"]]]
    # each of a flat wheel's three quantities made the worst in turn: its unit is the page's
    from wim_estimator.alarms import FlatLimits, wheel_flat_alarms

    unit_words = doc_words("alarm", "unit", report_layout()["alarm"]["unit"][1])
    (w,) = [x for x in theirs.wheels if x.wheel_class == "flat"]
    for quantity, limits in (("peak_force_n", FlatLimits(peak_warn_n=1e3, peak_error_n=2e3)),
                             ("flat_length_m", FlatLimits(length_warn_m=1e-4,
                                                          length_error_m=2e-4)),
                             ("dynamic_ratio", FlatLimits(ratio_warn=1.01, ratio_error=1.02))):
        (a,) = wheel_flat_alarms([w], limits)
        assert a.unit in unit_words & units["wheel_flat"], a.unit
        assert (a.value, a.severity) == (getattr(w, quantity), "error")
    # a train seen but not weighed (the data end with it on the section)
    doc = read_report_as_the_doc_says(report_to_msg(cut_report).data)
    assert (doc["status"], doc["reason"], doc["impact_status"]) == (
        "not_weighed", "incomplete", "not_weighed")
    assert (doc["axles"], doc["bogies"], doc["vehicles"], doc["alarms"], doc["wheels"],
            doc["mode"]) == ([], [], [], [], [], "")
    assert [doc["train"]["load_n"], doc["speed_mps"], doc["fit_rms_n"],
            doc["fit_quality"]] == ["NaN"] * 4


@pytest.fixture(scope="module")
def cut_report(flat_reports, flat_config):
    """The foreign bag's train with the bag cut while the train is on the section."""
    import dataclasses

    from wim_estimator.cli import passages_of
    from wim_estimator.conditioning import ConditioningConfig
    from wim_estimator.estimate import fit_or_not_weighed

    rec = flat_reports[0]
    (end_ns,) = [d.stamp_ns for d in rec.detections if (d.head, d.axle_index) == ("entry", 2)]
    cut = dataclasses.replace(
        rec, blocks=tuple(b for b in rec.blocks if b.end_ns <= end_ns),
        strain_blocks=tuple(b for b in rec.strain_blocks if b.end_ns <= end_ns),
        detections=tuple(d for d in rec.detections if d.stamp_ns < end_ns))
    (p,) = passages_of(cut, ConditioningConfig())
    return fit_or_not_weighed(p, cut.site, flat_config).report


def test_the_simulators_bridges_read_what_the_page_says(flat):
    """Sign and scale of "The impact channels": gamma(x_a) - gamma(x_b) = F S / (I t G),
    positive under a wheel; at each bridge's middle, every wheel of the run reads its
    static load to within the track's dynamics (a round wheel on class-6 rail)."""
    rail = PAPER_TRACK["rail"]
    n_per_strain = rail["I_m4"] * rail["web_thickness_m"] * rail["G_pa"] / rail[
        "first_moment_m3"]
    assert n_per_strain == pytest.approx(1.608e8, rel=1e-3)  # the page's figure
    imp, t = flat.site.impacts, flat.truth
    for a in t.axles:
        for side, q in (("left", a.left_n), ("right", a.right_n)):
            read = []
            for i, b in enumerate(imp.bridges):
                if b.rail == side:
                    at_ns = a.stamp_ns + 0.5 * (b.x_a_m + b.x_b_m) / t.speed_mps * 1e9
                    k = round((at_ns - flat.start_ns) * imp.sample_rate_hz / 1e9)
                    read.append(flat.impact_samples[i, k] * n_per_strain / q)
            assert min(read) > 0.8 and max(read) < 1.2  # positive, about Q
            assert np.median(read) == pytest.approx(1.0, abs=0.06)


def test_the_pages_example_report_is_what_its_rules_make():
    """The example a stranger copies: it reads with the page's reader, and its alarms hold
    the wheel_flat alarm its wheels raise under the page's default limits."""
    from wim_estimator.alarms import wheel_flat_alarms
    from wim_msgs_py.jsoncodec import from_json
    from wim_msgs_py.records import PassageReport

    (text,) = [b for b in re.findall(r"```json\n(.*?)```", PAGE.read_text(), re.S)
               if b.startswith('{"schema":"wim/passage_report/3"')]
    read_report_as_the_doc_says(text)
    rep = from_json(PassageReport, text)
    flats = wheel_flat_alarms(rep.wheels, passage_id=rep.passage_id)
    assert flats and [a for a in rep.alarms if a.kind == "wheel_flat"] == list(flats)


def test_our_alarms_on_the_wire_read_as_the_page_says(flat_reports):
    """wim/alarms as the estimator node publishes a report's alarms, decoded with
    rosbags and read by the page's "Alarms" table alone."""
    from rclpy.serialization import serialize_message

    from wim_msgs_py.convert import alarms_to_msg

    _, rep, _ = flat_reports
    assert any(a.kind == "wheel_flat" for a in rep.alarms)
    store = get_typestore(Stores.ROS2_JAZZY)
    raw = serialize_message(alarms_to_msg(rep.alarms, site_id=rep.site_id,
                                          stamp_ns=rep.end_ns))
    msg = store.deserialize_cdr(raw, "diagnostic_msgs/msg/DiagnosticArray")
    assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == rep.end_ns
    level = {"ok": 0, "warn": 1, "error": 2}
    number = re.compile(r"[-+]?((\d+\.?\d*|\.\d+)([eE][-+]?\d+)?|inf|nan)")
    assert len(msg.status) == len(rep.alarms)
    for st, a in zip(msg.status, rep.alarms, strict=True):  # the report's order
        values = [(kv.key, kv.value) for kv in st.values]
        assert [k for k, _ in values] == ["value", "limit", "unit", "subject", "passage_id"]
        v = dict(values)
        assert (st.level, st.name, st.hardware_id, st.message) == (
            level[a.severity], f"wim/{rep.site_id}/{a.kind}", rep.site_id, a.message)
        assert number.fullmatch(v["value"]) and number.fullmatch(v["limit"])
        assert (float(v["value"]), float(v["limit"]), v["unit"], v["subject"],
                v["passage_id"]) == (a.value, a.limit, a.unit, a.subject, rep.passage_id)


def site_paths() -> dict[str, str]:
    """{path: type} of the page's wim/site_info/3 table (``channels[].name``,
    ``track.rail.E_pa``; a name written ``.x`` after a path is its sibling)."""
    out: dict[str, str] = {}
    for cell, tp, _ in _page_table("key", "### `wim/site_info/3` (`wim/site`, record "
                                          "`SiteInfo`)"):
        last = ""
        for name in re.findall(r"`([^`]+)`", cell):
            path = last.rsplit(".", 1)[0] + name if name.startswith(".") else name
            assert path not in out, f"{path} documented twice"
            out[path] = tp
            last = path
    return out


def read_site_as_the_doc_says(text: str) -> set[str]:
    """Check a wim/site_info/3 document against the page's table: every key it holds is
    documented with its type; returns the documented paths it holds."""
    doc = json.loads(text)
    assert next(iter(doc)) == "schema" and doc.pop("schema") == "wim/site_info/3"
    paths, seen = site_paths(), set()

    def walk(value: object, path: str) -> None:
        tp = paths.get(path)
        if isinstance(value, dict) and (tp is None or not tp.startswith("{")):
            if tp is not None:
                seen.add(path)
            for k, v in value.items():
                walk(v, f"{path}.{k}" if path else k)
            return
        if isinstance(value, list) and value and isinstance(value[0], dict):
            seen.add(path)
            for v in value:
                walk(v, f"{path}[]")
            return
        assert tp is not None, f"site: {path} is not documented"
        seen.add(path)
        check_value(value, tp, path, {}, [])

    for key, value in doc.items():
        walk(value, key)
    return seen


def test_our_site_reads_with_a_reader_written_from_the_page(flat_reports):
    """The site document our code emits (shear bridges and an explicit track: every
    documented key in use), key for key and type for type the page's table."""
    from wim_msgs_py.convert import site_to_msg

    rec, _, _ = flat_reports
    seen = read_site_as_the_doc_says(site_to_msg(rec.site).data)
    assert seen == set(site_paths())


def test_without_rfid_the_flat_wheel_is_named_by_its_axle_in_the_train(flat, estimate_flat,
                                                                       tmp_path):
    """No wim/train_info: the page's rules for a report without an RFID layout."""
    import dataclasses

    foreign_bag(dataclasses.replace(flat, vehicle_reads=()), tmp_path / "bag",
                site_text=impact_site_json(flat))
    _, rep = estimate_flat(tmp_path / "bag")
    ((axle, _, _, _, rail),) = _truth_flats(flat)
    assert "no_vehicle_layout" in rep.flags and rep.vehicles == ()
    assert {a.vehicle_index for a in rep.axles} == {0}
    assert all((w.vehicle_id, w.vehicle_axle) == ("", w.axle_index) for w in rep.wheels)
    assert [(w.axle_index, w.rail) for w in rep.wheels if w.wheel_class != "round"] == [
        (axle, rail)]
    assert [a.subject for a in rep.alarms if a.kind == "wheel_flat"] == [
        f"axle {axle} {rail} wheel"]


@pytest.mark.parametrize("off_ms", [-5, 5])
def test_strain_stamped_5_ms_off_the_counter_judges_every_wheel_the_same(
        flat_reports, flat_config, off_ms):
    """The page's clock tolerance ("Timing"): 5 ms is 0.1 m at 20 m/s, a quarter of a
    bridge's read length: every wheel keeps its class, a strike near the end of a read
    length may lose its top (a few % of the peak), and the flat's length stays within
    its own sigma."""
    import dataclasses

    from wim_estimator.cli import passages_of
    from wim_estimator.conditioning import ConditioningConfig
    from wim_estimator.estimate import fit_or_not_weighed

    rec, theirs, _ = flat_reports
    off = dataclasses.replace(rec, strain_blocks=tuple(
        dataclasses.replace(b, stamp_ns=b.stamp_ns + off_ms * 1_000_000)
        for b in rec.strain_blocks))
    (p,) = passages_of(off, ConditioningConfig())
    rep = fit_or_not_weighed(p, off.site, flat_config).report
    assert [w.wheel_class for w in rep.wheels] == [w.wheel_class for w in theirs.wheels]
    for a, b in zip(rep.wheels, theirs.wheels, strict=True):
        assert a.dynamic_ratio == pytest.approx(b.dynamic_ratio, rel=0.03)
        if b.wheel_class == "flat":
            assert abs(a.flat_length_m - b.flat_length_m) <= b.flat_length_std_m
