"""driver_bridge (topic mode): u_q in physical units -> ardrone_autonomy's normalised cmd_vel.

The only node that knows the drone's normalisation and signs (:mod:`uav_landing.drivers.ardrone`).
What it flies is the supervisor's word (:mod:`uav_landing.drivers.supervisor`, ROS-free, on the
node's clock, so ``use_sim_time`` holds):

- FLYING: each fresh command is forwarded on arrival, clamped to the drone's limits; a fixed-rate
  timer (``rate_hz``) resends the newest one (the drone wants a command every 50 ms or less).
- HOVER (all-zero cmd_vel): no valid command within ``command_timeout_s``; while the controller
  flies (status APPROACH or LANDING), also its status silent that long, or its own hover (the
  all-zero command it sends when its estimates are stale). The hover goes out at exactly the
  last command + ``command_timeout_s``: a one-shot timer is armed for the supervisor's next
  deadline at every event (``next_deadline``), not checked at the resends only (they made it
  up to one period late: 302-318 ms for 0.3 s).
- LAND: a hover that lasts ``lost_timeout_s`` while the controller flies, or ABORT: climb at
  ``climb_speed_mps`` for ``climb_s`` (level; cmd_vel linear.z up), then ``/ardrone/land`` once,
  then hover cmd_vel. Latched: nothing flies the drone again but a restarted bridge.
- MOTORS_OFF: COMPLETE cuts the motors once (``motors_off``: ``/ardrone/reset`` or
  ``/ardrone/land``) after one hover cmd_vel. Latched.

``/uav_landing/command_applied`` is what was sent (the cmd_vel's u_q, clamped; the climb
included). ``/diagnostics`` carries two statuses at 1 Hz and at every change of state:
``driver_bridge: command`` (clamps, malformed commands, the last command's age) and
``driver_bridge: supervisor`` (state, LAND phase, reason, since when, the controller's status).

``/uav_landing/bridge_tick`` goes out after each controller status (the controller publishes
its command before its status): a geometry_msgs/TwistStamped holding the cmd_vel last sent,
stamped with the tick's time (the stamp of its command), ``frame_id`` ``reset`` or ``land`` if
the motors were cut or a land sent since the previous tick (that status's COMPLETE, or the end
of a climb), else ``cmd_vel``. A lockstep simulator waits for the tick of the period it is at and
flies the tick's own command (sim_plant ``lockstep_tick_topic``): DDS keeps no order across
topics, so a cmd_vel may arrive after the tick sent after it. Waiting for any status instead
raced the bridge's hop, and a controller whose clock lagged (its executor behind on a loaded
machine) released the plant with the ticks of earlier periods: it ran up to 0.9 s ahead.
"""

from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Twist, TwistStamped
from rclpy.node import Node
from std_msgs.msg import Empty, String

from uav_landing.drivers.ardrone import clamped_components, cmd_vel_to_command, command_to_cmd_vel
from uav_landing.drivers.params import BridgeParams
from uav_landing.drivers.supervisor import FLYING, HOVER, LAND, MOTORS_OFF, Decision, Supervisor
from uav_landing.nodes.common import (create_publisher, COMMAND_QOS, ThrottledWarner, declare_from_schema,
                                      read_params, spin_node)
from uav_landing.params import config_dir, read_ros_yaml

NAME = "driver_bridge"
PREFIX = "bridge."
# The limits must match the drone's configuration and the timer's period is fixed at start.
READ_ONLY = {"bridge.limits", "bridge.rate_hz"}
LEVELS = {FLYING: DiagnosticStatus.OK, HOVER: DiagnosticStatus.WARN, LAND: DiagnosticStatus.ERROR,
          MOTORS_OFF: DiagnosticStatus.OK}


