"""Wheel flats over DDS: the sim node's impact channels (``wim/rail_strain/raw``) through
the real conditioning and estimator processes give one ``wheel_flat`` alarm on
``wim/alarms`` naming the vehicle, axle and side of the flat wheel, and none for the
round wagon behind it; the bag recorded of that run, estimated offline, says the same."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import yaml
from conftest import wait_until

from wim_msgs_py import convert, topics
from wim_msgs_py.records import SampleBlock
from wim_sim.scenario import load_scenario

SIM_TIME = ["-p", "use_sim_time:=true"]
FLAT_WAGON = "31 80 4716 001-5"
ROUND_WAGON = "31 80 4716 002-3"
FLAT_SUBJECT = f"vehicle {FLAT_WAGON} axle 2 right wheel"


def two_wagons(tmp_path):
    """flat-1 with a round loaded Shimmns coupled behind the flat one."""
    doc = yaml.safe_load(load_scenario("flat-1").to_yaml())
    doc["train"]["vehicles"].append({"type": "shimmns", "id": ROUND_WAGON, "load": "loaded"})
    path = tmp_path / "two-wagons.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _estimator_value(listener, key):
    """The latest value of ``key`` in the estimator's /diagnostics status (-1: none yet)."""
    for msg in reversed(listener.got(topics.DIAGNOSTICS.name)):
        for status in msg.status:
            if status.name.endswith("/estimator"):
                values = {kv.key: kv.value for kv in status.values}
                if key in values:
                    return int(values[key])
    return -1


def flat_alarms(alarms):
    return [(a.severity, a.subject) for a in alarms if a.kind == "wheel_flat"]


def test_a_flat_wheel_alarms_on_the_wire_and_the_recorded_bag_says_the_same(
        procs, listener, tmp_path):
    scenario = two_wagons(tmp_path)
    for t in (topics.PASSAGES, topics.ALARMS, topics.DIAGNOSTICS):
        listener.subscribe(t.name, t.msg_class(), t.qos_profile())
    bag = tmp_path / "bag"
    procs.start("rec", ["-m", "wim_msgs_py.recorder", "--out", str(bag), "--all-wim",
                        "--discovery-interval", "0.2"])
    procs.start("cond", ["-m", "wim_estimator.conditioning_node", "--ros-args", *SIM_TIME,
                         "-p", "wait_for_subscribers:=2"])
    procs.start("est", ["-m", "wim_estimator.estimator_node", "--ros-args", *SIM_TIME,
                        "-p", "diagnostics_period_s:=0.2"])
    listener.wait_for_publishers(topics.PASSAGES.name, 1)
    listener.wait_for_publishers(topics.ALARMS.name, 1)
    # The RFID reads must reach the estimator before its train is weighed, or the flat's
    # alarm names the axle, not the wagon. The sim counts only its writers' matches, so it
    # also waits for this test's own train_info reader, which subscribes once the
    # estimator's diagnostics say its reader has matched. And the clock runs at 1x: a
    # read's packet lost to a full socket buffer while the stream starts is repaired at
    # the writer's next heartbeat (Fast DDS: 3 s), and at 5x the train was weighed 1.3 s
    # after its reads (seen: matched both ways, no read taken, the recorder had both);
    # in the field the reader stands seconds upstream of the zone.
    params = [f"scenario:={scenario}", "wait_for_subscribers.raw_blocks:=2",
              "wait_for_subscribers.axle_counter:=3", "wait_for_subscribers.train_info:=3",
              "wait_for_subscribers.truth:=1", "wait_for_subscribers.rail_strain:=2",
              "wait_for_subscribers.settle_s:=2.0", "wait_for_subscribers.timeout_s:=120.0",
              "speedup:=1.0", "tail_s:=25.0"]  # the clock runs on: the timers with it
    procs.start("sim", ["-m", "wim_sim.node", "--ros-args",
                        *[a for p in params for a in ("-p", p)]])
    wait_until(lambda: _estimator_value(listener, "publishers.vehicle") >= 1, 60,
               "the estimator's RFID reader matched")
    listener.subscribe(topics.TRAIN_INFO.name, topics.TRAIN_INFO.msg_class(),
                       topics.TRAIN_INFO.qos_profile())
    wait_until(lambda: listener.got(topics.PASSAGES.name), 150, "the train's report")
    (report,) = [convert.report_from_msg(m) for m in listener.got(topics.PASSAGES.name)]
    assert report.status == "weighed" and report.impact_status == "measured"
    wait_until(lambda: listener.got(topics.ALARMS.name), 10, "the train's alarms")
    on_wire = [a for m in listener.got(topics.ALARMS.name) for a in convert.alarms_from_msg(m)]
    (flat,) = flat_alarms(on_wire)
    assert flat[1] == FLAT_SUBJECT and flat_alarms(report.alarms) == [flat]
    by_wagon = {w.vehicle_id: {x.wheel_class for x in report.wheels
                               if x.vehicle_id == w.vehicle_id} for w in report.wheels}
    assert by_wagon == {FLAT_WAGON: {"round", "flat"}, ROUND_WAGON: {"round"}}
    bad_blocks_are_counted_and_the_estimator_goes_on(listener, procs)
    assert procs.wait("sim", 60) == 0, procs.log("sim")
    procs.stop("est")
    procs.stop("cond")
    assert procs.stop("rec") == 0, procs.log("rec")
    offline = subprocess.run([sys.executable, "-m", "wim_estimator.cli", str(bag), "--json",
                              "--quiet"], env=procs.env, capture_output=True, text=True,
                             timeout=120)
    assert offline.returncode == 0, offline.stderr
    (again,) = json.loads(offline.stdout)["passages"]
    assert again["passage_id"] == report.passage_id
    assert [(a["severity"], a["subject"]) for a in again["alarms"]
            if a["kind"] == "wheel_flat"] == [flat]
    assert [w["wheel_class"] for w in again["wheels"]] == [w.wheel_class for w in report.wheels]


