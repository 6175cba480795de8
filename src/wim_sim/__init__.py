"""Track-vehicle simulator of a railway weigh-in-motion site (seed sections 2-4).

The faces: the track (``build_track``), the vehicles and trains, ``simulate``
(models a-e, seed Figures 9-10) and its superposition path
(``moving_unit_load_response``, seed eq. 5), the sensor chain, the axle counter
and RFID reader, and scenarios (``load_scenario`` -> ``run_scenario`` ->
``write_run``).
"""

from wim_sim.detectors import axle_counter, rfid_reads
from wim_sim.errors import ScenarioError
from wim_sim.io import read_run, write_run
from wim_sim.irregularity import PSDS, Profile, psd_function, random_profile
from wim_sim.run import SimRun, iter_blocks, run_scenario
from wim_sim.scenario import Scenario, load_scenario, shipped_scenarios
from wim_sim.sensors import LoadCellSpec, StrainGaugeSpec, apply_bandwidth, measure
from wim_sim.simulate import (
    DT_DEFAULT_S,
    DT_FLATS_S,
    Motion,
    Probes,
    Response,
    moving_unit_load_response,
    simulate,
    superpose,
)
from wim_sim.track import (
    BEAM_TYPES,
    ElementValues,
    RailParams,
    StaticResult,
    SupportParams,
    TrackModel,
    TrackParams,
    TrackScales,
    build_track,
    free_rail_frequencies_hz,
    perturbation_scales,
    track_preset,
)
from wim_sim.vehicles import (
    G_MPS2,
    Train,
    Vehicle,
    WheelFlat,
    paper8_train,
    passenger_coach,
    shimmns,
)

__all__ = [
    "BEAM_TYPES",
    "DT_DEFAULT_S",
    "DT_FLATS_S",
    "G_MPS2",
    "PSDS",
    "ElementValues",
    "LoadCellSpec",
    "Motion",
    "Probes",
    "Profile",
    "RailParams",
    "Response",
    "Scenario",
    "ScenarioError",
    "SimRun",
    "StaticResult",
    "StrainGaugeSpec",
    "SupportParams",
    "TrackModel",
    "TrackParams",
    "TrackScales",
    "Train",
    "Vehicle",
    "WheelFlat",
    "apply_bandwidth",
    "axle_counter",
    "build_track",
    "free_rail_frequencies_hz",
    "iter_blocks",
    "load_scenario",
    "measure",
    "moving_unit_load_response",
    "paper8_train",
    "passenger_coach",
    "perturbation_scales",
    "psd_function",
    "random_profile",
    "read_run",
    "rfid_reads",
    "run_scenario",
    "shimmns",
    "shipped_scenarios",
    "simulate",
    "superpose",
    "track_preset",
    "write_run",
]
