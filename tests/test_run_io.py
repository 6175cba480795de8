import csv
import itertools
import json

import numpy as np
import pytest

from wim_msgs_py.records import (
    AxleDetection,
    AxleTruth,
    ChannelInfo,
    SensorDynamics,
    SiteInfo,
    TrainTruth,
    VehicleRead,
)
from wim_sim.io import FILES, read_run, write_run
from wim_sim.run import SimRun, iter_blocks


def synthetic_run(n_s=1234, rate=1000.0):
    rng = np.random.default_rng(0)
    chans = (
        *tuple(ChannelInfo(name=f"lc_l_{i:02d}", x_m=0.6 * i) for i in range(3)),
        ChannelInfo(name="bend_l_00", x_m=0.3, kind="bending_strain", unit="1", range=0.001),
    )
    site = SiteInfo(
        site_id="sim-test",
        channels=chans,
        sample_rate_hz=rate,
        sensor=SensorDynamics(20.0, 0.7),
        counter_heads_x_m={"entry": -10.0, "exit": 15.4},
        rfid_x_m=-20.0,
        track_preset="paper",
    )
    t = np.arange(n_s) / rate
    axles = tuple(
        AxleTruth(
            index=i,
            vehicle_index=i // 2,
            offset_m=1.62 + 1.8 * i,
            load_n=2e5 + i / 3,
            left_n=1e5 + i / 7,
            right_n=1e5 - i / 7,
            stamp_ns=10**18 + i * 90_000_000,
            flat_left_m=0.05 * (i == 1),
        )
        for i in range(4)
    )
    return SimRun(
        scenario_yaml="name: test\nseed: 3\n",
        site=site,
        start_ns=10**18,
        sample_t_s=t,
        samples=rng.normal(size=(4, n_s)) * 1e4,
        detections=(
            AxleDetection(10**18 + 123_456_789, "entry", 0),
            AxleDetection(10**18 + 223_456_789, "exit", 0),
        ),
        vehicle_reads=(
            VehicleRead(
                10**18 + 5,
                "31 80 4675 001-2",
                "shimmns",
                0,
                12.04,
                (1.62, 3.42, 8.62, 10.42),
                20.0 * (1 + 1 / 3),
            ),
        ),
        truth=TrainTruth(
            train_id="test-3",
            site_id="sim-test",
            stamp_ns=10**18 + 7,
            speed_mps=20.0,
            accel_mps2=-0.1,
            vehicle_ids=("a", "b"),
            axles=axles,
        ),
        true_channels=rng.normal(size=(4, n_s)),
        front_x_m=-30 + 20 * t,
        axle_offsets_m=np.array([1.62, 3.42, 5.22, 7.02]),
        contact_rails=("left",),
        contact_force_n=rng.normal(size=(1, 4, n_s)),
        track_x_m=(-10.2, 15.6),
    )


def test_write_read_round_trip_is_exact(tmp_path):
    run = synthetic_run()
    written = write_run(run, tmp_path / "out")
    assert {p.name for p in written} == set(FILES)
    assert all(p.is_file() for p in written)
    back = read_run(tmp_path / "out")
    assert back == run
    assert back.truth.axles[1].flat_left_m == 0.05


def test_csv_files_agree_with_the_arrays(tmp_path):
    run = synthetic_run()
    write_run(run, tmp_path)
    with (tmp_path / "channels.csv").open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["time_s", "stamp_ns", *run.site.channel_names]
    table = np.array([[float(x) for x in r] for r in rows[1:]])
    np.testing.assert_array_equal(table[:, 2:].T, run.samples)
    assert int(rows[5][1]) == run.start_ns + 4_000_000
    with (tmp_path / "truth_contact.csv").open() as fh:
        contact = list(csv.DictReader(fh))
    on = (run.axle_x_m >= -10.2) & (run.axle_x_m <= 15.6)
    assert len(contact) == int(on.sum())
    r = contact[0]
    k = round(float(r["time_s"]) * 1000)
    assert float(r["contact_force_n"]) == run.contact_force_n[0, int(r["axle"]), k]
    site = json.loads((tmp_path / "site.json").read_text())
    assert site["start_ns"] == run.start_ns and site["channels"][3]["kind"] == "bending_strain"


