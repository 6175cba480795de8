"""A counter head that misses an axle: alarmed, and the train weighed from the other head
and the RFID (the seed train against the simulator's truth); a train longer than its
RFID reads is not weighed; a detection at the edge of the window's judged part is its
axle's, whichever side of the edge the fitted crossing falls."""

import dataclasses

import numpy as np
import pytest

from wim_estimator.alarms import evaluate
from wim_estimator.cli import passages_of
from wim_estimator.conditioning import ConditioningConfig
from wim_estimator.estimate import EDGE_S, counter_faults, passage_kinematics, report_passage
from wim_sim.run import run_scenario
from wim_sim.scenario import load_scenario


@pytest.fixture(scope="module")
def run():
    return run_scenario(load_scenario("paper-8", overrides={"model": "a"}))


def renumbered(dets, head, drop):
    """``dets`` with ``head``'s detection of axle ``drop`` missing, the rest of that head
    numbered from 0 as a counter numbers what it saw."""
    own = [d for d in dets if d.head == head and d.axle_index != drop]
    own = [dataclasses.replace(d, axle_index=k) for k, d in enumerate(own)]
    return tuple(sorted([*own, *(d for d in dets if d.head != head)],
                        key=lambda d: d.stamp_ns))


def test_an_entry_head_missing_an_axle_is_alarmed_and_the_train_weighed_right(run):
    faulty = dataclasses.replace(run, detections=renumbered(run.detections, "entry", 3))
    (passage,) = passages_of(faulty, ConditioningConfig())
    rep = report_passage(passage, run.site)
    assert rep.status == "weighed" and "counter_fault:entry:1" in rep.flags
    true = np.array([a.load_n for a in run.truth.axles])
    err = np.array([a.load_n for a in rep.axles]) / true - 1
    assert len(rep.axles) == 8 and np.abs(err).max() < 0.015  # benchmark p95: 1.33 %
    alarms = evaluate(rep)
    assert [a.subject for a in alarms if a.kind == "counter_fault"] == ["counter head entry"]
    assert not [a for a in alarms if a.severity == "error"]  # the truth is under every limit


def test_a_train_longer_than_its_rfid_reads_is_not_weighed(run):
    # the second wagon's tag was not read: the reads describe 4 of the 8 axles
    reads = tuple(r for r in run.vehicle_reads if r.position == 0)
    (passage,) = passages_of(dataclasses.replace(run, vehicle_reads=reads),
                             ConditioningConfig())
    rep = report_passage(passage, run.site)
    assert (rep.status, rep.reason) == ("not_weighed", "counter_mismatch")


def test_a_detection_at_the_edge_of_the_window_is_its_axle_s_not_a_stray(run):
    """The window judged ends between an exit detection and its axle's fitted crossing
    (a jitter later): the detection is that axle's, not a stray after the train's last
    axle (a class 5, 30 m/s train through wim-sim was refused as counter_mismatch so)."""
    (passage,) = passages_of(run, ConditioningConfig())
    kin = passage_kinematics(passage, run.site)
    dets = passage.detections["exit"]
    seen = kin.t_s(np.array([d.stamp_ns for d in dets], dtype=np.int64))
    crossing = kin.time_at_s(run.site.counter_heads_x_m["exit"])[[d.axle_index for d in dets]]
    (later,) = np.nonzero(crossing > seen)[0][:1]  # an axle crossing after its detection
    edge_s = 0.5 * (seen[later] + crossing[later])
    end_ns = kin.t0_ns + round((edge_s + EDGE_S) * 1e9)
    cut = dataclasses.replace(passage, end_ns=end_ns)
    assert (cut.end_ns - kin.t0_ns) * 1e-9 - EDGE_S < crossing[later]  # judged: not its crossing
    assert counter_faults(cut, run.site, kin) == []
