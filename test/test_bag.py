"""rosbag2 recording and replay: bytes survive rclpy -> bag -> rclpy, bad bags say why, the nodes record and play."""

import importlib.util
import json
import os
import signal
import sqlite3
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, Imu
from std_msgs.msg import Int32, String

from uav_landing.bag import (GRAPH_TOPICS, BagError, BagReader, BagWriter, bag_info, deserialize, message_class,
                             message_definition, read_messages)
from uav_landing.bag.recorder import subscription_qos
from uav_landing.bag import typehash
from uav_landing.bag.writer import OFFERED_QOS, typestore
from uav_landing.nodes.bag_player import BagPlayer
from uav_landing.nodes.bag_player import main as player_main
from uav_landing.nodes.common import COMMAND_QOS, SENSOR_QOS
from uav_landing.nodes.flight_recorder import FlightRecorder, parse_topics
from uav_landing.nodes.flight_recorder import main as recorder_main

from conftest import REPO, ProbeRig

STORAGES = ("mcap", "sqlite3")
T0 = 1_700_000_000_000_000_000  # a wall-clock-like epoch in ns


def stamp(t_ns):
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def sample_messages(rng):
    """(topic, msgtype, message) for the round trip: the graph's kinds, one big image among them."""
    odom = Odometry()
    odom.header.stamp, odom.header.frame_id, odom.child_frame_id = stamp(T0), "odom", "pioneer/base_link"
    odom.pose.pose.position.x, odom.pose.pose.orientation.w, odom.twist.twist.angular.z = 1.25, 1.0, -0.3
    odom.pose.covariance = [float(v) for v in rng.normal(size=36)]
    image = Image(height=360, width=640, encoding="bgr8", is_bigendian=0, step=640 * 3)
    image.header.frame_id = "ardrone_base_frontcam"
    image.data = rng.integers(0, 256, 640 * 360 * 3, dtype=np.uint8).tobytes()
    twist = TwistStamped()
    twist.header.stamp = stamp(T0 + 5)
    twist.twist.linear.z, twist.twist.angular.y = 0.5, -0.2
    diag = DiagnosticArray(status=[DiagnosticStatus(level=DiagnosticStatus.WARN, name="nmpc", message="slow",
                                                    values=[KeyValue(key="solve_ms", value="17.5")])])
    return [
        ("/pioneer/odom", "nav_msgs/msg/Odometry", odom),
        ("/ardrone/front/image_raw", "sensor_msgs/msg/Image", image),
        ("/uav_landing/command", "geometry_msgs/msg/TwistStamped", twist),
        ("/uav_landing/status", "std_msgs/msg/String", String(data="APPROACH")),
        ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", diag),
        ("/clock", "rosgraph_msgs/msg/Clock", Clock(clock=stamp(T0 + 7))),
    ]


def write_bag(path, storage, entries, custom=None, qos=None):
    """entries: (topic, msgtype, t_ns, bytes); each topic added at its first entry."""
    with BagWriter(path, storage) as w:
        for topic, msgtype, t_ns, data in entries:
            if topic not in w.topics:
                w.add_topic(topic, msgtype, (qos or {}).get(topic, "reliable"))
            w.write(topic, t_ns, data)
        for k, v in (custom or {}).items():
            w.set_custom_data(k, v)
    return path


