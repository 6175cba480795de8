"""The package layering (docs/architecture.md): contract <- forward model <- simulator, estimator.

Checked in a fresh interpreter, so what a module pulls in is what a user's
process would load, not what earlier tests happened to import.
"""

import json
import subprocess
import sys

import pytest


def _modules_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys, json\n"
                          "print(json.dumps(sorted(sys.modules)))"],
                         capture_output=True, text=True, check=True)
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def test_estimator_core_loads_no_simulator_application():
    loaded = _modules_after("import wim_estimator; import wim_estimator.estimate")
    assert "wim_model.track" in loaded
    assert not {m for m in loaded if m.startswith("wim_sim")}
    assert not {"yaml", "rclpy"} & loaded


@pytest.mark.parametrize("package", ["wim_model", "wim_msgs_py"])
def test_lower_layers_load_nothing_above_them(package):
    loaded = _modules_after(f"import {package}")
    above = {"wim_sim", "wim_estimator", "yaml", "rclpy"}
    if package == "wim_msgs_py":
        above.add("wim_model")
    assert not {m for m in loaded if m.split(".")[0] in above}
