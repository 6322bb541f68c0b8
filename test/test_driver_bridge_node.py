"""driver_bridge in-process: normalisation and signs on /ardrone/cmd_vel, watchdog hover, motors off once."""

import math
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist, TwistStamped
from rcl_interfaces.msg import Log
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Empty, String

from uav_landing.nodes.common import COMMAND_QOS
from uav_landing.nodes.driver_bridge import DriverBridge

from conftest import ProbeRig


class Rig(ProbeRig):
    """The bridge and a probe node that plays controller and drone, on one executor."""

    def __init__(self, context, overrides=()):
        self.bridge = DriverBridge(context=context, parameter_overrides=list(overrides))
        self.probe = Node("bridge_probe", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.bridge)
        self.executor.add_node(self.probe)
        self.cmd_vel: list[tuple[float, Twist]] = []
        self.applied: list[TwistStamped] = []
        self.resets, self.lands, self.diagnostics, self.logs = [], [], [], []
        p = self.probe
        p.create_subscription(Twist, "/ardrone/cmd_vel", lambda m: self.cmd_vel.append((time.monotonic(), m)), COMMAND_QOS)
        p.create_subscription(TwistStamped, "/uav_landing/command_applied", self.applied.append, COMMAND_QOS)
        p.create_subscription(Empty, "/ardrone/reset", self.resets.append, COMMAND_QOS)
        p.create_subscription(Empty, "/ardrone/land", self.lands.append, COMMAND_QOS)
        p.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, COMMAND_QOS)
        p.create_subscription(Log, "/rosout", self.logs.append, 100)
        self.command_pub = p.create_publisher(TwistStamped, "/uav_landing/command", COMMAND_QOS)
        self.status_pub = p.create_publisher(String, "/uav_landing/status", COMMAND_QOS)

    def ready(self):
        """Both directions matched and the bridge already sending: nothing published is lost."""
        return self.spin_until(lambda: self.command_pub.get_subscription_count() > 0
                               and self.status_pub.get_subscription_count() > 0
                               and self.bridge.cmd_vel_pub.get_subscription_count() > 0
                               and self.bridge.reset_pub.get_subscription_count() > 0
                               and self.bridge.land_pub.get_subscription_count() > 0
                               and len(self.cmd_vel) > 0)

    def spin_for(self, seconds):
        self.spin_until(lambda: False, seconds)

    def command(self, zdot=0.0, phi=0.0, theta=0.0, r=0.0):
        msg = TwistStamped()
        msg.header.stamp = self.probe.get_clock().now().to_msg()
        msg.twist.linear.z, msg.twist.angular.x, msg.twist.angular.y, msg.twist.angular.z = zdot, phi, theta, r
        self.command_pub.publish(msg)

    def status(self, text):
        self.status_pub.publish(String(data=text))



@pytest.fixture
def rig(context):
    r = Rig(context)
    yield r
    r.close()


def last_cmd(rig):
    return rig.cmd_vel[-1][1]


def is_hover(t: Twist):
    return all(v == 0.0 for v in (t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z))


def commanded(t: Twist, theta):
    return abs(t.linear.x - theta / 0.35) < 1e-9


def test_commands_are_normalised_with_ardrone_autonomy_signs(rig):
    assert rig.ready()
    assert is_hover(last_cmd(rig))  # nothing commanded yet: hover
    rig.command(zdot=0.5, phi=0.1, theta=0.2, r=1.0)
    assert rig.spin_until(lambda: commanded(last_cmd(rig), 0.2))
    t = last_cmd(rig)
    assert t.linear.x == pytest.approx(0.2 / 0.35)   # nose down = forward
    assert t.linear.y == pytest.approx(-0.1 / 0.35)  # right roll = negative linear.y
    assert t.linear.z == pytest.approx(0.5)
    assert t.angular.z == pytest.approx(1.0 / 3.49)
    assert rig.spin_until(lambda: rig.applied and rig.applied[-1].twist.angular.y != 0.0)
    a = rig.applied[-1].twist
    assert (a.linear.z, a.angular.x, a.angular.y, a.angular.z) == pytest.approx((0.5, 0.1, 0.2, 1.0))


def test_clamped_command_is_reported_as_applied(rig):
    assert rig.ready()
    rig.command(theta=0.6)
    assert rig.spin_until(lambda: rig.applied and rig.applied[-1].twist.angular.y > 0.0)
    assert last_cmd(rig).linear.x == 1.0
    assert rig.applied[-1].twist.angular.y == pytest.approx(0.35)
    assert rig.spin_until(lambda: any(s.message.startswith("clamped") for d in rig.diagnostics for s in d.status))


