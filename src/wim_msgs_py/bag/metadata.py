"""rosbag2 ``metadata.yaml`` (version 9) and the QoS-profile text of MCAP channels.

The YAML is emitted in yaml-cpp's block style (what ``ros2 bag record`` writes):
two-space indents, sequences indented under their key, empty strings as ``""``
and an empty map as ``~``. ``offered_qos_profiles`` is, in version 9, a YAML list
of dicts in ``metadata.yaml`` and the same list dumped as text in the channel
metadata: readers such as ``rosbags`` match the two, so both come from one dict.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import yaml

from wim_msgs_py.bag.errors import BagFormatError

METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
STORAGE_ID = "mcap"
# rmw's "infinite" duration as rosbag2 writes it (RMW_DURATION_INFINITE).
INFINITE_SEC_NSEC = {"sec": 9223372036, "nsec": 854775807}

QOS_CHOICES = {
    "history": ("keep_last", "keep_all", "system_default", "unknown"),
    "reliability": ("reliable", "best_effort", "system_default", "best_available", "unknown"),
    "durability": ("volatile", "transient_local", "system_default", "best_available", "unknown"),
    "liveliness": (
        "automatic", "manual_by_topic", "system_default", "best_available", "unknown",
    ),
}
_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")
QOS_KEYS = (
    "history", "depth", "reliability", "durability", "deadline", "lifespan",
    "liveliness", "liveliness_lease_duration", "avoid_ros_namespace_conventions",
)


def qos_profile(
    *,
    history: str = "keep_last",
    depth: int = 10,
    reliability: str = "reliable",
    durability: str = "volatile",
    deadline: Mapping[str, int] = INFINITE_SEC_NSEC,
    lifespan: Mapping[str, int] = INFINITE_SEC_NSEC,
    liveliness: str = "automatic",
    liveliness_lease_duration: Mapping[str, int] = INFINITE_SEC_NSEC,
    avoid_ros_namespace_conventions: bool = False,
) -> dict[str, Any]:
    """One offered QoS profile as a rosbag2 v9 dict (durations as ``{sec, nsec}``)."""
    return normalize_qos(
        {
            "history": history, "depth": depth, "reliability": reliability,
            "durability": durability, "deadline": dict(deadline), "lifespan": dict(lifespan),
            "liveliness": liveliness,
            "liveliness_lease_duration": dict(liveliness_lease_duration),
            "avoid_ros_namespace_conventions": avoid_ros_namespace_conventions,
        },
        "qos",
    )


def normalize_qos(profile: Mapping[str, Any], where: str) -> dict[str, Any]:
    """Check one profile dict and return it with keys in rosbag2 order.

    Integer policies (metadata version <= 8) are accepted and turned into names.
    """
    missing = [k for k in QOS_KEYS if k not in profile]
    if missing:
        raise BagFormatError(where, f"QoS profile lacks {missing}")
    out: dict[str, Any] = {}
    for key in QOS_KEYS:
        value = profile[key]
        path = f"{where}.{key}"
        if key in QOS_CHOICES:
            choices = QOS_CHOICES[key]
            if isinstance(value, int) and not isinstance(value, bool):
                # rmw enums: 0 system_default, then the order of the rmw headers.
                by_int = {
                    "history": ("system_default", "keep_last", "keep_all"),
                    "reliability": ("system_default", "reliable", "best_effort"),
                    "durability": ("system_default", "transient_local", "volatile"),
                    "liveliness": ("system_default", "automatic", "", "manual_by_topic"),
                }[key]
                value = by_int[value] if 0 <= value < len(by_int) and by_int[value] else "unknown"
            if value not in choices:
                raise BagFormatError(path, f"must be one of {choices}, got {value!r}")
        elif key == "depth":
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise BagFormatError(path, f"must be an integer >= 0, got {value!r}")
        elif key in _DURATIONS:
            if not (isinstance(value, Mapping) and set(value) == {"sec", "nsec"}):
                raise BagFormatError(path, f"must be a mapping {{sec, nsec}}, got {value!r}")
            value = {"sec": int(value["sec"]), "nsec": int(value["nsec"])}
        elif not isinstance(value, bool):
            raise BagFormatError(path, f"must be a bool, got {value!r}")
        out[key] = value
    return out


def normalize_qos_list(profiles: Sequence[Mapping[str, Any]] | str, where: str) -> list[dict]:
    """A list of profiles (or its YAML text, as in channel metadata) -> checked dicts."""
    if isinstance(profiles, str):
        try:
            profiles = yaml.safe_load(profiles) or []
        except yaml.YAMLError as exc:
            raise BagFormatError(where, f"offered_qos_profiles is not YAML: {exc}") from None
    if not isinstance(profiles, Sequence) or isinstance(profiles, (str, bytes)):
        raise BagFormatError(where, f"offered_qos_profiles must be a list, got {profiles!r}")
    return [normalize_qos(p, f"{where}[{i}]") for i, p in enumerate(profiles)]


# ---------------------------------------------------------------- yaml-cpp style emitter
_PLAIN = re.compile(r"^[A-Za-z0-9_./][A-Za-z0-9_./ :-]*$")
_YAML_WORDS = frozenset(["null", "~", "true", "false", "yes", "no", "on", "off", "y", "n"])


def _scalar(value: Any) -> str:
    if value is None:
        return "~"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    text = str(value)
    needs_quotes = (
        not text
        or not _PLAIN.match(text)
        or text.lower() in _YAML_WORDS
        or text.endswith(" ")
        or ": " in text
        or _looks_numeric(text)
    )
    return json.dumps(text) if needs_quotes else text


def _looks_numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _emit(value: Any, indent: int, lines: list[str], prefix: str) -> None:
    """Append ``value`` in block style; ``prefix`` is the text before it on its first line."""
    pad = " " * indent
    if isinstance(value, Mapping) and value:
        first = True
        for key, item in value.items():
            head = prefix if first else pad
            first = False
            _emit_item(f"{head}{key}:", item, indent, lines)
    elif isinstance(value, Sequence) and not isinstance(value, str) and value:
        first = True
        for item in value:
            head = prefix if first else pad
            first = False
            _emit(item, indent + 2, lines, f"{head}- ")
    else:
        lines.append(f"{prefix}{_scalar(value if not isinstance(value, Mapping) else None)}")


def _emit_item(head: str, item: Any, indent: int, lines: list[str]) -> None:
    is_block = (isinstance(item, Mapping) and item) or (
        isinstance(item, Sequence) and not isinstance(item, str) and item
    )
    if not is_block:
        empty = "[]" if isinstance(item, Sequence) and not isinstance(item, str) else None
        lines.append(f"{head} {empty or _scalar(None if isinstance(item, Mapping) else item)}")
        return
    lines.append(head)
    _emit(item, indent + 2, lines, " " * (indent + 2))


def dump_yaml(value: Mapping[str, Any] | Sequence[Any]) -> str:
    """Block-style YAML as yaml-cpp's ``YAML::Dump`` writes it (no trailing newline)."""
    lines: list[str] = []
    _emit(value, 0, lines, "")
    return "\n".join(lines)


