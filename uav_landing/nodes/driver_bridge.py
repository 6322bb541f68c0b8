"""driver_bridge (topic mode): u_q in physical units -> ardrone_autonomy's normalised cmd_vel.

The only node that knows the drone's normalisation and signs (:mod:`uav_landing.drivers.ardrone`).
Each fresh command is forwarded on arrival; a fixed-rate timer resends the newest one (the
drone wants a command every 50 ms or less), or hover when the watchdog (on the node's clock, so
``use_sim_time`` holds) has seen nothing valid within command_timeout_s. COMPLETE cuts the motors
once; ABORT hovers, then lands. Either latches hover until a new manoeuvre (APPROACH or LANDING).

``/uav_landing/bridge_tick`` goes out after each controller status (the controller publishes
its command before its status): a geometry_msgs/TwistStamped holding the cmd_vel last sent,
stamped with the tick's time (the stamp of its command), ``frame_id`` ``reset`` or ``land`` if
that status also cut the motors or landed, else ``cmd_vel``. A lockstep simulator waits for the
tick of the period it is at and flies the tick's own command (sim_plant ``lockstep_tick_topic``):
DDS keeps no order across topics, so a cmd_vel may arrive after the tick sent after it. Waiting
for any status instead raced the bridge's hop, and a controller whose clock lagged (its executor
behind on a loaded machine) released the plant with the ticks of earlier periods: it ran up to
0.9 s ahead.
"""

from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Twist, TwistStamped
from rclpy.node import Node
from std_msgs.msg import Empty, String

from uav_landing.drivers.ardrone import Watchdog, clamped_components, cmd_vel_to_command, command_to_cmd_vel
from uav_landing.drivers.params import BridgeParams
from uav_landing.nodes.common import (create_publisher, COMMAND_QOS, ThrottledWarner, declare_from_schema,
                                      read_params, spin_node)
from uav_landing.params import config_dir, read_ros_yaml

NAME = "driver_bridge"
PREFIX = "bridge."
# The limits must match the drone's configuration and the timer's period is fixed at start.
READ_ONLY = {"bridge.limits", "bridge.rate_hz"}


