"""nmpc_controller in-process: fake estimates of the paper's geometry in, commands and status out.

Sim time (the probe publishes /clock), solvers interpreted (mpc.solver.jit := false).
"""

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry, Path
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Int32, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from test_nmpc import paper_like_start
from uav_landing.geometry import euler_to_R
from uav_landing.nodes.common import COMMAND_QOS, SENSOR_QOS
from uav_landing.nodes.nmpc_controller import NmpcControllerNode, platform_state_of, quad_state_of
from uav_landing.nodes.platform_estimator import quaternion_xyzw

T0 = 50.0

from conftest import ProbeRig


def set_stamp(stamp, t):
    stamp.sec, stamp.nanosec = divmod(round(t * 1e9), 1_000_000_000)


def odom(t, x):
    """An Odometry of a 12-state (pose in odom, twist in the body frame)."""
    msg = Odometry()
    set_stamp(msg.header.stamp, t)
    R = euler_to_R(x[6:9])
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y, p.z = (float(v) for v in x[0:3])
    o.x, o.y, o.z, o.w = quaternion_xyzw(R)
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    lin.x, lin.y, lin.z = (float(v) for v in R.T @ x[3:6])
    ang.x, ang.y, ang.z = (float(v) for v in x[9:12])
    return msg


def platform_msgs(t, x_m, u_m, input_std=(0.01, 0.01)):
    s = odom(t, x_m)
    cov = [0.0] * 36
    cov[0], cov[35] = input_std[0] ** 2, input_std[1] ** 2
    s.twist.covariance = cov
    s.twist.twist.linear.x, s.twist.twist.linear.y, s.twist.twist.linear.z = float(u_m[0]), 0.0, 0.0
    s.twist.twist.angular.x, s.twist.twist.angular.y, s.twist.twist.angular.z = 0.0, 0.0, float(u_m[1])
    i = TwistStamped()
    set_stamp(i.header.stamp, t)
    i.twist.linear.x, i.twist.angular.z = float(u_m[0]), float(u_m[1])
    return s, i


