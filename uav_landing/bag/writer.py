"""Write rosbag2 directories as ROS 2 Jazzy's rosbag2 writes them, from already-serialized CDR messages.

ROS-free: it takes the bytes rclpy already serialized (a raw subscription hands them over), so
recording never deserializes or re-serializes a message and the bag holds exactly what went over
the wire. The bag is the one ``ros2 bag record`` would make, so that ``ros2 bag info/play`` on a
Jazzy install take it as their own:

- metadata.yaml: version 9, ``ros_distro: jazzy``, per topic the QoS profiles its publisher
  offered (YAML lists with named enums) and the type's RIHS01 hash (PyYAML writes it; rosbag2
  reads it with yaml-cpp, which takes any YAML with these keys and values);
- mcap (foxglove's ``mcap`` writer with rosbag2_storage_mcap's default: uncompressed chunks):
  header profile ``ros2``, per type a ``ros2msg`` schema holding the installed .msg text with the
  types it uses appended, per topic a channel whose metadata holds ``offered_qos_profiles`` and
  ``topic_type_hash``, and the bag's metadata in a ``rosbag2`` metadata record;
- sqlite3 (rosbag2_storage_sqlite3, database schema 4): the ``schema``, ``metadata``, ``topics``,
  ``message_definitions`` and ``messages`` tables.

A recording survives its recorder's death (SIGKILL, a crash) but for its last moments: every
:data:`FLUSH_PERIOD_S` of wall time (checked at each message, and by the recorder node's timer
when nothing arrives) :meth:`BagWriter.flush` closes the mcap chunk in progress, however small,
and hands the file's buffer to the OS (sqlite3: commits, in WAL mode as rosbag2's "resilient"
preset), then rewrites metadata.yaml atomically. metadata.yaml is there from the start, marked as
unfinished (a top-level :data:`UNFINISHED_KEY` section beside rosbag2's, which rosbag2 and rosbags
ignore); :meth:`BagWriter.close` replaces it with the final one, without the mark, and completes
the storage file. A bag left unfinished is read by :mod:`.reader` up to its last complete record
and completed by ``uav-landing-bag-reindex`` (:mod:`.reindex`). Data handed to the OS survives the
process, not a power cut: nothing is fsync'ed (rosbag2 does not either).

Definitions and hashes come from the interface packages' installed files (:mod:`.typehash`).
A type whose .msg files are missing gets its definition from rosbags' Jazzy typestore; one whose
type description (.json) is missing gets an empty hash, which is what rosbag2 records when it
cannot learn one.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import sqlite3
import struct
import time
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import yaml
from mcap.writer import LIBRARY_IDENTIFIER as MCAP_PYTHON
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from uav_landing import __version__
from uav_landing.bag import typehash
from uav_landing.bag.topics import RELIABLE, SENSOR
from uav_landing.bag.typehash import TypeDefinition

METADATA_VERSION: Literal[9] = 9
"""Jazzy's rosbag2 metadata version (QoS profiles as YAML lists with named enums)."""

ROS_DISTRO = "jazzy"
"""What rosbag2 stores as ros_distro: the ROS_DISTRO of the install that recorded."""

STORAGES: dict[str, str] = {"mcap": ".mcap", "sqlite3": ".db3"}
"""Storage identifiers as ``ros2 bag`` names them (mcap is Jazzy's default), with their file suffix."""

MCAP_PROFILE = "ros2"
MCAP_LIBRARY = f"uav_landing {__version__} ({MCAP_PYTHON})"
"""The mcap header's library field: who wrote the file (rosbag2 neither reads nor checks it)."""

MCAP_CHUNK_SIZE = 768 * 1024
"""libmcap's default chunk size (uncompressed bytes), which rosbag2 keeps."""

SQLITE_SCHEMA_VERSION = 4

FLUSH_PERIOD_S = 0.5
"""Wall time between flushes while recording: what a killed recorder loses is at most this plus
the gap to the next message or timer check (the recorder's timer checks every 0.1 s), under a second.
Wall time, not the messages' stamps: the loss is counted in wall time, and sim time may pause or race."""

