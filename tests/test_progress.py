"""Progress bars: drawn for a command's long steps on a terminal (forced here with
WIM_PROGRESS=1), never with --quiet, never from library code that did not ask."""

import subprocess
import sys
from pathlib import Path

from wim_estimator.basis import BasisConfig, get_basis
from wim_model.track import track_preset
from wim_msgs_py import progress
from wim_msgs_py.records import SensorDynamics

ROOT = Path(__file__).resolve().parents[1]


def _config(x_m):
    return BasisConfig(track=track_preset("paper"), channel_x_m=(0.0, x_m),
                       sample_rate_hz=1000.0, sensor=SensorDynamics(), speeds_mps=(15.0, 20.0))


def test_basis_build_shows_its_progress_only_when_enabled(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("WIM_PROGRESS", "1")
    progress.enable(False)  # as in a process where no command asked (one may have, earlier)
    get_basis(_config(0.6), cache=tmp_path / "a")
    assert capsys.readouterr().err == ""  # a library call: silent
    progress.enable(True)
    try:
        get_basis(_config(1.2), cache=tmp_path / "b")  # another key: built, not memoised
    finally:
        progress.enable(False)
    err = capsys.readouterr().err
    assert "basis (left rail)" in err and "2/2" in err


def test_fraction_callback_reaches_the_end(monkeypatch, capsys):
    monkeypatch.setenv("WIM_PROGRESS", "1")
    progress.enable(True)
    try:
        bar = progress.fraction("work")
        for f in (0.25, 0.5, 1.0):
            bar(f)
    finally:
        progress.enable(False)
    assert "work: 100%" in capsys.readouterr().err
    assert progress.fraction("off") is None


def test_quiet_wins_over_the_forced_terminal(tmp_path):
    env = {"WIM_PROGRESS": "1", "WIM_CACHE_DIR": str(tmp_path), "PATH": "/usr/bin:/bin"}
    exe = Path(sys.executable).parent
    run = subprocess.run([str(exe / "wim-sim"), "run", "paper-8", "--set", "model=a",
                          "--out", str(tmp_path / "r"), "--quiet"], env=env,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and run.stderr == "", run.stderr
    loud = subprocess.run([str(exe / "wim-sim"), "run", "paper-8", "--set", "model=a",
                           "--out", str(tmp_path / "r2")], env=env, capture_output=True,
                          text=True, timeout=120)
    assert "wim-sim paper-8: 100%" in loud.stderr
