"""uav-landing-bag-reindex: make a bag whose recorder died a closed one, as ``ros2 bag reindex`` does for rosbag2.

    uav-landing-bag-reindex BAG [--force]

What Jazzy's ``ros2 bag reindex`` does (ros2bag/verb/reindex.py, rosbag2_cpp/src/rosbag2_cpp/reindexer.cpp):
it takes a bag directory (anything else is an error), finds its storage files by rosbag2's naming
(``<name>_<index>.<ext>``, sorted by index; none is an error), opens each with its storage
plugin and writes metadata.yaml anew from what they hold, over the old one: per topic its
metadata and message count, the message count, the earliest start, the duration, and
custom_data and ros_distro from the storage's own metadata record. It rewrites no storage file:
rosbag2's mcap plugin reads an mcap without summary or footer by scanning it.

This command does the same, with three differences, all because the readers here (rosbags, for
``uav-landing-report``, ``uav-landing-replay`` and ``bag_player``) need a complete storage file:

- an mcap file without its summary, footer and end magic (its writer was killed) is rewritten
  into a complete one, through foxglove's mcap writer as the recorder writes: its header, schemas,
  channels, metadata records and every message of its complete records in file order, then a
  final ``rosbag2`` metadata record (the new metadata.yaml, as a clean close writes) and the
  summary. The new file is checked with the official reader (CRCs validated, every message
  there) before it takes the original's place, and the original stays beside it, unchanged, as
  ``<file>.unfinished``: a repair never destroys the only copy of a flight, and whatever the
  rewrite got wrong can be redone from it. A ``.unfinished`` file already there is never
  overwritten (the command refuses: move it away first). Complete mcap files are left alone.
- a sqlite3 database left in WAL mode gets its write-ahead log checkpointed by sqlite itself
  (its own crash recovery, transactional: nothing to keep a copy of), the final metadata row
  the writer's close would have added, and rosbag2's default rollback journal mode back.
- custom_data and ros_distro come from the old metadata.yaml when it is readable (the recorder
  rewrites it every flush, so it holds what the storage's metadata record, written at open,
  lacks: the flight's parameters), else from the storage's last ``rosbag2`` metadata record; and
  topics listed there but absent from the storage (silent ones whose channel never reached the
  disk) are kept, with 0 messages. The duration spans the earliest to the latest message
  (rosbag2 adds up its files' durations).

Unlike ``ros2 bag reindex``, it refuses a bag whose metadata.yaml says its recorder is alive (a
live process of that pid on this host): reindexing a bag being written would race its writer.
``--force`` reindexes anyway (a reused pid). Exit code 0 when done, 2 with a one-line error.
"""

from __future__ import annotations

import argparse
import os
import socket
import sqlite3
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from mcap.reader import make_reader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from uav_landing.bag.reader import McapScan, SqliteScan, _reason, storage_files, unfinished_section
from uav_landing.bag.writer import (MCAP_CHUNK_SIZE, MCAP_LIBRARY, MCAP_PROFILE, STORAGES, BagError, dump_yaml,
                                    message_definition, metadata_document, write_metadata_yaml)

PROG = "uav-landing-bag-reindex"
KEPT_SUFFIX = ".unfinished"
"""Appended to an unfinished mcap file's name to keep the original beside its rewrite."""


@dataclass
class Reindexed:
    """What :func:`reindex` did."""

    path: Path
    storage: str
    message_count: int
    topics: int
    duration_s: float
    rewritten: list[str] = field(default_factory=list)
    """Storage files rewritten into complete ones."""
    kept: list[str] = field(default_factory=list)
    """The originals kept beside them."""
    cuts: list[str] = field(default_factory=list)
    """Where the data of an unfinished file stopped (a record cut off by the kill)."""
    recovered: list[str] = field(default_factory=list)
    """sqlite3 databases whose write-ahead log was checkpointed."""