class DriverBridge(Node):
    """Topic-mode bridge to ardrone_autonomy (or the simulated plant that speaks its topics)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NAME, **kwargs)
        values = read_ros_yaml(config_dir() / "ardrone_pioneer.yaml", NAME).get("bridge", {})
        p: BridgeParams = declare_from_schema(self, BridgeParams, PREFIX, values, READ_ONLY)
        self.params = p
        self.warner = ThrottledWarner(self.get_logger().warning)
        self.watchdog = Watchdog(p.command_timeout_s, clock=lambda: self.get_clock().now().nanoseconds * 1e-9)
        self._u_q = (0.0, 0.0, 0.0, 0.0)
        self.latched: str | None = None  # "COMPLETE" or "ABORT": hover until a new manoeuvre
        self.clamp_count = 0
        self.malformed_count = 0
        self._clamped_since_report: set[str] = set()  # components clamped since the last diagnostics

        self.cmd_vel_pub = create_publisher(self, Twist, "ardrone/cmd_vel", COMMAND_QOS)
        self.applied_pub = create_publisher(self, TwistStamped, "uav_landing/command_applied", COMMAND_QOS)
        self.land_pub = create_publisher(self, Empty, "ardrone/land", COMMAND_QOS)
        self.reset_pub = create_publisher(self, Empty, "ardrone/reset", COMMAND_QOS)
        self.diag_pub = create_publisher(self, DiagnosticArray, "/diagnostics", COMMAND_QOS)
        self.tick_pub = create_publisher(self, TwistStamped, "uav_landing/bridge_tick", COMMAND_QOS)
        self._tick_stamp = None  # the newest command's stamp (builtin_interfaces/Time): its tick's time
        self._sent = Twist()  # the cmd_vel last sent
        self.create_subscription(TwistStamped, "uav_landing/command", self._on_command, COMMAND_QOS)
        self.create_subscription(String, "uav_landing/status", self._on_status, COMMAND_QOS)
        self.create_timer(1.0 / p.rate_hz, self._send)
        self.create_timer(1.0, self._diagnose)
        self.add_post_set_parameters_callback(self._on_params_changed)

    def _on_params_changed(self, _params) -> None:
        # Validated already (the schema's on-set callback); cached so the 50 Hz path stays cheap.
        self.params = read_params(self, BridgeParams, PREFIX)
        self.watchdog.timeout_s = self.params.command_timeout_s

    def _on_command(self, msg: TwistStamped) -> None:
        u_q = (msg.twist.linear.z, msg.twist.angular.x, msg.twist.angular.y, msg.twist.angular.z)
        if not all(math.isfinite(v) for v in u_q):
            # Dropped, and not fed to the watchdog: a stream of bad commands ends in hover.
            self.malformed_count += 1
            self.warner.warn("non-finite", f"dropped a command with non-finite fields {u_q}")
            return
        self._u_q = u_q
        self._tick_stamp = msg.header.stamp
        self.watchdog.feed()
        if self.latched is None:
            # At once, not at the next resend tick: up to 1/rate_hz of delay on every command
            # is a delay the controller's model does not know about.
            self._send()

    def _on_status(self, msg: String) -> None:
        status = msg.data.strip().upper()
        action = "cmd_vel"
        if status in ("APPROACH", "LANDING"):
            self.latched = None
        elif status in ("COMPLETE", "ABORT") and self.latched is None:
            # Once only: a second reset would toggle the emergency state back.
            self.latched = status
            self._send()  # hover now, before the motors-off or land message
            action = "land" if status == "ABORT" or self.params.motors_off == "land" else "reset"
            (self.land_pub if action == "land" else self.reset_pub).publish(Empty())
            self.get_logger().info(f"{status}: hover, then {action}")
        if self._tick_stamp is not None:
            tick = TwistStamped()
            tick.header.stamp, tick.header.frame_id, tick.twist = self._tick_stamp, action, self._sent
            self.tick_pub.publish(tick)

    def _send(self) -> None:
        hover = self.latched is not None or self.watchdog.expired()
        u_q = (0.0, 0.0, 0.0, 0.0) if hover else self._u_q
        limits = self.params.limits
        clamped = clamped_components(u_q, limits)
        self.clamp_count += bool(clamped)
        self._clamped_since_report.update(clamped)
        linear, angular = command_to_cmd_vel(u_q, limits)
        twist = Twist()
        twist.linear.x, twist.linear.y, twist.linear.z = linear
        twist.angular.x, twist.angular.y, twist.angular.z = angular
        self.cmd_vel_pub.publish(twist)
        self._sent = twist
        applied = TwistStamped()
        applied.header.stamp = self.get_clock().now().to_msg()
        applied.header.frame_id = "ardrone_base_link"
        (applied.twist.linear.z, applied.twist.angular.x, applied.twist.angular.y,
         applied.twist.angular.z) = cmd_vel_to_command(linear, angular, limits)
        self.applied_pub.publish(applied)

    def _diagnose(self) -> None:
        age = self.watchdog.age()
        expired = self.watchdog.expired()
        status = DiagnosticStatus(name=f"{NAME}: command", hardware_id="ardrone")
        clamped = ", ".join(sorted(self._clamped_since_report))
        self._clamped_since_report.clear()
        status.level = DiagnosticStatus.WARN if expired or clamped else DiagnosticStatus.OK
        status.message = ("latched " + self.latched if self.latched else
                          "clamped " + clamped if clamped else
                          "hover: no fresh command" if expired else "ok")
        status.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ("watchdog", "expired" if expired else "fresh"), ("last_command_age_s", f"{age:.3f}"),
            ("clamped_since_last_report", clamped), ("clamped_periods_total", self.clamp_count),
            ("malformed_commands", self.malformed_count), ("latched", self.latched or ""))]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(array)


def main(args: list[str] | None = None) -> int:
    return spin_node(DriverBridge, args)
