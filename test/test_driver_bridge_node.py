"""driver_bridge in-process: normalisation and signs on /ardrone/cmd_vel, the watchdog's hover on time,
the supervisor's climb and land when the controller is lost, motors off once, landing latched."""

import math
import re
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


# Shorter than the defaults, binary-exact, so the supervisor's sequences run in a second or so.
LOST_S, CLIMB_S, CLIMB_MPS = 0.5, 0.375, 0.25


@pytest.fixture
def fast_rig(context):
    r = Rig(context, [Parameter("bridge.lost_timeout_s", value=LOST_S), Parameter("bridge.climb_s", value=CLIMB_S),
                      Parameter("bridge.climb_speed_mps", value=CLIMB_MPS)])
    yield r
    r.close()


def last_cmd(rig):
    return rig.cmd_vel[-1][1]


def is_hover(t: Twist):
    return all(v == 0.0 for v in (t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z))


def commanded(t: Twist, theta):
    return abs(t.linear.x - theta / 0.35) < 1e-9


def is_climb(t: Twist, speed=CLIMB_MPS):
    """Straight up at ``speed`` (control_vz_max 1.0 m/s), level, no yaw."""
    return (t.linear.z == pytest.approx(speed / 1.0) and t.linear.x == t.linear.y == 0.0
            and t.angular.x == t.angular.y == t.angular.z == 0.0)


def supervisor_status(rig):
    """The newest /diagnostics status of the bridge's supervisor, or None."""
    found = [s for d in rig.diagnostics for s in d.status if s.name == "driver_bridge: supervisor"]
    return found[-1] if found else None


def values(status):
    return {kv.key: kv.value for kv in status.values}


def fly(rig, status="LANDING", theta=0.1):
    """The controller flying: a command, then its status, as each tick sends them."""
    rig.command(theta=theta)
    rig.status(status)
    assert rig.spin_until(lambda: commanded(last_cmd(rig), theta) and rig.bridge.supervisor.flying)


def stamp(msg):
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def hover_delay(rig, theta=0.1):
    """One command, then none: (at the bridge, end to end) seconds to the hover after it.

    At the bridge: from the command's arrival to the hover going out, both from the stamps of
    /uav_landing/command_applied (the bridge's clock, the wall clock here: the forwarded command,
    then the first hover). End to end: from the probe's publication to its receiving the hover
    cmd_vel, which adds both hops through the one executor the rig shares with the bridge."""
    n, m = len(rig.cmd_vel), len(rig.applied)
    sent = time.monotonic()
    rig.command(theta=theta)
    assert rig.spin_until(lambda: any(commanded(c, theta) for _, c in rig.cmd_vel[n:]))
    assert rig.spin_until(lambda: is_hover(last_cmd(rig)) and rig.applied[-1].twist.angular.y == 0.0, 1.0)
    first = next(i for i in range(n, len(rig.cmd_vel)) if commanded(rig.cmd_vel[i][1], theta))
    end_to_end = next(t for t, c in rig.cmd_vel[first:] if is_hover(c)) - sent
    applied = rig.applied[m:]
    i = next(i for i, a in enumerate(applied) if a.twist.angular.y == pytest.approx(theta))
    hover = next(a for a in applied[i:] if a.twist.angular.y == 0.0)
    return stamp(hover) - stamp(applied[i]), end_to_end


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


def test_stale_command_gives_hover_on_time(rig):
    """The watchdog is a one-shot timer armed at each command, not a check at each 50 Hz resend
    (which hovered 302-318 ms after the last command, median 312): on the wall clock, within the
    timeout + 20 ms, the median within + 5 ms (benchmarks/bench_watchdog.py: 20 repeats, worst
    0.6-2 ms late at the bridge). One repeat of the five may be an outlier: at a load average of 7
    on two cores one sample in 30 came 97 ms late, the process starved of CPU."""
    assert rig.ready()
    assert not rig.bridge.get_parameter("use_sim_time").value
    delays = [hover_delay(rig, theta) for theta in (0.1, 0.2, 0.1, 0.2, 0.1)]
    at_bridge, end_to_end = (sorted(d) for d in zip(*delays))
    assert all(d > 0.3 - 0.001 for d in at_bridge), delays  # never early
    assert at_bridge[-2] <= 0.3 + 0.020 and at_bridge[2] <= 0.3 + 0.005, delays
    assert end_to_end[2] <= 0.3 + 0.020, delays  # the median, both hops through the rig's one executor
    assert rig.bridge.supervisor.state == "HOVER" and not rig.lands  # no flight: no land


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
    assert rig.spin_until(lambda: supervisor_status(rig) is not None
                          and values(supervisor_status(rig))["state"] == "MOTORS_OFF")
    assert "motors off by reset" in supervisor_status(rig).message


