import json
import subprocess
import sys

import numpy as np
import pytest

from wim_sim.cli import main
from wim_sim.io import read_run


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    assert main(["run", "paper-8", "--out", str(out), "--set", "model=a", "--quiet"]) == 0
    return out


def test_run_writes_a_readable_run(run_dir, capsys):
    run = read_run(run_dir)
    assert len(run.truth.axles) == 8 and len(run.vehicle_reads) == 2
    assert run.samples.shape == (10, run.sample_t_s.size)
    # every axle is seen once at each head, in order
    for head in ("entry", "exit"):
        idx = [d.axle_index for d in run.detections if d.head == head]
        assert idx == list(range(8))
    assert (run_dir / "scenario.yaml").read_text().count("model: a") == 1


def test_detections_agree_with_the_ground_truth(run_dir):
    run = read_run(run_dir)
    v = run.truth.speed_mps
    entry = np.array([d.stamp_ns for d in run.detections if d.head == "entry"])
    at_zero = np.array([a.stamp_ns for a in run.truth.axles])
    # the entry head is 10 m before x = 0; jitter 0.1 ms (1 sigma)
    np.testing.assert_allclose((at_zero - entry) * 1e-9, 10.0 / v, atol=6e-4)
    # axle positions of the truth pass x = 0 at the truth stamps
    for a, x in zip(run.truth.axles, run.axle_x_m, strict=True):
        t0 = (a.stamp_ns - run.start_ns) * 1e-9
        assert np.interp(t0, run.sample_t_s, x) == pytest.approx(0.0, abs=1e-6)


def test_recorded_samples_stay_within_noise_and_bias_of_the_filtered_truth(run_dir):
    from wim_model.sensor import apply_bandwidth
    from wim_msgs_py.records import SensorDynamics

    run = read_run(run_dir)
    filtered = apply_bandwidth(run.true_channels, 1e-3, SensorDynamics(20.0, 0.7))
    err = run.samples - filtered
    assert np.max(np.abs(err)) <= 5e3 + 200 + 1e-6
    np.testing.assert_allclose(
        np.abs(err.mean(axis=1)), 200.0, atol=4 * 5e3 / np.sqrt(3 * err.shape[1])
    )


def test_plot_writes_both_figures(run_dir, tmp_path, capsys):
    assert main(["plot", str(run_dir), "--out", str(tmp_path / "fig")]) == 0
    for name in ("sleeper.png", "share.png"):
        data = (tmp_path / "fig" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert (
        main(
            [
                "plot",
                str(run_dir),
                "--out",
                str(tmp_path / "one.png"),
                "--kind",
                "sleeper",
                "--channel",
                "lc_l_00",
            ]
        )
        == 0
    )
    assert (tmp_path / "one.png").is_file()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["run", "paper-8", "--out", "{d}", "--set", "sensors.load_cell.bandwidth_hz=-3"],
            "sensors.load_cell.bandwidth_hz: must be > 0 or null, got -3",
        ),
        (["run", "no-such-scenario", "--out", "{d}"], "neither a file nor a shipped scenario"),
        (["run", "paper-8", "--out", "{d}", "--set", "motion"], "must be path=value"),
        (["plot", "{d}", "--out", "{d}/x.png"], "not a wim-sim run directory"),
        (["plot", "RUN", "--out", "{d}/x.png", "--channel", "lc_q_99"], "no channel 'lc_q_99'"),
    ],
)
def test_bad_input_exits_2_naming_the_field(argv, message, tmp_path, run_dir, capsys):
    argv = [a.replace("{d}", str(tmp_path)).replace("RUN", str(run_dir)) for a in argv]
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_console_script_lists_the_shipped_scenarios():
    out = subprocess.run(
        [sys.executable, "-m", "wim_sim.cli", "scenarios"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    names = [line.split()[0] for line in out.splitlines()]
    assert {"paper-8", "paper-8-ideal"} <= set(names)


def test_bench_json_is_strict_and_keeps_every_finite_figure():
    from wim_msgs_py.cli_io import json_text

    doc = {"case": {"p95": np.float64("nan"), "ratio": 0.25, "n": 3},
           "rows": ((1.0, float("-inf")), [np.float64(2.5), None, "NaN"])}
    text = json_text(doc, indent=1)
    back = json.loads(text, parse_constant=lambda t: pytest.fail(f"bare {t}"))
    assert back == {"case": {"p95": None, "ratio": 0.25, "n": 3},
                    "rows": [[1.0, None], [2.5, None, "NaN"]]}
