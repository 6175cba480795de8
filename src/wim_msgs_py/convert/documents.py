"""JSON-document records <-> ``std_msgs/String`` (schemas in ``wim_msgs_py.jsoncodec``)."""

from __future__ import annotations

from typing import Any

from std_msgs.msg import String

from wim_msgs_py.jsoncodec import from_json, to_json
from wim_msgs_py.records import FilterSpec, PassageReport, SiteInfo, TrainTruth, VehicleRead


def document_to_msg(record: Any) -> String:
    """A record of ``jsoncodec.SCHEMAS`` (``VehicleRead``, ``SiteInfo``, ...) as JSON."""
    return String(data=to_json(record))


def document_from_msg(msg: String, cls: type) -> Any:
    """Validate and read the ``cls`` document a ``String`` carries."""
    return from_json(cls, msg.data)


def vehicle_to_msg(read: VehicleRead) -> String:
    return document_to_msg(read)


def vehicle_from_msg(msg: String) -> VehicleRead:
    return document_from_msg(msg, VehicleRead)


def site_to_msg(site: SiteInfo) -> String:
    return document_to_msg(site)


def site_from_msg(msg: String) -> SiteInfo:
    return document_from_msg(msg, SiteInfo)


def report_to_msg(report: PassageReport) -> String:
    return document_to_msg(report)


def report_from_msg(msg: String) -> PassageReport:
    return document_from_msg(msg, PassageReport)


def truth_to_msg(truth: TrainTruth) -> String:
    return document_to_msg(truth)


def truth_from_msg(msg: String) -> TrainTruth:
    return document_from_msg(msg, TrainTruth)


def filter_to_msg(spec: FilterSpec) -> String:
    return document_to_msg(spec)


def filter_from_msg(msg: String) -> FilterSpec:
    return document_from_msg(msg, FilterSpec)
