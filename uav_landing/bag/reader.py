"""Read rosbag2 directories back: raw CDR messages in time order, the bag's summary, rclpy messages.

Everything a user can get wrong about a bag (a wrong path, a file cut short or overwritten, a type
this machine has no Python module for, a topic the bag lacks) raises :class:`BagError` with a
one-line reason; rosbags', sqlite's and mcap's own exceptions never reach the caller. Only
:func:`deserialize` needs rclpy (imported when first used), so the rest runs without ROS.

A closed bag is read by rosbags. An unfinished one (its metadata.yaml still carries the writer's
:data:`~uav_landing.bag.writer.UNFINISHED_KEY` section: its recorder was killed, or still records)
is read as far as it reached the disk, with one warning on stderr: its mcap has no summary, footer
or end magic, so :class:`McapScan` reads it from the start record by record (foxglove mcap's record
parsers, our own framing) and stops at the first record the file does not hold whole; its sqlite3
database is opened read-only through its write-ahead log (rosbags opens databases ``immutable``,
which ignores the log). ``uav-landing-bag-reindex`` (:mod:`.reindex`) makes such a bag a closed one.
"""

from __future__ import annotations

import heapq
import importlib
import os
import re
import sqlite3
import struct
import sys
import urllib.parse
import zlib
from collections import defaultdict
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import get_chunk_data_stream
from mcap.writer import MCAP0_MAGIC
from rosbags.interfaces import Connection, ConnectionExtRosbag2, MessageDefinition, MessageDefinitionFormat
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.rosbag2.metadata import parse_qos

from uav_landing.bag.writer import STORAGES, UNFINISHED_KEY, BagError, _check_msgtype

_MAX_TIME = 2**63 - 1
REINDEX = "uav-landing-bag-reindex"
STORAGE_FILE = re.compile(r"^.+_(\d+)\.(mcap|db3)$")
"""A storage file's name as rosbag2 makes it, ``<bag>_<index>.<ext>`` (its reindexer's pattern, our two kinds)."""

MessageTuple = tuple[str, str, int, bytes]
"""(topic, msgtype "pkg/msg/Name", receive time [ns], CDR bytes)."""


def _reason(exc: BaseException) -> str:
    """An exception from a storage library as one readable line."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) < 300 else text[:297] + "..."


def storage_files(path: Path) -> list[Path]:
    """The storage files in bag directory ``path``, by index, as rosbag2's reindexer finds them."""
    found = [(int(m.group(1)), f) for f in path.iterdir() if (m := STORAGE_FILE.match(f.name)) and f.is_file()]
    return [f for _, f in sorted(found)]


def unfinished_section(doc: Any) -> dict[str, Any] | None:
    """metadata.yaml's writer section when it marks the bag unfinished (see writer.UNFINISHED_KEY), else None."""
    section = doc.get(UNFINISHED_KEY) if isinstance(doc, dict) else None
    return section if isinstance(section, dict) and section.get("closed") is False else None


def _load_metadata(path: Path) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """metadata.yaml's ``rosbag2_bagfile_information`` and its unfinished section (None for a closed bag),
    checked enough to give clear reasons.

    rosbags checks it too, but reports a missing key as a KeyError repr; this names the file.
    """
    if not path.exists():
        raise BagError(f"bag {path} does not exist")
    if not path.is_dir():
        raise BagError(f"bag {path} is not a directory (a rosbag2 bag is a directory with metadata.yaml)")
    meta_path = path / "metadata.yaml"
    if not meta_path.is_file():
        hint = f": {REINDEX} {path} rebuilds it from the storage file" if storage_files(path) else ""
        raise BagError(f"bag {path} has no metadata.yaml (not a rosbag2 bag, or its recording never closed){hint}")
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
    return info, unfinished_section(doc)


