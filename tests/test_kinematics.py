
import numpy as np
import pytest

from wim_estimator.errors import KinematicsError
from wim_estimator.kinematics import fit_kinematics, train_layout
from wim_model.simulate import Motion
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import AxleDetection, VehicleRead
from wim_sim.detectors import axle_counter

HEADS = {"entry": -10.0, "exit": 15.4}
WAGON = np.array([1.62, 3.42, 8.62, 10.42])
PAPER8 = np.concatenate([WAGON, WAGON + 12.04])


def detections(motion, offsets=PAPER8, jitter_s=0.0, seed=0, heads=HEADS):
    rng = np.random.default_rng(seed)
    return axle_counter(offsets, motion, heads, jitter_s=jitter_s, rng=rng)


def true_positions(motion, offsets, t_s):
    x_front = motion.x_front0_m + motion.speed_mps * t_s + 0.5 * motion.accel_mps2 * t_s**2
    return x_front[None, :] - np.asarray(offsets)[:, None]


@pytest.mark.parametrize("accel", [0.0, 0.6, -0.8])
def test_exact_detections_give_the_closed_form_motion_with_rfid_offsets(accel):
    m = Motion(speed_mps=20.0, accel_mps2=accel, x_front0_m=-30.0)
    kin = fit_kinematics(detections(m), HEADS, axle_offsets_m=PAPER8, t0_ns=0)
    assert kin.offsets_source == "rfid"
    assert kin.x0_m == pytest.approx(-30.0, abs=1e-6)
    assert kin.v0_mps == pytest.approx(20.0, abs=1e-6)
    assert kin.accel_mps2 == pytest.approx(accel, abs=1e-6)
    t = np.linspace(0.0, 3.0, 7)
    np.testing.assert_allclose(kin.x_m(t), true_positions(m, PAPER8, t), atol=1e-6)
    assert kin.rms_residual_s < 1e-9


@pytest.mark.parametrize("accel", [0.0, 0.6, -0.8])
def test_without_offsets_the_spacings_are_inferred(accel):
    m = Motion(speed_mps=15.0, accel_mps2=accel, x_front0_m=-25.0)
    kin = fit_kinematics(detections(m), HEADS, t0_ns=0)
    assert kin.offsets_source == "counter"
    np.testing.assert_allclose(kin.offsets_m, PAPER8 - PAPER8[0], atol=1e-6)
    assert kin.accel_mps2 == pytest.approx(accel, abs=1e-6)
    t = np.linspace(0.5, 2.5, 5)
    np.testing.assert_allclose(kin.x_m(t), true_positions(m, PAPER8, t), atol=1e-6)


def test_speed_at_the_section_is_the_true_one_when_braking():
    m = Motion(speed_mps=20.0, accel_mps2=-1.0, x_front0_m=-30.0)
    kin = fit_kinematics(detections(m), HEADS, axle_offsets_m=PAPER8, t0_ns=0, section_x_m=2.7)
    # time each axle reaches 2.7 m, then v = v0 + a t (closed form)
    d = 2.7 + PAPER8 + 30.0
    t = (-20.0 + np.sqrt(400.0 - 2.0 * d)) / -1.0
    np.testing.assert_allclose(kin.time_at_s(2.7), t, atol=1e-7)
    np.testing.assert_allclose(kin.axle_speeds_mps(2.7), 20.0 - t, atol=1e-6)
    assert kin.section_speed_mps == pytest.approx(np.mean(20.0 - t), abs=1e-6)


def test_time_at_is_the_inverse_of_x():
    m = Motion(speed_mps=12.0, accel_mps2=0.4, x_front0_m=-20.0)
    kin = fit_kinematics(detections(m), HEADS, axle_offsets_m=PAPER8)
    t = kin.time_at_s(1.2)
    x = np.array([kin.x_m(ti)[i, 0] for i, ti in enumerate(t)])
    np.testing.assert_allclose(x, 1.2, atol=1e-9)


def test_a_braking_train_that_stops_short_never_reaches():
    m = Motion(speed_mps=5.0, accel_mps2=-1.0, x_front0_m=-30.0)  # stops after 12.5 m
    kin = fit_kinematics(detections(m, heads={"a": -29.0, "b": -25.0, "c": -20.0}),
                         {"a": -29.0, "b": -25.0, "c": -20.0}, axle_offsets_m=PAPER8)
    assert np.all(np.isnan(kin.time_at_s(10.0)))


def test_jitter_errors_scale_with_the_jitter_and_match_the_reported_std():
    m = Motion(speed_mps=20.0, accel_mps2=0.0, x_front0_m=-30.0)
    rms = {}
    for jitter in (1e-4, 1e-3):
        errs, stds = [], []
        for seed in range(200):
            kin = fit_kinematics(detections(m, jitter_s=jitter, seed=seed), HEADS,
                                 axle_offsets_m=PAPER8, t0_ns=0, accel=False, section_x_m=2.7)
            errs.append(kin.section_speed_mps - 20.0)
            stds.append(kin.section_speed_std_mps)
        rms[jitter] = float(np.sqrt(np.mean(np.square(errs))))
        # the reported standard error describes the scatter (within sampling error)
        assert 0.7 < rms[jitter] / float(np.sqrt(np.mean(np.square(stds)))) < 1.3
    assert 8.0 < rms[1e-3] / rms[1e-4] < 12.0


