"""rosbag2 recording and replay without rosbag2_py: rosbags writes and reads, rclpy (de)serializes.

The core (:mod:`.writer`, :mod:`.reader`, :mod:`.topics`) needs no ROS: messages stay the CDR
bytes rclpy sent over the wire. :mod:`.recorder` is the rclpy side (raw subscriptions into a
:class:`BagWriter`); the executables are ``flight_recorder`` and ``bag_player`` (uav_landing.nodes).
"""

from uav_landing.bag.reader import BagReader, MessageTuple, bag_info, deserialize, message_class, read_messages
from uav_landing.bag.topics import GRAPH_TOPICS, KNOWN_TOPICS, qos_kind
from uav_landing.bag.writer import METADATA_VERSION, STORAGES, BagError, BagWriter, message_definition

__all__ = ["BagError", "BagReader", "BagWriter", "GRAPH_TOPICS", "KNOWN_TOPICS", "METADATA_VERSION",
           "MessageTuple", "STORAGES", "bag_info", "deserialize", "message_class", "message_definition",
           "qos_kind", "read_messages"]