def test_read_rejects_a_directory_that_is_not_a_run(tmp_path):
    from wim_msgs_py.errors import RecordError

    with pytest.raises(RecordError, match="not a wim-sim run directory"):
        read_run(tmp_path)


def test_blocks_cover_every_sample_contiguously():
    run = synthetic_run(n_s=1234)
    blocks = list(iter_blocks(run, block_samples=100))
    assert [b.n_samples for b in blocks] == [100] * 12 + [34]
    np.testing.assert_array_equal(np.hstack([b.data for b in blocks]), run.samples)
    assert blocks[0].stamp_ns == run.start_ns
    for prev, b in itertools.pairwise(blocks):
        assert b.gap_samples(prev) == 0 and b.stamp_ns == prev.end_ns
    assert blocks[0].channels == run.site.channel_names


# --- the real chain (model a: fast) -------------------------------------------------------

from wim_sim.run import run_scenario  # noqa: E402
from wim_sim.scenario import load_scenario  # noqa: E402


@pytest.fixture(scope="module")
def paper8_a():
    return run_scenario(load_scenario("paper-8", {"model": "a"}))


def test_same_seed_same_run_other_seed_other_noise_and_line(paper8_a):
    again = run_scenario(load_scenario("paper-8", {"model": "a"}))
    assert again == paper8_a
    other = run_scenario(load_scenario("paper-8", {"model": "a", "seed": 2}))
    assert not np.array_equal(other.samples, paper8_a.samples)
    # the perturbed line differs too: the true forces change by a few percent
    rel = np.abs(other.true_channels - paper8_a.true_channels).max() / 45e3
    assert 0.005 < rel < 0.3


def test_real_run_round_trip(paper8_a, tmp_path):
    write_run(paper8_a, tmp_path)
    assert read_run(tmp_path) == paper8_a


def test_ideal_twin_records_the_truth_exactly():
    run = run_scenario(load_scenario("paper-8-ideal", {"model": "a"}))
    np.testing.assert_array_equal(run.samples, run.true_channels)
    assert run.site.sensor.bandwidth_hz is None
    t = run.truth
    loads_t = [a.load_n / 9.80665e3 for a in t.axles]
    np.testing.assert_allclose(loads_t, [22, 22, 21, 21, 9.5, 13, 16.5, 17])
    for a in t.axles:
        assert a.left_n + a.right_n == pytest.approx(a.load_n)
    # contact forces of model (a) are the static wheel loads
    left = np.array([a.left_n for a in t.axles])
    np.testing.assert_allclose(
        run.contact_force_n[0], np.broadcast_to(left[:, None], run.axle_x_m.shape)
    )


def test_two_rail_layout_has_a_line_per_rail():
    over = {
        "model": "a",
        "sensors.layout": "two-rail",
        "sensors.strain_gauges": [{"x_m": 0.3, "kind": "bending_strain", "rail": "right"}],
    }
    run = run_scenario(load_scenario("paper-8", over))
    names = run.site.channel_names
    assert names[:10] == tuple(f"lc_l_{i:02d}" for i in range(10))
    assert names[10:20] == tuple(f"lc_r_{i:02d}" for i in range(10)) and names[20] == "bend_r_00"
    left, right = run.true_channels[:10], run.true_channels[10:20]
    assert not np.allclose(left, right)  # each rail has its own perturbation draw
    ideal = run_scenario(load_scenario("paper-8-ideal", over))
    np.testing.assert_allclose(ideal.true_channels[:10], ideal.true_channels[10:20])
    assert ideal.true_channels[20].max() > 1e-5  # rail-foot strain under a ~10 t wheel
