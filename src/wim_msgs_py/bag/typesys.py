"""Message definitions and type hashes of standard ROS 2 types, read from the installed share.

Schema text follows rosbag2's ``LocalMessageDefinitionSource`` (``ros2msg``): the
type's ``.msg`` file as it is (comments kept), then, depth first and each type
once, every dependency as a line of 80 ``=``, a line ``MSG: pkg/Name`` and its
``.msg``. Dependencies of a file are the field types found at line starts, in
sorted order, as rosbag2 collects them in a ``std::set``.
"""

from __future__ import annotations

import functools
import json
import os
import re
import sys
from pathlib import Path

from wim_msgs_py.bag.errors import TypeDefinitionError

SEPARATOR = "=" * 80
_PRIMITIVES = frozenset(
    (
        "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
        "int32", "uint32", "int64", "uint64", "string",
    )
)
# Same pattern as rosbag2's MSG_FIELD_TYPE_REGEX: a type word at a line start.
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_TYPE_NAME = re.compile(r"^([a-zA-Z]\w*)/(?:(msg)/)?([a-zA-Z]\w*)$")


def share_dirs() -> tuple[Path, ...]:
    """Directories searched for ``<pkg>/msg/<Name>.msg``: AMENT_PREFIX_PATH, then the venv."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes += [sys.prefix, sys.base_prefix]
    seen: dict[Path, None] = {}
    for prefix in prefixes:
        share = Path(prefix) / "share"
        if share.is_dir():
            seen.setdefault(share, None)
    return tuple(seen)


def split_type_name(type_name: str) -> tuple[str, str]:
    """``pkg/msg/Name`` or ``pkg/Name`` -> (``pkg``, ``Name``)."""
    match = _TYPE_NAME.match(type_name)
    if match is None:
        raise TypeDefinitionError(f"{type_name!r} is not a message type name like pkg/msg/Name")
    return match.group(1), match.group(3)


def _msg_file(type_name: str, suffix: str) -> Path:
    pkg, name = split_type_name(type_name)
    for share in share_dirs():
        path = share / pkg / "msg" / f"{name}{suffix}"
        if path.is_file():
            return path
    raise TypeDefinitionError(
        f"{type_name}: no {pkg}/msg/{name}{suffix} under {[str(s) for s in share_dirs()]}"
    )


@functools.cache
def msg_text(type_name: str) -> str:
    """The ``.msg`` file of a type, byte for byte."""
    return _msg_file(type_name, ".msg").read_text(encoding="utf-8")


def msg_dependencies(text: str, package: str) -> tuple[str, ...]:
    """Non-primitive field types of a ``.msg`` text as ``pkg/Name``, sorted, unique."""
    deps = set()
    for match in _FIELD_TYPE.finditer(text):
        word = match.group(1)
        if word in _PRIMITIVES:
            continue
        deps.add(word if "/" in word else f"{package}/{word}")
    return tuple(sorted(deps))


@functools.cache
def message_definition(type_name: str) -> str:
    """Full ``ros2msg`` schema text of a type with all its dependencies (see module doc)."""
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise TypeDefinitionError(f"{type_name}: dependency chain too deep at {name}")
        text = msg_text(name)
        result = text
        for dep in msg_dependencies(text, split_type_name(name)[0]):
            if dep not in seen:
                seen.add(dep)
                result += f"\n{SEPARATOR}\nMSG: {dep}\n" + append(dep, depth - 1)
        return result

    return append(type_name, 50)


@functools.cache
def type_hash(type_name: str) -> str:
    """RIHS01 type description hash of ``pkg/msg/Name`` from its ``.json`` next to the ``.msg``."""
    pkg, name = split_type_name(type_name)
    full = f"{pkg}/msg/{name}"
    path = _msg_file(type_name, ".json")
    for entry in json.loads(path.read_text(encoding="utf-8")).get("type_hashes", []):
        if entry.get("type_name") == full:
            return str(entry["hash_string"])
    raise TypeDefinitionError(f"{type_name}: {path} holds no type hash for {full}")


def full_type_name(type_name: str) -> str:
    """``pkg/Name`` or ``pkg/msg/Name`` -> ``pkg/msg/Name``."""
    pkg, name = split_type_name(type_name)
    return f"{pkg}/msg/{name}"
