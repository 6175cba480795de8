"""The forward model of a weigh-in-motion site: what the line and its sensors do
under a passing train (seed sections 2-4).

One layer that the simulator (`wim_sim`) and the estimator (`wim_estimator`)
both import (same physics everywhere): the rail on discrete supports
(`track`, beam elements in `beam`), the vehicle models (a)-(e) and their
catalogue (`vehicles`), wheel-rail contact (`contact`), time integration
(`dynamics`), one passage (`simulate`, with the superposition path of seed
eq. 5), the vertical rail profile (`irregularity`), a vehicle's wheel forces on it in
the frequency domain (`rough_rail`) and the sensor's own
dynamics G(s) of seed eq. 11 (`sensor`). It imports numpy, scipy and the
contract's records only: no scenario, YAML, traffic, detector or ROS module.

Example
-------
>>> from wim_model import Motion, Probes, build_track, paper8_train, simulate, track_preset
>>> track = build_track(track_preset("paper"))
>>> resp = simulate(track, paper8_train(), Motion(speed_mps=20.0, x_front0_m=-12.0),
...                 model="a", probes=Probes(sleeper_x_m=(2.4,)))
>>> resp.sleeper_force_n.shape[0]
1
>>> bool(resp.sleeper_force_n.max() > 0.35 * resp.static_wheel_load_n.max())
True
"""

from wim_model.irregularity import PSDS, Profile, psd_function, random_profile
from wim_model.rough_rail import point_stiffness_n_per_m, wheel_force_transfer
from wim_model.sensor import apply_bandwidth, discrete_bandwidth
from wim_model.simulate import (
    DT_DEFAULT_S,
    DT_FLATS_S,
    Motion,
    Probes,
    Response,
    moving_unit_load_response,
    simulate,
    superpose,
)
from wim_model.track import (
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
from wim_model.vehicles import Train, Vehicle, WheelFlat, paper8_train, passenger_coach, shimmns

__all__ = [
    "BEAM_TYPES",
    "DT_DEFAULT_S",
    "DT_FLATS_S",
    "PSDS",
    "ElementValues",
    "Motion",
    "Probes",
    "Profile",
    "RailParams",
    "Response",
    "StaticResult",
    "SupportParams",
    "TrackModel",
    "TrackParams",
    "TrackScales",
    "Train",
    "Vehicle",
    "WheelFlat",
    "apply_bandwidth",
    "build_track",
    "discrete_bandwidth",
    "free_rail_frequencies_hz",
    "moving_unit_load_response",
    "paper8_train",
    "passenger_coach",
    "perturbation_scales",
    "point_stiffness_n_per_m",
    "psd_function",
    "random_profile",
    "shimmns",
    "simulate",
    "superpose",
    "track_preset",
    "wheel_force_transfer",
]
