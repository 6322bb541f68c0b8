"""Record topics of a running graph into a :class:`BagWriter`, without deserializing anything.

Each topic gets a raw subscription (``create_subscription(..., raw=True)``): rclpy hands the
callback the CDR bytes as they came off the wire, and they go straight to the bag with the
receive time on the node's clock (sim time under ``use_sim_time``, as ``ros2 bag record
--use-sim-time`` does). No message is ever turned into a Python object, which is what keeps
recording cheap (the issue allows it 10 % of the stack's CPU; benchmarks/bench_recording.py).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from rclpy.node import Node
from rclpy.qos import QoSProfile

from uav_landing.bag.reader import message_class
from uav_landing.bag.topics import SENSOR, qos_kind
from uav_landing.bag.writer import BagError, BagWriter
from uav_landing.nodes.common import COMMAND_QOS, SENSOR_QOS, ThrottledWarner

# The reader's queue. The graph's profiles keep 5 (sensor) or 10 (commands) samples, enough for a
# controller that wants the newest one; a recorder that stalls for a moment (a GC pause, a slow
# disk, a 700 kB image being copied) must lose none, so its queues are deeper.
RECORD_DEPTH = 100


def subscription_qos(kind: str) -> QoSProfile:
    """The recorder's QoS for a topic of ``kind``: the graph's profile with a deeper queue."""
    base = SENSOR_QOS if kind == SENSOR else COMMAND_QOS
    return QoSProfile(reliability=base.reliability, durability=base.durability, history=base.history,
                      depth=RECORD_DEPTH)


class Recorder:
    """Raw subscriptions on ``node`` for ``topics`` (topic -> "pkg/msg/Name") that write into ``writer``.

    Every topic is added to the bag at once, so a topic nobody published still shows in the bag
    (with 0 messages), which tells the reader it was listened to. ``qos`` overrides the kind
    ("sensor" or "reliable") of some topics; the others follow :func:`uav_landing.bag.qos_kind`.
    Stamps are the node clock's receive time, nudged to be strictly increasing so that the bag
    keeps the arrival order; ``on_message(topic, msgtype, data)``, if given, sees every message
    right after it is written (the stack feeds its FlightLog from it).
    Raises BagError for a type without a Python module or a topic the writer refuses.
    """

    def __init__(self, node: Node, writer: BagWriter, topics: Mapping[str, str],
                 qos: Mapping[str, str] | None = None,
                 on_message: Callable[[str, str, bytes], None] | None = None) -> None:
        self.node = node
        self.writer = writer
        self._clock = node.get_clock()
        self._warner = ThrottledWarner(node.get_logger().error)
        self.failed = 0
        """Messages the writer refused (disk full, bag closed); each logged, throttled."""
        self._subscriptions: list[Any] = []
        self._on_message = on_message
        self._last_ns = -1
        qos = qos or {}
        for topic, msgtype in topics.items():
            kind = qos.get(topic) or qos_kind(topic)
            cls = message_class(msgtype)  # BagError before anything is subscribed
            writer.add_topic(topic, msgtype, kind)
            self._subscriptions.append(node.create_subscription(
                cls, topic, self._callback(topic, msgtype), subscription_qos(kind), raw=True))

    def _callback(self, topic: str, msgtype: str):
        write = self.writer.write
        now = self._clock.now
        hook = self._on_message

        # One closure per topic, so the hot path is a clock read and a write, nothing else.
        def on_message(data: bytes) -> None:
            # Strictly increasing stamps (+1 ns on a tie): many messages arrive within one /clock
            # tick, and a bag is read back in stamp order, so ties would lose the arrival order.
            t = max(now().nanoseconds, self._last_ns + 1)
            self._last_ns = t
            try:
                write(topic, t, data)
            except BagError as exc:
                self.failed += 1
                self._warner.warn(topic, f"not recorded: {exc}")
            if hook is not None:
                hook(topic, msgtype, data)
        return on_message

    @property
    def counts(self) -> dict[str, int]:
        """Messages recorded per topic so far."""
        return dict(self.writer.counts)

    def stop(self) -> None:
        """Destroy the subscriptions (the writer stays open: its owner closes it)."""
        for sub in self._subscriptions:
            self.node.destroy_subscription(sub)
        self._subscriptions.clear()
