"""``HealthStatus`` and ``Alarm`` <-> ``diagnostic_msgs/DiagnosticArray``.

Health goes to ``/diagnostics`` as it is. An alarm is one ``DiagnosticStatus``
on ``wim/alarms``: level WARN/ERROR (OK for severity ``ok``), name
``wim/<site_id>/<kind>``, message, hardware_id = site id, and exactly the
key/values ``value``, ``limit`` (decimal floats, ``nan``/``inf``/``-inf``),
``unit``, ``subject``, ``passage_id`` in that order.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Header

from wim_msgs_py.convert.stamps import stamp_to_msg
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import Alarm, HealthStatus

_LEVELS = {
    "ok": DiagnosticStatus.OK,
    "warn": DiagnosticStatus.WARN,
    "error": DiagnosticStatus.ERROR,
    "stale": DiagnosticStatus.STALE,
}
_SEVERITY_OF = {level: name for name, level in _LEVELS.items()}
ALARM_KEYS = ("value", "limit", "unit", "subject", "passage_id")
_ALARM_NAME = re.compile(r"wim/([^/]+)/([^/]+)")
_FLOAT = re.compile(r"[-+]?((\d+\.?\d*|\.\d+)([eE][-+]?\d+)?|inf|nan)")


def status_to_msg(status: HealthStatus) -> DiagnosticStatus:
    """One health status as a ``DiagnosticStatus``."""
    return DiagnosticStatus(
        level=_LEVELS[status.level],
        name=status.name,
        message=status.message,
        hardware_id=status.hardware_id,
        values=[KeyValue(key=k, value=v) for k, v in status.values],
    )


def status_from_msg(msg: DiagnosticStatus, path: str = "status") -> HealthStatus:
    """Read one ``DiagnosticStatus``; an unknown level is rejected."""
    level = _SEVERITY_OF.get(bytes(msg.level))
    if level is None:
        raise RecordError(f"{path}.level", f"must be 0..3, got {msg.level!r}")
    try:
        return HealthStatus(
            name=msg.name,
            level=level,
            message=msg.message,
            hardware_id=msg.hardware_id,
            values=tuple((kv.key, kv.value) for kv in msg.values),
        )
    except RecordError as e:
        raise RecordError(path, f"{e.field}: {e.reason}") from e


def health_to_msg(statuses: Sequence[HealthStatus], stamp_ns: int) -> DiagnosticArray:
    """Statuses stamped ``stamp_ns`` (ns), for ``/diagnostics``."""
    return DiagnosticArray(
        header=_header(stamp_ns), status=[status_to_msg(s) for s in statuses]
    )


def health_from_msg(msg: DiagnosticArray) -> tuple[HealthStatus, ...]:
    """The statuses of a ``/diagnostics`` message (its stamp: ``stamp_from_msg``)."""
    return tuple(status_from_msg(s, f"diagnostics.status[{i}]") for i, s in enumerate(msg.status))


def alarm_to_status(alarm: Alarm, site_id: str) -> HealthStatus:
    """The ``HealthStatus`` an alarm of site ``site_id`` travels as."""
    for field, value in (("site_id", site_id), ("alarm.kind", alarm.kind)):
        if not value or "/" in value:
            raise RecordError(field, f"must be non-empty without '/', got {value!r}")
    values = (repr(float(alarm.value)), repr(float(alarm.limit)), alarm.unit, alarm.subject,
              alarm.passage_id)
    return HealthStatus(
        name=f"wim/{site_id}/{alarm.kind}",
        level=alarm.severity,
        message=alarm.message,
        hardware_id=site_id,
        values=tuple(zip(ALARM_KEYS, values, strict=True)),
    )


def alarm_from_status(
    status: HealthStatus, path: str = "alarm", site_id: str | None = None
) -> Alarm:
    """The alarm a status carries; checks name, hardware id, keys and numbers."""
    m = _ALARM_NAME.fullmatch(status.name)
    if m is None:
        raise RecordError(f"{path}.name", f"must be wim/<site>/<kind>, got {status.name!r}")
    site, kind = m.groups()
    if site_id is not None and site != site_id:
        raise RecordError(f"{path}.name", f"is for site {site!r}, expected {site_id!r}")
    if status.hardware_id != site:
        raise RecordError(f"{path}.hardware_id", f"must be the site id {site!r}")
    if status.level == "stale":
        raise RecordError(f"{path}.level", "an alarm is OK, WARN or ERROR, not STALE")
    keys = tuple(k for k, _ in status.values)
    if keys != ALARM_KEYS:
        raise RecordError(f"{path}.values", f"keys must be {list(ALARM_KEYS)}, got {list(keys)}")
    v = dict(status.values)
    for key in ("value", "limit"):
        if not _FLOAT.fullmatch(v[key]):
            raise RecordError(f"{path}.values.{key}", f"must be a decimal number, got {v[key]!r}")
    return Alarm(
        kind=kind,
        severity=status.level,
        subject=v["subject"],
        value=float(v["value"]),
        limit=float(v["limit"]),
        unit=v["unit"],
        message=status.message,
        passage_id=v["passage_id"],
    )


def alarms_to_msg(alarms: Sequence[Alarm], *, site_id: str, stamp_ns: int) -> DiagnosticArray:
    """The alarms of one passage of site ``site_id``, stamped ``stamp_ns`` (the passage end)."""
    return health_to_msg([alarm_to_status(a, site_id) for a in alarms], stamp_ns)


def alarms_from_msg(msg: DiagnosticArray, *, site_id: str | None = None) -> tuple[Alarm, ...]:
    """Validate and read the alarms of a ``wim/alarms`` message (of ``site_id`` if given)."""
    paths = [f"alarms.status[{i}]" for i in range(len(msg.status))]
    return tuple(
        alarm_from_status(status_from_msg(s, p), p, site_id)
        for s, p in zip(msg.status, paths, strict=True)
    )


def _header(stamp_ns: int) -> Header:
    return Header(stamp=stamp_to_msg(stamp_ns))
