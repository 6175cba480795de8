"""The bag tools as a ROS user runs them: `wim-record info` against an independent
reader (rosbags), unknown --topics refused with the bag's list, defaults in every
--help, short flags as ros2 bag's, and no traceback when stdout's reader goes away."""

import subprocess
import sys
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader

from wim_msgs_py import recorder, replay

ROOT = Path(__file__).resolve().parents[1]
BAGS = [ROOT / "bags" / "paper-8", ROOT / "bags" / "traffic-3"]


@pytest.mark.parametrize("bag", BAGS, ids=lambda b: b.name)
def test_info_counts_match_an_independent_reader(bag, capsys):
    assert recorder.main(["info", str(bag)]) == 0
    out = capsys.readouterr().out
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        types = {c.topic: c.msgtype for c in reader.connections}
        duration_s = (reader.end_time - reader.start_time) / 1e9
        total = reader.message_count
    rows = {ln.split("|")[0].split("Topic:")[1].strip(): ln for ln in out.splitlines()
            if ln.strip().startswith("Topic:")}
    assert set(rows) == set(counts)
    for topic, row in rows.items():
        assert f"Type: {types[topic]} " in row or row.rstrip().endswith(types[topic])
        assert f"Count: {counts[topic]} |" in row
    assert f"Messages:          {total}\n" in out
    shown = float(next(ln for ln in out.splitlines() if ln.startswith("Duration:")).split()[1]
                  .rstrip("s"))
    assert shown == pytest.approx(duration_s, abs=2e-9)
    size = sum(f.stat().st_size for f in bag.glob("*.mcap"))
    assert f"{size / 2**20:.1f} MiB" in out or f"{size / 2**10:.1f} KiB" in out


def test_info_of_a_missing_bag_is_one_line_exit_2(capsys):
    assert recorder.main(["info", "/no/such/bag"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "wim-record info: /no/such/bag: does not exist"


def test_replay_refuses_a_topic_not_in_the_bag(capsys):
    assert replay.main([str(BAGS[0]), "--topics", "wim/site", "/wim/nope"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("wim-replay: --topics: /wim/nope not in the bag; its topics: ")
    assert "/wim/site" in err.split("its topics:")[1] and "\n" not in err


def test_short_flags_mean_what_ros2_bag_means():
    args = recorder._parse(["-a", "-o", "x", "-d", "60", "-s", "mcap"])
    assert args.all and args.out == Path("x") and args.split_duration == 60.0
    play = replay._parse(["b", "-r", "2.5", "-l", "-s", "mcap"])
    assert play.rate == 2.5 and play.loop


# (wim-sim run and plot have no option with a default to show)
COMMANDS = {"wim-estimate": ("wim_estimator.cli", []), "wim-report": ("wim_estimator.summary", []),
            "wim-record": ("wim_msgs_py.recorder", []), "wim-replay": ("wim_msgs_py.replay", []),
            "wim-pipeline": ("wim_estimator.pipeline", []),
            "wim-bench accuracy": ("wim_estimator.bench.cli", ["accuracy"]),
            "wim-bench recorder": ("wim_estimator.bench.cli", ["recorder"]),
            "wim-bench pipeline": ("wim_estimator.bench.cli", ["pipeline"]),
            "wim-bench fleet": ("wim_estimator.bench.cli", ["fleet"]),
            "wim-fleet trains": ("wim_fleet.cli", ["trains"])}


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_help_shows_defaults(command, capsys):
    import importlib

    module, sub = COMMANDS[command]
    with pytest.raises(SystemExit) as done:
        importlib.import_module(module).main([*sub, "--help"])
    assert done.value.code == 0
    assert "(default: " in capsys.readouterr().out


def test_closed_pipe_ends_quietly():
    exe = Path(sys.executable).parent / "wim-estimate"
    done = subprocess.run(f"'{exe}' '{BAGS[1]}' --json | head -c 10", shell=True,
                          capture_output=True, text=True, timeout=120)
    assert len(done.stdout) == 10 and done.stdout.startswith("{")
    assert "Traceback" not in done.stderr and "BrokenPipe" not in done.stderr, done.stderr
