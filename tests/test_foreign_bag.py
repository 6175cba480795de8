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


def foreign_bag(run: SimRun, path: Path) -> Path:
    """The run as another library would write it following docs/interfaces.md."""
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
    msgs.append((run.start_ns, "wim/site", "std_msgs/msg/String", String(data=site_json(run))))
    msgs.append((run.start_ns, "wim/truth", "std_msgs/msg/String", String(data=truth_json(run))))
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
