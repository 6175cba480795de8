"""Axle-load estimation from instrumented sleepers (seed section 4).

The faces: signal conditioning (``Conditioner``), passage buffering
(``PassageBuffer``), axle kinematics (``fit_kinematics``), the influence basis
[f*] of seed eq. 9 (``get_basis``) and its change with each sleeper's support
stiffness (``get_sensitivity``, learnt from train to train by ``SiteLearning``),
the solvers (``solve``: ``paper`` = seed
eq. 10, ``best``), site calibration, results and alarms
(``estimate_passage`` -> ``PassageReport``). No rclpy import: the ROS nodes
are separate modules.
"""

from wim_estimator.alarms import AlarmLimits, evaluate, tonnes_to_n, worst_severity
from wim_estimator.basis import Basis, BasisConfig, DenseAxles, RigidAxles, get_basis
from wim_estimator.calibration import SiteCalibration, calibrated_basis, fit_calibration
from wim_estimator.conditioning import (
    ChannelCalibration,
    Conditioner,
    ConditioningConfig,
    SectionOccupancy,
    StreamFilter,
    apply_filter_spec,
    calibration_from_mapping,
    design_sos,
)
from wim_estimator.errors import (
    CalibrationError,
    ConfigError,
    EstimatorError,
    KinematicsError,
    SolverError,
)
from wim_estimator.estimate import EstimatorConfig, estimate_passage
from wim_estimator.health import ChannelHealthMonitor, HealthLimits
from wim_estimator.kinematics import AxleKinematics, TrainLayout, fit_kinematics, train_layout
from wim_estimator.learnt_site import SiteSolve, site_solve
from wim_estimator.passage import BufferStats, Passage, PassageBuffer, passage_kinematics
from wim_estimator.rail_profile import ProfileModel, profile_loads
from wim_estimator.results import build_report
from wim_estimator.sensitivity import SiteLearning, SiteSensitivity, SiteStiffness, get_sensitivity
from wim_estimator.solver import Solution, SolverOptions, solve

__all__ = [
    "AlarmLimits",
    "AxleKinematics",
    "Basis",
    "BasisConfig",
    "BufferStats",
    "CalibrationError",
    "ChannelCalibration",
    "ChannelHealthMonitor",
    "Conditioner",
    "ConditioningConfig",
    "ConfigError",
    "DenseAxles",
    "EstimatorConfig",
    "EstimatorError",
    "HealthLimits",
    "KinematicsError",
    "Passage",
    "PassageBuffer",
    "ProfileModel",
    "RigidAxles",
    "SectionOccupancy",
    "SiteCalibration",
    "SiteLearning",
    "SiteSensitivity",
    "SiteSolve",
    "SiteStiffness",
    "Solution",
    "SolverError",
    "SolverOptions",
    "StreamFilter",
    "TrainLayout",
    "apply_filter_spec",
    "build_report",
    "calibrated_basis",
    "calibration_from_mapping",
    "design_sos",
    "estimate_passage",
    "evaluate",
    "fit_calibration",
    "fit_kinematics",
    "get_basis",
    "get_sensitivity",
    "passage_kinematics",
    "profile_loads",
    "site_solve",
    "solve",
    "tonnes_to_n",
    "train_layout",
    "worst_severity",
]
