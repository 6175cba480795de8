"""Trains that stop and go on, or turn back: the simulator's motion in closed form, and
a stop-and-go train over the cells weighed against the simulator's truth."""

import numpy as np
import pytest

from wim_estimator.cli import passages_of
from wim_estimator.conditioning import ConditioningConfig
from wim_estimator.estimate import report_passage
from wim_model.simulate import Motion
from wim_msgs_py.errors import RecordError
from wim_sim.detectors import axle_counter
from wim_sim.run import run_scenario
from wim_sim.scenario import load_scenario

OFFSETS = np.array([1.62, 3.42, 8.62, 10.42])


def test_a_stop_and_go_motion_brakes_stands_and_moves_off_continuously():
    m = Motion(8.0, -1.0, -20.0, stop_s=5.0, restart_accel_mps2=0.5)
    assert (m.stop_time_s, m.go_time_s, m.stop_x_m) == (8.0, 13.0, 12.0)  # 64 / 2 = 32 m
    t = np.array([4.0, 8.0, 10.0, 13.0, 15.0])
    np.testing.assert_allclose(m.front_m(t), [4.0, 12.0, 12.0, 12.0, 13.0])
    np.testing.assert_allclose(m.speed_at(t), [4.0, 0.0, 0.0, 0.0, 1.0])
    # time_at inverts front_m before and after the stand
    x = np.array([-10.0, 11.9, 12.5, 40.0])
    np.testing.assert_allclose(m.front_m(m.time_at(x)), x, atol=1e-9)
    assert m.time_at(12.5) > m.go_time_s


def test_a_reversing_train_is_counted_again_on_its_way_back():
    m = Motion(8.0, -1.0, -20.0, stop_s=5.0, restart_accel_mps2=-0.5)  # front stands at 12
    heads = {"entry": -10.0, "exit": 15.4}
    dets = axle_counter(OFFSETS, m, heads, jitter_s=0.0, rng=np.random.default_rng(0))
    entry = [d for d in dets if d.head == "entry"]
    assert [d.axle_index for d in entry] == list(range(8))  # 4 in, 4 back out
    assert not [d for d in dets if d.head == "exit"]  # it never got there
    t = np.array([d.stamp_ns for d in entry]) * 1e-9
    np.testing.assert_allclose(m.front_m(t[:4]) - OFFSETS, -10.0, atol=1e-6)
    np.testing.assert_allclose(m.front_m(t[4:]) - OFFSETS[::-1], -10.0, atol=1e-6)
    assert np.all(m.speed_at(t[4:]) < 0)


def test_a_stand_needs_a_braking_train_that_moves_off():
    with pytest.raises(RecordError, match=r"motion\.stop_s"):
        Motion(8.0, 0.0, -20.0, stop_s=5.0, restart_accel_mps2=0.5)
    with pytest.raises(RecordError, match=r"motion\.stop_s"):
        Motion(8.0, -1.0, -20.0, stop_s=5.0)


@pytest.mark.parametrize("stop_x_m", [16.0, -3.0])  # wagon 2 on the cells; before them
def test_a_stop_and_go_train_is_weighed_within_the_benchmarks_accuracy(stop_x_m):
    # the shipped paper-8-stop (the benchmark's disturbances), model (a), a 5 s stand
    accel = -8.0**2 / (2 * (stop_x_m + 25.0))  # front from -25 m to the stand
    run = run_scenario(load_scenario("paper-8-stop", overrides={
        "model": "a", "motion.stop_s": 5.0, "motion.accel_mps2": accel}))
    (passage,) = passages_of(run, ConditioningConfig())
    rep = report_passage(passage, run.site)
    assert rep.status == "weighed" and "stop_and_go" in rep.flags
    true = np.array([a.load_n for a in run.truth.axles])
    err = np.array([a.load_n for a in rep.axles]) / true - 1
    # the benchmark's per-train max axle error p95 is 1.33 %, its train rms 0.19 %
    assert np.abs(err).max() < 0.015
    assert abs(rep.train.load_n / true.sum() - 1) < 0.005


def test_a_reversing_train_is_reported_reversed_once():
    run = run_scenario(load_scenario("paper-8-reverse", overrides={
        "model": "a", "motion.stop_s": 2.0}))
    passages = passages_of(run, ConditioningConfig())
    assert [report_passage(p, run.site).reason for p in passages] == ["reversed"]