def _old_metadata(path: Path) -> Any:
    try:
        return yaml.safe_load((path / "metadata.yaml").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return None  # missing or garbled: rebuilt from the storage alone


def writer_alive(section: dict[str, Any]) -> int | None:
    """The pid of the writer named in an unfinished section, if that process lives on this host."""
    pid, host = section.get("writer_pid"), section.get("writer_host")
    if not isinstance(pid, int) or pid <= 0 or host != socket.gethostname():
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        pass  # someone else's process: alive
    try:  # a killed child its parent has not reaped yet is dead too
        stat = Path(f"/proc/{pid}/stat").read_text()
        if stat[stat.rindex(")") + 2:].startswith(("Z", "X")):
            return None
    except (OSError, ValueError):
        pass
    return pid


def _stored_metadata(texts: list[str]) -> dict[str, Any]:
    """The last parseable rosbag2 metadata the storage holds (its own record or row)."""
    for text in reversed(texts):
        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError:
            continue
        if isinstance(doc, dict):
            return doc
    return {}


def _topic_metadata(topic: str, msgtype: str, fmt: str, qos_yaml: str, digest: str) -> dict[str, Any]:
    try:
        qos = yaml.safe_load(qos_yaml) if qos_yaml else []
    except yaml.YAMLError:
        qos = []
    return {"name": topic, "type": msgtype, "serialization_format": fmt or "cdr",
            "offered_qos_profiles": qos if isinstance(qos, list) else [], "type_description_hash": digest or ""}


class _Topics:
    """Topics in order: the old metadata.yaml's first, then the storage's; counts from the storage."""

    def __init__(self, old_info: dict[str, Any] | None) -> None:
        self.meta: dict[tuple[str, str], dict[str, Any]] = {}
        self.counts: dict[tuple[str, str], int] = {}
        self.stored: set[tuple[str, str]] = set()
        for t in (old_info or {}).get("topics_with_message_count") or []:
            meta = t.get("topic_metadata") if isinstance(t, dict) else None
            if isinstance(meta, dict) and isinstance(meta.get("name"), str) and isinstance(meta.get("type"), str):
                key = (meta["name"], meta["type"])
                self.meta.setdefault(key, {"name": meta["name"], "type": meta["type"],
                                           "serialization_format": meta.get("serialization_format") or "cdr",
                                           "offered_qos_profiles": meta.get("offered_qos_profiles") or [],
                                           "type_description_hash": meta.get("type_description_hash") or ""})
                self.counts.setdefault(key, 0)

    def add(self, meta: dict[str, Any], count: int) -> None:
        key = (meta["name"], meta["type"])
        self.meta.setdefault(key, meta)
        self.counts[key] = self.counts.get(key, 0) + count
        self.stored.add(key)

    def unstored(self) -> list[dict[str, Any]]:
        return [m for k, m in self.meta.items() if k not in self.stored]

    def listing(self) -> list[tuple[dict[str, Any], int]]:
        return [(m, self.counts[k]) for k, m in self.meta.items()]


def reindex(path: str | Path, force: bool = False) -> Reindexed:
    """Rebuild bag ``path``'s metadata.yaml from its storage files, completing any unfinished one
    (see the module's doc); BagError, with nothing changed, when it cannot."""
    path = Path(path)
    if not path.is_dir():
        raise BagError(f"{path} is not a bag directory" + ("" if path.exists() else " (it does not exist)"))
    old_doc = _old_metadata(path)
    section = unfinished_section(old_doc)
    if section is not None and not force and (pid := writer_alive(section)) is not None:
        raise BagError(f"bag {path} is being recorded: its writer, pid {pid}, is alive on this host "
                       "(stop it first; --force if that pid is another process now)")
    files = storage_files(path)
    if not files:
        raise BagError(f"bag {path} has no storage file (<name>_<index>.mcap or .db3): nothing to reindex")
    suffixes = {f.suffix for f in files}
    if len(suffixes) > 1:
        raise BagError(f"bag {path} mixes storage files {', '.join(f.name for f in files)}")
    storage = next(s for s, ext in STORAGES.items() if ext in suffixes)
    old_info = old_doc.get("rosbag2_bagfile_information") if isinstance(old_doc, dict) else None
    old_info = old_info if isinstance(old_info, dict) else None
    if storage == "mcap":
        return _reindex_mcap(path, files, old_info)
    return _reindex_sqlite(path, files, old_info, unfinished=section is not None)


def _custom(old_info: dict[str, Any] | None, stored: dict[str, Any]) -> tuple[dict[str, str] | None, str]:
    source = old_info if old_info is not None else stored
    custom = source.get("custom_data")
    custom = {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else None
    distro = source.get("ros_distro") or stored.get("ros_distro") or ""
    return custom, str(distro)


def _result(path: Path, storage: str, meta: dict[str, Any]) -> Reindexed:
    return Reindexed(path, storage, meta["message_count"], len(meta["topics_with_message_count"]),
                     meta["duration"]["nanoseconds"] * 1e-9)


# -- mcap ------------------------------------------------------------------------------------
def _reindex_mcap(path: Path, files: list[Path], old_info: dict[str, Any] | None) -> Reindexed:
    scans: list[McapScan] = []
    try:
        for f in files:
            scans.append(McapScan(f))
        todo = [s for s in scans if not s.complete]
        for s in todo:
            kept = s.path.with_name(s.path.name + KEPT_SUFFIX)
            if kept.exists() or kept.is_symlink():
                raise BagError(f"{kept} exists (the original a former reindex kept): move it away first")
        topics = _Topics(old_info)
        stored: list[str] = []
        file_entries = []
        for s in scans:
            for cid, ch in sorted(s.channels.items()):
                schema = s.schemas.get(ch.schema_id)
                topics.add(_topic_metadata(ch.topic, schema.name if schema else "", ch.message_encoding,
                                           ch.metadata.get("offered_qos_profiles", ""),
                                           ch.metadata.get("topic_type_hash", "")), s.counts.get(cid, 0))
            stored += [m.metadata.get("serialized_metadata", "") for m in s.metadata if m.name == "rosbag2"]
            file_entries.append((s.path.name, s.start, s.end - s.start, s.message_count))
        custom, distro = _custom(old_info, _stored_metadata(stored))
        meta = metadata_document("mcap", topics.listing(), file_entries, custom, distro)
        text = dump_yaml(meta)
        result = _result(path, "mcap", meta)
        for s in todo:
            extra = topics.unstored() if len(scans) == 1 else []
            _rewrite(s, text, extra)
            result.rewritten.append(s.path.name)
            result.kept.append(s.path.name + KEPT_SUFFIX)
            if s.cut:
                result.cuts.append(f"{s.path.name}: {s.cut}")
    finally:
        for s in scans:
            s.close()
    write_metadata_yaml(path, dump_yaml({"rosbag2_bagfile_information": meta}))
    return result


def _rewrite(scan: McapScan, final_metadata: str, extra: list[dict[str, Any]]) -> None:
    """``scan``'s file rewritten complete; the original kept as ``<file>.unfinished``."""
    original = scan.path
    tmp = original.with_name(original.name + ".reindex.tmp")
    tmp.unlink(missing_ok=True)
    expected: dict[int, int] = {}
    try:
        with tmp.open("xb") as f:
            w = McapWriter(f, chunk_size=MCAP_CHUNK_SIZE, compression=CompressionType.NONE)
            header = scan.header
            w.start(profile=header.profile if header else MCAP_PROFILE,
                    library=header.library if header else MCAP_LIBRARY)
            schema_ids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in sorted(scan.schemas.items())}
            channel_ids = {cid: w.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0),
                                                   dict(c.metadata))
                           for cid, c in sorted(scan.channels.items())}
            for meta in extra:  # topics listened to whose channel never reached the disk
                try:
                    definition = message_definition(meta["type"])
                except BagError:
                    continue  # a type unknown here: metadata.yaml still lists the topic
                sid = w.register_schema(meta["type"], definition.encoding, definition.text.encode())
                w.register_channel(meta["name"], meta["serialization_format"], sid,
                                   {"offered_qos_profiles": dump_yaml(meta["offered_qos_profiles"]),
                                    "topic_type_hash": meta["type_description_hash"]})
            for record in scan.metadata:
                w.add_metadata(record.name, dict(record.metadata))
            for a in scan.attachments:
                w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
            for m in scan.file_order():
                new_id = channel_ids.get(m.channel_id)
                if new_id is None:
                    raise BagError(f"{original} is corrupt: a message of channel {m.channel_id}, "
                                   "which no channel record defines")
                w.add_message(new_id, m.log_time, m.data, m.publish_time, m.sequence)
                expected[new_id] = expected.get(new_id, 0) + 1
            w.add_metadata("rosbag2", {"serialized_metadata": final_metadata})
            w.finish()
            f.flush()
            os.fsync(f.fileno())
        _check_complete(tmp, expected)
        kept = original.with_name(original.name + KEPT_SUFFIX)
        try:
            os.link(original, kept)  # a second name for the original, so that its own name is replaced atomically
        except OSError:
            os.rename(original, kept)  # a file system without hard links: the name moves, the data stays
        os.replace(tmp, original)
    except BagError:
        tmp.unlink(missing_ok=True)
        raise
    except Exception as exc:  # OSError, the mcap writer's errors
        tmp.unlink(missing_ok=True)
        raise BagError(f"cannot rewrite {original}: {_reason(exc)}") from None