# -- (a) round trip --------------------------------------------------------------------------
@pytest.mark.parametrize("storage", STORAGES)
def test_round_trip_is_byte_for_byte_and_deserialises_equal(tmp_path, rng, storage):
    samples = sample_messages(rng)
    entries = [(topic, msgtype, T0 + 10_000_000 * i, serialize_message(msg))
               for i, (topic, msgtype, msg) in enumerate(samples)]
    path = write_bag(tmp_path / "bag", storage, entries, custom={"scenario": "paper", "params": "a: 1\nb: [2, 3]\n"},
                     qos={"/pioneer/odom": "sensor", "/ardrone/front/image_raw": "sensor"})

    back = list(read_messages(path))
    assert [(t, m, s) for t, m, s, _ in back] == [(t, m, s) for t, m, s, _ in entries]
    for (_, _, _, data), (_, _, _, original) in zip(back, entries):
        assert type(data) is bytes and data == original
    for (topic, msgtype, _, data), (_, _, msg) in zip(back, samples):
        assert deserialize(msgtype, data) == msg, topic
    assert len(back[1][3]) > 640 * 360 * 3

    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9
    assert meta["storage_identifier"] == storage
    assert meta["custom_data"] == {"scenario": "paper", "params": "a: 1\nb: [2, 3]\n"}
    by_topic = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert set(by_topic) == {t for t, _, _ in samples}
    odom = by_topic["/pioneer/odom"]
    assert odom["message_count"] == 1 and odom["topic_metadata"]["type"] == "nav_msgs/msg/Odometry"
    assert odom["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "best_effort"
    assert by_topic["/uav_landing/status"]["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "reliable"
    assert odom["topic_metadata"]["type_description_hash"].startswith("RIHS01_")

    # the message definitions (ros2msg text) are in the storage file, where ros2 bag reads them
    with BagReader(path) as reader:
        for topic, msgtype, _ in samples:
            text = reader.definition(topic)
            assert text == message_definition(msgtype)[0]
        assert "MSG: std_msgs/Header" in reader.definition("/pioneer/odom")
        assert "MSG: geometry_msgs/PoseWithCovariance" in reader.definition("/pioneer/odom")
        assert "uint8[] data" in reader.definition("/ardrone/front/image_raw")

    info = bag_info(path)
    assert info["storage"] == storage and info["version"] == 9 and info["message_count"] == len(samples)
    assert info["start_ns"] == T0 and info["end_ns"] == T0 + 10_000_000 * (len(samples) - 1)
    assert info["duration_s"] == pytest.approx(0.05)
    assert info["topics"]["/ardrone/front/image_raw"] == {"type": "sensor_msgs/msg/Image", "count": 1,
                                                         "qos": ["best_effort"]}
    assert info["custom_data"]["scenario"] == "paper"


@pytest.mark.parametrize("storage", STORAGES)
def test_messages_come_back_in_time_order_and_by_topic(tmp_path, storage):
    data = [serialize_message(Int32(data=i)) for i in range(6)]
    times = [30, 10, 50, 20, 60, 40]  # arrival order is not time order (a clock jump, two threads)
    entries = [("/a" if i % 2 else "/b", "std_msgs/msg/Int32", T0 + t, d) for i, (t, d) in enumerate(zip(times, data))]
    path = write_bag(tmp_path / "bag", storage, entries)
    assert [t - T0 for _, _, t, _ in read_messages(path)] == sorted(times)
    only_a = list(read_messages(path, ["/a"]))
    assert [deserialize(m, d).data for _, m, _, d in only_a] == [1, 3, 5]  # at 10, 20, 40


def test_type_hashes_and_qos_profiles_match_rclpy(context):
    node = Node("hash_probe", context=context)
    try:
        for i, (msgtype, cls) in enumerate([("nav_msgs/msg/Odometry", Odometry), ("sensor_msgs/msg/Image", Image),
                                            ("rosgraph_msgs/msg/Clock", Clock),
                                            ("diagnostic_msgs/msg/DiagnosticArray", DiagnosticArray)]):
            node.create_publisher(cls, f"/hash_probe_{i}", 1)
            (pub,) = node.get_publishers_info_by_topic(f"/hash_probe_{i}")
            assert str(pub.topic_type_hash) == message_definition(msgtype)[1]
    finally:
        node.destroy_node()
    for kind, profile in (("sensor", SENSOR_QOS), ("reliable", COMMAND_QOS)):
        q = OFFERED_QOS[kind]
        assert q.reliability.value == profile.reliability.value and q.depth == profile.depth
        assert q.durability.value == profile.durability.value


def test_every_graph_topic_has_a_usable_type():
    assert parse_topics(None) == GRAPH_TOPICS
    for topic in ("/clock", "/ardrone/front/image_raw", "/ardrone/front/camera_info", "/ardrone/cmd_vel",
                  "/uav_landing/marker_pose_cov", "/uav_landing/markers", "/sim/outcome", "/diagnostics"):
        assert topic in GRAPH_TOPICS
    for msgtype in set(GRAPH_TOPICS.values()):
        message_class(msgtype)
        assert message_definition(msgtype)[1].startswith("RIHS01_")
    assert parse_topics(["/x:std_msgs/msg/Int32", "/clock"]) == {"/x": "std_msgs/msg/Int32",
                                                                 "/clock": "rosgraph_msgs/msg/Clock"}
    with pytest.raises(BagError, match="no known type for /unknown: give it as 'name:pkg/msg/Type'"):
        parse_topics(["/unknown"])


# -- (e) the bag is the one Jazzy's rosbag2 writes ----------------------------------------------
JAZZY_KEYS = ["version", "storage_identifier", "duration", "starting_time", "message_count",
              "topics_with_message_count", "compression_format", "compression_mode", "relative_file_paths",
              "files", "custom_data", "ros_distro"]  # rosbag2_storage's yaml.hpp, in its order
TOPIC_KEYS = ["name", "type", "serialization_format", "offered_qos_profiles", "type_description_hash"]
INFINITE = {"sec": 9223372036, "nsec": 854775807}
SEPARATOR = "=" * 80 + "\n"


def installed_share(package):
    """share/<package> found from the package's Python module (where the ROS wheels put it), not via our code."""
    spec = importlib.util.find_spec(package)
    for parent in Path(spec.origin).resolve().parents:
        if (parent / "share" / package / "msg").is_dir():
            return parent / "share" / package
    raise AssertionError(f"no share/{package} above {spec.origin}")


def installed_hash(msgtype):
    """The RIHS01 hash in the message package's own type description (share/<pkg>/msg/<Type>.json)."""
    pkg, _, name = msgtype.split("/")
    doc = json.loads((installed_share(pkg) / "msg" / f"{name}.json").read_text())
    (value,) = [h["hash_string"] for h in doc["type_hashes"] if h["type_name"] == msgtype]
    assert value.startswith("RIHS01_") and len(value) == 7 + 64
    return value


def installed_msg(msgtype):
    pkg, _, name = msgtype.split("/")
    return (installed_share(pkg) / "msg" / f"{name}.msg").read_bytes().decode()


def expected_qos(reliability, depth):
    return [{"history": "keep_last", "depth": depth, "reliability": reliability, "durability": "volatile",
             "deadline": INFINITE, "lifespan": INFINITE, "liveliness": "automatic",
             "liveliness_lease_duration": INFINITE, "avoid_ros_namespace_conventions": False}]


# topic -> (type, qos kind, messages); /stamp's type has exactly one dependency, /idle gets no message
JAZZY_TOPICS = {"/pioneer/odom": ("nav_msgs/msg/Odometry", "sensor", 2),
                "/uav_landing/status": ("std_msgs/msg/String", "reliable", 1),
                "/stamp": ("std_msgs/msg/Header", "reliable", 1),
                "/idle": ("sensor_msgs/msg/Image", "sensor", 0)}


def jazzy_bag(path, storage, custom=None):
    samples = {"nav_msgs/msg/Odometry": Odometry(), "std_msgs/msg/String": String(data="HOVER"),
               "std_msgs/msg/Header": stamp_header()}
    with BagWriter(path, storage) as w:
        for topic, (msgtype, kind, _) in JAZZY_TOPICS.items():
            w.add_topic(topic, msgtype, kind)
        t = T0
        for topic, (msgtype, _, n) in JAZZY_TOPICS.items():
            for _ in range(n):
                w.write(topic, t, serialize_message(samples[msgtype]))
                t += 1_000_000
        for k, v in (custom or {}).items():
            w.set_custom_data(k, v)
    return path


def stamp_header():
    from std_msgs.msg import Header

    return Header(stamp=stamp(T0), frame_id="map")


def bag_metadata(path):
    text = (path / "metadata.yaml").read_text()
    return text, yaml.safe_load(text)["rosbag2_bagfile_information"]


def mcap_string(b, o):
    (n,) = struct.unpack_from("<I", b, o)
    return b[o + 4:o + 4 + n].decode(), o + 4 + n


def mcap_map(b, o):
    (n,) = struct.unpack_from("<I", b, o)
    end, o, out = o + 4 + n, o + 4, {}
    while o < end:
        k, o = mcap_string(b, o)
        out[k], o = mcap_string(b, o)
    return out


def mcap_records(data, start, end):
    o = start
    while o < end:
        op, n = struct.unpack_from("<BQ", data, o)
        yield op, data[o + 9:o + 9 + n]
        o += 9 + n


def parse_mcap(path):
    """The records of an mcap file, read with the spec (mcap.dev/spec) in hand, no mcap library."""
    data = path.read_bytes()
    assert data[:8] == data[-8:] == b"\x89MCAP0\r\n"
    out = {"schemas": {}, "channels": {}, "chunk_channels": [], "metadata": [], "messages": 0}
    footer = len(data) - 8 - 29
    summary_start, summary_offset_start, summary_crc = struct.unpack_from("<QQI", data, footer + 9)
    out["summary_crc_ok"] = summary_crc == zlib.crc32(data[summary_start:footer + 9 + 16])
    for op, rec in mcap_records(data, 8, footer):
        if op == 0x01:
            profile, o = mcap_string(rec, 0)
            out["header"] = (profile, mcap_string(rec, o)[0])
        elif op == 0x03:
            name, o = mcap_string(rec, 2)
            encoding, o = mcap_string(rec, o)
            out["schemas"][struct.unpack_from("<H", rec)[0]] = (name, encoding, mcap_string(rec, o)[0])
        elif op == 0x04:
            cid, sid = struct.unpack_from("<HH", rec)
            topic, o = mcap_string(rec, 4)
            encoding, o = mcap_string(rec, o)
            out["channels"][cid] = (sid, topic, encoding, mcap_map(rec, o))
        elif op == 0x06:
            _, _, size, _ = struct.unpack_from("<QQQI", rec)
            compression, o = mcap_string(rec, 28)
            assert compression == ""
            for op2, rec2 in mcap_records(rec, o + 8, o + 8 + size):
                if op2 == 0x04:
                    out["chunk_channels"].append(struct.unpack_from("<H", rec2)[0])
                elif op2 == 0x05:
                    out["messages"] += 1
        elif op == 0x0C:
            name, o = mcap_string(rec, 0)
            out["metadata"].append((name, mcap_map(rec, o)))
    return out


@pytest.mark.parametrize("storage", STORAGES)
def test_metadata_yaml_is_jazzy_rosbag2s_with_the_installed_type_hashes(tmp_path, storage):
    path = jazzy_bag(tmp_path / "flight", storage)
    _, meta = bag_metadata(path)
    assert list(meta) == JAZZY_KEYS
    assert meta["version"] == 9 and meta["ros_distro"] == "jazzy" and meta["storage_identifier"] == storage
    name = f"flight_0.{'mcap' if storage == 'mcap' else 'db3'}"  # rosbag2's <bag>_<index> file naming
    assert meta["relative_file_paths"] == [name] and (path / name).is_file()
    assert meta["files"] == [{"path": name, "starting_time": {"nanoseconds_since_epoch": T0},
                              "duration": {"nanoseconds": 3_000_000}, "message_count": 4}]
    assert meta["starting_time"] == {"nanoseconds_since_epoch": T0} and meta["duration"] == {"nanoseconds": 3_000_000}
    assert meta["message_count"] == 4 and meta["compression_format"] == meta["compression_mode"] == ""
    assert meta["custom_data"] is None  # rosbag2's empty custom_data: a null node
    assert [t["topic_metadata"]["name"] for t in meta["topics_with_message_count"]] == list(JAZZY_TOPICS)
    for entry in meta["topics_with_message_count"]:
        topic = entry["topic_metadata"]
        msgtype, kind, count = JAZZY_TOPICS[topic["name"]]
        assert list(topic) == TOPIC_KEYS and entry["message_count"] == count
        assert topic["type"] == msgtype and topic["serialization_format"] == "cdr"
        assert topic["type_description_hash"] == installed_hash(msgtype)
        assert topic["offered_qos_profiles"] == expected_qos("best_effort" if kind == "sensor" else "reliable",
                                                             5 if kind == "sensor" else 10)

    empty = BagWriter(tmp_path / "empty", storage)
    empty.close()
    _, meta = bag_metadata(tmp_path / "empty")
    # before a first message rosbag2's starting time is nanoseconds::max()
    assert meta["starting_time"] == {"nanoseconds_since_epoch": 2**63 - 1} and meta["message_count"] == 0
    assert meta["topics_with_message_count"] == [] and meta["ros_distro"] == "jazzy"


def test_mcap_channels_schemas_and_header_are_rosbag2s(tmp_path):
    path = jazzy_bag(tmp_path / "flight", "mcap")
    _, meta = bag_metadata(path)
    qos_by_topic = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
                    for t in meta["topics_with_message_count"]}
    rec = parse_mcap(path / "flight_0.mcap")
    profile, library = rec["header"]
    assert profile == "ros2" and library.strip()  # rosbag2 reads neither the library nor checks it
    assert rec["summary_crc_ok"] and rec["messages"] == 4
    channels = {topic: (sid, enc, md) for sid, topic, enc, md in rec["channels"].values()}
    assert set(channels) == set(JAZZY_TOPICS)
    for topic, (msgtype, kind, _) in JAZZY_TOPICS.items():
        sid, encoding, md = channels[topic]
        assert encoding == "cdr" and set(md) == {"offered_qos_profiles", "topic_type_hash"}
        assert md["topic_type_hash"] == installed_hash(msgtype)
        # a YAML string of the profile list, equal to metadata.yaml's
        qos = yaml.safe_load(md["offered_qos_profiles"])
        assert qos == qos_by_topic[topic] == expected_qos("best_effort" if kind == "sensor" else "reliable",
                                                          5 if kind == "sensor" else 10)
        name, schema_encoding, text = rec["schemas"][sid]
        assert name == msgtype and schema_encoding == "ros2msg"
        assert text.startswith(installed_msg(msgtype))  # the installed .msg itself, comments and all
    # the definition is the .msg with each used type appended after a separator, as rosbag2_cpp builds it
    assert rec["schemas"][channels["/stamp"][0]][2] == (installed_msg("std_msgs/msg/Header") + "\n" + SEPARATOR
                                                         + "MSG: builtin_interfaces/Time\n"
                                                         + installed_msg("builtin_interfaces/msg/Time"))
    odom = rec["schemas"][channels["/pioneer/odom"][0]][2]
    for dep in ("std_msgs/Header", "geometry_msgs/PoseWithCovariance", "geometry_msgs/Point",
                "builtin_interfaces/Time"):
        assert f"\n{SEPARATOR}MSG: {dep}\n" in odom
    assert odom.count(SEPARATOR) == 9
    # every channel with messages is in the data section too (the summary repeats them all)
    assert set(rec["chunk_channels"]) >= {cid for cid, c in rec["channels"].items() if c[1] != "/idle"}
    # rosbag2's metadata record, written at open and again at close: the last one is the bag's
    assert [name for name, _ in rec["metadata"]] == ["rosbag2", "rosbag2"]
    assert yaml.safe_load(rec["metadata"][-1][1]["serialized_metadata"]) == meta
    assert yaml.safe_load(rec["metadata"][0][1]["serialized_metadata"])["topics_with_message_count"] == []


def test_mcap_passes_the_official_readers_crc_checks(tmp_path, rng):
    from mcap.reader import make_reader
    from mcap.records import Chunk
    from mcap.stream_reader import CRCValidationError, StreamReader

    # ~4 MB of random payloads on two topics: several chunks
    written = [("/a" if i % 3 else "/b", T0 + i * 1000, rng.bytes(int(n)))
               for i, n in enumerate(rng.integers(1, 200_000, 40))]
    path = tmp_path / "crc"
    with BagWriter(path, "mcap") as w:
        w.add_topic("/a", "std_msgs/msg/String")
        w.add_topic("/b", "sensor_msgs/msg/Image", "sensor")
        for topic, t, data in written:
            w.write(topic, t, data)
    _, meta = bag_metadata(path)
    f = path / "crc_0.mcap"
    with f.open("rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        assert reader.get_header().profile == "ros2"
        back = [(channel.topic, m.log_time, m.data) for _, channel, m in reader.iter_messages()]
        summary = reader.get_summary()
        records = [(m.name, m.metadata) for m in reader.iter_metadata()]
    assert back == written
    assert summary.statistics.message_count == 40 and summary.statistics.channel_message_counts == {1: 26, 2: 14}
    assert {s.name: s.encoding for s in summary.schemas.values()} == {"std_msgs/msg/String": "ros2msg",
                                                                     "sensor_msgs/msg/Image": "ros2msg"}
    # uncompressed chunks, as rosbag2 writes them by default
    assert len(summary.chunk_indexes) >= 3 and {c.compression for c in summary.chunk_indexes} == {""}
    assert [name for name, _ in records] == ["rosbag2", "rosbag2"]
    assert yaml.safe_load(records[-1][1]["serialized_metadata"]) == meta
    # the chunks carry real CRCs, so the check above checked something
    with f.open("rb") as stream:
        chunks = [r for r in StreamReader(stream, emit_chunks=True, validate_crcs=True).records
                  if isinstance(r, Chunk)]
    assert len(chunks) == len(summary.chunk_indexes)
    assert all(c.uncompressed_crc == zlib.crc32(c.data) != 0 for c in chunks)
    # and one flipped bit in a message is caught
    data = bytearray(f.read_bytes())
    data[data.index(written[5][2]) + len(written[5][2]) // 2] ^= 1
    f.write_bytes(bytes(data))
    with f.open("rb") as stream, pytest.raises(CRCValidationError):
        list(make_reader(stream, validate_crcs=True).iter_messages())


def test_mcap_goes_to_disk_while_recording(tmp_path):
    from uav_landing.bag.writer import MCAP_CHUNK_SIZE

    path = tmp_path / "live"
    w = BagWriter(path, "mcap")
    w.add_topic("/a", "std_msgs/msg/String")
    payload = bytes(100_000)
    for i in range(30):
        w.write("/a", T0 + i, payload)
    # all but the chunk being filled is in the file already
    assert (path / "live_0.mcap").stat().st_size > 30 * len(payload) - MCAP_CHUNK_SIZE - len(payload)
    w.close()
    assert [d for _, _, _, d in read_messages(path)] == [payload] * 30


def test_sqlite3_tables_are_rosbag2s(tmp_path):
    path = jazzy_bag(tmp_path / "flight", "sqlite3")
    _, meta = bag_metadata(path)
    db = sqlite3.connect(path / "flight_0.db3")
    try:
        assert db.execute("SELECT schema_version, ros_distro FROM schema").fetchall() == [(4, "jazzy")]
        columns = [r[1] for r in db.execute("PRAGMA table_info(topics)")]
        assert columns == ["id", "name", "type", "serialization_format", "offered_qos_profiles",
                           "type_description_hash"]
        topics = db.execute("SELECT id, name, type, serialization_format, offered_qos_profiles, "
                            "type_description_hash FROM topics ORDER BY id").fetchall()
        definitions = {r[0]: r[1:] for r in db.execute(
            "SELECT topic_type, encoding, encoded_message_definition, type_description_hash FROM message_definitions")}
        metadata = db.execute("SELECT metadata_version, metadata FROM metadata ORDER BY id").fetchall()
        counts = dict(db.execute("SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id").fetchall())
    finally:
        db.close()
    qos_by_topic = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
                    for t in meta["topics_with_message_count"]}
    assert [t[1] for t in topics] == list(JAZZY_TOPICS)
    for topic_id, topic, msgtype, fmt, qos, digest in topics:
        assert (msgtype, fmt) == (JAZZY_TOPICS[topic][0], "cdr")
        assert digest == installed_hash(msgtype) and yaml.safe_load(qos) == qos_by_topic[topic]
        assert counts.get(topic_id, 0) == JAZZY_TOPICS[topic][2]
        encoding, text, definition_hash = definitions[msgtype]
        assert encoding == "ros2msg" and text.startswith(installed_msg(msgtype)) and definition_hash == digest
    assert [v for v, _ in metadata] == [9, 9] and yaml.safe_load(metadata[-1][1]) == meta


@pytest.fixture
def fresh_type_lookups():
    typehash.clear_caches()
    yield
    typehash.clear_caches()


@pytest.mark.parametrize("storage", STORAGES)
def test_a_type_without_installed_description_gets_an_empty_hash(tmp_path, monkeypatch, fresh_type_lookups,
                                                                  storage):
    # std_msgs as if installed without its type descriptions (.msg files only); geometry_msgs not at all
    fake = tmp_path / "share" / "std_msgs"
    (fake / "msg").mkdir(parents=True)
    for f in (installed_share("std_msgs") / "msg").glob("*.msg"):
        (fake / "msg" / f.name).write_bytes(f.read_bytes())
    real = typehash.share_directory
    monkeypatch.setattr(typehash, "share_directory",
                        lambda pkg: fake if pkg == "std_msgs" else None if pkg == "geometry_msgs" else real(pkg))
    path = tmp_path / "bag"
    with BagWriter(path, storage) as w:
        w.add_topic("/s", "std_msgs/msg/String")
        w.add_topic("/t", "geometry_msgs/msg/Twist")
        w.add_topic("/c", "rosgraph_msgs/msg/Clock")
        w.write("/s", T0, serialize_message(String(data="x")))
    _, meta = bag_metadata(path)
    hashes = {t["topic_metadata"]["name"]: t["topic_metadata"]["type_description_hash"]
              for t in meta["topics_with_message_count"]}
    # '' where nothing tells the hash, as rosbag2 records a topic whose publishers announce none
    assert hashes == {"/s": "", "/t": "", "/c": installed_hash("rosgraph_msgs/msg/Clock")}
    with BagReader(path) as reader:
        assert reader.definition("/s") == installed_msg("std_msgs/msg/String")  # still from the .msg
        # no files at all: rosbags' typestore knows the standard types
        assert reader.definition("/t") == typestore().generate_msgdef("geometry_msgs/msg/Twist", ros_version=2)[0]
    if storage == "mcap":
        channels = {c[1]: c[3] for c in parse_mcap(path / "bag_0.mcap")["channels"].values()}
        assert {t: md["topic_type_hash"] for t, md in channels.items()} == hashes
    else:
        db = sqlite3.connect(path / "bag_0.db3")
        try:
            assert dict(db.execute("SELECT name, type_description_hash FROM topics")) == hashes
        finally:
            db.close()
    assert list(read_messages(path, ["/s"]))[0][3] == serialize_message(String(data="x"))


def test_message_definition_is_the_installed_msg_files():
    text, digest, encoding = message_definition("std_msgs/msg/Header")
    assert encoding == "ros2msg" and digest == installed_hash("std_msgs/msg/Header")
    assert text == (installed_msg("std_msgs/msg/Header") + "\n" + SEPARATOR + "MSG: builtin_interfaces/Time\n"
                    + installed_msg("builtin_interfaces/msg/Time"))
    assert message_definition("std_msgs/msg/Empty").text == installed_msg("std_msgs/msg/Empty")


@pytest.mark.parametrize("storage", STORAGES)
def test_custom_data_strings_come_back_as_strings(tmp_path, storage):
    from ruamel.yaml import YAML

    custom = {"seed": "42", "flag": "true", "none": "~", "empty": "", "octal": "0o17", "float": "1e3",
              "exp": "1.0e3", "cr": "a\rb", "sep": "a\u2028b", "yes": "yes", "hex": "0x1F", "long": "ab " * 60,
              "when": "2026-01-01T10:00:00+01:00", "params": "a: 1\nb: [2, 3]\n", "unit": "°C, ünïcode",
              "quotes": "'single' \"double\" \\back", "hash": "# not a comment", "tab": "a\tb",
              "bell": "\x07", "trailing": "x ", "list": "- a", "recorded_by": "uav_landing flight_recorder"}
    path = jazzy_bag(tmp_path / "bag", storage, custom)
    text, meta = bag_metadata(path)
    assert meta["custom_data"] == custom
    # rosbags reads metadata.yaml as YAML 1.2 (ruamel): the same strings
    assert YAML(typ="safe").load(text)["rosbag2_bagfile_information"]["custom_data"] == custom
    assert bag_info(path)["custom_data"] == custom


def old_writer_bag(path, storage):
    """A bag as this package wrote them before it wrote Jazzy's: rosbags' own Writer, ros_distro 'rosbags'."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    entries = [("/pioneer/odom", "nav_msgs/msg/Odometry", "sensor", T0, serialize_message(Odometry())),
               ("/uav_landing/status", "std_msgs/msg/String", "reliable", T0 + 5, serialize_message(String(data="A")))]
    ts = typestore()
    with Writer(path, version=9, storage_plugin=plugin) as w:
        for topic, msgtype, kind, t, data in entries:
            text, _ = ts.generate_msgdef(msgtype, ros_version=2)
            conn = w.add_connection(topic, msgtype, msgdef=text, rihs01=ts.hash_rihs01(msgtype),
                                    offered_qos_profiles=[OFFERED_QOS[kind]])
            w.write(conn, t, data)
        w.set_custom_data("scenario", "paper")
    return entries


@pytest.mark.parametrize("storage", STORAGES)
def test_bags_written_before_jazzys_format_are_still_read(tmp_path, storage):
    path = tmp_path / "old"
    entries = old_writer_bag(path, storage)
    _, meta = bag_metadata(path)
    assert meta["ros_distro"] == "rosbags"
    assert meta["relative_file_paths"] == [f"old.{'mcap' if storage == 'mcap' else 'db3'}"]
    back = list(read_messages(path))
    assert [(t, m, s, d) for t, m, s, d in back] == [(t, m, s, d) for t, m, _, s, d in entries]
    info = bag_info(path)
    assert info["ros_distro"] == "rosbags" and info["custom_data"] == {"scenario": "paper"}
    assert info["topics"]["/pioneer/odom"] == {"type": "nav_msgs/msg/Odometry", "count": 1, "qos": ["best_effort"]}
    with BagReader(path) as reader:
        assert "MSG: std_msgs/Header" in reader.definition("/pioneer/odom")
    assert deserialize("std_msgs/msg/String", back[1][3]) == String(data="A")



# -- (c) bad bags ----------------------------------------------------------------------------
def assert_one_line(exc_info, *words):
    text = str(exc_info.value)
    assert "\n" not in text and "Traceback" not in text
    for w in words:
        assert w in text, text


def big_bag(tmp_path, storage):
    """A bag of a few MB (several mcap chunks, many sqlite pages)."""
    img = Image(height=360, width=640, encoding="bgr8", step=1920, data=bytes(640 * 360 * 3))
    data = serialize_message(img)
    entries = [("/ardrone/front/image_raw", "sensor_msgs/msg/Image", T0 + i * 33_000_000, data) for i in range(8)]
    entries += [("/uav_landing/status", "std_msgs/msg/String", T0 + i * 10_000_000, serialize_message(String(data="x")))
                for i in range(20)]
    return write_bag(tmp_path / f"big_{storage}", storage, entries)


def storage_file(path):
    (f,) = [p for p in path.iterdir() if p.suffix in (".mcap", ".db3")]
    return f


@pytest.mark.parametrize("storage", STORAGES)
def test_truncated_storage_file_is_a_bag_error(tmp_path, storage):
    path = big_bag(tmp_path, storage)
    f = storage_file(path)
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    with pytest.raises(BagError) as exc:
        list(read_messages(path))
    assert_one_line(exc, str(path), f"storage file {f.name} is truncated or corrupt")
    with pytest.raises(BagError):
        bag_info(path)


def test_corrupt_sqlite_pages_found_while_reading_are_a_bag_error(tmp_path):
    path = big_bag(tmp_path, "sqlite3")
    f = storage_file(path)
    b = bytearray(f.read_bytes())
    # Damaged pages among the messages (their headers: a page is 4096 bytes): the bag opens, reading fails.
    for page in range(len(b) // 4096 // 4, len(b) // 4096 * 3 // 4, 16):
        b[page * 4096:page * 4096 + 64] = b"\xff" * 64
    f.write_bytes(bytes(b))
    with pytest.raises(BagError) as exc:
        list(read_messages(path))
    assert_one_line(exc, str(path), "corrupt")


def test_missing_storage_file_is_a_bag_error(tmp_path):
    path = big_bag(tmp_path, "mcap")
    storage_file(path).unlink()
    with pytest.raises(BagError) as exc:
        bag_info(path)
    assert_one_line(exc, "lacks its storage file big_mcap_0.mcap")


META = ("rosbag2_bagfile_information:\n  version: {version}\n  storage_identifier: {storage}\n"
        "  relative_file_paths: [{file}]\n  topics_with_message_count: {topics}\n")


@pytest.mark.parametrize("text, words", [
    ("rosbag2_bagfile_information: {version: [9\n  :: garbage", ("metadata.yaml is not valid YAML (line 2",)),
    ("just a string\n", ("metadata.yaml has no 'rosbag2_bagfile_information'",)),
    ("", ("metadata.yaml has no 'rosbag2_bagfile_information'",)),
    ("rosbag2_bagfile_information: {version: 9}\n", ("metadata.yaml lacks 'storage_identifier'",)),
    (META.format(version=9, storage="mcap", file="x.mcap", topics="[]"), ("lacks its storage file x.mcap",)),
    (META.format(version=9, storage="zip", file="big_mcap_0.mcap", topics="[]"), ("uses storage 'zip'",)),
    (META.format(version=12, storage="mcap", file="big_mcap_0.mcap", topics="[]"), ("metadata version 12",)),
    (META.format(version=9, storage="mcap", file="big_mcap_0.mcap", topics="[{a: 1}]"),
     ("garbled metadata.yaml", "topic_metadata")),
])
def test_garbled_metadata_is_a_bag_error(tmp_path, text, words):
    path = big_bag(tmp_path, "mcap")
    (path / "metadata.yaml").write_text(text)
    with pytest.raises(BagError) as exc:
        read_messages(path)
    assert_one_line(exc, *words)


def test_missing_directory_and_missing_metadata_are_bag_errors(tmp_path):
    with pytest.raises(BagError) as exc:
        read_messages(tmp_path / "nowhere")
    assert_one_line(exc, "nowhere", "does not exist")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError) as exc:
        bag_info(tmp_path / "empty")
    assert_one_line(exc, "has no metadata.yaml")
    (tmp_path / "file").write_text("x")
    with pytest.raises(BagError, match="is not a directory"):
        bag_info(tmp_path / "file")


def test_absent_topic_is_a_bag_error_at_once(tmp_path):
    path = write_bag(tmp_path / "bag", "mcap", [("/a", "std_msgs/msg/Int32", T0, serialize_message(Int32()))])
    with pytest.raises(BagError) as exc:
        read_messages(path, ["/a", "/nope"])  # no iteration needed
    assert_one_line(exc, "no topic /nope", "it has /a")


def test_unknown_types_and_misuse_are_bag_errors(tmp_path):
    with BagWriter(tmp_path / "bag") as w:
        with pytest.raises(BagError, match="unknown message type 'foo_msgs/msg/Bar'"):
            w.add_topic("/x", "foo_msgs/msg/Bar")
        with pytest.raises(BagError, match="not of the form 'pkg/msg/Name'"):
            w.add_topic("/x", "nav_msgs/Odometry")
        with pytest.raises(BagError, match="qos 'fast'"):
            w.add_topic("/x", "std_msgs/msg/Int32", qos="fast")
        with pytest.raises(BagError, match="was not added"):
            w.write("/y", 0, b"")
        with pytest.raises(BagError, match="strings"):
            w.set_custom_data("k", 3)
    with pytest.raises(BagError, match="closed"):
        w.write("/y", 0, b"")
    with pytest.raises(BagError, match="exists already"):
        BagWriter(tmp_path / "bag")
    with pytest.raises(BagError, match="storage 'rosbag'"):
        BagWriter(tmp_path / "other", storage="rosbag")
    with pytest.raises(BagError, match="no Python module foo_msgs.msg"):
        deserialize("foo_msgs/msg/Bar", b"")
    with pytest.raises(BagError, match="cannot deserialize a nav_msgs/msg/Odometry from 3 bytes"):
        deserialize("nav_msgs/msg/Odometry", b"\x00\x01\x00")


# -- (b) the recorder node -------------------------------------------------------------------
class RecorderRig(ProbeRig):
    def __init__(self, context, overrides):
        self.node = FlightRecorder(context=context, parameter_overrides=overrides)
        self.probe = Node("recorder_probe", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.probe)

    def publisher(self, cls, topic, qos):
        pub = self.probe.create_publisher(cls, topic, qos)
        assert self.spin_until(lambda: pub.get_subscription_count() > 0), topic
        return pub


def test_recorder_writes_the_bytes_it_received(context, tmp_path, rng):
    out = tmp_path / "flight"
    rig = RecorderRig(context, [Parameter("output_dir", value=str(out)), Parameter("storage", value="sqlite3"),
                                Parameter("topics", value=["/ardrone/imu", "/uav_landing/status", "/pioneer/odom",
                                                           "/extra:std_msgs/msg/Int32"])])
    try:
        streams = {"/ardrone/imu": (Imu, SENSOR_QOS), "/uav_landing/status": (String, COMMAND_QOS),
                   "/extra": (Int32, SENSOR_QOS)}
        pubs = {t: rig.publisher(cls, t, qos) for t, (cls, qos) in streams.items()}
        sent = {t: [] for t in streams}
        before = rig.node.get_clock().now().nanoseconds
        for i in range(5):
            imu = Imu()
            imu.header.stamp, imu.angular_velocity.x = stamp(T0 + i), float(rng.normal())
            for topic, msg in (("/ardrone/imu", imu), ("/uav_landing/status", String(data=f"S{i}")),
                               ("/extra", Int32(data=i))):
                data = serialize_message(msg)
                pubs[topic].publish(data)  # raw: these exact bytes go over the wire
                sent[topic].append(data)
            rig.spin_until(lambda: False, 0.01)
        assert rig.spin_until(lambda: all(rig.node.writer.counts[t] == 5 for t in streams))
        after = rig.node.get_clock().now().nanoseconds
    finally:
        rig.close()  # destroy_node closes the bag
    assert rig.node.writer.closed
    back = list(read_messages(out))
    for topic in streams:
        assert [d for t, _, _, d in back if t == topic] == sent[topic], topic
    stamps = [s for _, _, s, _ in back]
    assert stamps == sorted(stamps) and before <= stamps[0] and stamps[-1] <= after
    info = bag_info(out)
    assert info["storage"] == "sqlite3"
    assert info["topics"]["/pioneer/odom"]["count"] == 0  # listened to, nothing came
    assert info["topics"]["/ardrone/imu"]["qos"] == ["best_effort"]
    assert info["topics"]["/uav_landing/status"]["qos"] == ["reliable"]
    assert info["custom_data"]["recorded_by"] == "uav_landing flight_recorder"


def test_recorder_stamps_with_sim_time(context, tmp_path):
    out = tmp_path / "sim"
    rig = RecorderRig(context, [Parameter("output_dir", value=str(out)), Parameter("use_sim_time", value=True),
                                Parameter("topics", value=["/clock", "/uav_landing/status"])])
    try:
        clock = rig.publisher(Clock, "/clock", COMMAND_QOS)  # sim_plant's /clock is reliable
        status = rig.publisher(String, "/uav_landing/status", COMMAND_QOS)
        clock.publish(Clock(clock=stamp(42_000_000_000)))
        assert rig.spin_until(lambda: rig.node.get_clock().now().nanoseconds == 42_000_000_000)
        status.publish(String(data="LANDING"))
        assert rig.spin_until(lambda: rig.node.writer.counts["/uav_landing/status"] == 1)
    finally:
        rig.close()
    msgs = list(read_messages(out, ["/uav_landing/status"]))
    # the sim time, 1 ns later: /clock itself was recorded at 42 s, and ties are nudged to keep the order
    assert [(t, s) for t, _, s, _ in msgs] == [("/uav_landing/status", 42_000_000_001)]
    assert bag_info(out)["custom_data"]["use_sim_time"] == "true"


def test_recorder_refuses_an_existing_directory_and_unknown_topics(context, tmp_path):
    (tmp_path / "taken").mkdir()
    with pytest.raises(BagError, match="exists already"):
        FlightRecorder(context=context, parameter_overrides=[Parameter("output_dir", value=str(tmp_path / "taken"))])
    with pytest.raises(BagError, match="unknown message type 'foo_msgs/msg/Bar'"):
        FlightRecorder(context=context, parameter_overrides=[Parameter("output_dir", value=str(tmp_path / "new")),
                                                             Parameter("topics", value=["/x:foo_msgs/msg/Bar"])])
    assert not (tmp_path / "new").exists()  # no half-made bag left behind


def test_recorder_main_refuses_a_bad_setup_with_exit_code_1(tmp_path, capfd):
    (tmp_path / "taken").mkdir()
    assert recorder_main(["--ros-args", "-p", f"output_dir:={tmp_path / 'taken'}"]) == 1
    err = capfd.readouterr().err
    assert "exists already" in err and "Traceback" not in err


def test_recorder_process_closes_the_bag_on_sigint(tmp_path):
    out = tmp_path / "sigint"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", "import sys; from uav_landing.nodes.flight_recorder import main; "
                             "sys.exit(main())", "--ros-args", "-p", f"output_dir:={out}"],
                            env=env, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()  # the first log line: recording has started
        assert f"recording {len(GRAPH_TOPICS)} topics" in line, line
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    rest = proc.stderr.read()
    assert "Traceback" not in rest, rest
    assert (out / "metadata.yaml").is_file(), line + rest
    info = bag_info(out)  # metadata.yaml written: the bag opens
    assert info["message_count"] == 0 and set(info["topics"]) == set(GRAPH_TOPICS)


# -- (d) the player --------------------------------------------------------------------------
PLAY_TIMES_MS = [0, 100, 200, 400, 800]


def play_bag(tmp_path, with_clock=False):
    entries = []
    for i, ms in enumerate(PLAY_TIMES_MS):
        topic, cls, msgtype = ("/a", String, "std_msgs/msg/String") if i % 2 == 0 else ("/b", Int32, "std_msgs/msg/Int32")
        msg = cls(data=f"m{i}") if cls is String else cls(data=i)
        entries.append((topic, msgtype, T0 + ms * 1_000_000, serialize_message(msg)))
    if with_clock:
        entries += [("/clock", "rosgraph_msgs/msg/Clock", T0 + ms * 1_000_000,
                     serialize_message(Clock(clock=stamp(5_000_000_000 + ms * 1_000_000)))) for ms in range(0, 801, 200)]
        entries.sort(key=lambda e: e[2])
    return write_bag(tmp_path / ("clocked" if with_clock else "plain"), "mcap", entries,
                     qos={"/b": "sensor", "/clock": "sensor"}), [e for e in entries if e[0] != "/clock"]


class PlayerRig(ProbeRig):
    def __init__(self, context, overrides):
        self.player = BagPlayer(context=context, parameter_overrides=[Parameter("delay_s", value=0.0), *overrides])
        self.probe = Node("player_probe", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.player)
        self.executor.add_node(self.probe)
        self.received = []  # (wall time, topic, bytes)
        # Deep queues: a loaded machine makes the player catch up in bursts, which depth 5 would drop.
        for topic, qos in (("/a", subscription_qos("reliable")), ("/b", subscription_qos("sensor")),
                           ("/clock", subscription_qos("sensor"))):
            cls = {"/a": String, "/b": Int32, "/clock": Clock}[topic]
            self.probe.create_subscription(
                cls, topic, lambda d, t=topic: self.received.append((time.monotonic(), t, d)), qos, raw=True)

    def play(self):
        assert self.spin_until(lambda: all(p.get_subscription_count() > 0 for p in self.player.publishers_.values())
                               and (self.player.clock_pub is None or self.player.clock_pub.get_subscription_count() > 0))
        while (wait := self.player.poll()) is not None:
            self.executor.spin_once(timeout_sec=min(wait, 0.005))
        self.spin_until(lambda: False, 0.2)  # the last messages in flight

    def topic(self, name):
        return [(w, d) for w, t, d in self.received if t == name]


def test_player_republishes_in_order_with_a_synthesised_clock_at_rate(context, tmp_path):
    path, entries = play_bag(tmp_path)
    rig = PlayerRig(context, [Parameter("bag", value=str(path)), Parameter("rate", value=4.0),
                              Parameter("clock_rate_hz", value=50.0)])
    try:
        assert rig.player.synthesise_clock
        rig.play()
    finally:
        rig.close()
    data = [(t, d) for _, t, d in rig.received if t != "/clock"]
    assert data == [(t, d) for t, _, _, d in entries]  # the same bytes, in the bag's order
    ticks = [deserialize("rosgraph_msgs/msg/Clock", d).clock for _, d in rig.topic("/clock")]
    ticks_ns = [c.sec * 1_000_000_000 + c.nanosec for c in ticks]
    assert ticks_ns[0] == T0 and ticks_ns[-1] == T0 + 800_000_000
    assert np.all(np.diff(ticks_ns) == 20_000_000)  # 50 Hz on the bag's timeline, none lost locally
    # relative timing: message k arrives about (t_k - t_0) / rate after the first (0.8 s of bag in ~0.2 s)
    walls = [w for w, t, _ in rig.received if t != "/clock"]
    for w, (_, _, t_ns, _) in zip(walls, entries):
        expected = (t_ns - T0) * 1e-9 / 4.0
        assert expected - 0.02 < w - walls[0] < expected + 0.3


def test_player_schedule_scales_with_rate_and_loops(context, tmp_path):
    path, entries = play_bag(tmp_path)
    player = BagPlayer(context=context, parameter_overrides=[
        Parameter("bag", value=str(path)), Parameter("rate", value=2.0), Parameter("loop", value=True),
        Parameter("publish_clock", value=False), Parameter("topics", value=["/a"])])
    try:
        assert set(player.publishers_) == {"/a"} and player.clock_pub is None
        assert player.poll(now=100.0) == pytest.approx(0.1)  # t=0 out; /a's next is 0.2 s of bag = 0.1 s wall
        assert player.published == {"/a": 1}
        assert player.poll(now=100.15) == pytest.approx(0.25)  # bag 0.3 s: nothing new until 0.8 s
        assert player.published == {"/a": 2}
        player.poll(now=100.4)  # bag 0.8 s: the last one, then the loop restarts one clock period later
        assert player.published == {"/a": 3} and player.loops == 1
        player.poll(now=100.41)
        assert player.published == {"/a": 4}  # t=0 of the second pass
    finally:
        player.destroy_node()


class FakePublisher:
    def __init__(self, log, topic):
        self.log, self.topic = log, topic

    def publish(self, msg):
        self.log.append((self.topic, msg))


def test_player_publishes_each_clock_tick_before_the_messages_of_its_instant(context, tmp_path):
    path, entries = play_bag(tmp_path)
    player = BagPlayer(context=context, parameter_overrides=[Parameter("bag", value=str(path)),
                                                             Parameter("clock_rate_hz", value=10.0)])
    try:
        log = []
        player.publishers_ = {t: FakePublisher(log, t) for t in player.publishers_}
        player.clock_pub = FakePublisher(log, "/clock")
        player.published = {t: 0 for t in player.publishers_}
        assert player.poll(now=0.0) == pytest.approx(0.1)
        assert player.poll(now=10.0) is None  # far past the end: everything, in order, then done
    finally:
        player.destroy_node()
    events = [(t, m.clock.sec * 10**9 + m.clock.nanosec - T0 if t == "/clock" else m) for t, m in log]
    ticks = [v for t, v in events if t == "/clock"]
    assert ticks == [i * 100_000_000 for i in range(9)]
    # every message comes right after the tick of its instant (the bag's times are multiples of 0.1 s)
    for (_, _, t_ns, data) in entries:
        i = events.index(next(e for e in events if e[1] is data or e[1] == data))
        last_tick = max(v for t, v in events[:i] if t == "/clock")
        assert last_tick == t_ns - T0


def test_player_republishes_the_recorded_clock_and_honours_offset(context, tmp_path):
    path, entries = play_bag(tmp_path, with_clock=True)
    rig = PlayerRig(context, [Parameter("bag", value=str(path)), Parameter("rate", value=8.0),
                              Parameter("start_offset_s", value=0.15)])
    try:
        assert not rig.player.synthesise_clock and "/clock" in rig.player.publishers_
        rig.play()
    finally:
        rig.close()
    clocks = [deserialize("rosgraph_msgs/msg/Clock", d).clock.sec for _, d in rig.topic("/clock")]
    assert len(clocks) == 4 and all(s == 5 for s in clocks)  # the recorded ones (sim time 5.2 .. 5.8 s)
    played = [(t, d) for _, t, d in rig.received if t != "/clock"]
    assert played == [(t, d) for t, _, s, d in entries if s >= T0 + 150_000_000]


def test_player_bad_bag_is_one_logged_line_and_exit_code_1(tmp_path, capfd):
    assert player_main(["--ros-args", "-p", f"bag:={tmp_path / 'missing'}"]) == 1
    err = capfd.readouterr().err
    assert "does not exist" in err and "Traceback" not in err
    path, _ = play_bag(tmp_path)
    assert player_main(["--ros-args", "-p", f"bag:={path}", "-p", "topics:=[/a, /nope]"]) == 1
    err = capfd.readouterr().err
    assert "has no topic /nope" in err and "Traceback" not in err
