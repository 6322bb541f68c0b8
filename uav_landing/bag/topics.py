"""The node graph's topics as a recorder needs them: message type and QoS kind, before any publisher exists.

A recorder cannot learn a topic's type from the graph until a publisher has been discovered, and
by then the first messages are gone; so the types come from this table (docs/design.md section 3).
The QoS kind follows docs/design.md section 8: sensor streams and estimates are recorded best effort
(a best-effort reader matches every publisher, whatever it offers), commands, status,
diagnostics and the outcome reliably (each one matters, and their publishers are reliable).

The nodes name their topics relative to their namespace (``ardrone/imu``; ``/clock`` and
``/diagnostics`` stay absolute: one clock and one diagnostics aggregator per system), so the
table holds those names: :data:`RECORDED_TOPICS` is what a recorder subscribes to, each name
resolved in its own namespace (as ``ros2 bag record`` does, the bag holds the resolved name). The
bag readers read bags of the default namespace: :data:`GRAPH_TOPICS` and the rest name the
topics as they resolve there (``/ardrone/imu``).
"""

from __future__ import annotations

SENSOR = "sensor"
RELIABLE = "reliable"

# topic -> (message type, QoS kind), relative names but for the system's own. Order: time, drone
# sensors, drone commands, robot, landing stack, diagnostics, simulation ground truth.
_TABLE: dict[str, tuple[str, str]] = {
    # rclpy's own /clock reader (TimeSource) and `ros2 bag play` use best effort: so do we, so that
    # any /clock publisher matches (sim_plant's is reliable, which a best-effort reader accepts).
    "/clock": ("rosgraph_msgs/msg/Clock", SENSOR),
    "ardrone/imu": ("sensor_msgs/msg/Imu", SENSOR),
    "ardrone/altitude": ("sensor_msgs/msg/Range", SENSOR),
    "ardrone/velocity": ("geometry_msgs/msg/TwistStamped", SENSOR),
    "ardrone/front/image_raw": ("sensor_msgs/msg/Image", SENSOR),
    "ardrone/front/camera_info": ("sensor_msgs/msg/CameraInfo", SENSOR),
    "ardrone/cmd_vel": ("geometry_msgs/msg/Twist", RELIABLE),
    # Rare but decisive for judging a flight (reset is how the motors are cut).
    "ardrone/takeoff": ("std_msgs/msg/Empty", RELIABLE),
    "ardrone/land": ("std_msgs/msg/Empty", RELIABLE),
    "ardrone/reset": ("std_msgs/msg/Empty", RELIABLE),
    "pioneer/odom": ("nav_msgs/msg/Odometry", SENSOR),
    "pioneer/cmd_vel": ("geometry_msgs/msg/Twist", RELIABLE),
    "uav_landing/marker_pose": ("geometry_msgs/msg/PoseStamped", SENSOR),
    "uav_landing/marker_pose_cov": ("geometry_msgs/msg/PoseWithCovarianceStamped", SENSOR),
    "uav_landing/quad_state": ("nav_msgs/msg/Odometry", SENSOR),
    "uav_landing/platform_state": ("nav_msgs/msg/Odometry", SENSOR),
    "uav_landing/platform_input": ("geometry_msgs/msg/TwistStamped", SENSOR),
    "uav_landing/command": ("geometry_msgs/msg/TwistStamped", RELIABLE),
    "uav_landing/command_applied": ("geometry_msgs/msg/TwistStamped", RELIABLE),
    "uav_landing/plan": ("nav_msgs/msg/Path", RELIABLE),
    "uav_landing/horizon": ("std_msgs/msg/Int32", RELIABLE),
    "uav_landing/status": ("std_msgs/msg/String", RELIABLE),
    "uav_landing/bridge_tick": ("geometry_msgs/msg/TwistStamped", RELIABLE),
    "uav_landing/markers": ("visualization_msgs/msg/MarkerArray", RELIABLE),
    "/diagnostics": ("diagnostic_msgs/msg/DiagnosticArray", RELIABLE),
    "sim/quad_state": ("nav_msgs/msg/Odometry", SENSOR),
    "sim/platform_state": ("nav_msgs/msg/Odometry", SENSOR),
    "sim/outcome": ("std_msgs/msg/String", RELIABLE),
}
_EXTRAS: dict[str, tuple[str, str]] = {"uav_landing/marker_debug": ("sensor_msgs/msg/Image", SENSOR)}


def in_root(topic: str) -> str:
    """``topic`` as it resolves in the default (root) namespace: ``ardrone/imu`` -> ``/ardrone/imu``."""
    return topic if topic.startswith("/") else "/" + topic


RECORDED_TOPICS: dict[str, str] = {topic: msgtype for topic, (msgtype, _) in _TABLE.items()}
"""What flight_recorder records by default: every topic of the graph, with its type, by the name the
nodes use (relative but for /clock and /diagnostics)."""

KNOWN_RECORDED_TOPICS: dict[str, str] = {**RECORDED_TOPICS, **{t: m for t, (m, _) in _EXTRAS.items()}}
"""Names whose type is known without a publisher (the default set plus opt-in extras), as the nodes use them."""

GRAPH_TOPICS: dict[str, str] = {in_root(topic): msgtype for topic, msgtype in RECORDED_TOPICS.items()}
"""Every topic of the graph in the default namespace, with its type: what its bags hold."""

SIM_PLANT_TOPICS: tuple[str, ...] = tuple(in_root(t) for t in (
    "/clock", "ardrone/imu", "ardrone/altitude", "ardrone/velocity", "ardrone/front/image_raw",
    "ardrone/front/camera_info", "pioneer/odom", "sim/quad_state", "sim/platform_state", "sim/outcome"))
"""What sim_plant publishes, in the default namespace (test_sim_plant_node holds the node to it):
uav-landing-stack starts the plant once these have their subscribers (sim_plant ``start_when_subscribed``)."""

KNOWN_TOPICS: dict[str, str] = {in_root(topic): msgtype for topic, msgtype in KNOWN_RECORDED_TOPICS.items()}
"""Topics of the default namespace whose type is known without a publisher."""

_QOS: dict[str, str] = {in_root(topic): kind for topic, (_, kind) in {**_TABLE, **_EXTRAS}.items()}


def qos_kind(topic: str) -> str:
    """"sensor" or "reliable" for ``topic``, a name of the table either as the nodes use it or as it
    resolves in the default namespace; unknown topics are best effort, which matches any publisher."""
    return _QOS.get(in_root(topic), SENSOR)