class Rig(ProbeRig):
    def __init__(self, context, background=False):
        # The probe steps sim time one period at a time, faster or slower than a solve: each tick
        # solves before the next (solve_in_background false) unless a test is about that.
        self.node = NmpcControllerNode(context=context, parameter_overrides=[
            Parameter("use_sim_time", Parameter.Type.BOOL, True),
            Parameter("mpc.solver.jit", Parameter.Type.BOOL, False),
            Parameter("solve_in_background", Parameter.Type.BOOL, background)])
        self.probe = p = Node("nmpc_probe", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(p)
        self.cmds, self.status, self.horizon, self.plans, self.diags = [], [], [], [], []
        p.create_subscription(TwistStamped, "/uav_landing/command", self.cmds.append, COMMAND_QOS)
        p.create_subscription(String, "/uav_landing/status", lambda m: self.status.append(m.data), COMMAND_QOS)
        p.create_subscription(Int32, "/uav_landing/horizon", lambda m: self.horizon.append(m.data), COMMAND_QOS)
        p.create_subscription(Path, "/uav_landing/plan", self.plans.append, COMMAND_QOS)
        p.create_subscription(DiagnosticArray, "/diagnostics", self.diags.append, COMMAND_QOS)
        self.markers = []
        p.create_subscription(MarkerArray, "/uav_landing/markers", self.markers.append, COMMAND_QOS)
        self.clock_pub = p.create_publisher(Clock, "/clock", 10)
        self.quad_pub = p.create_publisher(Odometry, "/uav_landing/quad_state", SENSOR_QOS)
        self.plat_pub = p.create_publisher(Odometry, "/uav_landing/platform_state", COMMAND_QOS)
        self.input_pub = p.create_publisher(TwistStamped, "/uav_landing/platform_input", COMMAND_QOS)
        self.start = p.create_client(Trigger, "/nmpc_controller/start")
        self.abort = p.create_client(Trigger, "/nmpc_controller/abort")
        self.t = T0
        x_q, x_m, u_m = paper_like_start(self.node.controller)
        self.x_q, self.x_m, self.u_m = x_q, x_m, u_m
        assert self.spin_until(lambda: all(pub.get_subscription_count() > 0 for pub in (
            self.clock_pub, self.quad_pub, self.plat_pub, self.input_pub)) and self.start.service_is_ready()
            and self.node.cmd_pub.get_subscription_count() > 0 and self.node.status_pub.get_subscription_count() > 0)
        self.set_time(T0)

    def set_time(self, t):
        self.t = t
        msg = Clock()
        set_stamp(msg.clock, t)
        self.clock_pub.publish(msg)
        assert self.spin_until(lambda: self.node.get_clock().now().nanoseconds >= round(t * 1e9))

    def publish_estimates(self, quad=None, input_std=(0.01, 0.01)):
        n = dict(self.node.dropped), {s: v[0] for s, v in self.node.est.items()}
        self.quad_pub.publish(quad or odom(self.t, self.x_q))
        s, i = platform_msgs(self.t, self.x_m, self.u_m, input_std)
        self.plat_pub.publish(s)
        self.input_pub.publish(i)
        # each stream either stored (stamp = now) or dropped
        assert self.spin_until(lambda: all(
            self.node.dropped[k] > n[0][k] or (k in self.node.est and self.node.est[k][0] >= self.t - 1e-9)
            for k in ("quad_state", "platform_state", "platform_input")))

    def periods(self, k, estimates=True):
        """k control periods of sim time, with fresh estimates at each unless told otherwise."""
        dt = self.node.model.dt
        for _ in range(k):
            if estimates:
                self.publish_estimates()
            n = len(self.status)
            self.set_time(self.t + dt)
            assert self.spin_until(lambda: len(self.status) > n and len(self.cmds) > 0)

    def call(self, client):
        future = client.call_async(Trigger.Request())
        assert self.spin_until(future.done, timeout_s=10.0)
        return future.result()


@pytest.fixture
def rig(context):
    r = Rig(context)
    yield r
    r.close()


def cmd_vector(msg):
    t = msg.twist
    return np.array([t.linear.z, t.angular.x, t.angular.y, t.angular.z])


def test_conversions_round_trip(rig):
    x_q = rig.x_q.copy()
    x_q[6:12] = [0.05, -0.1, 0.3, 0.01, 0.02, -0.03]
    x_q[3:6] = [0.3, -0.1, 0.05]
    assert np.allclose(quad_state_of(odom(1.0, x_q)), x_q, atol=1e-9)
    s, _ = platform_msgs(1.0, rig.x_m, rig.u_m)
    assert np.allclose(platform_state_of(s), rig.x_m, atol=1e-9)


def test_start_refused_without_estimates_then_flies(rig):
    assert rig.node.get_parameter("mpc.solver.jit").value is False
    rig.periods(2, estimates=False)
    assert rig.status[-1] == "IDLE" and np.all(cmd_vector(rig.cmds[-1]) == 0.0)
    assert "missing" in rig.diags[-1].status[0].message
    res = rig.call(rig.start)
    assert not res.success and "missing" in res.message
    rig.publish_estimates()
    res = rig.call(rig.start)
    assert res.success, res.message
    rig.periods(4)
    assert rig.status[-1] in ("APPROACH", "LANDING")
    u = cmd_vector(rig.cmds[-1])
    bounds = rig.node.controller.u_B
    assert np.any(u != 0.0) and np.all(np.abs(u) <= bounds + 1e-9)
    assert 1 <= rig.horizon[-1] <= rig.node.K_max and len(rig.plans[-1].poses) == rig.horizon[-1] + 1
    assert rig.plans[-1].header.frame_id == "odom"
    # estimates stop: hover, with the reason, still in flight
    rig.periods(6, estimates=False)
    assert np.all(cmd_vector(rig.cmds[-1]) == 0.0)
    assert "stale" in rig.diags[-1].status[0].message and rig.status[-1] in ("APPROACH", "LANDING")
    # abort
    res = rig.call(rig.abort)
    assert res.success
    rig.periods(2)
    assert rig.status[-1] == "ABORT" and np.all(cmd_vector(rig.cmds[-1]) == 0.0)


def test_nan_estimate_is_dropped(rig):
    bad = odom(rig.t, rig.x_q)
    bad.pose.pose.position.x = math.nan
    rig.publish_estimates(quad=bad)
    assert rig.node.dropped["quad_state"] == 1 and "quad_state" not in rig.node.est
    res = rig.call(rig.start)
    assert not res.success and "quad_state missing" in res.message
    rig.publish_estimates()
    assert rig.call(rig.start).success
    rig.periods(2)
    bad = odom(rig.t, rig.x_q)
    bad.twist.twist.angular.y = math.inf
    rig.publish_estimates(quad=bad)
    assert rig.node.dropped["quad_state"] == 2 and np.all(np.isfinite(rig.node.est["quad_state"][1]))
    rig.periods(2)
    assert rig.status[-1] in ("APPROACH", "LANDING")


def test_each_command_is_what_the_previous_period_planned(rig):
    """The OCP fixes u_q(0) to the command flying this period, so a tick sends the previous
    tick's u_q(1), before it solves; the first flying tick has no plan yet and hovers."""
    rig.publish_estimates()
    assert rig.call(rig.start).success
    sent, planned = [], []
    for _ in range(4):
        n = len(rig.cmds)
        rig.periods(1)
        assert rig.spin_until(lambda: len(rig.cmds) > n)
        sent.append(cmd_vector(rig.cmds[n]))
        planned.append(np.asarray(rig.node.last.u_q, dtype=float))
        # what the solve took as u_q(0) is what went out
        np.testing.assert_allclose(rig.node.sent, sent[-1])
    assert np.all(sent[0] == 0.0)
    assert np.any(planned[0] != 0.0)  # the approach does command something
    for k in range(1, 4):
        np.testing.assert_allclose(sent[k], planned[k - 1], atol=1e-9)


def test_rviz_markers_follow_the_estimates_and_the_plan(rig):
    rig.periods(1, estimates=False)
    assert rig.markers == []  # nothing to draw without estimates
    rig.publish_estimates()
    assert rig.call(rig.start).success
    rig.periods(2)
    assert rig.spin_until(lambda: len(rig.markers) >= 2)
    by_ns = {m.ns: m for m in rig.markers[-1].markers}
    assert set(by_ns) == {"plan", "platform", "camera", "hull"}
    hull = by_ns["hull"].pose.position
    np.testing.assert_allclose([hull.x, hull.y, hull.z], rig.x_q[0:3], atol=1e-6)
    assert len(by_ns["plan"].points) == rig.horizon[-1] + 1


def _set(rig, name, value):
    return rig.set_parameter(rig.probe, "nmpc_controller", name, value)


def test_live_tuning_through_set_parameters(rig):
    rig.publish_estimates()
    assert rig.call(rig.start).success
    rig.periods(3)
    assert np.max(np.abs([cmd_vector(m)[1] for m in rig.cmds[-2:]])) > 0.1  # the approach rolls hard
    # an accepted change: a tighter roll bound holds from the next period on
    res = _set(rig, "model.input_bounds.phi_B", 0.1)
    assert res.successful, res.reason
    n = len(rig.cmds)
    rig.periods(4)
    phis = [cmd_vector(m)[1] for m in rig.cmds[n + 1:]]  # the first was planned before the change
    assert phis and np.all(np.abs(phis) <= 0.1 + 1e-9), phis
    assert rig.node.controller.terms.weight_vector()[25] == 0.1  # the NLPs read the new u_B
    # a weight reaches the NLPs too
    assert _set(rig, "mpc.weights.Q_lambda", 5000.0).successful
    assert rig.node.controller.terms.mpc.weights.Q_lambda == 5000.0
    # refused, with the reason, and nothing changes
    res = _set(rig, "model.input_bounds.phi_B", -0.2)
    assert not res.successful and "phi_B" in res.reason and "0.01" in res.reason
    res = _set(rig, "mpc.horizon.K_max", 5)
    assert not res.successful and "read-only" in res.reason
    assert rig.node.get_parameter("model.input_bounds.phi_B").value == 0.1
    assert rig.node.controller.mpc.horizon.K_max == 16
    # the command latency is live, but must end within its period (model.dt = 0.08 s)
    assert _set(rig, "model.latency.command_s", 0.03).successful
    assert rig.node.controller.model.latency.command_s == 0.03
    res = _set(rig, "model.latency.command_s", 0.08)
    assert not res.successful and "model.latency.command_s" in res.reason and "model.dt" in res.reason
    assert rig.node.controller.model.latency.command_s == 0.03
    # the sensors' latencies are the estimators' and the plant's, not the controller's to change
    res = _set(rig, "model.latency.camera_s", 0.2)
    assert not res.successful and "read-only" in res.reason


def test_start_waits_for_the_robots_motion_to_settle(rig):
    """A landing flown on a barely initialised robot velocity coasts through the marker loss with it."""
    rig.publish_estimates(input_std=(0.3, 0.02))  # as the platform UKF's first outputs
    res = rig.call(rig.start)
    assert not res.success and "platform motion not settled" in res.message and "0.300" in res.message
    rig.publish_estimates(input_std=(0.05, 0.04))  # settled
    res = rig.call(rig.start)
    assert res.success, res.message


# -- failing safe: lost sensors behind an estimate, stamps from another clock, absurd values --------


def test_sensors_that_stop_while_commands_go_on_make_it_hover_within_the_stale_limit(context):
    """The review's finding, through quad_estimator: IMU, altitude and velocity stop while the
    bridge's command_applied goes on. The commands used to move UKF 1's clock, quad_state stayed
    milliseconds old and the controller flew on dead reckoning. Its stamp is its measurements'
    now: the controller hovers within stale_timeout_s and one period of the last sample."""
    from sensor_msgs.msg import Imu, Range

    from test_quad_estimator_node import imu_msg, range_msg, velocity_msg
    from uav_landing.nodes.quad_estimator import QuadEstimatorNode

    rig = Rig(context)
    est = QuadEstimatorNode(context=context, parameter_overrides=[Parameter("use_sim_time", value=True)])
    rig.executor.add_node(est)
    try:
        p = rig.probe
        imu_pub = p.create_publisher(Imu, "/ardrone/imu", SENSOR_QOS)
        range_pub = p.create_publisher(Range, "/ardrone/altitude", SENSOR_QOS)
        vel_pub = p.create_publisher(TwistStamped, "/ardrone/velocity", SENSOR_QOS)
        applied = p.create_publisher(TwistStamped, "/uav_landing/command_applied", COMMAND_QOS)
        p.create_subscription(TwistStamped, "/uav_landing/command", applied.publish, COMMAND_QOS)  # the bridge
        assert rig.spin_until(lambda: all(x.get_subscription_count() > 0 for x in (imu_pub, range_pub, vel_pub,
                                                                                   applied)))
        # UKF 1 starts at (0, 0, range): the robot placed so that this is the paper's start
        x_m = rig.x_m.copy()
        x_m[0:2] -= rig.x_q[0:2]
        height = float(rig.x_q[2])
        level = [0.0, 0.0, 0.0, 1.0]
        dt = rig.node.model.dt
        limit = rig.node.get_parameter("stale_timeout_s").value

        def step(t, sensors=True):
            rig.set_time(t)
            if sensors:
                n = est.received["imu"]
                if not est.received["altitude"] or round((t - T0) / 0.01) % 5 == 0:
                    range_pub.publish(range_msg(t, height))
                    vel_pub.publish(velocity_msg(t, [0.0, 0.0, 0.0]))
                imu_pub.publish(imu_msg(t, level, [0.0, 0.0, 0.0]))
                assert rig.spin_until(lambda: est.received["imu"] > n)
            s, i = platform_msgs(t, x_m, rig.u_m)
            rig.plat_pub.publish(s)
            rig.input_pub.publish(i)
            rig.spin_until(lambda: False, 0.003)

        t = T0
        for k in range(1, 41):  # 0.4 s of sensors before the start
            t = T0 + 0.01 * k
            step(t)
        assert est.ukf is not None and est.ukf.state[2] == pytest.approx(height, abs=0.05)
        res = rig.call(rig.start)
        assert res.success, res.message
        for _ in range(48):  # 0.48 s of flight on fresh measurements
            t += 0.01
            step(t)
        flown = [m for m in rig.cmds if stamp_of(m) > T0 + 0.4]
        assert any(np.any(cmd_vector(m) != 0.0) for m in flown)  # it does fly
        t_stop = t
        n_cmds = len(rig.cmds)
        for _ in range(60):  # the sensors stop; commands and the platform estimate go on
            t += 0.01
            step(t, sensors=False)
        after = rig.cmds[n_cmds:]
        hover = [stamp_of(m) for m in after if np.all(cmd_vector(m) == 0.0)]
        assert hover, [cmd_vector(m) for m in after]
        first = min(hover)
        assert limit < first - t_stop <= limit + dt + 1e-6, (first - t_stop)
        assert all(s in hover for s in (stamp_of(m) for m in after) if s >= first)  # and it stays there
        assert est.ukf.t > t_stop + limit  # the commands did move UKF 1's model on (until the hover repeats)
        assert rig.status[-1] in ("APPROACH", "LANDING")  # hovering in flight, ready to resume
        message = rig.diags[-1].status[0].message
        assert "stale" in message and "quad_state" in message and "platform_state" not in message
    finally:
        rig.executor.remove_node(est)
        est.destroy_node()
        rig.close()


def stamp_of(msg):
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def test_a_stamp_far_ahead_is_dropped_and_the_controller_goes_on(rig):
    import time

    rig.publish_estimates()
    kept = rig.node.est["quad_state"][0]
    start = time.monotonic()
    rig.quad_pub.publish(odom(rig.t + 1e5, rig.x_q))
    assert rig.spin_until(lambda: rig.node.dropped["quad_state"] == 1, timeout_s=1.0)
    rig.quad_pub.publish(odom(time.time(), rig.x_q))  # the wall clock's stamps on sim time
    assert rig.spin_until(lambda: rig.node.dropped["quad_state"] == 2, timeout_s=1.0)
    assert rig.node.est["quad_state"][0] == kept
    n = len(rig.status)
    rig.set_time(rig.t + rig.node.model.dt)
    assert rig.spin_until(lambda: len(rig.status) > n, timeout_s=1.0) and time.monotonic() - start < 1.5
    assert rig.call(rig.start).success  # the good estimates were kept


def test_absurd_values_in_an_estimate_are_dropped_and_it_goes_on(rig):
    bad = odom(rig.t, rig.x_q)
    o = bad.pose.pose.orientation
    o.x, o.y, o.z, o.w = 1e200, 0.0, 0.0, 1.0
    assert quad_state_of(bad) == "quaternion norm 1e+200 outside [0.5, 2]"
    rig.quad_pub.publish(bad)
    bad = odom(rig.t, rig.x_q)
    bad.twist.twist.angular.x = 1e300
    assert "beyond 50 rad/s" in quad_state_of(bad)
    rig.quad_pub.publish(bad)
    bad = odom(rig.t, rig.x_q)
    bad.pose.pose.position.y = 1e5
    rig.quad_pub.publish(bad)
    assert rig.spin_until(lambda: rig.node.dropped["quad_state"] == 3)
    assert "quad_state" not in rig.node.est
    s, i = platform_msgs(rig.t, rig.x_m, [1e300, 0.0])
    assert "v of 1e+300 m/s" in platform_state_of(s)
    rig.plat_pub.publish(s)
    rig.input_pub.publish(i)
    assert rig.spin_until(lambda: rig.node.dropped["platform_state"] == 1 and rig.node.dropped["platform_input"] == 1)
    rig.publish_estimates()
    assert rig.call(rig.start).success
    rig.periods(2)
    assert rig.status[-1] in ("APPROACH", "LANDING")
