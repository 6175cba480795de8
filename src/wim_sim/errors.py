"""Errors of the simulator: each names the field path and what was wrong."""

from __future__ import annotations

from wim_msgs_py.errors import RecordError


class ScenarioError(RecordError):
    """A scenario (YAML file or override) whose content does not fit the schema.

    ``field`` is the dotted path inside the scenario, e.g.
    ``sensors.load_cell.bandwidth_hz``; ``reason`` says what was wrong.
    """
