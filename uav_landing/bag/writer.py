"""Write rosbag2 directories (Jazzy, metadata version 9) from already-serialized CDR messages.

ROS-free: it takes the bytes rclpy already serialized (a raw subscription hands them over), so
recording never deserializes or re-serializes a message and the bag holds exactly what went over
the wire. rosbags does the file formats; this module adds what ``ros2 bag info/play`` on a full
Jazzy install needs from us: each topic's message definition (ros2msg text) and type hash from
rosbags' Jazzy typestore, and the QoS its publisher offered, so the player can offer it again.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from types import TracebackType
from typing import Literal

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from uav_landing.bag.topics import RELIABLE, SENSOR

METADATA_VERSION: Literal[9] = 9
"""Jazzy's rosbag2 metadata version (QoS profiles as YAML lists with named enums)."""

STORAGES: dict[str, StoragePlugin] = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
"""Storage identifiers as ``ros2 bag`` names them (mcap is Jazzy's default)."""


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


def message_definition(msgtype: str) -> tuple[str, str]:
    """(ros2msg definition text with its dependencies, RIHS01 type hash) of ``msgtype``.

    The text is what ``ros2 bag record`` stores (the .msg, then each used type after a line of
    '=' and ``MSG: pkg/Name``); the hash equals the one rclpy's publishers announce.
    """
    ts = typestore()
    _check_msgtype(msgtype)
    try:
        text, _md5 = ts.generate_msgdef(msgtype, ros_version=2)
        return text, ts.hash_rihs01(msgtype)
    except Exception as exc:  # TypesysError, KeyError: the typestore does not know the type
        raise BagError(f"unknown message type '{msgtype}': not a standard ROS 2 Jazzy message ({exc})") from None


def _check_msgtype(msgtype: str) -> None:
    parts = msgtype.split("/")
    if len(parts) != 3 or parts[1] != "msg" or not all(parts):
        raise BagError(f"message type '{msgtype}' is not of the form 'pkg/msg/Name'")


class BagWriter:
    """A rosbag2 directory being written; a context manager that closes it (metadata.yaml) on exit.

    ``BagWriter(path, storage="mcap")`` creates ``path`` at once (it must not exist) and opens
    the storage file; :meth:`close` (or leaving the ``with`` block, even on an exception, since
    what was recorded is still good) writes the index and metadata.yaml, without which no reader
    can open the bag.
    """

    def __init__(self, path: str | Path, storage: str = "mcap") -> None:
        self.path = Path(path)
        if storage not in STORAGES:
            raise BagError(f"storage '{storage}' is not one of {', '.join(STORAGES)}")
        self.storage = storage
        if self.path.exists():
            raise BagError(f"{self.path} exists already: a bag is never written over")
        self._writer = Writer(self.path, version=METADATA_VERSION, storage_plugin=STORAGES[storage])
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        """Messages written per topic."""
        self.bytes_written = 0
        """Payload bytes written (the files on disk add the index and headers)."""
        self.closed = False
        try:
            self._writer.open()
        except BaseException as exc:
            # The caller never gets this writer to close (a failure, or Ctrl-C while the directory
            # is made): leave no half-made bag behind; nothing was recorded into it. rosbags'
            # WriterError here means another process made the directory since our check: not ours.
            if isinstance(exc, WriterError) and self._writer.storage is None:
                self.closed = True
            else:
                self.discard()
            if isinstance(exc, (WriterError, OSError)):
                raise BagError(f"cannot create bag {self.path}: {exc}") from None
            raise

    # -- set-up ------------------------------------------------------------------------------
    def add_topic(self, topic: str, msgtype: str, qos: str = RELIABLE) -> None:
        """Register ``topic`` of type ``msgtype`` ("pkg/msg/Name") with the QoS its publisher offers."""
        self._check_open()
        if topic in self._connections:
            raise BagError(f"topic {topic} was added twice")
        if qos not in OFFERED_QOS:
            raise BagError(f"qos '{qos}' for {topic} is not one of {', '.join(OFFERED_QOS)}")
        text, rihs01 = message_definition(msgtype)
        try:
            conn = self._writer.add_connection(topic, msgtype, msgdef=text, rihs01=rihs01,
                                               offered_qos_profiles=[OFFERED_QOS[qos]])
        except (WriterError, OSError) as exc:
            raise BagError(f"cannot add topic {topic} to {self.path}: {exc}") from None
        self._connections[topic] = conn
        self.counts[topic] = 0

    def set_custom_data(self, key: str, value: str) -> None:
        """Store ``key: value`` in metadata.yaml's custom_data (e.g. the flight's parameters as YAML)."""
        self._check_open()
        if not isinstance(key, str) or not isinstance(value, str):
            raise BagError(f"custom_data must map strings to strings, got {key!r}: {type(value).__name__}")
        self._writer.set_custom_data(key, value)

    @property
    def topics(self) -> list[str]:
        return list(self._connections)

    # -- the hot path ------------------------------------------------------------------------
    def write(self, topic: str, t_ns: int, data: bytes) -> None:
        """Append one message: ``data`` is its CDR serialization (rclpy's bytes), ``t_ns`` the receive time."""
        conn = self._connections.get(topic)
        if conn is None:
            self._check_open()
            raise BagError(f"topic {topic} was not added to {self.path}")
        try:
            self._writer.write(conn, t_ns, data)
        except (WriterError, OSError, TypeError, ValueError) as exc:
            self._check_open()
            raise BagError(f"cannot write {topic} to {self.path}: {exc}") from None
        self.counts[topic] += 1
        self.bytes_written += len(data)

    # -- the end -----------------------------------------------------------------------------
    def close(self) -> None:
        """Finish the storage file and write metadata.yaml; a second call does nothing."""
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.close()
        except Exception as exc:  # disk full, storage gone: say so, and leave no half-open file
            try:
                self._writer.abort()
            except Exception:
                pass
            raise BagError(f"cannot finish bag {self.path}: {exc}") from None

    def discard(self) -> None:
        """Abandon the bag and remove its directory (which this writer created): for a failed set-up."""
        if not self.closed:
            self.closed = True
            try:
                self._writer.abort()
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
        # Closed cleanly on an exception too (unlike rosbags' own writer, which aborts): the
        # messages already written are valid, and a flight's recording is worth keeping.
        self.close()
        return False
