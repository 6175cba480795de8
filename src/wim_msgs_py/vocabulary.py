"""The words of the contract, in one place: flags, alarm kinds, severities, rails.

Every value that a report, an alarm or a site description carries as a string
from a fixed set is a member of one of these ``StrEnum``s (a member *is* its
string: ``PassageFlag.ONE_RAIL == "one_rail"``, and ``json`` writes it as
such). ``docs/interfaces.md`` lists every member in tables, and
``tests/test_vocabulary.py`` checks the tables against this module, so the
page and the code cannot drift apart.

The parametrised flags, ``channel_dropped:<rail>:<index>`` and (of a passage)
``counter_fault:<head>:<n>``, are built by `channel_dropped` and
`counter_fault` and read back by `parse_channel_dropped` and
`parse_counter_fault`; nothing else edits flag text.

Example
-------
>>> channel_dropped("left", 3)
'channel_dropped:left:3'
>>> parse_channel_dropped("channel_dropped:left:3")
('left', 3)
>>> PassageFlag("one_rail") is PassageFlag.ONE_RAIL
True
"""

from __future__ import annotations

import re
from enum import StrEnum

from wim_msgs_py.errors import RecordError


class Rail(StrEnum):
    """A rail of the track, seen in the direction of travel."""

    LEFT = "left"
    RIGHT = "right"


class ChannelKind(StrEnum):
    """What a channel measures (``SiteInfo.channels[].kind``)."""

    LOAD_CELL = "load_cell"  # rail-seat force, N, compression positive
    BENDING_STRAIN = "bending_strain"  # rail-foot longitudinal strain, 1, tension positive
    SHEAR_STRAIN = "shear_strain"  # web shear strain at the neutral axis, 1


class BeamType(StrEnum):
    """The beam theory of the rail (``TrackInfo.rail.beam``)."""

    EULER_BERNOULLI = "euler_bernoulli"
    TIMOSHENKO = "timoshenko"


class Severity(StrEnum):
    """The severity of an alarm, in increasing order."""

    OK = "ok"
    WARN = "warn"
    ERROR = "error"


class AlarmKind(StrEnum):
    """What an alarm is about (``Alarm.kind``); limits in ``wim_estimator.alarms``."""

    AXLE_OVERLOAD = "axle_overload"
    WAGON_OVERLOAD = "wagon_overload"
    LONGITUDINAL_IMBALANCE = "longitudinal_imbalance"
    AXLE_IMBALANCE = "axle_imbalance"
    LATERAL_IMBALANCE = "lateral_imbalance"
    WHEEL_FLAT = "wheel_flat"  # a wheel's impacts over a limit (wim_estimator.alarms.FlatLimits)
    SITE_CHANGED = "site_changed"  # a wim/site of another site_id mid-stream, refused
    COUNTER_FAULT = "counter_fault"  # a counter head's axles disagree with the train's


class PassageStatus(StrEnum):
    """Whether a train was weighed (``PassageReport.status``)."""

    WEIGHED = "weighed"
    NOT_WEIGHED = "not_weighed"


class NotWeighedReason(StrEnum):
    """Why a train was reported without loads (``PassageReport.reason``)."""

    STARTED_MID_TRAIN = "started_mid_train"  # its first axles passed before the data began
    ESTIMATOR_RESTARTED = "estimator_restarted"  # the estimator died while it held the train
    INCOMPLETE = "incomplete"  # the data ended before the train left the section
    STOPPED_OVER_SECTION = "stopped_over_section"  # the counter went quiet with axles inside
    IRREGULAR_MOTION = "irregular_motion"  # the detections fit no motion of one body
    REVERSED = "reversed"  # the train came in, stood and backed out
    COUNTER_MISMATCH = "counter_mismatch"  # entry, exit head and RFID disagree on the axles
    CLOCK_JUMP = "clock_jump"  # the stream's clock went back during the train
    DATA_GAP = "data_gap"  # too few samples of the train arrived to weigh every axle
    KINEMATICS_FAILURE = "kinematics_failure"  # the detections do not place the axles
    SOLVER_FAILURE = "solver_failure"  # the estimate could not be computed


class WheelClass(StrEnum):
    """What a wheel's impacts say about its tread (``WheelResult.wheel_class``)."""

    ROUND = "round"  # no impact above the round-wheel limit
    FLAT = "flat"  # one strike, or strikes one circumference apart
    OUT_OF_ROUND = "out_of_round"  # strikes without that spacing (e.g. polygonisation)
    NOT_READ = "not_read"  # never alone over a bridge (or no static load): not measured


