"""A message type's definition text and RIHS01 hash, found where rosbag2 finds them: its package's share directory.

``ros2 bag record`` (Jazzy) stores, per type, the installed ``share/<pkg>/msg/<Name>.msg`` with
every type it uses appended after a separator line (rosbag2_cpp's LocalMessageDefinitionSource),
and per topic the REP-2011 type hash the publishers announce, which rosidl generated into
``share/<pkg>/msg/<Name>.json`` next to the .msg. This module reads both from the installed
interface packages, so that a bag of ours carries what a bag of rosbag2's would; nothing here
needs rclpy.
"""

from __future__ import annotations

import functools
import importlib.util
import json
import re
import sys
from pathlib import Path
from typing import NamedTuple

SEPARATOR = "=" * 80 + "\n"
"""The line rosbag2 puts before each appended definition (then ``MSG: pkg/Name`` or ``IDL: pkg/msg/Name``)."""

_RIHS01 = re.compile(r"RIHS01_[0-9a-f]{64}")

# How rosbag2 finds the types a definition uses, reproduced so that the same files are appended
# in the same order: in .msg text, the first word of each line (with an optional array suffix
# and whitespace after it) that is not a primitive; in .idl text, each #include'd file.
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+", re.ASCII)
_IDL_INCLUDE = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)', re.ASCII)
_TYPE_NAME = re.compile(r"([a-zA-Z0-9_]+)/(?:msg/)?([a-zA-Z0-9_]+)", re.ASCII)
_PRIMITIVES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
                         "int32", "uint32", "int64", "uint64", "string"})
_MAX_DEPTH = 50  # a definition nested deeper than any real one is a loop


class TypeDefinition(NamedTuple):
    """What a bag stores about a message type: the definition text, its type hash, the text's encoding."""

    text: str
    """The full definition: the type's own, then each type it uses after a separator line."""
    type_hash: str
    """RIHS01_<64 hex>, or '' when the type's description is not installed (as rosbag2 writes it then)."""
    encoding: str
    """'ros2msg' (from .msg files) or 'ros2idl' (from .idl files, when a .msg is missing)."""


@functools.cache
def share_directory(package: str) -> Path | None:
    """The installed ``share/<package>`` directory, or None when the package is not installed.

    The ament index first (a sourced ROS install or workspace), then the prefix the package's
    Python module is installed under: pip-installed ROS wheels put ``share/`` next to ``lib/``
    in their prefix (a venv) without registering it where AMENT_PREFIX_PATH points.
    """
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(package))
    except (ImportError, LookupError, OSError, ValueError):
        pass  # not indexed (or no index at all): look next to the Python module
    try:
        spec = importlib.util.find_spec(package)
    except (ImportError, ValueError):
        spec = None
    locations: list[str] = []
    if spec is not None:
        locations = list(spec.submodule_search_locations or ([spec.origin] if spec.origin else []))
    candidates = [parent / "share" / package for loc in locations for parent in Path(loc).resolve().parents]
    candidates.append(Path(sys.prefix) / "share" / package)
    return next((c for c in candidates if (c / "package.xml").is_file() or (c / "msg").is_dir()), None)


def _split(msgtype: str) -> tuple[str, str] | None:
    match = _TYPE_NAME.fullmatch(msgtype)
    return (match[1], match[2]) if match else None


@functools.cache
def type_hash(msgtype: str) -> str:
    """The RIHS01 hash of ``msgtype`` ("pkg/msg/Name") from its installed type description; '' if there is none."""
    parts = _split(msgtype)
    share = share_directory(parts[0]) if parts else None
    if share is None:
        return ""
    try:
        doc = json.loads((share / "msg" / f"{parts[1]}.json").read_bytes())
        entries = doc["type_hashes"]
    except (OSError, ValueError, KeyError, TypeError):
        return ""
    wanted = f"{parts[0]}/msg/{parts[1]}"
    for entry in entries if isinstance(entries, list) else []:
        if isinstance(entry, dict) and entry.get("type_name") == wanted:
            value = entry.get("hash_string")
            return value if isinstance(value, str) and _RIHS01.fullmatch(value) else ""
    return ""


class _NotFound(Exception):
    pass


def _read(name: str, suffix: str) -> str:
    parts = _split(name)
    share = share_directory(parts[0]) if parts else None
    if share is None:
        raise _NotFound(name)
    try:
        # Bytes, not read_text: the stored text must be the file's, line endings included.
        return (share / "msg" / f"{parts[1]}{suffix}").read_bytes().decode("utf-8", errors="replace")
    except OSError:
        raise _NotFound(name) from None


def _dependencies(text: str, package: str, idl: bool) -> list[str]:
    if idl:
        found = set(_IDL_INCLUDE.findall(text))
    else:
        found = {word if "/" in word else f"{package}/{word}"
                 for word in _MSG_FIELD_TYPE.findall(text) if word not in _PRIMITIVES}
    return sorted(found)


def _full_text(msgtype: str, idl: bool) -> str:
    suffix, label = (".idl", "IDL: ") if idl else (".msg", "MSG: ")
    seen: set[str] = set()

    def expand(name: str, depth: int) -> str:
        if depth > _MAX_DEPTH:
            raise _NotFound(name)
        text = _read(name, suffix)
        out = [text]
        for dep in _dependencies(text, name.split("/", 1)[0], idl):
            if dep not in seen:
                seen.add(dep)
                out += ["\n", SEPARATOR, label, dep, "\n", expand(dep, depth + 1)]
        return "".join(out)

    body = expand(msgtype, 0)
    # rosbag2 heads an IDL definition with its own separator too; a .msg one starts bare.
    return f"{SEPARATOR}{label}{msgtype}\n{body}" if idl else body


@functools.cache
def installed_definition(msgtype: str) -> TypeDefinition | None:
    """rosbag2's definition of ``msgtype`` ("pkg/msg/Name") from the installed files; None if they are missing.

    The .msg files when the type and every type it uses have one, else the .idl files (rosbag2's
    fallback), else None.
    """
    for idl, encoding in ((False, "ros2msg"), (True, "ros2idl")):
        try:
            return TypeDefinition(_full_text(msgtype, idl), type_hash(msgtype), encoding)
        except _NotFound:
            continue
    return None


_CACHED = (share_directory, type_hash, installed_definition)  # the cached originals, even if replaced


def clear_caches() -> None:
    """Forget what was looked up (packages installed meanwhile, or tests that move them)."""
    for fn in _CACHED:
        fn.cache_clear()