def _check_complete(path: Path, expected: dict[int, int]) -> None:
    """The official reader reads ``path`` whole, CRCs checked, with the messages ``expected`` per channel."""
    try:
        with path.open("rb") as f:
            reader = make_reader(f, validate_crcs=True)
            counts: dict[int, int] = {}
            for _schema, channel, _message in reader.iter_messages(log_time_order=False):
                counts[channel.id] = counts.get(channel.id, 0) + 1
            summary = reader.get_summary()
    except Exception as exc:
        raise BagError(f"the rewrite of {path.name} does not read back: {_reason(exc)}") from None
    stats = summary.statistics if summary is not None else None
    if counts != expected or stats is None or stats.message_count != sum(expected.values()):
        raise BagError(f"the rewrite of {path.name} reads back {sum(counts.values())} messages, "
                       f"not {sum(expected.values())}")


# -- sqlite3 ---------------------------------------------------------------------------------
def _wal_mode(path: Path) -> bool:
    """Whether a database file's header says WAL (bytes 18 and 19 are 2; 1 in rollback mode)."""
    try:
        with path.open("rb") as f:
            head = f.read(20)
    except OSError:
        return False
    return len(head) == 20 and head[18] == 2 and head[19] == 2


def _reindex_sqlite(path: Path, files: list[Path], old_info: dict[str, Any] | None, unfinished: bool) -> Reindexed:
    topics = _Topics(old_info)
    stored: list[str] = []
    file_entries = []
    open_files = [f for f in files if unfinished or _wal_mode(f) or f.with_name(f.name + "-wal").exists()]
    for f in files:
        scan = SqliteScan(f)
        try:
            for tid, (topic, msgtype, fmt, qos, digest) in scan.topics.items():
                topics.add(_topic_metadata(topic, msgtype, fmt, qos, digest), scan.counts.get(tid, 0))
            stored += scan.metadata
            file_entries.append((f.name, scan.start, scan.end - scan.start, scan.message_count))
        finally:
            scan.close()
    custom, distro = _custom(old_info, _stored_metadata(stored))
    meta = metadata_document("sqlite3", topics.listing(), file_entries, custom, distro)
    result = _result(path, "sqlite3", meta)
    for f in open_files:
        _close_database(f, dump_yaml(meta))
        result.recovered.append(f.name)
    write_metadata_yaml(path, dump_yaml({"rosbag2_bagfile_information": meta}))
    return result