class ImpactStatus(StrEnum):
    """Whether the wheels of a passage were measured (``PassageReport.impact_status``)."""

    MEASURED = "measured"  # ``wheels`` holds every wheel of every rail with impact channels
    NO_IMPACT_CHANNELS = "no_impact_channels"  # the site declares none: nothing measured
    NO_STRAIN_DATA = "no_strain_data"  # the site has them, no strain sample of the train came
    NOT_WEIGHED = "not_weighed"  # the train was not weighed: no static loads to compare
    FAILED = "failed"  # the strain data came but could not be judged (a fault: /diagnostics)


class PassageFlag(StrEnum):
    """Why a passage's estimate may be less trustworthy (``PassageReport.flags``).

    Besides these, a passage carries ``channel_dropped:<rail>:<index>``
    (`channel_dropped`) for every load cell the solver left out.
    """

    # from the passage buffer (the train's data and counter/RFID bookkeeping)
    TIMEOUT = "timeout"
    AXLE_COUNT_MISMATCH = "axle_count_mismatch"
    RFID_AXLE_COUNT_MISMATCH = "rfid_axle_count_mismatch"
    RFID_INCOMPLETE = "rfid_incomplete"
    SAMPLES_MISSING = "samples_missing"
    MAX_DURATION = "max_duration"
    FLUSHED = "flushed"
    NO_EXIT_HEAD = "no_exit_head"
    PARTIAL_TRAIN = "partial_train"
    CLOCK_JUMP = "clock_jump"
    # from the estimate
    SAMPLES_DROPPED = "samples_dropped"
    PARTLY_CALIBRATED = "partly_calibrated"
    ONE_RAIL = "one_rail"
    POOR_FIT = "poor_fit"
    SPEED_REFINED = "speed_refined"
    NO_VEHICLE_LAYOUT = "no_vehicle_layout"
    STOP_AND_GO = "stop_and_go"
    SITE_NOT_LEARNT = "site_not_learnt"


class AxleFlag(StrEnum):
    """Why one axle's load may be less trustworthy (``AxleResult.flags``).

    An axle also carries the passage's ``poor_fit`` and every
    ``channel_dropped:<rail>:<index>`` (they concern all its axles).
    """

    HIGH_STD = "high_std"
    NON_POSITIVE_LOAD = "non_positive_load"
    POOR_FIT = "poor_fit"


CHANNEL_DROPPED = "channel_dropped"
_CHANNEL_DROPPED_RE = re.compile(rf"{CHANNEL_DROPPED}:({'|'.join(Rail)}):(0|[1-9][0-9]*)")


def channel_dropped(rail: str, index: int) -> str:
    """The flag of load cell ``index`` (0-based, in increasing x) of ``rail`` left out."""
    return f"{CHANNEL_DROPPED}:{Rail(rail)}:{int(index)}"


def parse_channel_dropped(flag: str) -> tuple[str, int] | None:
    """(rail, index) of a ``channel_dropped:<rail>:<index>`` flag, else None."""
    m = _CHANNEL_DROPPED_RE.fullmatch(flag)
    return (m.group(1), int(m.group(2))) if m else None


COUNTER_FAULT = "counter_fault"
_COUNTER_FAULT_RE = re.compile(rf"{COUNTER_FAULT}:(.+):(0|[1-9][0-9]*)")


def counter_fault(head: str, wrong: int) -> str:
    """The passage flag of a counter head that missed or counted twice ``wrong`` axles
    of the train (against the RFID and the other head): the train was weighed from the
    sound data, that head's detections placed by time or left out."""
    if not head:
        raise RecordError("counter_fault.head", "must be a non-empty id")
    return f"{COUNTER_FAULT}:{head}:{int(wrong)}"


def parse_counter_fault(flag: str) -> tuple[str, int] | None:
    """(head, axles missed or doubled) of a ``counter_fault:<head>:<n>`` flag, else None."""
    m = _COUNTER_FAULT_RE.fullmatch(flag)
    return (m.group(1), int(m.group(2))) if m else None


def is_known_flag(flag: str, vocabulary: type[StrEnum]) -> bool:
    """True when ``flag`` is a member of ``vocabulary`` or a ``channel_dropped`` (or, of a
    passage, ``counter_fault``) flag."""
    return (flag in vocabulary._value2member_map_ or parse_channel_dropped(flag) is not None
            or (vocabulary is PassageFlag and parse_counter_fault(flag) is not None))


__all__ = [
    "CHANNEL_DROPPED", "COUNTER_FAULT", "AlarmKind", "AxleFlag", "BeamType", "ChannelKind",
    "ImpactStatus", "PassageFlag", "Rail", "Severity", "WheelClass",
    "channel_dropped", "counter_fault", "is_known_flag", "parse_channel_dropped",
    "parse_counter_fault",
]
