"""A bag written by another library from docs/interfaces.md alone reads and estimates as ours.

The bag is built here with ``rosbags``' writer and serializer, every message
put together by hand from the layout the doc gives (no ``wim_msgs_py.convert``),
from the samples and events of the ideal twin ``paper-8-ideal``: under a
namespace, in blocks of another size, the channel columns in another order,
log times at reception rather than at the stamps, no QoS recorded.
"""

from __future__ import annotations

import json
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


@pytest.fixture(scope="module")
def ideal() -> SimRun:
    return run_scenario(load_scenario("paper-8-ideal"))


def _stamp(store: object, ns: int) -> object:
    return store.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def _header(store: object, ns: int, frame_id: str) -> object:
    return store.types["std_msgs/msg/Header"](stamp=_stamp(store, ns), frame_id=frame_id)


def site_json(run: SimRun) -> str:
    s = run.site
    return json.dumps({
        "schema": "wim/site_info/1", "site_id": "km_42",
        "channels": [{"name": c.name, "x_m": c.x_m, "rail": c.rail, "kind": c.kind,
                      "unit": c.unit, "range": c.range} for c in s.channels],
        "sample_rate_hz": s.sample_rate_hz,
        "sensor": {"bandwidth_hz": s.sensor.bandwidth_hz, "zeta": s.sensor.zeta},
        "counter_heads_x_m": s.counter_heads_x_m, "rfid_x_m": s.rfid_x_m,
        "track_preset": s.track_preset,
    })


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


def foreign_bag(run: SimRun, path: Path, site_text: str | None = None) -> Path:
    """The run as another library would write it following docs/interfaces.md (its
    site as ``site_text`` when given, else as a wim/site_info/1 document)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    rate = run.site.sample_rate_hz
    names = list(reversed(run.site.channel_names))  # any column order: readers go by name
    fields = [T["sensor_msgs/msg/PointField"](name=n, offset=8 * i, datatype=8, count=1)
              for i, n in enumerate(["t", *names])]
    msgs: list[tuple[int, str, str, object]] = []  # (log time, topic, type, message)
    cols = np.array([run.site.channel_names.index(n) for n in names])
    for k in range(0, run.samples.shape[1], BLOCK):
        x = run.samples[cols, k : k + BLOCK]
        n = x.shape[1]
        rows = np.empty((n, 1 + len(names)), dtype="<f8")
        rows[:, 0] = np.arange(n) / rate
        rows[:, 1:] = x.T
        stamp = run.start_ns + round(k * 1e9 / rate)
        cloud = T["sensor_msgs/msg/PointCloud2"](
            header=_header(store, stamp, "wim_site"), height=1, width=n, fields=fields,
            is_bigendian=False, point_step=8 * len(fields), row_step=8 * len(fields) * n,
            data=np.frombuffer(rows.tobytes(), dtype=np.uint8), is_dense=True)
        msgs.append((stamp + round(n * 1e9 / rate), "wim/load_cells/raw",
                     "sensor_msgs/msg/PointCloud2", cloud))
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
