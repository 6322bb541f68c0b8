"""flight_recorder: the graph's topics into a rosbag2 directory (mcap or sqlite3), as ``ros2 bag record`` would.

    ros2 run uav_landing flight_recorder [--ros-args -p output_dir:=runs/x -p storage:=sqlite3
                                          -p topics:="[/clock, /ardrone/imu, /my/topic:std_msgs/msg/String]"
                                          -p use_sim_time:=true]

Types come from a table (:data:`uav_landing.bag.topics.RECORDED_TOPICS`), so recording starts
before any publisher exists; a topic outside it is given as ``name:pkg/msg/Type``. Names are
resolved as the node's own (``-r __ns:=/drone1`` records ``/drone1/ardrone/imu``, ``/clock`` stays
``/clock``), and the bag holds the resolved names, as ``ros2 bag record`` does. Messages are
stamped with their receive time on the node's clock (``use_sim_time`` honoured). On Ctrl-C or
SIGTERM the bag is closed cleanly (index and metadata.yaml written); a bag that cannot be created
(the directory exists, a type is unknown) is one logged line and exit code 1.

A recorder killed outright (SIGKILL, a crash, the OOM killer) loses under a second: the writer
flushes every :data:`~uav_landing.bag.writer.FLUSH_PERIOD_S` of wall time (the mcap chunk closed,
metadata.yaml rewritten), at a message, or at this node's steady-clock timer when none comes (sim
time may stand still). The readers take such a bag with a warning; ``uav-landing-bag-reindex``
completes it.
"""

from __future__ import annotations

import sys
import time
from datetime import datetime
from typing import Callable

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from uav_landing.bag import STORAGES, BagError, BagWriter, message_class, message_definition
from uav_landing.bag.recorder import Recorder
from uav_landing.bag.topics import KNOWN_RECORDED_TOPICS, RECORDED_TOPICS, in_root, qos_kind
from uav_landing.nodes.common import ThrottledWarner, spin_node

NAME = "flight_recorder"

FLUSH_CHECK_S = 0.1
"""How often the steady-clock timer asks the writer whether a flush is due (a comparison unless it is)."""


def default_output_dir() -> str:
    """runs/<YYYYmmdd-HHMMSS>-flight, local wall time: one new directory per run."""
    return f"runs/{datetime.now().strftime('%Y%m%d-%H%M%S')}-flight"


def parse_topics(entries: list[str] | None, resolve: Callable[[str], str] = in_root) -> dict[str, str]:
    """resolved topic -> type from ``name`` (a known topic) or ``name:pkg/msg/Type`` entries; BagError otherwise.

    ``resolve`` turns a name into the topic it names (a node's ``resolve_topic_name``; by default
    as in the root namespace). No entries: every topic of the graph. ':' cannot occur in a ROS
    name, so it separates name and type unambiguously.
    """
    if not entries:
        return {resolve(name): msgtype for name, msgtype in RECORDED_TOPICS.items()}
    known = {resolve(name): msgtype for name, msgtype in KNOWN_RECORDED_TOPICS.items()}
    topics: dict[str, str] = {}
    unknown = []
    for entry in entries:
        name, _, msgtype = entry.strip().partition(":")
        name = name.strip()
        try:
            topic = resolve(name)
        except Exception as exc:  # noqa: BLE001 - rclpy's several kinds of invalid name
            raise BagError(f"topic '{name}' in 'topics' is not a valid topic name: {exc}") from exc
        msgtype = msgtype.strip() or known.get(topic, "")
        if not msgtype:
            unknown.append(name)
            continue
        topics[topic] = msgtype
    if unknown:
        raise BagError(f"no known type for {', '.join(unknown)}: give it as 'name:pkg/msg/Type'")
    return topics


def recorded_qos(topics: dict[str, str], resolve: Callable[[str], str] = in_root) -> dict[str, str]:
    """The QoS kind of each resolved topic of the table: the recorder's own lookup knows the
    default namespace's names only."""
    kinds = {resolve(name): qos_kind(name) for name in KNOWN_RECORDED_TOPICS}
    return {topic: kinds[topic] for topic in topics if topic in kinds}