def _mcap_unfinished(path: Path) -> bool:
    """Whether an mcap file lacks its end magic (a recording cut short, or a copy)."""
    try:
        with path.open("rb") as f:
            f.seek(0, os.SEEK_END)
            if f.tell() < 16:
                return True
            f.seek(-8, os.SEEK_END)
            return f.read(8) != MCAP0_MAGIC
    except OSError:
        return False


# -- unfinished mcap: the data section, record by record ---------------------------------------
_OPCODE_NAMES = {int(op): op.name.title().replace("_", "") for op in Opcode}


@dataclass
class ChunkEntry:
    """A complete chunk found by :class:`McapScan`: where it is and what it holds."""

    offset: int
    length: int
    start: int = _MAX_TIME
    end: int = 0
    counts: dict[int, int] = field(default_factory=lambda: defaultdict(int))


class McapScan:
    """One .mcap file read from its start, record by record, as far as it holds whole records.

    What a writer killed mid-recording leaves: the magic, the header, records and chunks, and
    perhaps a last record cut off (its length says more bytes than the file has) — no data end,
    summary, footer or end magic. foxglove mcap's readers cannot take that: the seeking one wants
    the footer, and the non-seeking ``StreamReader`` (what ``make_reader`` gives for a stream)
    reads a cut-off record's short byte string as if whole and then raises ``EndOfFile`` (or a
    ``struct.error``, by where the cut falls), with a log-time-ordered iteration sorted in memory
    first. So this frames the records itself (opcode and length, checked against the file's size)
    and hands each whole one to mcap's own record parsers and chunk decoder (CRCs checked). A
    record cut off, or a zero opcode (blocks a file system allocated but never got), ends the
    data: :attr:`cut` says where. A whole record that does not parse is corruption: BagError.

    Opening scans the file once (every chunk decoded, no payload kept): :attr:`channels`,
    :attr:`schemas`, :attr:`metadata`, per-channel :attr:`counts`, :attr:`start`/:attr:`end`
    (inclusive) and :attr:`chunks`; :meth:`messages` then reads the chunks again, in time order.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.header: Header | None = None
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: list[Metadata] = []
        """Metadata records, in file order (rosbag2 writes a ``rosbag2`` one at open and at close)."""
        self.attachments: list[Attachment] = []
        self.chunks: list[ChunkEntry] = []
        self.loose: list[tuple[int, Message]] = []
        """(offset, message) of the messages outside chunks (rosbag2 and our writer always chunk)."""
        self.counts: dict[int, int] = defaultdict(int)
        self.start, self.end = _MAX_TIME, 0
        self.complete = False
        """Whether the file is a finished one: data end, summary, footer and end magic."""
        self.data_end = 0
        """Offset just past the last whole record of the data section."""
        self.size = 0
        self.cut: str | None = None
        """Why the data stops short of a data end record (None when it does not, or the file ends at a record's end)."""
        try:
            self._file = self.path.open("rb")
        except OSError as exc:
            raise BagError(f"cannot read {self.path}: {_reason(exc)}") from None
        try:
            self._scan()
        except BaseException:
            self._file.close()
            raise

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    def _corrupt(self, offset: int, what: str) -> BagError:
        return BagError(f"{self.path} is corrupt at byte {offset}: {what}")

    def _scan(self) -> None:
        f = self._file
        self.size = size = os.fstat(f.fileno()).st_size
        magic = f.read(8)
        if magic != MCAP0_MAGIC:
            if MCAP0_MAGIC.startswith(magic):
                raise BagError(f"{self.path} holds {len(magic)} bytes: its writer died before writing anything")
            raise BagError(f"{self.path} is not an mcap file (no mcap magic)")
        pos = self.data_end = 8
        in_summary = False
        while pos < size:
            head = f.read(9)
            if len(head) < 9:
                self.cut = None if in_summary else f"a record header cut off at byte {pos}"
                break
            op, length = struct.unpack("<BQ", head)
            if op == 0:
                self.cut = None if in_summary else f"an opcode 0 at byte {pos} (never written)"
                break
            if length > size - pos - 9:
                if not in_summary:  # a summary cut short loses nothing: the data section is whole
                    name = _OPCODE_NAMES.get(op, f"opcode {op:#x}")
                    self.cut = f"a {name} record cut off at byte {pos} ({size - pos - 9} of its {length} bytes)"
                break
            body = f.read(length)
            if op == Opcode.FOOTER:
                self.complete = in_summary and f.read(8) == MCAP0_MAGIC
                break
            if op == Opcode.DATA_END:
                in_summary = True
                self.data_end = pos + 9 + length
            elif not in_summary:  # the summary repeats what the data section holds
                self._record(op, body, pos)
                self.data_end = pos + 9 + length
            pos += 9 + length

    def _record(self, op: int, body: bytes, pos: int) -> None:
        stream = ReadDataStream(BytesIO(body))
        try:
            if op == Opcode.HEADER:
                self.header = Header.read(stream)
            elif op == Opcode.SCHEMA:
                schema = Schema.read(stream)
                self.schemas[schema.id] = schema
            elif op == Opcode.CHANNEL:
                channel = Channel.read(stream)
                self.channels[channel.id] = channel
            elif op == Opcode.MESSAGE:
                message = Message.read(stream, len(body))
                self.loose.append((pos, message))
                self._count(message.channel_id, message.log_time)
            elif op == Opcode.CHUNK:
                entry = ChunkEntry(pos, 9 + len(body))
                self._index_chunk(entry, self._chunk_records(body, pos))
                self.chunks.append(entry)
            elif op == Opcode.METADATA:
                self.metadata.append(Metadata.read(stream))
            elif op == Opcode.ATTACHMENT:
                self.attachments.append(Attachment.read(stream))
        except (McapError, struct.error, UnicodeDecodeError, ValueError) as exc:
            raise self._corrupt(pos, f"{_OPCODE_NAMES.get(op, op)} record: {_reason(exc)}") from None

    def _count(self, channel_id: int, t: int) -> None:
        self.counts[channel_id] += 1
        if t < self.start:
            self.start = t
        if t > self.end:
            self.end = t

    def _chunk_records(self, body: bytes, pos: int) -> bytes:
        """A chunk record's records, decompressed, its CRC checked."""
        try:
            chunk = Chunk.read(ReadDataStream(BytesIO(body)))
            if chunk.compression == "":
                data = chunk.data
                if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
                    raise self._corrupt(pos, "a chunk's CRC does not match its records")
            else:
                stream, n = get_chunk_data_stream(chunk, validate_crc=True)
                data = stream.read(n)
        except BagError:
            raise
        except Exception as exc:  # CRCValidationError, struct.error, a decompressor's error
            raise self._corrupt(pos, f"chunk: {_reason(exc)}") from None
        if len(data) != chunk.uncompressed_size:
            raise self._corrupt(pos, f"a chunk of {len(data)} bytes says {chunk.uncompressed_size}")
        return data

    def _inner(self, data: bytes, pos: int) -> Iterator[tuple[int, int, int]]:
        """(opcode, start, end) of each record in a chunk's records."""
        o, n = 0, len(data)
        while o < n:
            if n - o < 9:
                raise self._corrupt(pos, "a chunk ends inside a record header")
            op, length = struct.unpack_from("<BQ", data, o)
            o += 9
            if length > n - o:
                raise self._corrupt(pos, "a record runs past the end of its chunk")
            yield op, o, o + length
            o += length

    def _index_chunk(self, entry: ChunkEntry, data: bytes) -> None:
        for op, a, b in self._inner(data, entry.offset):
            try:
                if op == Opcode.MESSAGE:
                    if b - a < 22:
                        raise ValueError(f"a message record of {b - a} bytes")
                    channel_id, _seq, t = struct.unpack_from("<HIQ", data, a)
                    self._count(channel_id, t)
                    entry.counts[channel_id] += 1
                    entry.start, entry.end = min(entry.start, t), max(entry.end, t)
                elif op == Opcode.SCHEMA:
                    schema = Schema.read(ReadDataStream(BytesIO(data[a:b])))
                    self.schemas[schema.id] = schema
                elif op == Opcode.CHANNEL:
                    channel = Channel.read(ReadDataStream(BytesIO(data[a:b])))
                    self.channels[channel.id] = channel
            except (McapError, struct.error, UnicodeDecodeError, ValueError) as exc:
                raise self._corrupt(entry.offset, f"in a chunk: {_reason(exc)}") from None

    def _chunk_messages(self, entry: ChunkEntry) -> Iterator[Message]:
        """The messages of a chunk, in file order (read from the file again)."""
        self._file.seek(entry.offset + 9)
        data = self._chunk_records(self._file.read(entry.length - 9), entry.offset)
        for op, a, b in self._inner(data, entry.offset):
            if op == Opcode.MESSAGE:
                channel_id, sequence, log_time, publish_time = struct.unpack_from("<HIQQ", data, a)
                yield Message(channel_id=channel_id, sequence=sequence, log_time=log_time,
                              publish_time=publish_time, data=data[a + 22:b])

    def messages(self, channel_ids: Collection[int] | None = None,
                 start: int | None = None) -> Iterator[tuple[int, int, bytes]]:
        """(channel id, log time, data) of the messages of ``channel_ids`` (all when None) at or after
        ``start``, in time order (file order among equal times), one chunk in memory at a time
        but for chunks whose times overlap."""
        wanted = None if channel_ids is None else set(channel_ids)
        sources: list[Iterator[tuple[int, tuple[int, int], int, bytes | None]]] = []
        for k, entry in enumerate(self.chunks):
            if (start is not None and entry.end < start) or (wanted is not None and not wanted & entry.counts.keys()):
                continue
            sources.append(self._chunk_source(k, entry, wanted, start))
        loose = sorted((m.log_time, (len(self.chunks), i), m.channel_id, m.data) for i, (_, m) in enumerate(self.loose)
                       if (wanted is None or m.channel_id in wanted) and (start is None or m.log_time >= start))
        if loose:
            sources.append(iter(loose))
        for t, _order, channel_id, data in heapq.merge(*sources):
            if data is not None:
                yield channel_id, t, data

    def _chunk_source(self, k: int, entry: ChunkEntry, wanted: set[int] | None,
                      start: int | None) -> Iterator[tuple[int, tuple[int, int], int, bytes | None]]:
        # First a stand-in at the chunk's start time: the merge decodes a chunk only when its turn comes.
        yield entry.start, (k, -1), 0, None
        found = [(m.log_time, (k, i), m.channel_id, m.data) for i, m in enumerate(self._chunk_messages(entry))
                 if (wanted is None or m.channel_id in wanted) and (start is None or m.log_time >= start)]
        found.sort()
        yield from found

    def file_order(self) -> Iterator[Message]:
        """Every message in file order (what a rewrite copies)."""
        loose = iter(self.loose)
        pending = next(loose, None)
        for entry in self.chunks:
            while pending is not None and pending[0] < entry.offset:
                yield pending[1]
                pending = next(loose, None)
            yield from self._chunk_messages(entry)
        while pending is not None:
            yield pending[1]
            pending = next(loose, None)

    def close(self) -> None:
        self._file.close()


# -- unfinished sqlite3: read-only, through the write-ahead log ---------------------------------
class SqliteScan:
    """One .db3 file of a bag whose writer did not close it, opened read-only.

    A writer in WAL mode (ours, rosbag2's "resilient" preset) leaves its committed transactions in
    the -wal file until a checkpoint; a read-only connection sees them, changing nothing on disk.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        uri = f"file:{urllib.parse.quote(str(self.path.resolve()))}?mode=ro"
        try:
            self._db = sqlite3.connect(uri, uri=True, check_same_thread=False)
            tables = {r[0] for r in self._db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            if not {"topics", "messages"} <= tables:
                raise BagError(f"{self.path} has no rosbag2 tables (topics, messages)")
            columns = [r[1] for r in self._db.execute("PRAGMA table_info(topics)")]
            hash_column = "type_description_hash" if "type_description_hash" in columns else "''"
            qos_column = "offered_qos_profiles" if "offered_qos_profiles" in columns else "''"
            self.topics: dict[int, tuple[str, str, str, str, str]] = {
                r[0]: r[1:] for r in self._db.execute(
                    f"SELECT id, name, type, serialization_format, {qos_column}, {hash_column} "
                    "FROM topics ORDER BY id")}
            """id -> (name, type, serialization format, offered QoS YAML, type hash)."""
            self.definitions: dict[str, tuple[str, str]] = {}
            if "message_definitions" in tables:
                self.definitions = {r[0]: (r[1], r[2]) for r in self._db.execute(
                    "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions")}
            self.counts: dict[int, int] = {}
            self.start, self.end = _MAX_TIME, 0
            for topic_id, n, t0, t1 in self._db.execute(
                    "SELECT topic_id, COUNT(*), MIN(timestamp), MAX(timestamp) FROM messages GROUP BY topic_id"):
                self.counts[topic_id] = n
                self.start, self.end = min(self.start, t0), max(self.end, t1)
            self.metadata: list[str] = []
            if "metadata" in tables:
                self.metadata = [r[0] for r in self._db.execute("SELECT metadata FROM metadata ORDER BY id")]
        except BagError:
            self.close()
            raise
        except sqlite3.Error as exc:
            self.close()
            raise BagError(f"cannot read {self.path}: {_reason(exc)}") from None

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    def messages(self, topic_ids: Collection[int] | None = None,
                 start: int | None = None) -> Iterator[tuple[int, int, bytes]]:
        where, args = ["timestamp >= ?"], [start or 0]
        if topic_ids is not None:
            ids = sorted(set(topic_ids))
            where.append(f"topic_id IN ({', '.join('?' * len(ids))})")
            args += ids
        try:
            cursor = self._db.execute(f"SELECT topic_id, timestamp, data FROM messages WHERE {' AND '.join(where)} "
                                      "ORDER BY timestamp, id", args)
            for topic_id, t, data in cursor:
                yield topic_id, t, bytes(data)
        except sqlite3.Error as exc:
            raise BagError(f"{self.path} is corrupt: {_reason(exc)}") from None

    def close(self) -> None:
        db = getattr(self, "_db", None)
        if db is not None:
            db.close()


_FORMATS = {"ros2msg": MessageDefinitionFormat.MSG, "ros2idl": MessageDefinitionFormat.IDL,
            "omgidl": MessageDefinitionFormat.IDL}


def _qos_list(value: Any) -> list:
    try:
        return parse_qos(value) if value else []
    except Exception:  # a garbled profile: the messages are still good
        return []


class _UnfinishedSource:
    """What :class:`BagReader` reads from a bag its writer never closed: every storage file scanned.

    Topics come from metadata.yaml (the writer's last snapshot lists every topic it was given,
    with its QoS) and from the storage files (a topic added after that snapshot); counts, times
    and definitions from the storage files only.
    """

    def __init__(self, path: Path, info: dict[str, Any]) -> None:
        storage = info["storage_identifier"]
        self.scans: list[McapScan | SqliteScan] = []
        try:
            for name in info["relative_file_paths"]:
                f = path / Path(name).name
                self.scans.append(McapScan(f) if storage == "mcap" else SqliteScan(f))
            self._index(info)
        except BaseException:
            self.close()
            raise

    def _index(self, info: dict[str, Any]) -> None:
        conns: dict[tuple[str, str], dict[str, Any]] = {}

        def entry(topic: str, msgtype: str, fmt: str, qos: Any, digest: str) -> dict[str, Any]:
            return conns.setdefault((topic, msgtype), {"id": len(conns) + 1, "topic": topic, "msgtype": msgtype,
                                                       "fmt": fmt or "cdr", "qos": _qos_list(qos),
                                                       "digest": digest or "", "count": 0, "msgdef": None})

        for t in info.get("topics_with_message_count") or []:
            meta = t.get("topic_metadata") if isinstance(t, dict) else None
            if isinstance(meta, dict) and meta.get("name") and meta.get("type"):
                entry(meta["name"], meta["type"], meta.get("serialization_format", ""),
                      meta.get("offered_qos_profiles"), meta.get("type_description_hash", ""))
        self._maps: list[dict[int, int]] = []  # per file: channel/topic id -> connection id
        for scan in self.scans:
            ids: dict[int, int] = {}
            if isinstance(scan, McapScan):
                for cid, ch in scan.channels.items():
                    schema = scan.schemas.get(ch.schema_id)
                    msgtype = schema.name if schema is not None else ""
                    e = entry(ch.topic, msgtype, ch.message_encoding, ch.metadata.get("offered_qos_profiles"),
                              ch.metadata.get("topic_type_hash", ""))
                    e["count"] += scan.counts.get(cid, 0)
                    if schema is not None and e["msgdef"] is None:
                        e["msgdef"] = MessageDefinition(_FORMATS.get(schema.encoding, MessageDefinitionFormat.NONE),
                                                        schema.data.decode("utf-8", "replace"))
                    ids[cid] = e["id"]
            else:
                for tid, (topic, msgtype, fmt, qos, digest) in scan.topics.items():
                    e = entry(topic, msgtype, fmt, qos, digest)
                    e["count"] += scan.counts.get(tid, 0)
                    if msgtype in scan.definitions and e["msgdef"] is None:
                        encoding, text = scan.definitions[msgtype]
                        e["msgdef"] = MessageDefinition(_FORMATS.get(encoding, MessageDefinitionFormat.NONE), text)
                    ids[tid] = e["id"]
            self._maps.append(ids)
        self.connections = [
            Connection(e["id"], e["topic"], e["msgtype"],
                       e["msgdef"] or MessageDefinition(MessageDefinitionFormat.NONE, ""),
                       e["digest"], e["count"], ConnectionExtRosbag2(e["fmt"], e["qos"]), self)
            for e in conns.values()]
        self.message_count = sum(s.message_count for s in self.scans)
        self.start = min((s.start for s in self.scans), default=_MAX_TIME)
        self.end = max((s.end for s in self.scans), default=0)
        self.cuts = [f"{s.path.name}: {s.cut}" for s in self.scans if isinstance(s, McapScan) and s.cut]

    def messages(self, conns: list[Connection], start: int | None) -> Iterator[tuple[Connection, int, bytes]]:
        by_id = {c.id: c for c in conns}

        def source(k: int, scan: McapScan | SqliteScan,
                   wanted: dict[int, int]) -> Iterator[tuple[int, int, int, bytes]]:
            for sid, t, data in scan.messages(wanted, start):
                yield t, k, wanted[sid], data

        sources = []
        for k, (scan, ids) in enumerate(zip(self.scans, self._maps)):
            wanted = {sid: cid for sid, cid in ids.items() if cid in by_id}
            if wanted:
                sources.append(source(k, scan, wanted))
        for t, _k, cid, data in heapq.merge(*sources, key=lambda m: (m[0], m[1])):
            yield by_id[cid], t, data

    def close(self) -> None:
        for scan in self.scans:
            scan.close()


_warned: set[str] = set()


def _warn_once(path: Path, text: str) -> None:
    """One warning on stderr per bag and process (report and replay open a bag twice)."""
    key = str(path.resolve())
    if key not in _warned:
        _warned.add(key)
        print(f"warning: {text}", file=sys.stderr, flush=True)


class BagReader:
    """An open rosbag2 directory: its topics, its summary and its messages in time order."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.metadata, self.unfinished = _load_metadata(self.path)
        """metadata.yaml's rosbag2 part; its writer's section while the bag is unfinished (None once closed)."""
        self.warning: str | None = None
        """Why the messages may stop short (an unfinished bag), as warned on stderr."""
        self._reader: Reader | None = None
        self._source: _UnfinishedSource | None = None
        if self.unfinished is not None:
            self._open_unfinished()
        else:
            self._open_closed()
        self.topics: dict[str, str] = {c.topic: c.msgtype for c in self.connections}
        """topic -> message type, as metadata.yaml lists them."""

    def _open_closed(self) -> None:
        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except Exception as exc:  # ReaderError, sqlite3/apsw errors, struct errors, OSError ...
            reason = _reason(exc)
            if isinstance(exc, ReaderError) and "metadata" in reason.lower():
                raise BagError(f"bag {self.path} has garbled metadata.yaml: {reason}") from None
            names = self.metadata["relative_file_paths"]
            files = ", ".join(names)
            cut = self.metadata["storage_identifier"] == "mcap" and any(
                _mcap_unfinished(self.path / Path(f).name) for f in names)
            hint = f"; {REINDEX} {self.path} recovers the messages before the cut" if cut else ""
            raise BagError(f"cannot open bag {self.path}: storage file {files} is truncated or corrupt "
                           f"({reason}){hint}") from None
        self.connections: list[Connection] = list(self._reader.connections)

    def _open_unfinished(self) -> None:
        try:
            self._source = _UnfinishedSource(self.path, self.metadata)
        except (KeyError, TypeError, AttributeError) as exc:
            raise BagError(f"bag {self.path} has garbled metadata.yaml: {_reason(exc)}") from None
        self.connections = list(self._source.connections)
        src = self._source
        pid = self.unfinished.get("writer_pid")
        span = (f"{src.message_count} messages, {(src.end - src.start) * 1e-9:.3f} s" if src.message_count
                else "no messages")
        cut = f"; the data stops at {'; '.join(src.cuts)}" if src.cuts else ""
        self.warning = (f"bag {self.path} was not closed: its recorder{f' (pid {pid})' if pid else ''} is still "
                        f"writing it or died; read as far as it reached the disk: {span}{cut}; "
                        f"`{REINDEX} {self.path}` completes it")
        _warn_once(self.path, self.warning)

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
        if self._source is not None:
            it = self._source.messages(conns, start_ns)
        else:
            assert self._reader is not None
            it = self._reader.messages(connections=conns, start=start_ns)
        while True:
            try:
                conn, t_ns, data = next(it)
            except StopIteration:
                return
            except BagError:
                raise
            except Exception as exc:  # a damaged chunk or page found only when read
                raise BagError(f"bag {self.path} is corrupt: {_reason(exc)}") from None
            yield conn.topic, conn.msgtype, t_ns, bytes(data)

    def info(self) -> dict[str, Any]:
        """The summary ``ros2 bag info`` prints, as a dict (times in ns, inclusive of the last message).

        Keys: path, storage, version, ros_distro, message_count, start_ns, end_ns (None when
        empty), duration_ns, duration_s, topics {topic: {type, count, qos}}, custom_data, closed
        (False for an unfinished bag: its figures are those of what its storage holds).
        """
        if self._source is not None:
            count, first, last = self._source.message_count, self._source.start, self._source.end
        else:
            assert self._reader is not None
            # rosbags' end_time is exclusive (last stamp + 1 ns); ros2 bag info shows the last stamp.
            count, first, last = self._reader.message_count, self._reader.start_time, self._reader.end_time - 1
        start = first if count else None
        end = last if count else None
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
            "closed": self.unfinished is None,
        }

    def definition(self, topic: str) -> str:
        """The message definition text stored for ``topic`` ('' when the bag has none)."""
        self._select([topic])
        return next(c.msgdef.data for c in self.connections if c.topic == topic)

    def close(self) -> None:
        if self._source is not None:
            self._source.close()
        elif self._reader is not None and self._reader.is_open:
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
