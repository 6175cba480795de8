"""The simulator application of a railway weigh-in-motion site (seed Figure 4).

It drives the forward model (`wim_model`: track, vehicles, contact, sensor
G(s)) with scenarios: the measuring chain after G(s) (sampling, bias, noise,
quantisation, saturation: ``measure``), the axle counter and RFID reader
(``axle_counter``, ``rfid_reads``), YAML scenarios (``load_scenario`` ->
``run_scenario`` -> ``write_run``), traffic, the sim node and ``wim-sim``.
"""

from wim_sim.detectors import axle_counter, rfid_reads
from wim_sim.errors import ScenarioError
from wim_sim.io import read_run, write_run
from wim_sim.run import SimRun, iter_blocks, run_scenario
from wim_sim.scenario import Scenario, load_scenario, shipped_scenarios
from wim_sim.sensors import LoadCellSpec, StrainGaugeSpec, measure

__all__ = [
    "LoadCellSpec",
    "Scenario",
    "ScenarioError",
    "SimRun",
    "StrainGaugeSpec",
    "axle_counter",
    "iter_blocks",
    "load_scenario",
    "measure",
    "read_run",
    "rfid_reads",
    "run_scenario",
    "shipped_scenarios",
    "write_run",
]