class FlightRecorder(Node):
    """Raw subscriptions to every topic asked for, written into one bag until shutdown."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NAME, **kwargs)
        d = self.declare_parameter
        # Read-only: they shape the bag, which is created here, once.
        d("output_dir", default_output_dir(), ParameterDescriptor(
            read_only=True, description="bag directory to create (must not exist); "
                                        "default runs/<YYYYmmdd-HHMMSS>-flight, relative to the working directory"))
        d("storage", "mcap", ParameterDescriptor(
            read_only=True, description="rosbag2 storage plugin", additional_constraints="one of " + ", ".join(STORAGES)))
        d("topics", list(RECORDED_TOPICS), ParameterDescriptor(
            type=ParameterType.PARAMETER_STRING_ARRAY, read_only=True,
            description="topics to record: known names, or 'name:pkg/msg/Type' for others; "
                        "default every topic of the node graph (docs/design.md section 3)"))
        g = lambda name: self.get_parameter(name).value  # noqa: E731
        topics = parse_topics(list(g("topics") or []), self.resolve_topic_name)
        for msgtype in set(topics.values()):  # every type checked before the directory exists
            message_class(msgtype)
            message_definition(msgtype)
        self.writer = BagWriter(g("output_dir"), storage=g("storage"))
        try:
            self.writer.set_custom_data("recorded_by", f"uav_landing {NAME}")
            self.writer.set_custom_data("wall_start", datetime.now().astimezone().isoformat(timespec="seconds"))
            self.writer.set_custom_data("use_sim_time", str(bool(g("use_sim_time"))).lower())
            self.recorder = Recorder(self, self.writer, topics, qos=recorded_qos(topics, self.resolve_topic_name))
            self.writer.flush()  # metadata.yaml lists every topic from the start
            self._flush_warner = ThrottledWarner(self.get_logger().error)
            # Wall time, not the node's clock: under use_sim_time a stopped /clock must not stop the flushes.
            self._flush_timer = self.create_timer(FLUSH_CHECK_S, self._flush_if_due,
                                                  clock=Clock(clock_type=ClockType.STEADY_TIME))
            self._t0 = time.monotonic()
            self.get_logger().info(f"recording {len(topics)} topics into {self.writer.path} ({self.writer.storage})")
        except BaseException as exc:
            # Before main() holds this node, nobody else would close the bag. Interrupted (the
            # context shut down under it, when the node runs outside main()): leave a valid, empty
            # bag, as Ctrl-C promises. Failed: nothing was recorded, leave no directory in the way
            # of a rerun.
            if isinstance(exc, (KeyboardInterrupt, ExternalShutdownException)) or not self.context.ok():
                self.writer.close()
            else:
                self.writer.discard()
            raise

    def _flush_if_due(self) -> None:
        try:
            self.writer.flush_if_due()
        except BagError as exc:
            self._flush_warner.warn("flush", str(exc))

    def close(self) -> None:
        """Stop listening and finish the bag (metadata.yaml); safe to call twice."""
        if self.writer.closed:
            return
        self.destroy_timer(self._flush_timer)
        self.recorder.stop()
        self.writer.close()
        n = sum(self.writer.counts.values())
        silent = [t for t, c in self.writer.counts.items() if c == 0]
        msg = (f"wrote {n} messages ({self.writer.bytes_written / 1e6:.1f} MB) in "
               f"{time.monotonic() - self._t0:.1f} s to {self.writer.path}"
               + (f"; nothing arrived on {len(silent)} topics" if silent else ""))
        if self.context.ok():
            self.get_logger().info(msg)
        else:  # Ctrl-C shut the context down first: no /rosout any more, the console still gets it
            print(f"[INFO] [{NAME}]: {msg}", file=sys.stderr)

    def destroy_node(self) -> None:
        try:
            self.close()
        finally:
            super().destroy_node()


RECORDER_GRACE_S = 10.0
"""How long a stop waits for the bag to close (index and metadata.yaml): longer than the other
nodes' STOP_GRACE_S, because a bag cut short is lost and closing one takes milliseconds unless the
disk stalls."""


def _log_error(exc: BaseException) -> None:
    rclpy.logging.get_logger(NAME).error(" ".join(str(exc).split()))


def main(args: list[str] | None = None) -> int:
    """Exit code 0 once the bag is closed, 1 (one logged line, no traceback) when it cannot be made or closed.

    A bad setup is a BagError, or a parameter rclpy refused (`topics:=/a` is a string).
    """
    return spin_node(FlightRecorder, args, errors=(BagError, InvalidParameterTypeException,
                                                   InvalidParameterValueException),
                     report=_log_error, grace_s=RECORDER_GRACE_S)
