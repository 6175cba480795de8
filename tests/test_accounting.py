"""Every train accounted for: a passage the estimator cannot trust is reported as not
weighed with its reason (never an exception, never silence), and wim-estimate reports
every passage and says in its exit code whether one was not weighed."""

import dataclasses
import json

import numpy as np
import pytest

from test_passage import HEADS, PAPER8, Train, V, make_site, run
from wim_estimator.alarms import evaluate
from wim_estimator.estimate import not_weighed_reason, report_passage
from wim_estimator.passage import passage_kinematics
from wim_msgs_py import jsoncodec
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import AxleDetection, PassageReport

SITE = make_site()


def stop_and_go(t_front_s, stop_at_s, stop_s, heads=HEADS):
    """Detections of a train at V whose front is at x = -30 m at ``t_front_s``, which
    stands still for ``stop_s`` from ``stop_at_s`` (s) and goes on."""
    out = []
    for head, x in heads.items():
        for i, off in enumerate(PAPER8):
            t = t_front_s + (x + 30.0 + off) / V
            if t >= stop_at_s:
                t += stop_s
            out.append(AxleDetection(stamp_ns=round(t * 1e9), head=head, axle_index=i))
    return sorted(out, key=lambda d: d.stamp_ns)


@dataclasses.dataclass(frozen=True)
class Given(Train):
    """A train whose detections are given."""

    dets: tuple = ()

    def detections(self, heads=HEADS):
        return list(self.dets)


def only(passages):
    assert len(passages) == 1
    return passages[0]


def test_a_train_that_stops_between_the_heads_and_goes_on_is_not_weighed_irregular_motion():
    train = Given(t_start_s=1.0, dets=tuple(stop_and_go(1.0, 2.6, 3.0)))
    p = only(run(SITE, [train], 12.0)[0])
    assert not_weighed_reason(p, SITE) is None  # the buffer saw a complete train...
    rep = report_passage(p, SITE)
    assert (rep.status, rep.reason) == ("not_weighed", "irregular_motion")  # ...not one motion
    assert rep.axles == () and np.isnan(rep.train.load_n)


def test_a_train_that_stops_longer_than_the_timeout_is_reported_stopped():
    train = Given(t_start_s=1.0, dets=tuple(stop_and_go(1.0, 2.6, 60.0)))
    first = run(SITE, [train], 20.0)[0][0]  # the counter goes quiet for a minute
    assert "timeout" in first.flags
    assert report_passage(first, SITE).reason == "stopped_over_section"


def test_a_train_whose_first_axles_were_missed_is_reported_started_mid_train():
    dets = [d for d in Train(t_start_s=1.0).detections() if d.stamp_ns > 2_300_000_000]
    p = only(run(SITE, [Given(t_start_s=1.0, dets=tuple(dets))], 8.0)[0])
    assert report_passage(p, SITE).reason == "started_mid_train"
    # one passage to the train's end: the section is clear when the exit head has
    # numbered the entry head's last axle, not when it has counted as many
    assert p.n_axles_counted("exit") == 8


def test_a_train_cut_by_the_end_of_the_data_is_reported_incomplete():
    p = only(run(SITE, [Train(t_start_s=1.0)], 3.0)[0])  # the data end with the train on
    assert "flushed" in p.flags
    assert report_passage(p, SITE).reason == "incomplete"


def faulty_head(head, drop=(), double=()):
    """The detections of a train whose ``head`` missed axles ``drop`` and counted axles
    ``double`` twice (0.2 ms apart), numbering what it saw from 0 as a head does."""
    dets = []
    for d in Train(t_start_s=1.0).detections():
        if d.head == head and d.axle_index in drop:
            continue
        dets.append(d)
        if d.head == head and d.axle_index in double:
            dets.append(dataclasses.replace(d, stamp_ns=d.stamp_ns + 200_000))
    dets.sort(key=lambda d: d.stamp_ns)
    own = [dataclasses.replace(d, axle_index=k)
           for k, d in enumerate(d for d in dets if d.head == head)]
    return tuple(sorted([*own, *(d for d in dets if d.head != head)],
                        key=lambda d: d.stamp_ns))


def test_an_entry_head_that_missed_an_axle_without_rfid_is_not_weighed():
    p = only(run(SITE, [Given(t_start_s=1.0, dets=faulty_head("entry", drop=(3,)))], 8.0)[0])
    # the heads' numbers no longer describe one motion, and nothing says which is right
    assert report_passage(p, SITE).reason == "irregular_motion"


@pytest.mark.parametrize(("head", "drop", "double", "wrong"), [
    ("entry", (3,), (), 1), ("entry", (7,), (), 1), ("exit", (0,), (), 1),
    ("entry", (), (5,), 1), ("exit", (2, 4), (), 2)])
def test_a_head_that_missed_or_doubled_axles_is_alarmed_and_the_train_weighed_from_the_rest(
        head, drop, double, wrong):
    sound = only(run(SITE, [Train(t_start_s=1.0, rfid=True)], 8.0)[0])
    faulty = only(run(SITE, [Given(t_start_s=1.0, rfid=True,
                                   dets=faulty_head(head, drop, double))], 8.0)[0])
    rep, ref = report_passage(faulty, SITE), report_passage(sound, SITE)
    assert (rep.status, ref.status) == ("weighed", "weighed")
    assert f"counter_fault:{head}:{wrong}" in rep.flags
    assert not any(f.startswith("counter_fault") for f in ref.flags)
    # the same motion as with a sound counter (the other head and the RFID place the train)
    kin, kin_ref = passage_kinematics(faulty, SITE), passage_kinematics(sound, SITE)
    t = np.linspace(0.0, 3.0, 31)
    np.testing.assert_allclose(kin.x_m(kin.t_s(sound.t0_ns) + t), kin_ref.x_m(t), atol=2e-3)
    assert len(rep.axles) == 8
    (alarm,) = [a for a in evaluate(rep) if a.kind == "counter_fault"]
    assert (alarm.subject, alarm.value, alarm.severity) == (f"counter head {head}", wrong, "warn")


def test_a_not_weighed_report_travels_and_must_say_why():
    p = only(run(SITE, [Train(t_start_s=1.0)], 3.0)[0])
    rep = report_passage(p, SITE)
    back = jsoncodec.from_json(PassageReport, jsoncodec.to_json(rep))
    assert (back.status, back.reason, back.flags) == (rep.status, rep.reason, rep.flags)
    with pytest.raises(RecordError, match=r"reason"):
        dataclasses.replace(rep, reason="")
    with pytest.raises(RecordError, match=r"status"):
        dataclasses.replace(rep, status="maybe")


def test_a_version_1_report_reads_as_weighed_and_may_not_carry_the_new_keys():
    p = only(run(SITE, [Train(t_start_s=1.0)], 3.0)[0])
    rep = dataclasses.replace(report_passage(p, SITE), status="weighed", reason="",
                              impact_status="no_impact_channels")
    doc = json.loads(jsoncodec.to_json(rep))
    assert doc["schema"] == "wim/passage_report/3"
    del doc["status"], doc["reason"], doc["impact_status"], doc["wheels"]
    old = jsoncodec.from_json(PassageReport, json.dumps({**doc, "schema": "wim/passage_report/1"}))
    assert (old.status, old.reason) == ("weighed", "")
    with pytest.raises(RecordError, match=r"passage_report\.status"):
        jsoncodec.from_json(PassageReport, json.dumps(
            {**doc, "schema": "wim/passage_report/1", "status": "weighed"}))