def test_abort_climbs_then_lands_and_stays_landed(fast_rig):
    rig = fast_rig
    ticks = []
    rig.probe.create_subscription(TwistStamped, "/uav_landing/bridge_tick", ticks.append, COMMAND_QOS)
    assert rig.ready() and rig.spin_until(lambda: rig.bridge.tick_pub.get_subscription_count() > 0)
    fly(rig, "APPROACH")
    n = len(rig.cmd_vel)
    rig.status("ABORT")
    assert rig.spin_until(lambda: ticks and ticks[-1].header.frame_id == "cmd_vel" and is_climb(ticks[-1].twist))
    assert rig.spin_until(lambda: rig.lands)
    for action in ("land", "cmd_vel"):  # the land goes with the controller's next tick, once
        k = len(ticks)
        rig.status("ABORT")
        assert rig.spin_until(lambda: len(ticks) > k)
        assert ticks[-1].header.frame_id == action and is_hover(ticks[-1].twist)
    rig.spin_for(0.1)
    # the flown command (resent until the ABORT arrived), then the climb until the land, then hover
    kinds = "".join("f" if commanded(m, 0.1) else "c" if is_climb(m) else "h" if is_hover(m) else "?"
                    for _, m in rig.cmd_vel[n:])
    assert re.fullmatch(r"f*c{%d,}h+" % int(0.8 * CLIMB_S * 50), kinds), kinds
    assert len(rig.lands) == 1 and not rig.resets and is_hover(last_cmd(rig))
    assert rig.bridge.supervisor.reason == "controller ABORT"
    rig.status("APPROACH")  # latched: no new manoeuvre flies the drone again
    rig.spin_for(0.05)
    rig.command(theta=0.1)
    rig.spin_for(0.2)
    assert all(is_hover(m) for _, m in rig.cmd_vel[-5:]) and len(rig.lands) == 1


def test_commands_stop_in_flight_hover_on_time_then_climb_then_land(fast_rig):
    """The controller killed in flight: hover at the command timeout, then after lost_timeout_s
    the climb, then /ardrone/land; command_applied says what went out all along."""
    rig = fast_rig
    assert rig.ready()
    fly(rig)
    sent = time.monotonic()
    rig.command(theta=0.2)
    rig.status("LANDING")
    assert rig.spin_until(lambda: rig.lands, 3.0)
    land_at = time.monotonic()
    after = [(t - sent, m) for t, m in rig.cmd_vel if t > sent]
    first = next(i for i, (_, m) in enumerate(after) if commanded(m, 0.2))
    hover_at = next(t for t, m in after[first:] if is_hover(m))
    climb_at = next(t for t, m in after if is_climb(m))
    # end to end, so with both hops (the watchdog's own figure is the test above's)
    assert 0.3 - 0.001 < hover_at <= 0.3 + 0.050
    assert all(is_hover(m) for t, m in after if hover_at <= t < climb_at)
    assert 0.3 + LOST_S - 0.001 < climb_at <= 0.3 + LOST_S + 0.050
    assert 0.3 + LOST_S + CLIMB_S - 0.001 < land_at - sent <= 0.3 + LOST_S + CLIMB_S + 0.080
    rig.spin_for(0.05)
    assert is_hover(last_cmd(rig)) and len(rig.lands) == 1 and not rig.resets
    applied = [a.twist.linear.z for a in rig.applied]
    assert CLIMB_MPS in applied and applied[-1] == 0.0  # the climb, as sent, then hover
    status = supervisor_status(rig)
    assert status is not None and values(status)["state"] == "LAND" and values(status)["phase"] == "land"
    reason = values(status)["reason"]
    assert reason.startswith("lost, hovering for 0.5 s: ") and "commands missing" in reason
    assert status.level == status.ERROR
    rig.command(theta=0.1)  # a fresh command after LAND does not fly
    rig.status("LANDING")
    rig.spin_for(0.1)
    assert is_hover(last_cmd(rig)) and len(rig.lands) == 1


def test_status_silent_in_flight_lands(fast_rig):
    rig = fast_rig
    assert rig.ready()
    fly(rig)
    start = time.monotonic()
    while not rig.lands and time.monotonic() - start < 3.0:  # commands, and no status
        rig.command(theta=0.1)
        rig.spin_for(0.08)
    assert rig.lands
    assert 0.3 + LOST_S + CLIMB_S - 0.01 < time.monotonic() - start < 0.3 + LOST_S + CLIMB_S + 0.2
    assert "status silent" in rig.bridge.supervisor.reason


def test_the_controller_hovering_in_flight_lands(fast_rig):
    """An estimator lost: the controller sends its own hover and keeps saying LANDING."""
    rig = fast_rig
    assert rig.ready()
    fly(rig)
    start = time.monotonic()
    while not rig.lands and time.monotonic() - start < 3.0:
        rig.command()  # all zero
        rig.status("LANDING")
        rig.spin_for(0.08)
    assert rig.lands and "the controller hovers in LANDING" in rig.bridge.supervisor.reason
    assert LOST_S + CLIMB_S - 0.01 < time.monotonic() - start < LOST_S + CLIMB_S + 0.2


def test_no_land_before_the_controller_flies(fast_rig):
    """The hold before ~/start: a hover never escalates (the controller's cold solve blocks it)."""
    rig = fast_rig
    assert rig.ready()
    rig.command(theta=0.1)
    rig.status("IDLE")
    rig.spin_for(0.3 + LOST_S + CLIMB_S + 0.2)
    assert not rig.lands and is_hover(last_cmd(rig)) and rig.bridge.supervisor.state == "HOVER"
    status = supervisor_status(rig)
    assert status is not None and values(status)["state"] == "HOVER" and values(status)["controller_status"] == "IDLE"
    fly(rig)  # and it flies again


def test_motors_off_by_land_and_live_timeout_change(rig):
    b = rig.bridge
    assert rig.ready()
    assert all(r.successful for r in b.set_parameters([Parameter("bridge.motors_off", value="land"),
                                                      Parameter("bridge.command_timeout_s", value=0.5)]))
    assert b.supervisor.command_timeout_s == 0.5 and b.supervisor.motors_off == "land"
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
