"""Read rosbag2 directories back: raw CDR messages in time order, the bag's summary, rclpy messages.

Everything a user can get wrong about a bag (a wrong path, a recording that never closed, a file
cut short or overwritten, a type this machine has no Python module for, a topic the bag lacks)
raises :class:`BagError` with a one-line reason; rosbags', sqlite's and mcap's own exceptions
never reach the caller. Only :func:`deserialize` needs rclpy (imported when first used), so the
rest runs without ROS.
"""

from __future__ import annotations

import importlib
from collections.abc import Collection, Iterator
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import yaml
from rosbags.interfaces import Connection
from rosbags.rosbag2 import Reader, ReaderError

from uav_landing.bag.writer import STORAGES, BagError, _check_msgtype

MessageTuple = tuple[str, str, int, bytes]
"""(topic, msgtype "pkg/msg/Name", receive time [ns], CDR bytes)."""


def _reason(exc: BaseException) -> str:
    """An exception from a storage library as one readable line."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) < 300 else text[:297] + "..."


def _load_metadata(path: Path) -> dict[str, Any]:
    """metadata.yaml's ``rosbag2_bagfile_information``, checked enough to give clear reasons.

    rosbags checks it too, but reports a missing key as a KeyError repr; this names the file.
    """
    if not path.exists():
        raise BagError(f"bag {path} does not exist")
    if not path.is_dir():
        raise BagError(f"bag {path} is not a directory (a rosbag2 bag is a directory with metadata.yaml)")
    meta_path = path / "metadata.yaml"
    if not meta_path.is_file():
        raise BagError(f"bag {path} has no metadata.yaml (not a rosbag2 bag, or its recording never closed)")
    try:
        doc = yaml.safe_load(meta_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise BagError(f"cannot read {meta_path}: {_reason(exc)}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        raise BagError(f"{meta_path} is not valid YAML ({where}{getattr(exc, 'problem', None) or _reason(exc)})") from None
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise BagError(f"{meta_path} has no 'rosbag2_bagfile_information' mapping: not rosbag2 metadata")
    for key in ("version", "storage_identifier", "relative_file_paths", "topics_with_message_count"):
        if key not in info:
            raise BagError(f"{meta_path} lacks '{key}': garbled rosbag2 metadata")
    version = info["version"]
    if not isinstance(version, int) or not 1 <= version <= 9:
        raise BagError(f"{meta_path}: rosbag2 metadata version {version!r} is not one this reader knows (1 to 9)")
    storage = info["storage_identifier"]
    if storage not in STORAGES:
        raise BagError(f"bag {path} uses storage '{storage}'; this reader knows {', '.join(STORAGES)}")
    files = info["relative_file_paths"]
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        raise BagError(f"{meta_path}: 'relative_file_paths' is not a list of file names")
    if missing := [f for f in files if not (path / Path(f).name).is_file()]:
        raise BagError(f"bag {path} lacks its storage file {', '.join(missing)} (listed in metadata.yaml)")
    return info


class BagReader:
    """An open rosbag2 directory: its topics, its summary and its messages in time order."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.metadata = _load_metadata(self.path)
        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except Exception as exc:  # ReaderError, sqlite3/apsw errors, struct errors, OSError ...
            reason = _reason(exc)
            if isinstance(exc, ReaderError) and "metadata" in reason.lower():
                raise BagError(f"bag {self.path} has garbled metadata.yaml: {reason}") from None
            files = ", ".join(self.metadata["relative_file_paths"])
            raise BagError(f"cannot open bag {self.path}: storage file {files} is truncated or corrupt ({reason})") from None
        self.connections: list[Connection] = list(self._reader.connections)
        self.topics: dict[str, str] = {c.topic: c.msgtype for c in self.connections}
        """topic -> message type, as metadata.yaml lists them."""

    def _select(self, topics: Collection[str] | None) -> list[Connection]:
        if topics is None:
            return self.connections
        wanted = list(dict.fromkeys(topics))
        if missing := [t for t in wanted if t not in self.topics]:
            raise BagError(f"bag {self.path} has no topic {', '.join(missing)} "
                           f"(it has {', '.join(sorted(self.topics)) or 'no topics'})")
        return [c for c in self.connections if c.topic in wanted]

    def messages(self, topics: Collection[str] | None = None, start_ns: int | None = None) -> Iterator[MessageTuple]:
        """Messages of ``topics`` (all when None) at or after ``start_ns``, in time order.

        Asked-for topics the bag lacks raise at once, not at the first iteration.
        """
        conns = self._select(topics)
        if not conns:
            return iter(())
        return self._iterate(conns, start_ns)

    def _iterate(self, conns: list[Connection], start_ns: int | None) -> Iterator[MessageTuple]:
        it = self._reader.messages(connections=conns, start=start_ns)
        while True:
            try:
                conn, t_ns, data = next(it)
            except StopIteration:
                return
            except Exception as exc:  # a damaged chunk or page found only when read
                raise BagError(f"bag {self.path} is corrupt: {_reason(exc)}") from None
            yield conn.topic, conn.msgtype, t_ns, bytes(data)

    def info(self) -> dict[str, Any]:
        """The summary ``ros2 bag info`` prints, as a dict (times in ns, inclusive of the last message).

        Keys: path, storage, version, ros_distro, message_count, start_ns, end_ns (None when
        empty), duration_ns, duration_s, topics {topic: {type, count, qos}}, custom_data.
        """
        r = self._reader
        count = r.message_count
        # rosbags' end_time is exclusive (last stamp + 1 ns); ros2 bag info shows the last stamp.
        start = r.start_time if count else None
        end = r.end_time - 1 if count else None
        duration = (end - start) if count else 0
        topics: dict[str, dict[str, Any]] = {}
        for c in self.connections:
            qos = [q.reliability.name.lower() for q in getattr(c.ext, "offered_qos_profiles", [])]
            entry = topics.setdefault(c.topic, {"type": c.msgtype, "count": 0, "qos": qos})
            entry["count"] += c.msgcount
        return {
            "path": str(self.path),
            "storage": str(self.metadata.get("storage_identifier")),
            "version": self.metadata.get("version"),
            "ros_distro": self.metadata.get("ros_distro"),
            "message_count": count,
            "start_ns": start,
            "end_ns": end,
            "duration_ns": duration,
            "duration_s": duration * 1e-9,
            "topics": topics,
            "custom_data": dict(self.metadata.get("custom_data") or {}),
        }

    def definition(self, topic: str) -> str:
        """The message definition text stored for ``topic`` ('' when the bag has none)."""
        self._select([topic])
        return next(c.msgdef.data for c in self.connections if c.topic == topic)

    def close(self) -> None:
        if self._reader.is_open:
            try:
                self._reader.close()
            except Exception:
                pass  # closing a damaged file may fail too; nothing is left to lose

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> Literal[False]:
        self.close()
        return False