UNFINISHED_KEY = "uav_landing_recording"
"""metadata.yaml's top-level section, beside ``rosbag2_bagfile_information``, while the bag is being
written: ``closed: false``, the writer's pid and host. A closed bag's metadata.yaml has none."""

_MAX_TIME = 2**63 - 1  # rosbag2's starting_time before the first message (nanoseconds::max)


class BagError(Exception):
    """A bag cannot be written or read; the message is one line a user can act on."""


# What a default-QoS DDS publisher reports for deadline, lifespan and lease: infinite. rosbag2
# writes these figures when it records, so our bags read like its own.
_INFINITE = QosTime(9223372036, 854775807)


def _qos(reliability: QosReliability, depth: int) -> Qos:
    return Qos(QosHistory.KEEP_LAST, depth, reliability, QosDurability.VOLATILE, _INFINITE, _INFINITE,
               QosLiveliness.AUTOMATIC, _INFINITE, False)


# The profiles the graph's publishers offer: nodes/common.py's SENSOR_QOS (best effort, depth 5)
# and COMMAND_QOS (reliable, depth 10), restated here so that this module needs no rclpy
# (test_bag checks that they agree).
OFFERED_QOS: dict[str, Qos] = {
    SENSOR: _qos(QosReliability.BEST_EFFORT, 5),
    RELIABLE: _qos(QosReliability.RELIABLE, 10),
}

_typestore: Typestore | None = None


def typestore() -> Typestore:
    """rosbags' ROS 2 Jazzy typestore (every standard message), loaded once (~0.15 s)."""
    global _typestore
    if _typestore is None:
        _typestore = get_typestore(Stores.ROS2_JAZZY)
    return _typestore


def message_definition(msgtype: str) -> TypeDefinition:
    """(definition text, RIHS01 type hash, encoding) that a bag stores for ``msgtype`` ("pkg/msg/Name").

    The text is what ``ros2 bag record`` stores: the installed .msg, then each type it uses after
    a line of '=' and ``MSG: pkg/Name``. The hash is the one in the package's type description
    (the one rclpy's publishers announce), '' when that is not installed. A type installed
    nowhere but known to rosbags' Jazzy typestore gets the typestore's text; any other raises.
    """
    _check_msgtype(msgtype)
    found = typehash.installed_definition(msgtype)
    if found is not None:
        return found
    try:
        text, _md5 = typestore().generate_msgdef(msgtype, ros_version=2)
    except Exception as exc:  # TypesysError, KeyError: the typestore does not know the type
        raise BagError(f"unknown message type '{msgtype}': not a standard ROS 2 Jazzy message ({exc})") from None
    return TypeDefinition(text, typehash.type_hash(msgtype), "ros2msg")


def _check_msgtype(msgtype: str) -> None:
    parts = msgtype.split("/")
    if len(parts) != 3 or parts[1] != "msg" or not all(parts):
        raise BagError(f"message type '{msgtype}' is not of the form 'pkg/msg/Name'")


# -- YAML ------------------------------------------------------------------------------------
# rosbag2 writes metadata.yaml, the mcap metadata record, the sqlite metadata table and every QoS
# string with yaml-cpp, and reads them back with yaml-cpp, as strings it converts: any valid YAML
# with the same keys and values does for it. PyYAML writes them, in block style, one line per
# scalar. Its dumper quotes a string that YAML 1.1 would read as something else; ours quotes, as
# well, those that only YAML 1.2 readers (ruamel, which rosbags reads metadata.yaml with) would
# take for numbers, and writes a multi-line string double-quoted on one line (plain PyYAML folds
# it into a single-quoted block), so that every reader gets every string back as that string.


class _Dumper(yaml.SafeDumper):
    pass


_LINE_BREAKS = frozenset("\n\r\x85\u2028\u2029")


def _represent_str(dumper: yaml.SafeDumper, value: str) -> yaml.ScalarNode:
    style = '"' if not _LINE_BREAKS.isdisjoint(value) else None
    return dumper.represent_scalar("tag:yaml.org,2002:str", value, style=style)


_Dumper.add_representer(str, _represent_str)
# YAML 1.2 core-schema numbers that YAML 1.1 reads as strings (1e3, 1.0e3, 0o17).
_Dumper.add_implicit_resolver("tag:yaml.org,2002:float",
                              re.compile(r"[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?$"),
                              list("-+.0123456789"))
