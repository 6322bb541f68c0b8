"""flight_recorder: the graph's topics into a rosbag2 directory (mcap or sqlite3), as ``ros2 bag record`` would.

    ros2 run uav_landing flight_recorder [--ros-args -p output_dir:=runs/x -p storage:=sqlite3
                                          -p topics:="[/clock, /ardrone/imu, /my/topic:std_msgs/msg/String]"
                                          -p use_sim_time:=true]

Types come from a table (:data:`uav_landing.bag.GRAPH_TOPICS`), so recording starts before any
publisher exists; a topic outside it is given as ``name:pkg/msg/Type``. Messages are stamped
with their receive time on the node's clock (``use_sim_time`` honoured). On Ctrl-C or SIGTERM
the bag is closed cleanly (index and metadata.yaml written); a bag that cannot be created (the
directory exists, a type is unknown) is one logged line and exit code 1.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from uav_landing.bag import GRAPH_TOPICS, KNOWN_TOPICS, STORAGES, BagError, BagWriter, message_class, message_definition
from uav_landing.bag.recorder import Recorder

NAME = "flight_recorder"


def default_output_dir() -> str:
    """runs/<YYYYmmdd-HHMMSS>-flight, local wall time: one new directory per run."""
    return f"runs/{datetime.now().strftime('%Y%m%d-%H%M%S')}-flight"


def parse_topics(entries: list[str] | None) -> dict[str, str]:
    """topic -> type from ``name`` (a known topic) or ``name:pkg/msg/Type`` entries; BagError otherwise.

    ':' cannot occur in a ROS name, so it separates name and type unambiguously.
    """
    if not entries:
        return dict(GRAPH_TOPICS)
    topics: dict[str, str] = {}
    unknown = []
    for entry in entries:
        name, _, msgtype = entry.strip().partition(":")
        name = name.strip()
        if not name.startswith("/"):
            raise BagError(f"topic '{name}' in 'topics' must be absolute (start with '/')")
        msgtype = msgtype.strip() or KNOWN_TOPICS.get(name, "")
        if not msgtype:
            unknown.append(name)
            continue
        topics[name] = msgtype
    if unknown:
        raise BagError(f"no known type for {', '.join(unknown)}: give it as 'name:pkg/msg/Type'")
    return topics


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
        d("topics", list(GRAPH_TOPICS), ParameterDescriptor(
            type=ParameterType.PARAMETER_STRING_ARRAY, read_only=True,
            description="topics to record: known names, or 'name:pkg/msg/Type' for others; "
                        "default every topic of the node graph (docs/design.md section 3)"))
        g = lambda name: self.get_parameter(name).value  # noqa: E731
        topics = parse_topics(list(g("topics") or []))
        for msgtype in set(topics.values()):  # every type checked before the directory exists
            message_class(msgtype)
            message_definition(msgtype)
        self.writer = BagWriter(g("output_dir"), storage=g("storage"))
        try:
            self.writer.set_custom_data("recorded_by", f"uav_landing {NAME}")
            self.writer.set_custom_data("wall_start", datetime.now().astimezone().isoformat(timespec="seconds"))
            self.writer.set_custom_data("use_sim_time", str(bool(g("use_sim_time"))).lower())
            self.recorder = Recorder(self, self.writer, topics)
            self._t0 = time.monotonic()
            self.get_logger().info(f"recording {len(topics)} topics into {self.writer.path} ({self.writer.storage})")
        except BaseException as exc:
            # Before main() holds this node, nobody else would close the bag. Interrupted (Ctrl-C,
            # SIGTERM shutting the context down): leave a valid, empty bag, as Ctrl-C promises.
            # Failed: nothing was recorded, leave no directory in the way of a rerun.
            if isinstance(exc, (KeyboardInterrupt, ExternalShutdownException)) or not self.context.ok():
                self.writer.close()
            else:
                self.writer.discard()
            raise

    def close(self) -> None:
        """Stop listening and finish the bag (metadata.yaml); safe to call twice."""
        if self.writer.closed:
            return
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


@contextmanager
def _signals_ignored() -> Iterator[None]:
    """A second Ctrl-C or SIGTERM is ignored inside the block (it would cut the bag's closing short).

    Python-level handlers, not a thread's signal mask: Fast DDS's threads would take a
    process-directed signal the main thread masks.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, lambda *_: None) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


def main(args: list[str] | None = None) -> int:
    """Exit code 0 once the bag is closed, 1 (one logged line, no traceback) when it cannot be made or closed."""
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        # The executor first: a Ctrl-C inside rclpy's Executor() leaves a half-built one (a
        # traceback from its __del__), and the node's "recording" line means Ctrl-C is safe now.
        executor = SingleThreadedExecutor()
        node = FlightRecorder()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # Ctrl-C / SIGTERM: the bag is closed below (or was, if it came during start-up)
    except _rclpy.RCLError:
        if rclpy.ok():
            raise
        # SIGTERM shut the context down under rclpy's feet during start-up: a stop like any other
    except (BagError, InvalidParameterTypeException, InvalidParameterValueException) as exc:
        # The bag cannot be made, or rclpy refused a parameter (`topics:=/a` is a string): one line.
        rclpy.logging.get_logger(NAME).error(" ".join(str(exc).split()))
        code = 1
    finally:
        if node is not None:
            try:
                with _signals_ignored():
                    node.destroy_node()
            except BagError as exc:
                rclpy.logging.get_logger(NAME).error(str(exc))
                code = 1
        rclpy.try_shutdown()
    return code