def _rejected_strain(listener) -> int:
    latest = {}
    for msg in listener.got(topics.DIAGNOSTICS.name):
        for st in msg.status:
            for kv in st.values:
                if kv.key == "rejected.strain_block":
                    latest[st.name] = int(kv.value)
    return sum(latest.values())


def bad_blocks_are_counted_and_the_estimator_goes_on(listener, procs):
    """A strain block of other channels and one claiming 2 s of samples (the limit is
    1 s) are refused, counted on /diagnostics, and the node lives on."""
    imp = _impacts()
    pub = listener.publisher(topics.RAIL_STRAIN.name, topics.RAIL_STRAIN.msg_class(),
                             topics.RAIL_STRAIN.qos_profile())
    listener.wait_for_subscribers(topics.RAIL_STRAIN.name, 2)
    names = imp.channel_names
    pub.publish(convert.block_to_msg(SampleBlock(0, 10_000.0, ("x", *names[1:]),
                                                 np.zeros((len(names), 10)))))
    huge = convert.block_to_msg(SampleBlock(0, 10_000.0, names, np.zeros((len(names), 10))))
    huge.width, huge.row_step = 20_000, 20_000 * huge.point_step  # 2 s claimed: refused unread
    pub.publish(huge)
    wait_until(lambda: _rejected_strain(listener) >= 2, 20, "2 strain blocks rejected")
    assert procs.poll_alive("est")
    counted = {kv.key: kv.value for m in listener.got(topics.DIAGNOSTICS.name)
               for st in m.status for kv in st.values if kv.key.startswith("wheels.")}
    assert counted == {"wheels.measured": "1"}


def _impacts():
    from wim_sim.run import impact_channels

    return impact_channels(load_scenario("flat-1"))