def test_more_axles_give_a_better_speed():
    m = Motion(speed_mps=20.0, accel_mps2=0.0, x_front0_m=-30.0)
    long_train = np.concatenate([PAPER8 + 24.08 * k for k in range(8)])  # 64 axles
    rms = []
    for offs in (PAPER8, long_train):
        errs = [fit_kinematics(detections(m, offs, 1e-3, seed), HEADS, axle_offsets_m=offs,
                               accel=False).v0_mps - 20.0 for seed in range(100)]
        rms.append(np.sqrt(np.mean(np.square(errs))))
    # speed from heads 25.4 m apart: error ~ 1/sqrt(n) times the time spread
    assert rms[1] < rms[0] / 2.0


def test_a_missing_detection_costs_nothing_with_exact_times():
    m = Motion(speed_mps=18.0, accel_mps2=0.5, x_front0_m=-30.0)
    dets = [d for d in detections(m) if not (d.head == "exit" and d.axle_index == 5)]
    for offsets in (PAPER8, None):
        kin = fit_kinematics(dets, HEADS, axle_offsets_m=offsets, t0_ns=0)
        t = np.linspace(0.5, 2.5, 5)
        np.testing.assert_allclose(kin.x_m(t), true_positions(m, PAPER8, t), atol=1e-5)
        assert kin.det_axle.size == 15


def test_residuals_point_at_a_wrong_detection():
    m = Motion(speed_mps=20.0, accel_mps2=0.0, x_front0_m=-30.0)
    dets = detections(m)
    bad = next(i for i, d in enumerate(dets) if d.head == "exit" and d.axle_index == 3)
    dets[bad] = AxleDetection(stamp_ns=dets[bad].stamp_ns + 5_000_000, head="exit", axle_index=3)
    kin = fit_kinematics(dets, HEADS, axle_offsets_m=PAPER8, accel=False)
    worst = int(np.argmax(np.abs(kin.residuals_s)))
    assert (kin.det_head[worst], int(kin.det_axle[worst])) == ("exit", 3)
    assert kin.residuals_s[worst] > 0  # measured later than predicted


def test_adjusted_shifts_time_and_scales_speed():
    m = Motion(speed_mps=20.0, accel_mps2=0.3, x_front0_m=-30.0)
    kin = fit_kinematics(detections(m), HEADS, axle_offsets_m=PAPER8, t0_ns=0, section_x_m=2.7)
    t = np.linspace(0.0, 3.0, 11)
    np.testing.assert_allclose(kin.adjusted(dt_s=0.01).x_m(t + 0.01), kin.x_m(t), atol=1e-9)
    fast = kin.adjusted(speed_factor=1.02)
    np.testing.assert_allclose(fast.speed_mps(t), 1.02 * kin.speed_mps(t), rtol=1e-12)
    t_mid = np.mean(kin.time_at_s(2.7))
    assert fast.x_ref_m(t_mid) == pytest.approx(kin.x_ref_m(t_mid), abs=1e-9)


def test_single_head_needs_offsets_or_a_speed_hint():
    m = Motion(speed_mps=20.0, accel_mps2=0.0, x_front0_m=-30.0)
    entry_only = [d for d in detections(m) if d.head == "entry"]
    with pytest.raises(KinematicsError, match="do not determine"):
        fit_kinematics(entry_only, HEADS)
    kin = fit_kinematics(entry_only, HEADS, speed_hint_mps=20.0, t0_ns=0)
    assert "speed_from_hint" in kin.flags
    t = np.array([1.0, 2.0])
    np.testing.assert_allclose(kin.x_m(t), true_positions(m, PAPER8, t), atol=1e-6)
    kin = fit_kinematics(entry_only, HEADS, axle_offsets_m=PAPER8, t0_ns=0)
    assert kin.v0_mps == pytest.approx(20.0, abs=1e-6)


def test_bad_input_is_named():
    with pytest.raises(KinematicsError):
        fit_kinematics([], HEADS)
    with pytest.raises(RecordError, match=r"detection\.head"):
        fit_kinematics([AxleDetection(stamp_ns=0, head="middle", axle_index=0)], HEADS)
    dets = [AxleDetection(stamp_ns=k, head="entry", axle_index=i)
            for k, i in ((0, 0), (10**8, 2))]
    with pytest.raises(KinematicsError, match=r"axles \[1\]"):
        fit_kinematics(dets, HEADS, speed_hint_mps=10.0)


def test_offsets_that_do_not_cover_the_detections_are_ignored():
    m = Motion(speed_mps=20.0, accel_mps2=0.0, x_front0_m=-30.0)
    kin = fit_kinematics(detections(m), HEADS, axle_offsets_m=WAGON)
    assert "rfid_offsets_ignored" in kin.flags and kin.offsets_source == "counter"