class DriverBridge(Node):
    """Topic-mode bridge to ardrone_autonomy (or the simulated plant that speaks its topics)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NAME, **kwargs)
        values = read_ros_yaml(config_dir() / "ardrone_pioneer.yaml", NAME).get("bridge", {})
        p: BridgeParams = declare_from_schema(self, BridgeParams, PREFIX, values, READ_ONLY)
        self.params = p
        self.warner = ThrottledWarner(self.get_logger().warning)
        # Through a lambda of its own: rclpy keys a logger call's severity by its call site, which
        # would otherwise be ThrottledWarner's, shared with the warnings.
        self.state_log = ThrottledWarner(lambda text: self.get_logger().info(text))
        self.supervisor = Supervisor.from_params(p, clock=self._now)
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
        self._tick_action: str | None = None  # "reset" or "land" sent since the last tick
        self._sent = Twist()  # the cmd_vel last sent
        self._sent_key: tuple | None = None  # (state, phase, u_q) it was sent for
        self._state = (self.supervisor.state, self.supervisor.phase)
        self.create_subscription(TwistStamped, "uav_landing/command", self._on_command, COMMAND_QOS)
        self.create_subscription(String, "uav_landing/status", self._on_status, COMMAND_QOS)
        # The supervisor's next deadline (the hover at last command + command_timeout_s, the land,
        # the climb's end): a one-shot timer, re-armed whenever the deadline moves.
        self._deadline_timer = self.create_timer(1.0, self._on_deadline, autostart=False)
        self._armed_for: float | None = None
        self.create_timer(1.0 / p.rate_hz, self._resend)
        self.create_timer(1.0, self._diagnose)
        self.add_post_set_parameters_callback(self._on_params_changed)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_params_changed(self, _params) -> None:
        # Validated already (the schema's on-set callback); cached so the 50 Hz path stays cheap.
        self.params = read_params(self, BridgeParams, PREFIX)
        self.supervisor.configure_from(self.params)
        self._apply(self.supervisor.update())

    # -- inputs ------------------------------------------------------------------------------
    def _on_command(self, msg: TwistStamped) -> None:
        u_q = (msg.twist.linear.z, msg.twist.angular.x, msg.twist.angular.y, msg.twist.angular.z)
        if not all(math.isfinite(v) for v in u_q):
            # Dropped, and no heartbeat: a stream of bad commands ends in hover.
            self.malformed_count += 1
            self.warner.warn("non-finite", f"dropped a command with non-finite fields {u_q}")
            return
        self._tick_stamp = msg.header.stamp
        decision = self.supervisor.command(u_q)
        # Flying, at once, not at the next resend: up to 1/rate_hz of delay on every command is a
        # delay the controller's model does not know about.
        self._apply(decision, send=decision.state == FLYING)

    def _on_status(self, msg: String) -> None:
        self._apply(self.supervisor.status(msg.data))
        if self._tick_stamp is not None:
            tick = TwistStamped()
            tick.header.stamp, tick.header.frame_id, tick.twist = self._tick_stamp, self._tick_action or "cmd_vel", self._sent
            self.tick_pub.publish(tick)
            self._tick_action = None

    def _on_deadline(self) -> None:
        self._deadline_timer.cancel()  # one-shot; _apply re-arms it for the next deadline
        self._armed_for = None
        self._apply(self.supervisor.update())

    def _resend(self) -> None:
        self._apply(self.supervisor.update(), send=True)

    # -- outputs -----------------------------------------------------------------------------
    def _apply(self, d: Decision, send: bool = False) -> None:
        """Send what the supervisor decided: the cmd_vel first (a hover before a motors-off or land
        message), then its events; log and report a change of state; re-arm the deadline."""
        if send or (d.state, d.phase, d.u_q) != self._sent_key:
            self._send(d)
        for event in d.events:
            (self.land_pub if event == "land" else self.reset_pub).publish(Empty())
            self._tick_action = event
            self.get_logger().info(f"{d.state}: /ardrone/{event} sent ({d.reason})")
        state = (d.state, d.phase)
        if state != self._state:
            self._state = state
            text = f"{d.state}{' (' + d.phase + ')' if d.phase else ''}: {d.reason}"
            if d.state == LAND:
                self.get_logger().warning(text)
            elif d.state == MOTORS_OFF:
                self.get_logger().info(text)
            else:  # FLYING <-> HOVER: the first flying tick's hover, every stale estimate's
                self.state_log.warn("hover", text)
            self._diagnose()
        self._rearm()

    def _rearm(self) -> None:
        deadline = self.supervisor.next_deadline()
        if deadline == self._armed_for:
            return
        self._armed_for = deadline
        if deadline is None:
            self._deadline_timer.cancel()
            return
        # The timer counts from its reset, a moment after this reading: it fires at the deadline
        # or a few microseconds after, never before.
        self._deadline_timer.timer_period_ns = max(math.ceil((deadline - self._now()) * 1e9), 1000)
        self._deadline_timer.reset()

    def _send(self, d: Decision) -> None:
        now = self.get_clock().now()  # the moment it goes out: command_applied's stamp
        limits = self.params.limits
        clamped = clamped_components(d.u_q, limits)
        self.clamp_count += bool(clamped)
        self._clamped_since_report.update(clamped)
        linear, angular = command_to_cmd_vel(d.u_q, limits)
        twist = Twist()
        twist.linear.x, twist.linear.y, twist.linear.z = linear
        twist.angular.x, twist.angular.y, twist.angular.z = angular
        self.cmd_vel_pub.publish(twist)
        self._sent, self._sent_key = twist, (d.state, d.phase, d.u_q)
        applied = TwistStamped()  # what was sent, in physical units: the clamp and the climb included
        applied.header.stamp = now.to_msg()
        applied.header.frame_id = "ardrone_base_link"
        (applied.twist.linear.z, applied.twist.angular.x, applied.twist.angular.y,
         applied.twist.angular.z) = cmd_vel_to_command(linear, angular, limits)
        self.applied_pub.publish(applied)

    def _diagnose(self) -> None:
        sup = self.supervisor
        age = sup.command_age()
        missing = not age < sup.command_timeout_s
        command = DiagnosticStatus(name=f"{NAME}: command", hardware_id="ardrone")
        clamped = ", ".join(sorted(self._clamped_since_report))
        self._clamped_since_report.clear()
        command.level = DiagnosticStatus.WARN if missing or clamped else DiagnosticStatus.OK
        command.message = ("clamped " + clamped if clamped else "no fresh command" if missing else "ok")
        command.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ("last_command_age_s", f"{age:.3f}"), ("clamped_since_last_report", clamped),
            ("clamped_periods_total", self.clamp_count), ("malformed_commands", self.malformed_count))]
        state = DiagnosticStatus(name=f"{NAME}: supervisor", hardware_id="ardrone", level=LEVELS[sup.state])
        state.message = f"{sup.state}{' (' + sup.phase + ')' if sup.phase else ''}: {sup.reason}"
        state.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ("state", sup.state), ("phase", sup.phase), ("reason", sup.reason),
            ("in_state_s", f"{self._now() - sup.since:.3f}"), ("controller_status", sup.controller_status),
            ("controller_flying", str(sup.flying).lower()), ("last_status_age_s", f"{sup.status_age():.3f}"),
            ("latched", str(sup.latched).lower()))]
        array = DiagnosticArray(status=[command, state])
        array.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(array)


def main(args: list[str] | None = None) -> int:
    return spin_node(DriverBridge, args)
