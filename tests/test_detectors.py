import math

import numpy as np
import pytest

from wim_model.simulate import Motion
from wim_sim.detectors import VehicleTag, axle_counter, rfid_reads

OFFSETS = np.array([1.62, 3.42, 8.62, 10.42, 13.66, 15.46, 20.66, 22.46])
HEADS = {"entry": -10.0, "exit": 15.4}


def times(dets, head):
    return np.array([d.stamp_ns for d in dets if d.head == head]) * 1e-9


def test_constant_speed_times_are_distance_over_speed():
    m = Motion(20.0, 0.0, -30.0)
    dets = axle_counter(OFFSETS, m, HEADS, jitter_s=0.0, rng=np.random.default_rng(0))
    for head, x in HEADS.items():
        expected = (x + 30.0 + OFFSETS) / 20.0
        np.testing.assert_allclose(times(dets, head), expected, atol=1e-9)
        assert [d.axle_index for d in dets if d.head == head] == list(range(8))
    stamps = [d.stamp_ns for d in dets]
    assert stamps == sorted(stamps)


def test_accelerating_train_satisfies_kinematics():
    m = Motion(5.0, 0.8, -30.0)
    dets = axle_counter(OFFSETS, m, HEADS, jitter_s=0.0, rng=np.random.default_rng(0))
    for head, x in HEADS.items():
        t = times(dets, head)
        # position of each axle at its detection time is the head
        pos = m.x_front0_m + 5.0 * t + 0.4 * t**2 - OFFSETS
        np.testing.assert_allclose(pos, x, atol=1e-7)


def test_braking_to_a_stop_loses_the_axles_that_never_arrive():
    v0, a = 10.0, -2.0  # stops after 25 m, at t = 5 s
    m = Motion(v0, a, -20.0)  # front stops at x = 5 m
    dets = axle_counter(
        OFFSETS, m, {"entry": -10.0, "exit": 4.0}, jitter_s=0.0, rng=np.random.default_rng(0)
    )
    # entry: axle reaches -10 if its stop position 5 - o >= -10, i.e. o <= 15
    assert len(times(dets, "entry")) == int(np.sum(OFFSETS <= 15.0))
    assert len(times(dets, "exit")) == int(np.sum(OFFSETS <= 1.0))
    t = times(dets, "entry")
    d = -10.0 + 20.0 + OFFSETS[: t.size]
    np.testing.assert_allclose(t, (v0 - np.sqrt(v0**2 + 2 * a * d)) / -a, atol=1e-9)
    assert np.all(t <= 5.0)


def test_start_from_rest():
    t = Motion(0.0, 0.5, 0.0).time_at(np.array([1.0, 4.0, -1.0]))
    np.testing.assert_allclose(t[:2], np.sqrt(2 * np.array([1.0, 4.0]) / 0.5))
    assert math.isnan(t[2])


def test_detections_after_the_recording_are_dropped():
    m = Motion(20.0, 0.0, -30.0)
    dets = axle_counter(OFFSETS, m, HEADS, jitter_s=0.0, rng=np.random.default_rng(0), t_end_s=2.0)
    assert all(d.stamp_ns <= 2e9 for d in dets)
    assert len(times(dets, "exit")) == int(np.sum((15.4 + 30 + OFFSETS) / 20 <= 2.0))


def test_jitter_statistics_and_start_epoch():
    offsets = np.arange(4000) * 2.0
    m = Motion(20.0, 0.0, -30.0)
    dets = axle_counter(
        offsets, m, {"entry": -10.0}, jitter_s=1e-4, rng=np.random.default_rng(11), start_ns=10**18
    )
    err = (np.array([d.stamp_ns for d in dets]) - 10**18) * 1e-9 - (20.0 + offsets) / 20.0
    assert abs(err.mean()) < 4 * 1e-4 / math.sqrt(err.size)
    assert err.std() == pytest.approx(1e-4, rel=0.05)


def test_rfid_one_read_per_vehicle_with_speed_error():
    tags = [
        VehicleTag(f"w{i}", "shimmns", 12.04, (1.62, 3.42, 8.62, 10.42), 12.04 * i)
        for i in range(3)
    ]
    m = Motion(15.0, 0.5, -40.0)
    reads = rfid_reads(tags, m, -20.0, speed_bias_pct=1.0, rng=np.random.default_rng(0))
    assert [r.position for r in reads] == [0, 1, 2]
    for r, tag in zip(reads, tags, strict=True):
        t = r.stamp_ns * 1e-9
        assert m.x_front0_m + 15 * t + 0.25 * t**2 - tag.front_offset_m == pytest.approx(
            -20.0, abs=1e-7
        )
        assert r.speed_mps == pytest.approx((15 + 0.5 * t) * 1.01, rel=1e-9)
        assert r.axle_offsets_m == tag.axle_offsets_m and r.vehicle_id == tag.vehicle_id
    noisy = rfid_reads(
        tags * 500,
        Motion(20.0, 0.0, -40.0),
        -20.0,
        speed_sigma_pct=2.0,
        rng=np.random.default_rng(1),
    )
    rel = np.array([r.speed_mps for r in noisy]) / 20.0 - 1
    assert rel.std() == pytest.approx(0.02, rel=0.1)
