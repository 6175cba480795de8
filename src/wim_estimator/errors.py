"""Errors the estimator core raises on purpose.

Bad input (a record, block, parameter or file that does not fit) raises
``RecordError(field_path, reason)`` from the contract, or ``ConfigError``, its
subclass for configuration values. Failures of the computation itself (too few
detections to place the axles, a singular system) derive from
``EstimatorError``.
"""

from __future__ import annotations

from wim_msgs_py.errors import RecordError, WimError

__all__ = [
    "CalibrationError",
    "ConfigError",
    "CounterMismatchError",
    "DataGapError",
    "EstimatorError",
    "IrregularMotionError",
    "KinematicsError",
    "RecordError",
    "SolverError",
    "WimError",
]


class EstimatorError(WimError):
    """Base of the estimator's computation failures."""


class KinematicsError(EstimatorError):
    """The detections do not determine the axle positions (too few, inconsistent)."""


class IrregularMotionError(KinematicsError):
    """The detections do not fit one body moving at constant acceleration (a stop, a
    reversal, a head that missed or doubled axles)."""


class CounterMismatchError(KinematicsError):
    """The counter saw more of the train than its RFID reads describe (a vehicle without
    a tag, a read lost): the RFID layout cannot place every axle."""


class SolverError(EstimatorError):
    """The load estimate could not be computed (e.g. a rank-deficient system)."""


class DataGapError(SolverError):
    """Too few samples of the passage arrived to estimate from."""


class ConfigError(RecordError):
    """A configuration value (parameter, limit, filter) that does not fit.

    ``field`` is the parameter path, e.g. ``filter.lowpass_hz``.
    """


class CalibrationError(RecordError):
    """A site calibration file or its content that does not fit the site."""