_Dumper.add_implicit_resolver("tag:yaml.org,2002:int", re.compile(r"0o[0-7]+$"), ["0"])


def dump_yaml(node: Any) -> str:
    """``node`` (dicts, lists, str, int, bool, None) as YAML, keys in their order."""
    return yaml.dump(node, Dumper=_Dumper, sort_keys=False, default_flow_style=False, allow_unicode=True,
                     width=float("inf"))


def qos_profiles(profiles: list[Qos]) -> list[dict[str, Any]]:
    """QoS profiles in metadata version 9's form (rosbag2_storage's YAML encoding of rclcpp::QoS)."""
    def time(t: QosTime) -> dict[str, int]:
        return {"sec": t.sec, "nsec": t.nsec}

    return [{"history": q.history.name.lower(), "depth": q.depth, "reliability": q.reliability.name.lower(),
             "durability": q.durability.name.lower(), "deadline": time(q.deadline), "lifespan": time(q.lifespan),
             "liveliness": q.liveliness.name.lower(), "liveliness_lease_duration": time(q.liveliness_lease_duration),
             "avoid_ros_namespace_conventions": q.avoid_ros_namespace_conventions} for q in profiles]


# -- mcap, with rosbag2_storage_mcap's default options -----------------------------------------
class _McapFile:
    """One .mcap file, written by foxglove's mcap writer as rosbag2_storage_mcap has libmcap write it.

    Uncompressed chunks of libmcap's default size, every index and the summary (schemas and
    channels repeated, statistics, summary offsets). Unlike rosbag2's (libmcap with noChunkCRC)
    each chunk carries its CRC, which readers check when asked to. The writer keeps one chunk in
    memory and writes it out when it fills, or at :meth:`flush` (every :data:`FLUSH_PERIOD_S`)
    however small: a recording goes to disk as it is made.
    """

    def __init__(self, path: Path) -> None:
        self._file = path.open("xb")
        try:
            self._writer = McapWriter(self._file, chunk_size=MCAP_CHUNK_SIZE, compression=CompressionType.NONE)
            self._writer.start(profile=MCAP_PROFILE, library=MCAP_LIBRARY)
        except BaseException:
            self._file.close()
            raise
        self._schema_ids: dict[str, int] = {}

    def add_topic(self, topic: str, msgtype: str, definition: TypeDefinition, qos: str, type_hash: str) -> int:
        schema_id = self._schema_ids.get(msgtype)
        if schema_id is None:
            schema_id = self._writer.register_schema(msgtype, definition.encoding, definition.text.encode())
            self._schema_ids[msgtype] = schema_id
        return self._writer.register_channel(topic, "cdr", schema_id,
                                             {"offered_qos_profiles": qos, "topic_type_hash": type_hash})

    def write(self, channel_id: int, t_ns: int, data: bytes) -> None:
        # rosbag2 puts the send time in publish_time; a raw subscription gives us the receive time only.
        self._writer.add_message(channel_id, log_time=t_ns, data=data, publish_time=t_ns)

    def add_metadata(self, serialized: str) -> None:
        """A ``rosbag2`` metadata record (rosbag2 writes one when it opens the file, one when it closes it)."""
        self._writer.add_metadata("rosbag2", {"serialized_metadata": serialized})

    def flush(self) -> None:
        """End the chunk in progress, however small, and hand everything to the OS.

        foxglove's public ``Writer.flush()`` (mcap 1.6.0, the pinned version): it finalizes the
        current chunk with its message indexes (nothing when it holds no message yet: its schema
        and channel records wait for the next one) and flushes the stream. A kill
        afterwards leaves a file whose every chunk is complete, less at most a cut-off last record.
        """
        self._writer.flush()

    def close(self, serialized: str) -> None:
        self.add_metadata(serialized)
        self._writer.finish()
        self._file.close()

    def abort(self) -> None:
        self._file.close()


