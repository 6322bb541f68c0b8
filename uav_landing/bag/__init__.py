"""rosbag2 recording and replay without rosbag2_py: bags written as Jazzy's rosbag2 writes them, read by rosbags.

The core (:mod:`.writer`, :mod:`.reader`, :mod:`.topics`, :mod:`.typehash`) needs no ROS:
messages stay the CDR bytes rclpy sent over the wire. :mod:`.recorder` is the rclpy side (raw
subscriptions into a :class:`BagWriter`); the executables are ``flight_recorder`` and
``bag_player`` (uav_landing.nodes). A writer killed mid-recording leaves a bag readable to within
a second of its death (:data:`FLUSH_PERIOD_S`); :mod:`.reindex` (``uav-landing-bag-reindex``)
completes such a bag, as ``ros2 bag reindex`` does.
"""

from uav_landing.bag.reader import BagReader, MessageTuple, bag_info, deserialize, message_class, read_messages
from uav_landing.bag.topics import GRAPH_TOPICS, KNOWN_TOPICS, qos_kind
from uav_landing.bag.typehash import TypeDefinition, type_hash
from uav_landing.bag.writer import (FLUSH_PERIOD_S, METADATA_VERSION, ROS_DISTRO, STORAGES, BagError, BagWriter,
                                    message_definition)

__all__ = ["BagError", "BagReader", "BagWriter", "FLUSH_PERIOD_S", "GRAPH_TOPICS", "KNOWN_TOPICS", "METADATA_VERSION",
           "MessageTuple", "ROS_DISTRO", "STORAGES", "TypeDefinition", "bag_info", "deserialize", "message_class",
           "message_definition", "qos_kind", "read_messages", "type_hash"]