def read_messages(path: str | Path, topics: Collection[str] | None = None) -> Iterator[MessageTuple]:
    """(topic, msgtype, t_ns, raw CDR) of every message of ``topics`` (all when None), in time order.

    The bag is opened and the topics checked now (BagError at once); it is closed when the
    iteration ends or the iterator is closed.
    """
    reader = BagReader(path)
    try:
        it = reader.messages(topics)
    except BaseException:
        reader.close()
        raise

    def gen() -> Iterator[MessageTuple]:
        try:
            yield from it
        finally:
            reader.close()

    return gen()


def bag_info(path: str | Path) -> dict[str, Any]:
    """The bag's summary (see :meth:`BagReader.info`)."""
    with BagReader(path) as reader:
        return reader.info()


_classes: dict[str, Any] = {}


def message_class(msgtype: str) -> Any:
    """The rclpy message class of "pkg/msg/Name", imported from ``pkg.msg``."""
    cls = _classes.get(msgtype)
    if cls is None:
        _check_msgtype(msgtype)
        pkg, _, name = msgtype.split("/")
        try:
            cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
        except (ImportError, AttributeError):
            raise BagError(f"unknown message type '{msgtype}': no Python module {pkg}.msg with {name} "
                           "(is its interface package installed and sourced?)") from None
        _classes[msgtype] = cls
    return cls


def deserialize(msgtype: str, data: bytes) -> Any:
    """The rclpy message ``data`` (CDR bytes) holds, of type ``msgtype`` ("pkg/msg/Name")."""
    from rclpy.serialization import deserialize_message

    cls = message_class(msgtype)
    try:
        return deserialize_message(data, cls)
    except Exception as exc:
        raise BagError(f"cannot deserialize a {msgtype} from {len(data)} bytes: {_reason(exc)}") from None