# -- sqlite3, as rosbag2_storage_sqlite3 writes it -------------------------------------------
_SQLITE_TABLES = (
    "CREATE TABLE schema(schema_version INTEGER PRIMARY KEY,ros_distro TEXT NOT NULL);",
    "CREATE TABLE metadata(id INTEGER PRIMARY KEY,metadata_version INTEGER NOT NULL,metadata TEXT NOT NULL);",
    "CREATE TABLE topics(id INTEGER PRIMARY KEY,name TEXT NOT NULL,type TEXT NOT NULL,"
    "serialization_format TEXT NOT NULL,offered_qos_profiles TEXT NOT NULL,type_description_hash TEXT NOT NULL);",
    "CREATE TABLE message_definitions(id INTEGER PRIMARY KEY,topic_type TEXT NOT NULL,encoding TEXT NOT NULL,"
    "encoded_message_definition TEXT NOT NULL,type_description_hash TEXT NOT NULL);",
    "CREATE TABLE messages(id INTEGER PRIMARY KEY,topic_id INTEGER NOT NULL,timestamp INTEGER NOT NULL, "
    "data BLOB NOT NULL);",
    "CREATE INDEX timestamp_idx ON messages (timestamp ASC);",
)


class _SqliteFile:
    """One .db3 file with rosbag2's tables, in transactions that :meth:`flush` commits.

    With ``journal_mode=WAL``, as rosbag2_storage_sqlite3's "resilient" preset: a commit appends
    to the -wal file and never touches the pages already in the database, so a process killed at
    any moment leaves a database that sqlite opens with every committed transaction (rosbag2's
    default, an in-memory journal, leaves a corrupt one when a transaction's pages had spilled
    into the file). ``synchronous=OFF``, as its default preset, not the resilient preset's NORMAL:
    what a killed process wrote is the OS's already, and NORMAL's fsync at each checkpoint costs
    the recorder ~4 ms per camera image (5.5 against 3.0 ms for a 700 kB row, stalls of 90 ms),
    for a power cut only, which the mcap files are not fsync'ed against either. :meth:`close`
    checkpoints the WAL and returns the file to rosbag2's default rollback mode: a closed bag is
    one .db3 file, as before.
    """

    def __init__(self, path: Path) -> None:
        if path.exists():
            raise FileExistsError(f"{path} exists")
        self._db = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
        try:
            # rosbag2's resilient preset's journal (a kill loses no commit), its default preset's
            # synchronous=OFF (no fsync: see the class's doc).
            self._db.execute("PRAGMA journal_mode=WAL;")
            self._db.execute("PRAGMA synchronous=OFF;")
            for statement in _SQLITE_TABLES:
                self._db.execute(statement)
            self._db.execute("INSERT INTO schema (schema_version, ros_distro) VALUES (?, ?)",
                             (SQLITE_SCHEMA_VERSION, ROS_DISTRO))
            self._db.execute("BEGIN")
        except BaseException:
            self._db.close()
            raise
        self._cursor = self._db.cursor()
        self._types: set[str] = set()

    def add_topic(self, topic: str, msgtype: str, definition: TypeDefinition, qos: str, type_hash: str) -> int:
        cur = self._cursor
        cur.execute("INSERT INTO topics (name, type, serialization_format, offered_qos_profiles, "
                    "type_description_hash) VALUES (?, ?, ?, ?, ?)", (topic, msgtype, "cdr", qos, type_hash))
        topic_id = cur.lastrowid
        if msgtype not in self._types:
            cur.execute("INSERT INTO message_definitions (topic_type, encoding, encoded_message_definition, "
                        "type_description_hash) VALUES (?, ?, ?, ?)",
                        (msgtype, definition.encoding, definition.text, type_hash))
            self._types.add(msgtype)
        assert topic_id is not None
        return topic_id

    def write(self, topic_id: int, t_ns: int, data: bytes) -> None:
        self._cursor.execute("INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)",
                             (topic_id, t_ns, data))

    def add_metadata(self, serialized: str) -> None:
        self._cursor.execute("INSERT INTO metadata (metadata_version, metadata) VALUES (?, ?)",
                             (METADATA_VERSION, serialized))

    def flush(self) -> None:
        """Commit what was written (a killed process keeps it) and start the next transaction."""
        self._db.execute("COMMIT")
        self._db.execute("BEGIN")

    def close(self, serialized: str) -> None:
        self.add_metadata(serialized)
        self._db.execute("COMMIT")
        # Checkpoint the WAL into the database and remove it: one file in rosbag2's default mode.
        self._db.execute("PRAGMA journal_mode=DELETE;")
        self._db.close()

    def abort(self) -> None:
        try:
            if self._db.in_transaction:
                self._db.execute("ROLLBACK")
        finally:
            self._db.close()


