"""The nodes' parameters as a ROS user meets them: --help from the declarations,
bad values, unknown keys and a missing params file refused in one line with exit 2,
before the node starts; an integer given for a double is that double."""

from __future__ import annotations

import subprocess
import time

import pytest
from conftest import PYTHON

from wim_estimator import conditioning_node, estimator_node, pipeline
from wim_fleet import store_node
from wim_sim import node as sim_node

NODES = {"wim_sim.node": sim_node.PARAMS,
         "wim_estimator.conditioning_node": conditioning_node.PARAMS,
         "wim_estimator.estimator_node": estimator_node.PARAMS,
         "wim_fleet.store_node": store_node.PARAMS}


def run(module, args, env, timeout=60):
    # The timeout is the test of "does not start": a node that went on to wait for
    # discovery or data would never return. No tighter wall-clock bound: a shared
    # machine's imports alone took 8-25 s under load.
    return subprocess.run([PYTHON, "-m", module, *args], env=env, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize("module", sorted(NODES))
def test_help_lists_every_declared_parameter(module, ros_env):
    done = run(module, ["--help"], ros_env)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    for p in NODES[module]:
        row = next((ln for ln in lines if ln.split()[:1] == [p.name]), None)
        assert row is not None, p.name
        assert p.type_name in row.split() and p.shown_default in row, row
    assert any(ln.split()[:2] == ["speedup", "double"] for ln in lines) or \
        module != "wim_sim.node"
    tail_s = next(ln for ln in lines if ln.split()[:1] == ["passage.timeout_s"]) \
        if module.endswith("estimator_node") else None
    assert tail_s is None or " s " in tail_s  # unit from the name


BAD = [
    ("wim_sim.node", ["-p", "speedup:=fast"], "parameter speedup: must be a double, got 'fast'"),
    ("wim_sim.node", ["-p", "block_samples:=0"], "parameter block_samples: must be >= 1"),
    ("wim_estimator.estimator_node", ["-p", "mode:=fast"],
     "parameter mode: must be one of paper, best, got 'fast'"),
    ("wim_estimator.estimator_node", ["-p", "modee:=best"],
     "parameter modee: unknown; did you mean mode?"),
    ("wim_fleet.store_node", ["-p", "prune_period_s:=0.5"],
     "parameter prune_period_s: must be >= 1"),
    ("wim_estimator.conditioning_node", ["--params-file", "/no/such/file.yaml"],
     "--params-file /no/such/file.yaml: No such file or directory"),
]


@pytest.mark.parametrize(("module", "args", "message"), BAD)
def test_bad_parameter_is_one_line_and_exit_2(module, args, message, ros_env):
    done = run(module, ["--ros-args", *args], ros_env)
    assert done.returncode == 2, (done.stdout, done.stderr)
    assert message in done.stderr, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "Traceback" not in done.stderr


def test_misspelt_key_in_a_params_file_is_refused(ros_env, tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("/**/wim_conditioning:\n  ros__parameters:\n    tare.tau: 3.0\n")
    done = run("wim_estimator.conditioning_node", ["--ros-args", "--params-file", str(path)],
               ros_env)
    assert done.returncode == 2
    assert done.stderr.strip().endswith("parameter tare.tau: unknown; did you mean tare.tau_s?")


def test_integer_for_a_double_is_taken(procs):
    # runs (the node waits for subscribers), where rclpy alone refuses an INTEGER for a DOUBLE
    procs.start("cond", ["-m", "wim_estimator.conditioning_node", "--ros-args",
                         "-p", "tare.tau_s:=3", "-p", "filter.notch_hz:=[50]"])
    time.sleep(3.0)
    assert procs.poll_alive("cond"), procs.log("cond")


def test_pipeline_fails_at_once_with_the_nodes_last_lines(ros_env, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**/wim_estimator:\n  ros__parameters:\n    modee: best\n")
    t0 = time.monotonic()
    done = subprocess.run([PYTHON, "-m", "wim_estimator.pipeline", "paper-8", "--once",
                           "--params", str(bad)], env=ros_env, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 1
    # before the launcher would have stopped waiting for the estimator and started the sim
    assert time.monotonic() - t0 < pipeline.DISCOVERY_TIMEOUT_S
    assert "node estimator (wim_estimator.estimator_node) exited with 2" in done.stderr
    assert "estimator| " in done.stderr and "did you mean mode?" in done.stderr
    missing = subprocess.run([PYTHON, "-m", "wim_estimator.pipeline", "paper-8", "--once",
                              "--params", str(tmp_path / "none.yaml")], env=ros_env,
                             capture_output=True, text=True, timeout=60)
    assert missing.returncode == 2 and "No such file" in missing.stderr
