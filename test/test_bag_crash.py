"""A recorder killed outright loses at most its last second: its bag reads back, uav-landing-bag-reindex completes it.

Writers run as child processes and are SIGKILLed: the bag then holds no summary, footer or end
magic (mcap) or a write-ahead log never checkpointed (sqlite3), and a metadata.yaml marked
unfinished. Every message stamped more than 1 s before the kill must read back; the reindexed
bag must be what a clean close writes; and flight_recorder itself, killed while a topic streams
at 50 Hz, must leave the same.
"""

import base64
import hashlib
import os
import pickle
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
import zlib
from pathlib import Path

import pytest
import yaml
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from conftest import CONFIG, REPO
from uav_landing.bag import BagError, BagReader, BagWriter, bag_info, deserialize, read_messages
from uav_landing.bag.reader import McapScan
from uav_landing.bag.reindex import main as reindex_main
from uav_landing.bag.reindex import writer_alive
from uav_landing.bag.writer import FLUSH_PERIOD_S, UNFINISHED_KEY, dump_yaml
from uav_landing.nodes.common import COMMAND_QOS

STORAGES = ("mcap", "sqlite3")
MAGIC = b"\x89MCAP0\r\n"
T0 = 1_700_000_000_000_000_000
RATE_HZ = 100.0
BLOB_EVERY = 5  # a 300 kB message every 5th: chunks fill (768 kB) as well as being cut by time

# The writer: /count (Int32 i) at RATE_HZ, /blob every BLOB_EVERY-th, each stamped with the wall time
# it is scheduled for and written no earlier, so the stamp of the first message lost is known.
# "stream": until killed. "fixed": the given entries, a flush, then it waits to be killed.
CHILD = r"""
import base64, pickle, sys, time
from uav_landing.bag import BagWriter
mode, path, storage = sys.argv[1:4]
w = BagWriter(path, storage)
w.add_topic("/count", "std_msgs/msg/Int32")
w.add_topic("/blob", "std_msgs/msg/String", "sensor")
w.add_topic("/silent", "std_msgs/msg/String")
w.set_custom_data("params_yaml", "a: 1\nb: [2, 3]\n")
w.set_custom_data("scenario", "crash")
if mode == "fixed":
    for topic, t, data in pickle.loads(base64.b64decode(sys.stdin.read())):
        w.write(topic, t, data)
    w.flush()
    print("flushed", flush=True)
    time.sleep(3600)
rate, every = float(sys.argv[4]), int(sys.argv[5])
period = int(1e9 / rate)
blob = b"\x00\x01\x00\x00" + (300_000).to_bytes(4, "little") + bytes(300_000)
t0 = time.time_ns() + 50_000_000
print("ready", t0, period, flush=True)
i = 0
while True:
    i += 1
    t = t0 + i * period
    time.sleep(max(0.0, (t - time.time_ns()) * 1e-9))
    w.write("/count", t, b"\x00\x01\x00\x00" + i.to_bytes(4, "little"))
    if i % every == 0:
        w.write("/blob", t + 1, blob)
"""


def _env():
    return dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def _child(*args, stdin=None):
    return subprocess.Popen([sys.executable, "-c", CHILD, *args], env=_env(), stdout=subprocess.PIPE,
                            stdin=subprocess.PIPE if stdin is not None else subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)


def kill_streaming_writer(path, storage, seconds):
    """A writer streaming into ``path`` SIGKILLed after ``seconds``: (kill time [ns], first stamp, period)."""
    proc = _child("stream", str(path), storage, str(RATE_HZ), str(BLOB_EVERY))
    try:
        line = proc.stdout.readline().split()
        assert line and line[0] == "ready", line + [proc.stderr.read()]
        t0, period = int(line[1]), int(line[2])
        time.sleep(max(0.0, (t0 - time.time_ns()) * 1e-9) + seconds)
        kill_ns = time.time_ns()
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return kill_ns, t0 + period, period


def killed_after_flush(path, storage, entries):
    """A writer that wrote ``entries`` and flushed, then SIGKILLed."""
    proc = _child("fixed", str(path), storage, stdin=True)
    try:
        proc.stdin.write(base64.b64encode(pickle.dumps(entries)).decode())
        proc.stdin.close()
        assert proc.stdout.readline().strip() == "flushed", proc.stderr.read()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return path


def counts_of(msgs):
    return [int.from_bytes(d[4:8], "little") for t, _, _, d in msgs if t == "/count"]


def sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def rosbag2_info(path):
    return yaml.safe_load((path / "metadata.yaml").read_text())


def official_mcap(path):
    """(topic, log time, data) of every message, by foxglove's reader with every CRC checked; the summary."""
    from mcap.reader import make_reader

    with path.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        msgs = [(c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages()]
        summary = reader.get_summary()
        records = [(r.name, dict(r.metadata)) for r in reader.iter_metadata()]
    return msgs, summary, records


def assert_complete_mcap(f):
    data = f.read_bytes()
    assert data[:8] == data[-8:] == MAGIC


def wal_header(f):
    head = f.read_bytes()[:20]
    return head[18], head[19]


# -- writing ---------------------------------------------------------------------------------
@pytest.mark.parametrize("storage", STORAGES)
def test_metadata_yaml_is_there_from_open_marked_unfinished_and_close_writes_the_final_one(tmp_path, storage):
    path = tmp_path / "bag"
    w = BagWriter(path, storage)
    doc = rosbag2_info(path)
    assert doc[UNFINISHED_KEY]["closed"] is False and doc[UNFINISHED_KEY]["writer_pid"] == os.getpid()
    assert doc["rosbag2_bagfile_information"]["message_count"] == 0
    w.add_topic("/a", "std_msgs/msg/String")
    w.set_custom_data("k", "v\nw")
    w.write("/a", T0, serialize_message(String(data="x")))
    w.flush()
    doc = rosbag2_info(path)
    info = doc["rosbag2_bagfile_information"]
    # the snapshot is the final document's text, numbers put in place
    assert (path / "metadata.yaml").read_text() == dump_yaml(
        {"rosbag2_bagfile_information": w._metadata(), UNFINISHED_KEY: w._unfinished_section()})
    assert info["message_count"] == 1 and info["topics_with_message_count"][0]["message_count"] == 1
    assert info["custom_data"] == {"k": "v\nw"} and info["starting_time"]["nanoseconds_since_epoch"] == T0
    assert not (path / "metadata.yaml.tmp").exists()
    w.close()
    doc = rosbag2_info(path)
    assert set(doc) == {"rosbag2_bagfile_information"}  # a closed bag's, as before
    assert sorted(p.name for p in path.iterdir()) == sorted(["metadata.yaml", w.file_name])
    if storage == "sqlite3":
        assert wal_header(path / w.file_name) == (1, 1)  # rosbag2's default rollback mode again
    else:
        assert_complete_mcap(path / w.file_name)


def test_write_flushes_once_a_flush_period_has_passed(tmp_path):
    path = tmp_path / "bag"
    w = BagWriter(path, "mcap")
    w.add_topic("/a", "std_msgs/msg/String")
    f = path / w.file_name
    w.write("/a", T0, b"\x00\x01\x00\x00" + bytes(8))
    before, size = w.flushes, f.stat().st_size
    assert not w.flush_if_due()  # not yet due
    time.sleep(FLUSH_PERIOD_S + 0.05)
    w.write("/a", T0 + 1, b"\x00\x01\x00\x00" + bytes(8))  # due: this write flushes
    assert w.flushes == before + 1 and f.stat().st_size > size
    scan = McapScan(f)
    try:  # both messages in one complete chunk, far smaller than the chunk size
        assert len(scan.chunks) == 1 and scan.message_count == 2 and not scan.complete
    finally:
        scan.close()
    assert not w.flush_if_due()  # nothing new
    w.write("/a", T0 + 2, b"\x00\x01\x00\x00" + bytes(8))
    time.sleep(FLUSH_PERIOD_S + 0.05)
    assert w.flush_if_due() and not w.flush_if_due()
    w.close()
    msgs, summary, _ = official_mcap(f)
    assert len(msgs) == 3 and len(summary.chunk_indexes) == 2


def test_foxglove_writer_flush_ends_the_chunk_and_writes_no_empty_one(tmp_path):
    """The writer relies on mcap's public Writer.flush() for chunks cut by time."""
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader
    from mcap.writer import CompressionType, Writer

    f = tmp_path / "x.mcap"
    with f.open("wb") as stream:
        w = Writer(stream, chunk_size=1 << 20, compression=CompressionType.NONE)
        w.start(profile="ros2")
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        cid = w.register_channel("/a", "cdr", sid)
        w.add_message(cid, log_time=1, data=b"x", publish_time=1)
        w.flush()
        size = f.stat().st_size
        w.flush()  # no new message: no chunk
        assert f.stat().st_size == size
        with f.open("rb") as r:  # the chunk is whole in the file before finish()
            chunks = []
            try:
                for rec in StreamReader(r, emit_chunks=True, validate_crcs=True).records:
                    chunks.append(rec)
            except Exception:
                pass  # the file simply ends: no footer yet
        assert [type(c) for c in chunks if isinstance(c, Chunk)] == [Chunk]
        w.add_message(cid, log_time=2, data=b"y", publish_time=2)
        w.finish()
    with f.open("rb") as r:
        assert sum(isinstance(rec, Chunk) for rec in StreamReader(r, emit_chunks=True).records) == 2


# -- a SIGKILLed writer ----------------------------------------------------------------------
@pytest.mark.parametrize("seconds", [1.3, 2.6])
@pytest.mark.parametrize("storage", STORAGES)
def test_a_killed_writers_bag_reads_back_to_within_a_second_of_the_kill(tmp_path, storage, seconds, capfd):
    path = tmp_path / "bag"
    kill_ns, first, period = kill_streaming_writer(path, storage, seconds)
    f = path / f"bag_0{'.mcap' if storage == 'mcap' else '.db3'}"
    doc = rosbag2_info(path)
    assert doc[UNFINISHED_KEY]["closed"] is False  # the kill case: never closed
    if storage == "mcap":
        assert f.read_bytes()[-8:] != MAGIC
    else:
        assert f.with_name(f.name + "-wal").exists()
    msgs = list(read_messages(path))
    assert "was not closed" in capfd.readouterr().err
    counts = counts_of(msgs)
    assert counts == list(range(1, len(counts) + 1))  # what is there is a prefix, nothing missing inside it
    last = first + (len(counts) - 1) * period
    lost_first = last + period  # the first message not in the bag was stamped then
    assert lost_first > kill_ns - 1_000_000_000, f"lost {(kill_ns - last) / 1e6:.0f} ms before the kill"
    assert len(counts) >= (seconds - 1.0) * RATE_HZ
    stamps = [t for _, _, t, _ in msgs]
    assert stamps == sorted(stamps)
    blobs = [d for t, _, _, d in msgs if t == "/blob"]
    assert len(blobs) >= len(counts) // BLOB_EVERY - 1 and all(len(b) == 300_008 for b in blobs)
    info = bag_info(path)
    assert not info["closed"] and info["message_count"] == len(msgs)
    assert info["start_ns"] == first and info["end_ns"] == stamps[-1]
    assert info["topics"]["/count"]["count"] == len(counts) and info["topics"]["/silent"]["count"] == 0
    assert info["custom_data"]["scenario"] == "crash"
    with BagReader(path) as reader:
        assert reader.warning and "was not closed" in reader.warning
        assert "\nint32 data" in reader.definition("/count")
        later = list(reader.messages(["/count"], start_ns=stamps[len(stamps) // 2]))
        assert later and all(t >= stamps[len(stamps) // 2] for _, _, t, _ in later)


@pytest.mark.parametrize("storage", STORAGES)
def test_reindex_makes_a_killed_writers_bag_complete(tmp_path, storage, capsys):
    path = tmp_path / "bag"
    kill_streaming_writer(path, storage, 1.6)
    f = path / f"bag_0{'.mcap' if storage == 'mcap' else '.db3'}"
    before = list(read_messages(path))
    original = sha(f)
    assert reindex_main([str(path)]) == 0
    out = capsys.readouterr().out
    assert f"{len(before)} messages on 3 topics" in out
    meta = rosbag2_info(path)
    assert set(meta) == {"rosbag2_bagfile_information"}
    info = meta["rosbag2_bagfile_information"]
    stamps = [t for _, _, t, _ in before]
    assert info["message_count"] == len(before) and info["files"][0]["message_count"] == len(before)
    assert info["starting_time"]["nanoseconds_since_epoch"] == stamps[0]
    assert info["duration"]["nanoseconds"] == stamps[-1] - stamps[0]
    by_topic = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert by_topic == {"/count": len(counts_of(before)), "/blob": sum(t == "/blob" for t, *_ in before), "/silent": 0}
    assert info["custom_data"] == {"params_yaml": "a: 1\nb: [2, 3]\n", "scenario": "crash"}
    assert info["ros_distro"] == "jazzy" and info["relative_file_paths"] == [f.name]
    # rosbags reads it as a closed bag now, every message there
    assert bag_info(path)["closed"] and list(read_messages(path)) == before
    if storage == "mcap":
        assert_complete_mcap(f)
        msgs, summary, records = official_mcap(f)
        assert msgs == [(t, s, d) for t, _, s, d in before]
        assert summary.statistics.message_count == len(before)
        assert {c.topic for c in summary.channels.values()} == {"/count", "/blob", "/silent"}
        assert [name for name, _ in records] == ["rosbag2", "rosbag2"]  # open's and the final one, as a close
        assert yaml.safe_load(records[-1][1]["serialized_metadata"]) == info
        kept = f.with_name(f.name + ".unfinished")
        assert sha(kept) == original and f"kept as {kept.name}" in out
        # a second run: the file is complete, left alone; the same metadata
        text = (path / "metadata.yaml").read_text()
        assert reindex_main([str(path)]) == 0 and sha(kept) == original
        assert (path / "metadata.yaml").read_text() == text
    else:
        assert not f.with_name(f.name + "-wal").exists() and wal_header(f) == (1, 1)
        db = sqlite3.connect(f)
        rows = [yaml.safe_load(r[0]) for r in db.execute("SELECT metadata FROM metadata ORDER BY id")]
        db.close()
        assert len(rows) == 2 and rows[-1] == info


@pytest.mark.parametrize("storage", STORAGES)
def test_a_reindexed_bag_is_the_bag_a_clean_close_writes(tmp_path, storage):
    entries = [("/count", T0 + i * 10_000_000, b"\x00\x01\x00\x00" + i.to_bytes(4, "little")) for i in range(300)]
    entries += [("/blob", T0 + i * 50_000_000 + 1, b"\x00\x01\x00\x00" + bytes(100_000)) for i in range(60)]
    entries.sort(key=lambda e: e[1])
    killed = killed_after_flush(tmp_path / "killed" / "bag", storage, entries)
    clean = tmp_path / "clean" / "bag"
    with BagWriter(clean, storage) as w:
        for topic, msgtype, qos in (("/count", "std_msgs/msg/Int32", "reliable"),
                                    ("/blob", "std_msgs/msg/String", "sensor"),
                                    ("/silent", "std_msgs/msg/String", "reliable")):
            w.add_topic(topic, msgtype, qos)
        w.set_custom_data("params_yaml", "a: 1\nb: [2, 3]\n")
        w.set_custom_data("scenario", "crash")
        for topic, t, data in entries:
            w.write(topic, t, data)
    assert reindex_main([str(killed)]) == 0
    assert (killed / "metadata.yaml").read_text() == (clean / "metadata.yaml").read_text()
    assert list(read_messages(killed)) == list(read_messages(clean))
    name = f"bag_0{'.mcap' if storage == 'mcap' else '.db3'}"
    if storage == "mcap":
        a, b = official_mcap(killed / name), official_mcap(clean / name)
        assert a[0] == b[0] and a[2] == b[2]  # messages; metadata records, the final one included
        assert ({(c.topic, c.message_encoding, tuple(sorted(c.metadata.items()))) for c in a[1].channels.values()}
                == {(c.topic, c.message_encoding, tuple(sorted(c.metadata.items()))) for c in b[1].channels.values()})
        assert {(s.name, s.encoding, s.data) for s in a[1].schemas.values()} == {
            (s.name, s.encoding, s.data) for s in b[1].schemas.values()}
    else:
        def tables(f):
            db = sqlite3.connect(f)
            try:
                return [db.execute(f"SELECT * FROM {t} ORDER BY 1").fetchall()
                        for t in ("schema", "topics", "message_definitions", "messages", "metadata")]
            finally:
                db.close()
        assert tables(killed / name) == tables(clean / name)


def test_reindex_refuses_a_bag_still_being_written_and_a_kept_original_in_the_way(tmp_path, capsys):
    path = tmp_path / "bag"
    proc = _child("stream", str(path), "mcap", str(RATE_HZ), str(BLOB_EVERY))
    try:
        assert proc.stdout.readline().startswith("ready")
        assert writer_alive(rosbag2_info(path)[UNFINISHED_KEY]) == proc.pid
        assert reindex_main([str(path)]) == 2
        err = capsys.readouterr().err
        assert f"its writer, pid {proc.pid}, is alive" in err and "\n" not in err.strip()
        proc.send_signal(signal.SIGKILL)
        time.sleep(0.1)
        assert writer_alive(rosbag2_info(path)[UNFINISHED_KEY]) is None  # a zombie is dead
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    kept = path / "bag_0.mcap.unfinished"
    kept.write_bytes(b"older")
    assert reindex_main([str(path)]) == 2
    assert "exists (the original a former reindex kept): move it away first" in capsys.readouterr().err
    assert kept.read_bytes() == b"older" and (path / "bag_0.mcap").read_bytes()[-8:] != MAGIC  # nothing changed
    kept.unlink()
    assert reindex_main([str(path)]) == 0
    assert reindex_main([str(tmp_path / "nowhere")]) == 2
    assert "is not a bag directory" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert reindex_main([str(tmp_path / "empty")]) == 2
    assert "has no storage file" in capsys.readouterr().err


def test_reindex_rebuilds_a_missing_metadata_yaml_from_the_storage_alone(tmp_path):
    entries = [("/count", T0 + i, b"\x00\x01\x00\x00" + i.to_bytes(4, "little")) for i in range(50)]
    path = killed_after_flush(tmp_path / "bag", "mcap", entries)
    (path / "metadata.yaml").unlink()
    with pytest.raises(BagError, match="has no metadata.yaml.*uav-landing-bag-reindex"):
        bag_info(path)
    assert reindex_main([str(path)]) == 0
    info = bag_info(path)
    assert info["closed"] and info["message_count"] == 50 and info["topics"]["/count"]["count"] == 50
    # the storage's own metadata record (written at open) has no custom data yet; the topics the
    # first chunk carries are all there, /silent's channel too
    assert set(info["topics"]) == {"/count", "/blob", "/silent"}


# -- an mcap cut anywhere ----------------------------------------------------------------------
def test_an_mcap_cut_at_any_byte_reads_its_complete_chunks_and_stops_cleanly(tmp_path):
    path = tmp_path / "bag"
    w = BagWriter(path, "mcap")
    w.add_topic("/count", "std_msgs/msg/Int32")
    for i in range(120):
        w.write("/count", T0 + i, b"\x00\x01\x00\x00" + i.to_bytes(4, "little") + bytes(300))
        if i % 10 == 9:
            w.flush()  # a chunk of 10 messages
    w._storage.abort()  # the file as a kill leaves it right after a flush
    w.closed = True
    f = path / w.file_name
    data = f.read_bytes()
    meta = (path / "metadata.yaml").read_text()
    scan = McapScan(f)
    ends = [c.offset + c.length for c in scan.chunks]
    sizes = [sum(c.counts.values()) for c in scan.chunks]
    scan.close()
    assert len(ends) >= 12 and sum(sizes) == 120 and data[-8:] != MAGIC
    cut_bag = tmp_path / "cut"
    cut_bag.mkdir()
    (cut_bag / "metadata.yaml").write_text(meta.replace("bag_0.mcap", "cut_0.mcap"))
    cuts = sorted(set(range(16, len(data) + 1, 211)) | {e + d for e in ends for d in (-1, 0, 1, 9)})
    for cut in cuts:
        if cut > len(data):
            continue
        (cut_bag / "cut_0.mcap").write_bytes(data[:cut])
        got = [int.from_bytes(d[4:8], "little") for _, _, _, d in read_messages(cut_bag)]
        assert got == list(range(sum(n for e, n in zip(ends, sizes) if e <= cut))), cut
    # zeros after the data (blocks a file system allocated but never got) end it too
    (cut_bag / "cut_0.mcap").write_bytes(data[:ends[5]] + bytes(4096))
    assert len(list(read_messages(cut_bag))) == sum(sizes[:6])
    # a whole chunk that does not match its CRC is corruption, not a cut
    bad = bytearray(data)
    bad[ends[3] - 40] ^= 0xFF
    (cut_bag / "cut_0.mcap").write_bytes(bytes(bad))
    with pytest.raises(BagError, match="corrupt at byte"):
        bag_info(cut_bag)


def test_a_closed_bags_cut_mcap_is_still_an_error_that_names_the_repair(tmp_path):
    path = tmp_path / "bag"
    with BagWriter(path, "mcap") as w:
        w.add_topic("/a", "std_msgs/msg/String")
        for i in range(6000):
            w.write("/a", T0 + i, serialize_message(String(data="x" * 500)))
    f = path / "bag_0.mcap"
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    with pytest.raises(BagError, match="truncated or corrupt.*uav-landing-bag-reindex .* recovers"):
        bag_info(path)
    assert reindex_main([str(path)]) == 0
    n = bag_info(path)["message_count"]
    assert 0 < n < 6000 and len(list(read_messages(path))) == n


# -- the report on an unfinished bag ---------------------------------------------------------
def test_the_report_reads_an_unfinished_flight_with_a_warning(tmp_path, model_params, capsys):
    from test_report import TOPICS, flight

    from uav_landing.report import main as report_main

    events = flight(model_params)
    path = tmp_path / "flight"
    w = BagWriter(path, "mcap")
    for topic in dict.fromkeys(t for t, _ in events):
        w.add_topic(topic, TOPICS[topic])
    w.set_custom_data("params_yaml", (CONFIG / "ardrone_pioneer.yaml").read_text())
    w.set_custom_data("scenario", "killed")
    for i, (topic, msg) in enumerate(events[: len(events) * 2 // 3]):  # the recorder died two thirds in
        w.write(topic, T0 + i * 1000, serialize_message(msg))
    w.flush()
    w._storage.abort()
    w.closed = True
    assert report_main([str(path), "-o", str(tmp_path / "report")]) == 0
    captured = capsys.readouterr()
    assert captured.err.count(f"bag {path} was not closed") == 1  # once, though the report opens it twice
    assert (tmp_path / "report" / "summary.md").is_file()


# -- flight_recorder, killed ---------------------------------------------------------------------
@pytest.fixture
def graph(context, tmp_path):
    from test_clean_stop import Graph

    g = Graph(context, tmp_path)
    yield g
    g.close()


@pytest.mark.slow
@pytest.mark.parametrize("storage", STORAGES)
def test_a_sigkilled_flight_recorder_leaves_a_bag_that_reads_to_within_a_second_of_the_kill(graph, tmp_path, storage):
    bag = tmp_path / "bag"
    graph.start("flight_recorder", "-p", f"output_dir:={bag}", "-p", "topics:=[/uav_landing/status]",
                "-p", f"storage:={storage}", name=f"flight_recorder_{storage}")
    pub = graph.probe.create_publisher(String, "/uav_landing/status", COMMAND_QOS)
    log = f"flight_recorder_{storage}"
    assert graph.spin_until(lambda: graph.alive() and pub.get_subscription_count() > 0, 30.0), graph.log(log)

    def recorded():  # as the recorder's last flush says (its metadata.yaml)
        return rosbag2_info(bag)["rosbag2_bagfile_information"]["message_count"]

    # "0" until the recorder has one (the publisher may match before the recorder's reader does)
    warm_up = time.monotonic() + 20.0
    while not recorded() and time.monotonic() < warm_up:
        pub.publish(String(data="0"))
        graph.spin_until(lambda: False, 0.05)
    assert recorded(), graph.log(log)
    sent = []  # (wall time [ns] of the publish, counter)
    end = time.monotonic() + 3.0
    next_t = time.monotonic()
    i = 0
    while time.monotonic() < end:  # 50 Hz for 3 s
        i += 1
        sent.append((time.time_ns(), i))
        pub.publish(String(data=str(i)))
        next_t += 0.02
        while (wait := next_t - time.monotonic()) > 0:
            graph.executor.spin_once(timeout_sec=wait)
    kill_ns = time.time_ns()
    proc = graph.procs[f"flight_recorder_{storage}"]
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    assert len(sent) >= 140

    assert rosbag2_info(bag)[UNFINISHED_KEY]["closed"] is False
    got = [n for _, m, _, d in read_messages(bag, ["/uav_landing/status"]) if (n := int(deserialize(m, d).data))]
    assert got == list(range(1, len(got) + 1))  # reliable, in order, a prefix
    must = [n for t, n in sent if t < kill_ns - 1_000_000_000]
    assert must and got[-1] >= must[-1], (
        f"lost from message {got[-1] + 1}; those up to {must[-1]} were sent more than 1 s before the kill")
    info = bag_info(bag)
    assert not info["closed"] and info["custom_data"]["recorded_by"] == "uav_landing flight_recorder"
    assert info["topics"]["/uav_landing/status"]["count"] == info["message_count"] >= len(got)
    assert reindex_main([str(bag)]) == 0
    assert bag_info(bag)["closed"]
    assert [n for _, m, _, d in read_messages(bag) if (n := int(deserialize(m, d).data))] == got