_STORAGE_CLASSES = {"mcap": _McapFile, "sqlite3": _SqliteFile}


_MARK = 7_349_162_558_000_000_000
"""Placeholder integers (19 digits, no real count or time this far from both) in the cached text of
metadata.yaml's snapshots, where each flush puts the counts and times."""
_MARKS = re.compile(r"(?<=: )(7349162558\d{9})(?=\n)")


def metadata_document(storage: str, topics: list[tuple[dict[str, Any], int]],
                      files: list[tuple[str, int, int, int]], custom: dict[str, str] | None,
                      ros_distro: str = ROS_DISTRO) -> dict[str, Any]:
    """rosbag2's BagMetadata, its keys in the order rosbag2_storage emits them.

    ``topics``: (topic_metadata, message count); ``files``: (relative path, start [ns], duration
    [ns], message count), start ignored for a file without messages.
    """
    count = sum(n for *_, n in files)
    starts = [start for _, start, _, n in files if n]
    ends = [start + duration for _, start, duration, n in files if n]
    start = min(starts) if starts else _MAX_TIME
    return {
        "version": METADATA_VERSION,
        "storage_identifier": storage,
        "duration": {"nanoseconds": max(ends) - start if ends else 0},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": count,
        "topics_with_message_count": [{"topic_metadata": meta, "message_count": n} for meta, n in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [path for path, *_ in files],
        "files": [{"path": path, "starting_time": {"nanoseconds_since_epoch": fstart if n else _MAX_TIME},
                   "duration": {"nanoseconds": duration if n else 0}, "message_count": n}
                  for path, fstart, duration, n in files],
        "custom_data": dict(custom) if custom else None,
        "ros_distro": ros_distro,
    }


def write_metadata_yaml(directory: Path, text: str) -> None:
    """``directory``/metadata.yaml := ``text``, atomically: a reader (or a kill) sees the old file or the new."""
    tmp = directory / "metadata.yaml.tmp"
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, directory / "metadata.yaml")