def read(position, offsets, length=12.04, vid=None):
    return VehicleRead(stamp_ns=position, vehicle_id=vid or f"v{position}", vehicle_type="Shimmns",
                       position=position, length_m=length, axle_offsets_m=tuple(offsets),
                       speed_mps=20.0)


def test_train_layout_chains_vehicles_and_groups_bogies():
    lay = train_layout([read(1, WAGON), read(0, WAGON)])
    np.testing.assert_allclose(lay.offsets_m, PAPER8)
    assert lay.vehicle_of_axle.tolist() == [0, 0, 0, 0, 1, 1, 1, 1]
    assert lay.bogie_of_axle.tolist() == [0, 0, 1, 1, 2, 2, 3, 3]
    assert lay.vehicle_ids == ("v0", "v1")
    with pytest.raises(RecordError, match=r"vehicle_reads\.position"):
        train_layout([read(0, WAGON), read(2, WAGON)])


def renumbered(dets):
    """Each head numbers the axles it saw itself, as a counter does."""
    out, count = [], {}
    for d in sorted(dets, key=lambda d: d.stamp_ns):
        i = count.get(d.head, 0)
        count[d.head] = i + 1
        out.append(AxleDetection(stamp_ns=d.stamp_ns, head=d.head, axle_index=i))
    return out


@pytest.mark.parametrize("offsets", [PAPER8, None])
def test_a_head_that_missed_an_axle_is_renumbered_by_time(offsets):
    m = Motion(speed_mps=20.0, accel_mps2=0.4, x_front0_m=-30.0)
    dets = renumbered(d for d in detections(m) if not (d.head == "exit" and d.axle_index == 3))
    assert [d.axle_index for d in dets if d.head == "exit"] == list(range(7))
    kin = fit_kinematics(dets, HEADS, axle_offsets_m=offsets, t0_ns=0, speed_hint_mps=20.0)
    assert "detections_reassociated" in kin.flags
    t = np.linspace(0.5, 2.5, 5)
    np.testing.assert_allclose(kin.x_m(t), true_positions(m, PAPER8, t), atol=1e-5)
    # without re-numbering, the shifted indices break the fit
    naive = fit_kinematics(dets, HEADS, axle_offsets_m=offsets, t0_ns=0, associate=False)
    assert naive.rms_residual_s > 1e-3


def test_a_spurious_detection_is_left_out():
    m = Motion(speed_mps=20.0, accel_mps2=0.0, x_front0_m=-30.0)
    dets = detections(m)
    extra = AxleDetection(stamp_ns=dets[-1].stamp_ns + 400_000_000, head="exit", axle_index=8)
    kin = fit_kinematics(renumbered([*dets, extra]), HEADS, axle_offsets_m=PAPER8, t0_ns=0)
    assert "detections_unmatched" in kin.flags
    assert kin.det_axle.size == 16 and kin.rms_residual_s < 1e-9


@pytest.mark.parametrize("stop_x_m", [16.0, -3.0, 30.0])  # on the cells, before, beyond
def test_a_stop_and_go_train_is_placed_by_both_sides_of_its_stand(stop_x_m):
    v0 = 8.0
    m = Motion(v0, -v0 * v0 / (2 * (stop_x_m + 25.0)), -25.0, stop_s=20.0,
               restart_accel_mps2=0.3)
    kin = fit_kinematics(detections(m, jitter_s=1e-4, seed=1), HEADS, axle_offsets_m=PAPER8,
                         t0_ns=0)
    assert "stop_and_go" in kin.flags and kin.stops
    assert kin.stop_x_m == pytest.approx(stop_x_m, abs=0.01)
    assert kin.stop_t_s == pytest.approx(m.stop_time_s, abs=0.01)
    assert kin.go_t_s == pytest.approx(m.go_time_s, abs=0.01)
    t = np.linspace(0.0, m.go_time_s + 12.0, 400)
    np.testing.assert_allclose(kin.x_ref_m(t), m.front_m(t), atol=0.01)
    np.testing.assert_allclose(kin.speed_mps(t), m.speed_at(t), atol=0.01)
    # time_at_s inverts x_ref_m on both sides of the stand
    x_before, x_after = kin.stop_x_m - PAPER8[0] - 2.0, kin.stop_x_m - PAPER8[0] + 3.0
    t_before, t_after = kin.time_at_s(x_before)[0], kin.time_at_s(x_after)[0]
    assert t_before < kin.stop_t_s < kin.go_t_s < t_after
    assert kin.x_ref_m(t_before) - PAPER8[0] == pytest.approx(x_before, abs=1e-9)
    assert kin.x_ref_m(t_after) - PAPER8[0] == pytest.approx(x_after, abs=1e-9)


def test_without_rfid_offsets_a_stop_and_go_train_is_not_fitted_as_one():
    m = Motion(8.0, -64.0 / 82.0, -25.0, stop_s=20.0, restart_accel_mps2=0.3)
    kin = fit_kinematics(detections(m), HEADS, t0_ns=0)
    assert not kin.stops and np.abs(kin.residuals_m).max() > 0.3  # irregular: not weighed