def _close_database(path: Path, final_metadata: str) -> None:
    """What the writer's close does: the final metadata row, the WAL checkpointed, rollback mode back."""
    try:
        db = sqlite3.connect(path, isolation_level=None)  # read-write: sqlite replays its WAL
        try:
            check = db.execute("PRAGMA quick_check").fetchone()
            if not check or check[0] != "ok":
                raise BagError(f"{path} is damaged (sqlite's quick_check: {check[0] if check else 'no answer'})")
            tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            if "metadata" in tables:
                db.execute("INSERT INTO metadata (metadata_version, metadata) VALUES (?, ?)", (9, final_metadata))
            db.execute("PRAGMA journal_mode=DELETE;")
        finally:
            db.close()
    except sqlite3.Error as exc:
        raise BagError(f"cannot complete {path}: {_reason(exc)}") from None


# -- the command -----------------------------------------------------------------------------
class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, no usage block
        print(f"{PROG}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Complete a rosbag2 bag whose recorder died (as ros2 bag reindex does): "
                                       "an unfinished mcap rewritten complete (the original kept as "
                                       "<file>.unfinished), metadata.yaml rebuilt from the storage files.")
    p.add_argument("bag", type=Path, metavar="BAG", help="the bag (a rosbag2 directory)")
    p.add_argument("--force", action="store_true",
                   help="reindex even though metadata.yaml names a writer process alive on this host")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        r = reindex(args.bag, force=args.force)
    except BagError as exc:
        print(f"{PROG}: error: " + " ".join(str(exc).split()), file=sys.stderr)
        return 2
    print(f"reindexed {r.path} ({r.storage}): {r.message_count} messages on {r.topics} topics, {r.duration_s:.3f} s")
    for name, kept in zip(r.rewritten, r.kept):
        print(f"rewrote {name} complete; the original is kept as {kept}")
    for cut in r.cuts:
        print(f"the data stopped at {cut}")
    for name in r.recovered:
        print(f"completed {name} (write-ahead log checkpointed)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