class BagWriter:
    """A rosbag2 directory being written; a context manager that closes it (metadata.yaml) on exit.

    ``BagWriter(path, storage="mcap")`` creates ``path`` at once (it must not exist), opens the
    storage file ``<name>_0.mcap`` or ``<name>_0.db3`` (rosbag2's naming) and writes a
    metadata.yaml marked unfinished. :meth:`write` flushes every :data:`FLUSH_PERIOD_S` (and so does
    :meth:`flush_if_due`, for a caller's timer), so a killed writer leaves a bag readable to within
    a second of its death. :meth:`close` (or leaving the ``with`` block, even on an exception,
    since what was recorded is still good) writes the index and the final metadata.yaml.
    """

    def __init__(self, path: str | Path, storage: str = "mcap") -> None:
        self.path = Path(path)
        if storage not in STORAGES:
            raise BagError(f"storage '{storage}' is not one of {', '.join(STORAGES)}")
        self.storage = storage
        if self.path.exists():
            raise BagError(f"{self.path} exists already: a bag is never written over")
        self.file_name = f"{self.path.name}_0{STORAGES[storage]}"
        """The storage file's name inside the bag directory."""
        self._topics: dict[str, tuple[int, str, TypeDefinition, str]] = {}  # topic -> (id, type, definition, qos)
        self._custom: dict[str, str] = {}
        self._start, self._end = _MAX_TIME, 0
        self.counts: dict[str, int] = {}
        """Messages written per topic."""
        self.bytes_written = 0
        """Payload bytes written (the files on disk add the index and headers)."""
        self.flushes = 0
        """Flushes so far (the one at open included)."""
        self.closed = False
        self._dirty = False
        self._flush_due = 0.0
        self._template: tuple[tuple[int, int], list[str]] | None = None  # (key, text split at the marks)
        self._custom_version = 0
        try:
            self.path.mkdir(parents=True)
        except FileExistsError:
            # Another process made the directory since our check: not ours to remove.
            self.closed = True
            raise BagError(f"cannot create bag {self.path}: it exists already") from None
        except OSError as exc:
            self.closed = True
            raise BagError(f"cannot create bag {self.path}: {exc}") from None
        try:
            self._storage: Any = _STORAGE_CLASSES[storage](self.path / self.file_name)
            self._storage.add_metadata(dump_yaml(self._metadata()))
            self._flush()  # header and metadata on disk, and metadata.yaml: readable from now on
        except BaseException as exc:
            # The caller never gets this writer to close (a failure, or Ctrl-C while the file is
            # made): leave no half-made bag behind; nothing was recorded into it.
            self.discard()
            if isinstance(exc, (OSError, sqlite3.Error)):
                raise BagError(f"cannot create bag {self.path}: {exc}") from None
            raise

    # -- set-up ------------------------------------------------------------------------------
    def add_topic(self, topic: str, msgtype: str, qos: str = RELIABLE) -> None:
        """Register ``topic`` of type ``msgtype`` ("pkg/msg/Name") with the QoS its publisher offers."""
        self._check_open()
        if topic in self._topics:
            raise BagError(f"topic {topic} was added twice")
        if qos not in OFFERED_QOS:
            raise BagError(f"qos '{qos}' for {topic} is not one of {', '.join(OFFERED_QOS)}")
        definition = message_definition(msgtype)
        try:
            topic_id = self._storage.add_topic(topic, msgtype, definition, dump_yaml(qos_profiles([OFFERED_QOS[qos]])),
                                               definition.type_hash)
        except (OSError, sqlite3.Error) as exc:
            raise BagError(f"cannot add topic {topic} to {self.path}: {exc}") from None
        self._topics[topic] = (topic_id, msgtype, definition, qos)
        self.counts[topic] = 0
        self._dirty = True

    def set_custom_data(self, key: str, value: str) -> None:
        """Store ``key: value`` in metadata.yaml's custom_data (e.g. the flight's parameters as YAML)."""
        self._check_open()
        if not isinstance(key, str) or not isinstance(value, str):
            raise BagError(f"custom_data must map strings to strings, got {key!r}: {type(value).__name__}")
        self._custom[key] = value
        self._custom_version += 1
        self._dirty = True

    @property
    def topics(self) -> list[str]:
        return list(self._topics)

    # -- the hot path ------------------------------------------------------------------------
    def write(self, topic: str, t_ns: int, data: bytes) -> None:
        """Append one message: ``data`` is its CDR serialization (rclpy's bytes), ``t_ns`` the receive time."""
        entry = self._topics.get(topic)
        if entry is None or self.closed:
            self._check_open()
            raise BagError(f"topic {topic} was not added to {self.path}")
        if not isinstance(data, bytes):
            try:
                data = memoryview(data).tobytes()
            except TypeError:
                raise BagError(f"cannot write {topic} to {self.path}: data is a {type(data).__name__}, "
                               "not bytes") from None
        if not 0 <= t_ns <= _MAX_TIME:
            raise BagError(f"cannot write {topic} to {self.path}: time {t_ns} ns is outside 0 .. 2^63-1")
        try:
            self._storage.write(entry[0], t_ns, data)
        except (OSError, sqlite3.Error, struct.error, TypeError, ValueError, OverflowError) as exc:
            raise BagError(f"cannot write {topic} to {self.path}: {exc}") from None
        self.counts[topic] += 1
        self.bytes_written += len(data)
        if t_ns < self._start:
            self._start = t_ns
        if t_ns > self._end:
            self._end = t_ns
        self._dirty = True
        if time.monotonic() >= self._flush_due:
            self.flush()

    # -- surviving a kill --------------------------------------------------------------------
    def flush(self) -> None:
        """Put everything written so far on disk (as far as the OS: a killed process keeps it) and
        rewrite metadata.yaml, still marked unfinished, with the counts and times of now."""
        self._check_open()
        try:
            self._flush()
        except Exception as exc:  # OSError, sqlite3.Error: disk full, directory gone
            raise BagError(f"cannot flush bag {self.path}: {exc}") from None

    def flush_if_due(self) -> bool:
        """:meth:`flush` if something changed and :data:`FLUSH_PERIOD_S` has passed since the last
        one (a recorder's timer calls this when no message comes); True when it flushed."""
        if self.closed or not self._dirty or time.monotonic() < self._flush_due:
            return False
        self.flush()
        return True

    def _flush(self) -> None:
        self._storage.flush()
        write_metadata_yaml(self.path, self._snapshot_yaml())
        self._dirty = False
        self.flushes += 1
        self._flush_due = time.monotonic() + FLUSH_PERIOD_S

    def _unfinished_section(self) -> dict[str, Any]:
        return {"closed": False, "writer_pid": os.getpid(), "writer_host": socket.gethostname(),
                "flush_period_s": FLUSH_PERIOD_S,
                "note": "being recorded, or its recorder died: the counts are those of the last flush; "
                        "uav-landing-bag-reindex completes a bag whose recorder died"}

    def _snapshot_yaml(self) -> str:
        """metadata.yaml while recording: the final document's text and the unfinished section.

        Dumping it takes PyYAML ~25 ms for the graph's 28 topics, too long twice a second on the
        recorder's thread; the text is rendered once per set of topics and custom data, with
        placeholders where the numbers go, and the numbers are put in at each flush (~0.1 ms).
        """
        key = (len(self._topics), self._custom_version)
        if self._template is None or self._template[0] != key:
            marks = iter(range(_MARK, _MARK + 3 + len(self._topics)))
            start, duration, count = next(marks), next(marks), next(marks)
            doc = self._metadata_document({t: next(marks) for t in self._topics},
                                          [(self.file_name, start, duration, count)])
            text = dump_yaml({"rosbag2_bagfile_information": doc, UNFINISHED_KEY: self._unfinished_section()})
            self._template = (key, _MARKS.split(text))
        count = sum(self.counts.values())
        values = [self._start if count else _MAX_TIME, self._end - self._start if count else 0, count,
                  *(self.counts[t] for t in self._topics)]
        parts = self._template[1]
        return "".join(part if i % 2 == 0 else str(values[int(part) - _MARK]) for i, part in enumerate(parts))

    # -- the end -----------------------------------------------------------------------------
    def _metadata(self) -> dict[str, Any]:
        """rosbag2's BagMetadata of the bag as written so far."""
        count = sum(self.counts.values())
        return self._metadata_document(self.counts, [(self.file_name, self._start, self._end - self._start, count)])

    def _metadata_document(self, counts: dict[str, int], files: list[tuple[str, int, int, int]]) -> dict[str, Any]:
        topics = [({"name": topic, "type": msgtype, "serialization_format": "cdr",
                    "offered_qos_profiles": qos_profiles([OFFERED_QOS[qos]]),
                    "type_description_hash": definition.type_hash}, counts[topic])
                  for topic, (_, msgtype, definition, qos) in self._topics.items()]
        return metadata_document(self.storage, topics, files, self._custom)

    def close(self) -> None:
        """Finish the storage file and write metadata.yaml; a second call does nothing."""
        if self.closed:
            return
        self.closed = True
        metadata = self._metadata()
        try:
            self._storage.close(dump_yaml(metadata))
            # Only once the storage file is complete: a metadata.yaml without the unfinished
            # section is a finished bag's.
            write_metadata_yaml(self.path, dump_yaml({"rosbag2_bagfile_information": metadata}))
        except Exception as exc:  # disk full, storage gone: say so, and leave no half-open file
            try:
                self._storage.abort()
            except Exception:
                pass
            raise BagError(f"cannot finish bag {self.path}: {exc}") from None

    def discard(self) -> None:
        """Abandon the bag and remove its directory (which this writer created): for a failed set-up."""
        if not self.closed:
            self.closed = True
            storage = getattr(self, "_storage", None)
            if storage is not None:
                try:
                    storage.abort()
                except Exception:
                    pass
        shutil.rmtree(self.path, ignore_errors=True)

    def _check_open(self) -> None:
        if self.closed:
            raise BagError(f"bag {self.path} is closed already")

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> Literal[False]:
        # Closed cleanly on an exception too: the messages already written are valid, and a
        # flight's recording is worth keeping.
        self.close()
        return False
