"""The scripts of examples/, each run as a user runs it, over DDS."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import PYTHON, wait_until

from wim_estimator import cli
from wim_estimator.conditioning import ConditioningConfig
from wim_estimator.estimate import EstimatorConfig
from wim_msgs_py import convert, topics
from wim_msgs_py.bag import BagReader

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
T = 9.80665 * 1000.0


@pytest.mark.timeout(120)
def test_listener_prints_passages_and_alarms(procs, listener):
    _, reports = cli.run(ROOT / "bags" / "paper-8", EstimatorConfig(), ConditioningConfig())
    (report,) = reports
    assert report.alarms, "paper-8's 22 t axles warn"
    procs.start("listen", [str(EXAMPLES / "listen_passages.py"), "--count", "1"])
    pub = listener.publisher(topics.PASSAGES.name, topics.PASSAGES.msg_class(),
                             topics.PASSAGES.qos_profile())
    alarms = listener.publisher(topics.ALARMS.name, topics.ALARMS.msg_class(),
                                topics.ALARMS.qos_profile())
    listener.wait_for_subscribers(topics.PASSAGES.name, 1, timeout_s=30)
    listener.wait_for_subscribers(topics.ALARMS.name, 1, timeout_s=30)
    pub.publish(convert.report_to_msg(report))
    alarms.publish(convert.alarms_to_msg(report.alarms, site_id=report.site_id,
                                         stamp_ns=report.end_ns))
    assert procs.wait("listen", 30) == 0, procs.log("listen")
    out = procs.log("listen")
    assert f"passage {report.passage_id}: {report.speed_mps * 3.6:.1f} km/h, 8 axles, " \
           f"{report.train.load_n / T:.2f} t" in out
    for v in report.vehicles:
        assert f"vehicle {v.index} {v.vehicle_id}: {v.load_n / T:.2f} t" in out
    for a in report.alarms:
        assert f"ALARM {a.severity} {a.kind}: {a.message}" in out


@pytest.mark.timeout(120)
def test_driver_skeleton_publishes_the_contract(procs, listener):
    for t in (topics.SITE, topics.RAW_BLOCKS, topics.AXLE_COUNTER):
        listener.subscribe(t.name, t.msg_class(), t.qos_profile())
    n = 30
    procs.start("driver", [str(EXAMPLES / "acquisition_driver.py"), "--blocks", str(n),
                           "--wait-for-subscribers", "1"])
    assert procs.wait("driver", 60) == 0, procs.log("driver")
    wait_until(lambda: len(listener.got(topics.RAW_BLOCKS.name)) >= n, 10, "the blocks")
    (site_msg,) = listener.got(topics.SITE.name)
    site = convert.site_from_msg(site_msg)  # validated as the nodes validate it
    blocks = [convert.block_from_msg(m, channels=site.channel_names)
              for m in listener.got(topics.RAW_BLOCKS.name)]
    assert len(blocks) == n
    assert all(b.rate_hz == site.sample_rate_hz and b.data.shape == (10, 100) for b in blocks)
    stamps = np.array([b.stamp_ns for b in blocks])
    np.testing.assert_allclose(np.diff(stamps), 1e8, atol=1)  # contiguous: 100 samples a block
    dets = [convert.detection_from_msg(m) for m in listener.got(topics.AXLE_COUNTER.name)]
    assert sorted((d.head, d.axle_index) for d in dets) == sorted(
        (h, i) for h in ("entry", "exit") for i in range(4))
    assert all(stamps[0] <= d.stamp_ns < stamps[-1] + 1e8 for d in dets)
    # the first axle reaches cell j 0.6 m / 20 m/s = 30 ms (samples) after cell j-1
    data = np.concatenate([b.data for b in blocks], axis=1)
    first = (data > 20e3).argmax(axis=1)
    np.testing.assert_allclose(np.diff(first), 30, atol=2)


@pytest.mark.timeout(240)
def test_replay_compare_finds_the_recorded_reports_again(ros_env, tmp_path):
    bag = tmp_path / "bag"
    made = subprocess.run([PYTHON, "-m", "wim_estimator.pipeline", "paper-8", "--once",
                           "--record", str(bag)], env=ros_env, capture_output=True, text=True,
                          timeout=150)
    assert made.returncode == 0, made.stderr
    assert "/wim/passages" in BagReader(bag).topics
    done = subprocess.run([PYTHON, str(EXAMPLES / "replay_compare.py"), str(bag)],
                          env=ros_env, capture_output=True, text=True, timeout=150)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "8 axles, largest difference" in done.stdout and "(ok 0.1 %)" in done.stdout