def qos_text(profiles: Sequence[Mapping[str, Any]]) -> str:
    """Channel-metadata text of ``offered_qos_profiles`` (empty string for no profiles)."""
    return dump_yaml(list(profiles)) if profiles else ""


# ---------------------------------------------------------------- bag metadata
@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag.

    ``offered_qos_profiles`` holds rosbag2 v9 profile dicts (see ``qos_profile``);
    ``type_description_hash`` is the RIHS01 hash (empty when unknown).
    """

    name: str
    type: str
    offered_qos_profiles: tuple[dict[str, Any], ...] = ()
    type_description_hash: str = ""
    serialization_format: str = "cdr"
    message_count: int = 0

    def topic_metadata(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "type": self.type,
            "serialization_format": self.serialization_format,
            "offered_qos_profiles": [dict(p) for p in self.offered_qos_profiles],
            "type_description_hash": self.type_description_hash,
        }


@dataclass(frozen=True)
class FileInfo:
    """One ``.mcap`` file of a bag: relative path, first log time, duration, count (ns)."""

    path: str
    starting_time_ns: int
    duration_ns: int
    message_count: int


@dataclass(frozen=True)
class BagInfo:
    """What ``metadata.yaml`` says about a bag."""

    topics: tuple[TopicInfo, ...]
    files: tuple[FileInfo, ...]
    starting_time_ns: int
    duration_ns: int
    message_count: int
    custom_data: dict[str, str] = field(default_factory=dict)
    ros_distro: str = ROS_DISTRO
    compression_format: str = ""
    compression_mode: str = ""

    @property
    def end_time_ns(self) -> int:
        return self.starting_time_ns + self.duration_ns

    def to_dict(self) -> dict[str, Any]:
        return {
            "rosbag2_bagfile_information": {
                "version": METADATA_VERSION,
                "storage_identifier": STORAGE_ID,
                "duration": {"nanoseconds": self.duration_ns},
                "starting_time": {"nanoseconds_since_epoch": self.starting_time_ns},
                "message_count": self.message_count,
                "topics_with_message_count": [
                    {"topic_metadata": t.topic_metadata(), "message_count": t.message_count}
                    for t in self.topics
                ],
                "compression_format": self.compression_format,
                "compression_mode": self.compression_mode,
                "relative_file_paths": [f.path for f in self.files],
                "files": [
                    {
                        "path": f.path,
                        "starting_time": {"nanoseconds_since_epoch": f.starting_time_ns},
                        "duration": {"nanoseconds": f.duration_ns},
                        "message_count": f.message_count,
                    }
                    for f in self.files
                ],
                "custom_data": dict(self.custom_data) or None,
                "ros_distro": self.ros_distro,
            }
        }

    def to_yaml(self) -> str:
        return dump_yaml(self.to_dict()) + "\n"


def summarize(
    topics: Sequence[TopicInfo], files: Sequence[FileInfo], **extra: Any
) -> BagInfo:
    """BagInfo whose totals are those of ``files``."""
    used = [f for f in files if f.message_count]
    start = min((f.starting_time_ns for f in used), default=0)
    end = max((f.starting_time_ns + f.duration_ns for f in used), default=start)
    return BagInfo(
        topics=tuple(topics),
        files=tuple(files),
        starting_time_ns=start,
        duration_ns=end - start,
        message_count=sum(f.message_count for f in files),
        **extra,
    )


def _get(node: Any, key: str, where: str) -> Any:
    if not isinstance(node, Mapping) or key not in node:
        raise BagFormatError(f"{where}.{key}", "is missing")
    return node[key]


def parse_metadata(text: str, where: str = "metadata.yaml") -> BagInfo:
    """Parse a rosbag2 ``metadata.yaml`` (version >= 4; QoS text of v4-8 accepted)."""
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise BagFormatError(where, f"is not YAML: {exc}") from None
    root = _get(doc, "rosbag2_bagfile_information", where)
    where = f"{where}:rosbag2_bagfile_information"
    storage = _get(root, "storage_identifier", where)
    if storage != STORAGE_ID:
        raise BagFormatError(f"{where}.storage_identifier", f"is {storage!r}, not 'mcap'")
    topics = []
    for i, item in enumerate(_get(root, "topics_with_message_count", where) or []):
        tw = f"{where}.topics_with_message_count[{i}].topic_metadata"
        meta = _get(item, "topic_metadata", tw.rsplit(".", 1)[0])
        topics.append(
            TopicInfo(
                name=_get(meta, "name", tw),
                type=_get(meta, "type", tw),
                offered_qos_profiles=tuple(
                    normalize_qos_list(meta.get("offered_qos_profiles") or [], tw)
                ),
                type_description_hash=meta.get("type_description_hash", "") or "",
                serialization_format=_get(meta, "serialization_format", tw),
                message_count=int(item.get("message_count", 0)),
            )
        )
    files = tuple(
        FileInfo(
            path=_get(f, "path", f"{where}.files[{i}]"),
            starting_time_ns=int(_get(f, "starting_time", where)["nanoseconds_since_epoch"]),
            duration_ns=int(_get(f, "duration", where)["nanoseconds"]),
            message_count=int(_get(f, "message_count", where)),
        )
        for i, f in enumerate(root.get("files") or [])
    )
    if not files:
        files = tuple(FileInfo(p, 0, 0, 0) for p in _get(root, "relative_file_paths", where))
    return BagInfo(
        topics=tuple(topics),
        files=files,
        starting_time_ns=int(_get(root, "starting_time", where)["nanoseconds_since_epoch"]),
        duration_ns=int(_get(root, "duration", where)["nanoseconds"]),
        message_count=int(_get(root, "message_count", where)),
        custom_data={str(k): str(v) for k, v in (root.get("custom_data") or {}).items()},
        ros_distro=str(root.get("ros_distro", "") or ""),
        compression_format=str(root.get("compression_format", "") or ""),
        compression_mode=str(root.get("compression_mode", "") or ""),
    )
