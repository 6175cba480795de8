"""The Examples in the public faces' docstrings run, and say what they show."""

import doctest
import importlib

import pytest

# Modules whose docstrings carry runnable Examples (add a module when you add one).
MODULES = ["wim_model", "wim_model.track", "wim_msgs_py.vocabulary", "wim_msgs_py.jsoncodec",
           "wim_msgs_py.bag", "wim_estimator.estimate", "wim_estimator.grid",
           "wim_estimator.streamclock", "wim_msgs_py.cli_io", "wim_estimator.site_state",
           "wim_estimator.rail_profile"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0, f"{name} has no Example"
    assert result.failed == 0
