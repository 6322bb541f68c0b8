"""rosbag2 recording and replay: bytes survive rclpy -> bag -> rclpy, bad bags say why, the nodes record and play."""

import os
import signal
import subprocess
import sys
import time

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
from uav_landing.bag.writer import OFFERED_QOS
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
    assert_one_line(exc, "lacks its storage file big_mcap.mcap")


META = ("rosbag2_bagfile_information:\n  version: {version}\n  storage_identifier: {storage}\n"
        "  relative_file_paths: [{file}]\n  topics_with_message_count: {topics}\n")


@pytest.mark.parametrize("text, words", [
    ("rosbag2_bagfile_information: {version: [9\n  :: garbage", ("metadata.yaml is not valid YAML (line 2",)),
    ("just a string\n", ("metadata.yaml has no 'rosbag2_bagfile_information'",)),
    ("", ("metadata.yaml has no 'rosbag2_bagfile_information'",)),
    ("rosbag2_bagfile_information: {version: 9}\n", ("metadata.yaml lacks 'storage_identifier'",)),
    (META.format(version=9, storage="mcap", file="x.mcap", topics="[]"), ("lacks its storage file x.mcap",)),
    (META.format(version=9, storage="zip", file="big_mcap.mcap", topics="[]"), ("uses storage 'zip'",)),
    (META.format(version=12, storage="mcap", file="big_mcap.mcap", topics="[]"), ("metadata version 12",)),
    (META.format(version=9, storage="mcap", file="big_mcap.mcap", topics="[{a: 1}]"),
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
