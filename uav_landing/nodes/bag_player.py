"""bag_player: replay a rosbag2 directory onto the graph with its original timing, as ``ros2 bag play`` would.

    ros2 run uav_landing bag_player --ros-args -p bag:=DIR [-p rate:=1.0] [-p start_offset_s:=0.0]
        [-p topics:="[/ardrone/imu, ...]"] [-p loop:=false] [-p publish_clock:=true]

Messages are republished as the CDR bytes the bag holds (``Publisher.publish(bytes)``, never
deserialized), each at its recorded time relative to the first one played, divided by ``rate``,
on wall time. With ``publish_clock`` the player is the graph's time source: it republishes the
bag's own /clock when it has one (the recorded sim time, exactly), otherwise it publishes /clock
from the recorded receive times at ``clock_rate_hz``; nodes then run with ``use_sim_time:=true``.
Each topic is offered the QoS its publisher offered when recorded. A recorded name is published
relative to the player's namespace, /clock and /diagnostics as they are (one clock and one
diagnostics aggregator per system): in the default namespace that is the recorded name, and with
``-r __ns:=/drone1`` a bag of the default namespace feeds /drone1's graph. ``topics`` selects by
the recorded names. A bag that cannot be read (missing, garbled, truncated, a topic asked for that
it lacks) is logged in one line, exit code 1. SIGINT and SIGTERM stop it at once
(:func:`uav_landing.nodes.common.spin_node`), without waiting for the readers' acknowledgements.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.duration import Duration
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import QosDurability, QosReliability
from rosgraph_msgs.msg import Clock

from uav_landing.bag import BagError, BagReader, message_class
from uav_landing.nodes.common import create_publisher, float_range, SENSOR_QOS, spin_node

NAME = "bag_player"
CLOCK = "/clock"
SYSTEM_TOPICS = (CLOCK, "/diagnostics")


def published_name(recorded: str) -> str:
    """The name a recorded topic is published under: relative to the player's namespace, but the system's own."""
    return recorded if recorded in SYSTEM_TOPICS else recorded.lstrip("/")


def offered_qos(profiles: list[Any]) -> QoSProfile:
    """The QoS to publish a recorded topic with, from the profiles its publishers offered.

    Best effort only if every recorded publisher was (a reliable offer would also satisfy
    best-effort readers, but reliable readers expect reliability from a reliable source);
    transient local likewise; with no record, reliable, which every reader accepts.
    """
    if not profiles:
        return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                          history=HistoryPolicy.KEEP_LAST, depth=10)
    best_effort = all(p.reliability == QosReliability.BEST_EFFORT for p in profiles)
    latched = all(p.durability == QosDurability.TRANSIENT_LOCAL for p in profiles)
    depth = max([p.depth for p in profiles] + [1])
    return QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
                      history=HistoryPolicy.KEEP_LAST, depth=depth)


class BagPlayer(Node):
    """The bag's messages, republished on their recorded schedule by :meth:`poll`.

    :meth:`poll` publishes everything due and returns the wall seconds until the next event
    (None once done); :meth:`run` drives it between executor spins, so the node still answers
    its parameter services while it plays.
    """

    def __init__(self, **kwargs) -> None:
        super().__init__(NAME, **kwargs)
        d = self.declare_parameter
        d("bag", "", ParameterDescriptor(read_only=True, description="rosbag2 directory to play (required)"))
        d("rate", 1.0, ParameterDescriptor(read_only=True, description="playback speed: bag time per wall time [-]",
                                          floating_point_range=[float_range(0.01, 100.0)]))
        d("start_offset_s", 0.0, ParameterDescriptor(
            read_only=True, description="skip this much of the bag's beginning [s]",
            floating_point_range=[float_range(0.0, 1e6)]))
        # Declared by type, so that unset (and `topics:=[]`) means all; get_parameter would refuse it.
        topics = d("topics", rclpy.Parameter.Type.STRING_ARRAY, ParameterDescriptor(
            type=ParameterType.PARAMETER_STRING_ARRAY, read_only=True,
            description="topics to play; empty or unset: all (/clock follows publish_clock)"))
        d("loop", False, ParameterDescriptor(read_only=True, description="start over at the end, forever"))
        d("publish_clock", True, ParameterDescriptor(
            read_only=True, description="publish /clock from the bag: its recorded /clock if it has one, else "
                                        "synthesised from the receive times at clock_rate_hz; false: no /clock "
                                        "unless listed in topics"))
        d("clock_rate_hz", 100.0, ParameterDescriptor(
            read_only=True, description="rate of the synthesised /clock [Hz]", floating_point_range=[float_range(1.0, 1000.0)]))
        d("delay_s", 0.5, ParameterDescriptor(
            read_only=True, description="wall time between creating the publishers and the first message, so that "
                                        "running subscribers discover them first [s] (ros2 bag play --delay)",
            floating_point_range=[float_range(0.0, 60.0)]))
        g = lambda name: self.get_parameter(name).value  # noqa: E731
        self.rate = float(g("rate"))
        self.loop = bool(g("loop"))
        self.delay_s = float(g("delay_s"))
        if not g("bag"):
            raise BagError("parameter 'bag' is required: the rosbag2 directory to play (-p bag:=DIR)")
        self.reader = BagReader(g("bag"))
        try:
            self._set_up(list(topics.value or []), bool(g("publish_clock")), float(g("start_offset_s")),
                         float(g("clock_rate_hz")))
        except BaseException:
            self.reader.close()
            raise

    def _set_up(self, wanted: list[str], publish_clock: bool, offset_s: float, clock_rate_hz: float) -> None:
        bag = self.reader
        info = bag.info()
        requested = list(dict.fromkeys(wanted)) or [t for t in bag.topics if t != CLOCK]
        bag.messages(requested)  # BagError now for a topic the bag lacks
        has_clock = CLOCK in bag.topics
        if publish_clock and has_clock and CLOCK not in requested:
            requested.append(CLOCK)  # the recorded sim time, not a synthesised one
        self.synthesise_clock = publish_clock and not has_clock
        self.selection = requested
        if not info["message_count"]:
            raise BagError(f"bag {bag.path} holds no messages")
        self.t_begin = info["start_ns"] + int(round(offset_s * 1e9))
        self.t_end = info["end_ns"]
        if self.t_begin > self.t_end:
            raise BagError(f"start_offset_s {offset_s} is past the end of bag {bag.path} "
                           f"({info['duration_s']:.3f} s long)")
        self.clock_period_ns = int(round(1e9 / clock_rate_hz))
        self.publishers_: dict[str, Any] = {}
        for conn in bag.connections:
            if conn.topic in requested and conn.topic not in self.publishers_:
                qos = offered_qos(list(getattr(conn.ext, "offered_qos_profiles", [])))
                self.publishers_[conn.topic] = create_publisher(self, message_class(conn.msgtype),
                                                                published_name(conn.topic), qos)
        # Best effort, as rclpy's TimeSource reads it and as the recorder recorded sim_plant's.
        self.clock_pub = (create_publisher(self, Clock, CLOCK, SENSOR_QOS)
                          if self.synthesise_clock else self.publishers_.get(CLOCK))
        self.published: dict[str, int] = {t: 0 for t in self.publishers_}
        self.clock_ticks = 0
        """Synthesised /clock messages published."""
        self.loops = 0
        self._restart()
        self.get_logger().info(
            f"playing {len(self.publishers_)} topics of {bag.path} ({info['duration_s']:.2f} s, "
            f"{info['message_count']} messages) at rate {self.rate:g}"
            + (", /clock synthesised" if self.synthesise_clock else ", /clock recorded" if self.clock_pub else ""))

    def _restart(self) -> None:
        self._messages = self.reader.messages(self.selection, start_ns=self.t_begin)
        self._pending = next(self._messages, None)
        self._next_tick = self.t_begin if self.synthesise_clock else None
        self._wall0: float | None = None

    def bag_time(self, now: float) -> int:
        """The bag time [ns] that wall time ``now`` (time.monotonic) plays."""
        return self.t_begin + int((now - self._wall0) * self.rate * 1e9)

    def poll(self, now: float | None = None) -> float | None:
        """Publish every message (and /clock tick) due at wall time ``now``; seconds to the next, None when done.

        The first call starts the playback clock. Events come in bag-time order, a clock tick
        before the messages of the same instant, so a subscriber's sim time has reached a
        message's time when the message arrives.
        """
        now = time.monotonic() if now is None else now
        if self._wall0 is None:
            self._wall0 = now
        due = self.bag_time(now)
        while True:
            t_msg = self._pending[2] if self._pending is not None else None
            t_tick = self._next_tick if self._next_tick is not None and self._next_tick <= self.t_end else None
            if t_msg is None and t_tick is None:
                if not self.loop:
                    return None
                # The next pass starts one clock period (bag time) after this pass's last instant,
                # never sooner: a bag of one instant must not replay at full CPU speed.
                start = self._wall0 + (self.t_end - self.t_begin + self.clock_period_ns) * 1e-9 / self.rate
                self.loops += 1
                self._restart()
                self._wall0 = max(start, now)
                due = self.bag_time(now)
                continue
            t_next = min(t for t in (t_msg, t_tick) if t is not None)
            if t_next > due:
                return (t_next - due) * 1e-9 / self.rate
            if t_tick is not None and t_tick <= t_next:
                self.clock_pub.publish(_clock_msg(t_tick))
                self.clock_ticks += 1
                self._next_tick = t_tick + self.clock_period_ns
            else:
                topic, _, _, data = self._pending
                self.publishers_[topic].publish(data)
                self.published[topic] += 1
                self._pending = next(self._messages, None)

    def run(self, executor: Any, stopping: Callable[[], bool] = lambda: False) -> bool:
        """Wait ``delay_s``, then play to the end (forever with ``loop``), spinning ``executor`` in between.

        True when played to the end (the last messages flushed); False when ``stopping()`` turned
        True first (checked whenever the executor wakes), or the context shut down.
        """
        end = time.monotonic() + self.delay_s
        while not stopping() and rclpy.ok(context=self.context) and (left := end - time.monotonic()) > 0:
            executor.spin_once(timeout_sec=left)
        while not stopping() and rclpy.ok(context=self.context):
            wait = self.poll()
            if wait is None:
                self.flush()
                return True
            executor.spin_once(timeout_sec=min(wait, 0.1))
        # Stopped: no flush, whose wait for the readers' acknowledgements would hold the stop up.
        return False

    def flush(self, timeout_s: float = 1.0) -> None:
        """Give reliable readers up to ``timeout_s`` to acknowledge the last messages before exit."""
        for pub in list(self.publishers_.values()):
            if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                pub.wait_for_all_acked(Duration(nanoseconds=int(timeout_s * 1e9)))

    def destroy_node(self) -> None:
        self.reader.close()
        super().destroy_node()


def _clock_msg(t_ns: int) -> Clock:
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
    return msg


def _play(node: BagPlayer, executor: Any, stopping: Callable[[], bool]) -> None:
    if node.run(executor, stopping):
        n = sum(node.published.values())
        node.get_logger().info(f"played {n} messages" + (f", {node.loops} loops" if node.loops else ""))


def _log_error(exc: BaseException) -> None:
    rclpy.logging.get_logger(NAME).error(" ".join(str(exc).split()))


def main(args: list[str] | None = None) -> int:
    """Exit code 0 when played to the end (or stopped by SIGINT / SIGTERM), 1 with a one-line reason for a bad bag.

    A bad bag is a BagError, or a parameter rclpy refused (`rate:=2` is an integer).
    """
    return spin_node(BagPlayer, args, run=_play,
                     errors=(BagError, InvalidParameterTypeException, InvalidParameterValueException),
                     report=_log_error)