def test_stale_command_gives_hover_within_the_timeout(rig):
    assert rig.ready()
    rig.command(theta=0.1)
    sent = time.monotonic()
    assert rig.spin_until(lambda: commanded(last_cmd(rig), 0.1))
    assert rig.spin_until(lambda: is_hover(last_cmd(rig)), 1.0)
    hover_at = next(t for t, m in rig.cmd_vel if t > sent and is_hover(m))
    # command_timeout_s (0.3) plus one timer period (0.02), with a little slack for the executor.
    assert 0.25 < hover_at - sent < 0.3 + 0.02 + 0.05


def test_nan_command_gives_hover_and_a_warning(rig):
    assert rig.ready()
    rig.command(theta=0.1)
    assert rig.spin_until(lambda: commanded(last_cmd(rig), 0.1))
    for _ in range(20):  # a stream of NaN: every one dropped, so the watchdog runs out
        rig.command(theta=math.nan)
        rig.spin_for(0.02)
    assert is_hover(last_cmd(rig))
    assert rig.bridge.malformed_count == 20
    assert rig.spin_until(lambda: any(log.level == Log.WARN and "non-finite" in log.msg for log in rig.logs))
    assert sum("non-finite" in log.msg for log in rig.logs) == 1  # throttled


def test_complete_cuts_the_motors_exactly_once(rig):
    assert rig.ready()
    rig.command(theta=0.1)
    assert rig.spin_until(lambda: commanded(last_cmd(rig), 0.1))
    for _ in range(3):  # the controller repeats its status every period
        rig.status("COMPLETE")
        rig.command(theta=0.1)
    assert rig.spin_until(lambda: rig.resets)
    rig.spin_for(0.2)
    assert len(rig.resets) == 1 and not rig.lands
    assert is_hover(last_cmd(rig))  # latched: commands after COMPLETE are not flown


def test_abort_hovers_then_lands(rig):
    assert rig.ready()
    rig.command(theta=0.1)
    assert rig.spin_until(lambda: commanded(last_cmd(rig), 0.1))
    rig.status("ABORT")
    assert rig.spin_until(lambda: rig.lands)
    rig.spin_for(0.1)
    assert len(rig.lands) == 1 and not rig.resets and is_hover(last_cmd(rig))
    rig.status("APPROACH")  # a new manoeuvre re-arms the bridge
    rig.spin_for(0.05)
    rig.command(theta=0.1)
    assert rig.spin_until(lambda: commanded(last_cmd(rig), 0.1))


def test_motors_off_by_land_and_live_timeout_change(rig):
    b = rig.bridge
    assert rig.ready()
    assert all(r.successful for r in b.set_parameters([Parameter("bridge.motors_off", value="land"),
                                                      Parameter("bridge.command_timeout_s", value=0.5)]))
    assert b.watchdog.timeout_s == 0.5
    [refused] = b.set_parameters([Parameter("bridge.limits.euler_angle_max", value=0.21)])
    assert not refused.successful and "read-only" in refused.reason
    rig.status("COMPLETE")
    assert rig.spin_until(lambda: rig.lands)
    assert not rig.resets


def test_each_status_is_relayed_as_a_tick_carrying_that_ticks_cmd_vel(rig):
    """What a lockstep simulator waits for: after the controller's status, the cmd_vel the
    bridge sent for that tick, stamped with the tick's time (the command's stamp), in one
    message: DDS keeps no order across topics, so a separate cmd_vel may arrive after it."""
    got = []
    rig.probe.create_subscription(TwistStamped, "/uav_landing/bridge_tick", got.append, COMMAND_QOS)
    assert rig.ready() and rig.spin_until(lambda: rig.bridge.tick_pub.get_subscription_count() > 0)
    rig.status("IDLE")
    rig.spin_for(0.1)
    assert got == []  # no command yet: no tick time to relay
    theta_max = rig.bridge.params.limits.euler_angle_max
    for theta in (0.1, -0.2):
        msg = TwistStamped()
        msg.header.stamp.sec, msg.header.stamp.nanosec = 7, int(theta * 1e9) % 1_000_000_000
        msg.twist.angular.y = theta
        rig.command_pub.publish(msg)
        rig.status("APPROACH")
        assert rig.spin_until(lambda: len(got) > 0 and got[-1].header.stamp.nanosec == msg.header.stamp.nanosec)
        tick = got[-1]
        assert tick.header.stamp.sec == 7 and tick.header.frame_id == "cmd_vel"
        assert tick.twist.linear.x == pytest.approx(theta / theta_max)  # the normalised pitch sent
        assert rig.spin_until(lambda: commanded(last_cmd(rig), theta))  # as the cmd_vel said
    rig.status("COMPLETE")
    assert rig.spin_until(lambda: got[-1].header.frame_id == "reset")
    assert is_hover(got[-1].twist) and rig.spin_until(lambda: rig.resets)
