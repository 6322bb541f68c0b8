"""platform_estimator in-process: a synthetic quad state + marker stream in, the robot's state and inputs out.

The robot drives at v = 0.3 m/s, omega = 0.2 rad/s on flat ground; the quadrotor flies 1.5 m
behind and 0.4 m above the platform (test_platform_ukf.quad_pose). Time is simulated
(use_sim_time, /clock from the probe), so 4 s of stream take well under a second.
"""

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Range

from test_platform_ukf import mirrored, marker, quad_pose
from uav_landing.models import CameraModel, MobileRobotModel, PlatformGeometry
from uav_landing.nodes.common import COMMAND_QOS, SENSOR_QOS
from uav_landing.nodes.platform_estimator import PlatformEstimatorNode, quaternion_xyzw
from uav_landing.geometry import euler_to_R

DT = 1.0 / 30.0
T0 = 100.0  # s: sim time of the first sample
U = np.array([0.3, 0.2])

from conftest import ProbeRig


def set_stamp(stamp, t):
    stamp.sec, stamp.nanosec = divmod(round(t * 1e9), 1_000_000_000)


def stamp_of(header):
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def to_stamp(header, t):
    set_stamp(header.stamp, t)


def quad_msg(t, x_q, att_std=0.004, height_std=0.01):
    msg = Odometry()
    to_stamp(msg.header, t)
    msg.header.frame_id, msg.child_frame_id = "odom", "ardrone_base_link"
    R = euler_to_R(x_q[6:9])
    p = msg.pose.pose
    p.position.x, p.position.y, p.position.z = (float(v) for v in x_q[0:3])
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = quaternion_xyzw(R)
    v = R.T @ x_q[3:6]
    msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.linear.z = (float(a) for a in v)
    msg.pose.covariance = [float(c) for c in np.diag([1e-4, 1e-4, height_std**2] + [att_std**2] * 3).ravel()]
    return msg


def marker_msg(t, P_pc, R_cp, params):
    msg = PoseWithCovarianceStamped()
    to_stamp(msg.header, t)
    msg.header.frame_id = "ardrone_base_frontcam"
    p = msg.pose.pose
    p.position.x, p.position.y, p.position.z = (float(v) for v in P_pc)
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = quaternion_xyzw(R_cp)
    std = np.concatenate([params.marker_position_std_m, [params.marker_rotation_std_rad] * 3])
    msg.pose.covariance = [float(c) for c in np.diag(std**2).ravel()]
    return msg


class Rig(ProbeRig):
    """The estimator and a probe node that plays the clock, quad_estimator and marker_detector."""

    def __init__(self, context, overrides=()):
        self.node = PlatformEstimatorNode(context=context, parameter_overrides=[
            Parameter("use_sim_time", Parameter.Type.BOOL, True), *overrides])
        self.probe = Node("platform_probe", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.probe)
        self.states, self.inputs, self.diagnostics = [], [], []
        p = self.probe
        p.create_subscription(Odometry, "/uav_landing/platform_state", self.states.append, SENSOR_QOS)
        p.create_subscription(TwistStamped, "/uav_landing/platform_input", self.inputs.append, SENSOR_QOS)
        p.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, COMMAND_QOS)
        self.clock_pub = p.create_publisher(Clock, "/clock", 10)
        self.quad_pub = p.create_publisher(Odometry, "/uav_landing/quad_state", SENSOR_QOS)
        self.cov_pub = p.create_publisher(PoseWithCovarianceStamped, "/uav_landing/marker_pose_cov", SENSOR_QOS)
        self.pose_pub = p.create_publisher(PoseStamped, "/uav_landing/marker_pose", SENSOR_QOS)
        self.range_pub = p.create_publisher(Range, "/ardrone/altitude", SENSOR_QOS)

    def ready(self):
        n = self.node
        return self.spin_until(lambda: self.clock_pub.get_subscription_count() > 0
                               and self.quad_pub.get_subscription_count() > 0
                               and (self.cov_pub.get_subscription_count() + self.pose_pub.get_subscription_count()) > 0
                               and n.state_pub.get_subscription_count() > 0
                               and n.input_pub.get_subscription_count() > 0
                               and self.range_pub.get_subscription_count() > 0)

    def set_time(self, t):
        msg = Clock()
        set_stamp(msg.clock, t)
        self.clock_pub.publish(msg)
        ns = round(t * 1e9)
        assert self.spin_until(lambda: self.node.get_clock().now().nanoseconds >= ns)

    def send_quad(self, msg):
        n = len(self.node._quad) + sum(v for k, v in self.node.rejected.items() if k.startswith("quad"))
        self.quad_pub.publish(msg)
        assert self.spin_until(lambda: len(self.node._quad) + sum(
            v for k, v in self.node.rejected.items() if k.startswith("quad")) > n or len(self.node._quad) == 50)

    def send_range(self, msg):
        before = self.node.ranges
        self.range_pub.publish(msg)
        assert self.spin_until(lambda: self.node.ranges > before)

    def send_marker(self, msg):
        before = self.node.markers
        (self.pose_pub if isinstance(msg, PoseStamped) else self.cov_pub).publish(msg)
        assert self.spin_until(lambda: self.node.markers > before)



@pytest.fixture
def rig(context):
    r = Rig(context)
    assert r.ready()
    yield r
    r.close()


@pytest.fixture(scope="module")
def models(model_params):
    return PlatformGeometry.from_params(model_params.platform), CameraModel(model_params.camera)


def drive(rig, models, duration, t_start=T0, x_m=None, seed=3):
    """Stream quad states and marker poses of the true robot for ``duration``; the final (t, x_m)."""
    geometry, camera = models
    params = rig.node.params
    rng = np.random.default_rng(seed)
    x_m = MobileRobotModel.state(np.zeros(3), np.zeros(3), U) if x_m is None else x_m
    t = t_start
    for k in range(round(duration / DT)):
        if k:
            x_m = MobileRobotModel.step(x_m, U, DT)
            t += DT
        rig.set_time(t)
        x_q = quad_pose(x_m, geometry, t)
        x_q_est = x_q.copy()
        x_q_est[6:9] += 0.004 * rng.standard_normal(3)
        rig.send_quad(quad_msg(t, x_q_est))
        rig.send_marker(marker_msg(t, *marker(camera, geometry, x_q, x_m, params, rng), params))
    return t, x_m


def test_converges_to_the_robots_inputs_and_coasts_through_marker_loss(rig, models):
    assert rig.node.ukf is None
    t_end, x_m = drive(rig, models, 4.0)
    ukf = rig.node.ukf
    assert ukf is not None and ukf.accepted["marker"] == 120 and ukf.dropped == {}
    rig.spin_until(lambda: False, 0.05)
    assert rig.states and rig.inputs
    s, u = rig.states[-1], rig.inputs[-1]
    assert s.header.frame_id == "odom" and s.child_frame_id == "pioneer/base_link"
    assert u.header.frame_id == "pioneer/base_link"
    # converged: over the last second (25 outputs) v and omega within 0.05 on average; a single
    # output's omega is good to its std, ~0.06 rad/s with estimators.yaml's turn-rate noise
    last = [m for m in rig.inputs if stamp_of(m.header) > t_end - 1.0]
    assert len(last) >= 20
    assert abs(np.mean([m.twist.linear.x for m in last]) - U[0]) < 0.05
    assert abs(np.mean([m.twist.angular.z for m in last]) - U[1]) < 0.05
    assert s.twist.twist.linear.x == u.twist.linear.x and s.twist.twist.angular.z == u.twist.angular.z
    assert 3.0 * math.sqrt(s.twist.covariance[35]) < 0.25 and 3.0 * math.sqrt(s.twist.covariance[0]) < 0.25
    # the published pose is at (about) t_end
    p = s.pose.pose.position
    assert np.linalg.norm(np.array([p.x, p.y, p.z]) - x_m[0:3]) < 0.1
    # the robot's yaw from the quaternion
    q = s.pose.pose.orientation
    yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y**2 + q.z**2))
    assert abs(math.remainder(yaw - x_m[8], 2 * math.pi)) < math.radians(3.0)

    # Markers stop: it keeps publishing, predicting, with growing covariance.
    var0 = rig.states[-1].pose.covariance[0]
    n0 = len(rig.states)
    for k in range(1, 31):
        rig.set_time(t_end + 0.04 * k)
        rig.spin_until(lambda: False, 0.004)
    rig.spin_until(lambda: False, 0.05)
    coast = rig.states[n0:]
    assert len(coast) >= 20
    var = [m.pose.covariance[0] for m in coast]
    assert var[-1] > var0 and all(b >= a for a, b in zip(var, var[1:]))
    assert coast[-1].twist.covariance[0] > rig.states[n0 - 1].twist.covariance[0]
    assert ukf.accepted["marker"] == 120  # no update while coasting
    # 1.2 s on, the prediction still follows the robot (to within the v, omega errors' share)
    p1 = coast[-1].pose.pose.position
    truth = MobileRobotModel.step(x_m, U, stamp_of(coast[-1].header) - t_end)
    assert np.linalg.norm(np.array([p1.x, p1.y, p1.z]) - truth[0:3]) < 0.1
    status = rig.diagnostics[-1].status[0]
    values = {kv.key: kv.value for kv in status.values}
    assert values["initialised"] == "True" and float(values["last_marker_age_s"]) > 0.5
    assert status.message.startswith("coasting")


def test_a_mirrored_marker_pose_is_gated_and_counted(rig, models):
    geometry, camera = models
    t, x_m = drive(rig, models, 2.0)
    t += DT
    x_m = MobileRobotModel.step(x_m, U, DT)
    rig.set_time(t)
    x_q = quad_pose(x_m, geometry, t)
    rig.send_quad(quad_msg(t, x_q))
    P_pc, R_cp = rig.node.ukf.marker_pose(np.concatenate([x_m[0:3], x_m[6:9], U]), x_q)
    rig.send_marker(marker_msg(t, P_pc, mirrored(P_pc, R_cp), rig.node.params))
    assert rig.node.ukf.dropped == {"marker.gated": 1} and rig.node.ukf.accepted["marker"] == 60
    rig.set_time(t + 1.1)  # /diagnostics comes at 1 Hz of the node's clock
    assert rig.spin_until(lambda: rig.diagnostics and "filter.marker.gated: 1" in
                          {kv.key: kv.value for kv in rig.diagnostics[-1].status[0].values}["dropped"])
    values = {kv.key: kv.value for kv in rig.diagnostics[-1].status[0].values}
    assert float(values["last_marker_d2"]) > rig.node.params.marker_gate_chi2
    # and the next good poses are fused again
    drive(rig, models, 0.5, t_start=t + 1.1 + DT, x_m=MobileRobotModel.step(x_m, U, 1.1 + DT), seed=4)
    assert rig.node.ukf.accepted["marker"] == 75 and rig.node.ukf.dropped == {"marker.gated": 1}


def test_waits_for_a_quad_height_that_has_seen_the_altimeter(rig, models):
    """quad_estimator starts at height 0 (std 1 m) when no range came before its first IMU message.
    Marker poses paired with that state would place the robot 1 m low: they are dropped until the
    quad state's height is settled, and the filter then starts where the robot is."""
    geometry, camera = models
    params = rig.node.params
    rng = np.random.default_rng(7)
    x_m = MobileRobotModel.state(np.zeros(3), np.zeros(3), U)
    t = T0
    for k in range(6):  # 0.2 s of a quad estimate at z = 0, std 1 m, with the marker in view
        if k:
            x_m, t = MobileRobotModel.step(x_m, U, DT), t + DT
        rig.set_time(t)
        x_q = quad_pose(x_m, geometry, t)
        unsettled = x_q.copy()
        unsettled[2] = 0.0
        rig.send_quad(quad_msg(t, unsettled, height_std=1.0))
        rig.send_marker(marker_msg(t, *marker(camera, geometry, x_q, x_m, params, rng), params))
    assert rig.node.ukf is None and rig.node.rejected["marker.quad_unsettled"] == 6
    t, x_m = drive(rig, models, 0.5, t_start=t + DT, x_m=MobileRobotModel.step(x_m, U, DT))
    ukf = rig.node.ukf
    assert ukf is not None and ukf.accepted["marker"] == 15
    # started from the first settled pair: the robot within a few cm, not a metre below
    assert np.linalg.norm(ukf.robot_state()[0][0:3] - x_m[0:3]) < 0.05
    assert rig.node.get_parameter("max_quad_height_std_m").value == 0.5


def test_malformed_inputs_are_dropped_and_counted(rig, models, model_params):
    geometry, camera = models
    params = rig.node.params
    rng = np.random.default_rng(5)
    x_m = MobileRobotModel.state(np.zeros(3), np.zeros(3), U)
    t = T0
    rig.set_time(t)
    x_q = quad_pose(x_m, geometry, t)
    good = marker_msg(t, *marker(camera, geometry, x_q, x_m, params, rng), params)
    # a marker pose before any quad state: dropped, not initialised
    rig.send_marker(good)
    assert rig.node.ukf is None and rig.node.rejected["marker.no_quad_state"] == 1
    # malformed quad states
    bad = quad_msg(t, x_q)
    bad.pose.pose.position.x = math.nan
    rig.send_quad(bad)
    bad = quad_msg(t, x_q)
    bad.pose.pose.orientation.x = bad.pose.pose.orientation.y = bad.pose.pose.orientation.z = 0.0
    bad.pose.pose.orientation.w = 0.0
    rig.send_quad(bad)
    rig.send_quad(quad_msg(0.0, x_q))
    assert len(rig.node._quad) == 0
    assert {k: v for k, v in rig.node.rejected.items() if k.startswith("quad")} == {
        "quad_state.nan": 1, "quad_state.quaternion": 1, "quad_state.stamp": 1}
    rig.send_quad(quad_msg(t, x_q))
    # malformed marker poses
    for field, value in (("x", math.nan), ("w", 0.0)):
        bad = marker_msg(t, *marker(camera, geometry, x_q, x_m, params, rng), params)
        if field == "x":
            bad.pose.pose.position.x = value
        else:
            o = bad.pose.pose.orientation
            o.x = o.y = o.z = o.w = 0.0
        rig.send_marker(bad)
    bad = marker_msg(t, *marker(camera, geometry, x_q, x_m, params, rng), params)
    bad.pose.covariance = [math.inf] * 36
    rig.send_marker(bad)
    rig.send_marker(marker_msg(t + 50.0, *marker(camera, geometry, x_q, x_m, params, rng), params))
    rig.send_marker(marker_msg(0.0, *marker(camera, geometry, x_q, x_m, params, rng), params))
    assert rig.node.ukf is None
    assert rig.node.rejected == {"marker.no_quad_state": 1, "marker.nan": 2, "marker.quaternion": 1,
                                 "marker.stamp": 2, "quad_state.nan": 1, "quad_state.quaternion": 1,
                                 "quad_state.stamp": 1}
    # the good one still initialises the filter, and a stale one is the filter's to drop
    rig.send_marker(good)
    assert rig.node.ukf is not None and rig.node.ukf.accepted["marker"] == 1
    # older than the replay window (0.3 + 0.02 s) behind the filter, not yet behind the node clock by
    # more than the window and max_lag_s (0.5 s): the filter's own stale check
    rig.send_quad(quad_msg(t - 0.5, x_q))  # paired by stamp: the nearest quad state is this one
    rig.send_marker(marker_msg(t - 0.5, *marker(camera, geometry, x_q, x_m, params, rng), params))
    assert rig.node.ukf.dropped == {"marker.stale": 1}
    # further behind the node clock: refused at the door
    rig.send_marker(marker_msg(t - 1.0, *marker(camera, geometry, x_q, x_m, params, rng), params))
    assert rig.node.rejected["marker.stamp"] == 3 and rig.node.ukf.dropped == {"marker.stale": 1}
    rig.set_time(t + 1.1)
    assert rig.spin_until(lambda: rig.diagnostics and "filter.marker.stale" in
                          {kv.key: kv.value for kv in rig.diagnostics[-1].status[0].values}["dropped"])
    assert rig.states  # still alive and publishing


def range_msg(t, r, max_range=6.0):
    msg = Range()
    to_stamp(msg.header, t)
    msg.header.frame_id = "ardrone_base_link"
    msg.radiation_type, msg.min_range, msg.max_range, msg.range = Range.ULTRASOUND, 0.0, max_range, r
    return msg


def test_altitude_ranges_over_the_platform_are_fused_and_malformed_ones_dropped(rig, models):
    geometry, _ = models
    t, x_m = drive(rig, models, 1.0)
    assert rig.node.ukf is not None
    for bad in (range_msg(t, math.nan), range_msg(t, -0.1), range_msg(t, 7.0), range_msg(0.0, 0.3)):
        rig.send_range(bad)
    rig.send_range(range_msg(t, math.inf))  # REP 117's "no return": not fused, not malformed
    assert {k: v for k, v in rig.node.rejected.items() if k.startswith("range")} == {
        "range.invalid": 3, "range.stamp": 1}
    # the marker out of view for 0.2 s; the drone now 0.15 m above the platform plane
    t += 0.2
    rig.set_time(t)
    x_m = MobileRobotModel.step(x_m, U, 0.2)
    P_p, R_p = geometry.pose(x_m)
    x_q = np.zeros(12)
    x_q[0:3] = P_p + R_p @ np.array([-0.2, 0.0, 0.0]) + np.array([0.0, 0.0, 0.15])
    rig.send_quad(quad_msg(t, x_q))
    rig.send_range(range_msg(t, 0.15))
    assert rig.node.ukf.accepted["range"] == 1
    rig.set_time(t + 1.1)
    assert rig.spin_until(lambda: rig.diagnostics and {
        kv.key: kv.value for kv in rig.diagnostics[-1].status[0].values}.get("ranges_fused") == "1")


def test_marker_pose_without_covariance(context, models):
    r = Rig(context, [Parameter("use_marker_covariance", Parameter.Type.BOOL, False)])
    try:
        assert r.ready()
        assert r.pose_pub.get_subscription_count() == 1 and r.cov_pub.get_subscription_count() == 0
        geometry, camera = models
        params = r.node.params
        x_m = MobileRobotModel.state(np.zeros(3), np.zeros(3), U)
        r.set_time(T0)
        x_q = quad_pose(x_m, geometry, T0)
        r.send_quad(quad_msg(T0, x_q))
        cov = marker_msg(T0, *marker(camera, geometry, x_q, x_m, params, np.random.default_rng(1)), params)
        r.send_marker(PoseStamped(header=cov.header, pose=cov.pose.pose))
        assert r.node.ukf is not None and r.node.ukf.accepted["marker"] == 1
        np.testing.assert_allclose(r.node.ukf.state[0:3], x_m[0:3], atol=0.1)
    finally:
        r.close()


def test_noise_is_tuned_live_keeping_the_estimate(rig, models):
    drive(rig, models, 0.5)
    ukf = rig.node.ukf
    assert ukf is not None
    x = ukf.state.copy()
    res = rig.set_parameter(rig.probe, "platform_estimator", "ukf.marker_position_std_m", [0.02, 0.02, 0.05])
    assert res.successful, res.reason
    assert rig.node.ukf is ukf and np.array_equal(ukf.state, x)
    np.testing.assert_allclose(np.diag(ukf._R_marker)[0:3], [0.0004, 0.0004, 0.0025])
    res = rig.set_parameter(rig.probe, "platform_estimator", "ukf.process_noise_speed", -1.0)
    assert not res.successful and "process_noise_speed" in res.reason
    # geometry is another matter: a new platform tilt restarts the filter at the next marker pose
    assert rig.set_parameter(rig.probe, "platform_estimator", "model.platform.tilt_deg", 12.0).successful
    assert rig.node.ukf is None


# -- failing safe: marker loss, stamps from another clock, absurd values, a lost filter -------------


def values_of(diag):
    return {kv.key: kv.value for kv in diag.status[0].values}




def test_past_max_coast_s_platform_state_is_stamped_with_the_newest_marker_pose(rig, models):
    """The estimate coasts through the marker loss before touchdown (0.5 s in paper.yaml), predicted
    to the clock; longer, its stamp falls back to the newest marker pose's, so the controller's
    stale check judges it by the marker behind it."""
    t_marker, x_m = drive(rig, models, 1.0)
    coast = rig.node.get_parameter("max_coast_s").value
    assert coast == pytest.approx(1.5)
    stamps = []
    for k in range(1, 51):  # 2 s without a marker pose
        rig.set_time(t_marker + 0.04 * k)
        n = len(rig.states)
        assert rig.spin_until(lambda: len(rig.states) > n)
        stamps.append((rig.node.get_clock().now().nanoseconds * 1e-9, stamp_of(rig.states[-1].header)))
    rig.spin_until(lambda: False, 0.02)
    for now, s in stamps:
        if now - t_marker <= coast - 0.05:
            assert s >= now - 0.045  # predicted to (about) the clock
        elif now - t_marker > coast + 0.05:
            assert s == pytest.approx(t_marker, abs=1e-6), (now, s)
    last_state, last_input = rig.states[-1], rig.inputs[-1]
    assert stamp_of(last_state.header) == stamp_of(last_input.header) == pytest.approx(t_marker, abs=1e-6)
    p = last_state.pose.pose.position  # the state just after that pose: the robot where it was then
    assert np.linalg.norm(np.array([p.x, p.y, p.z]) - x_m[0:3]) < 0.1
    rig.set_time(t_marker + 3.05)  # /diagnostics at 1 Hz of the node clock
    assert rig.spin_until(lambda: rig.diagnostics and values_of(rig.diagnostics[-1])["platform_state"]
                          == "held at the newest marker pose")
    values = values_of(rig.diagnostics[-1])
    assert float(values["marker_age_s"]) > coast and float(values["newest_marker_stamp_s"]) == pytest.approx(t_marker)
    assert "held at the newest one" in rig.diagnostics[-1].status[0].message
    # the marker back in view: fresh again
    t, _ = drive(rig, models, 0.2, t_start=t_marker + 3.1, x_m=MobileRobotModel.step(x_m, U, 3.1))
    rig.set_time(t + 0.04)
    n = len(rig.states)
    assert rig.spin_until(lambda: len(rig.states) > n and stamp_of(rig.states[-1].header) >= t + 0.04 - 1e-6)


def test_a_stamp_far_ahead_is_dropped_at_once_and_the_node_keeps_publishing(rig, models):
    import time

    geometry, camera = models
    t, x_m = drive(rig, models, 0.3)
    params = rig.node.params
    x_q = quad_pose(x_m, geometry, t)
    rng = np.random.default_rng(2)
    start = time.monotonic()
    rig.send_quad(quad_msg(t + 1e5, x_q))
    rig.send_marker(marker_msg(t + 1e5, *marker(camera, geometry, x_q, x_m, params, rng), params))
    rig.send_marker(marker_msg(time.time(), *marker(camera, geometry, x_q, x_m, params, rng), params))
    rig.send_range(range_msg(t + 1e5, 0.5))
    assert time.monotonic() - start < 1.0
    assert rig.node.rejected == {"quad_state.stamp": 1, "marker.stamp": 2, "range.stamp": 1}
    assert rig.node.ukf.t <= t + 1e-9
    rig.set_time(t + 0.04)
    n = len(rig.states)
    assert rig.spin_until(lambda: len(rig.states) > n, timeout_s=1.0)
    assert time.monotonic() - start < 1.5


def test_absurd_values_are_dropped_with_the_reason_and_the_node_goes_on(rig, models):
    geometry, camera = models
    t, x_m = drive(rig, models, 0.3)
    params = rig.node.params
    x_q = quad_pose(x_m, geometry, t)
    rng = np.random.default_rng(3)

    def quad(**change):
        msg = quad_msg(t, x_q)
        for path, value in change.items():
            obj = msg
            *parents, leaf = path.split("__")
            for name in parents:
                obj = getattr(obj, name)
            setattr(obj, leaf, value)
        return msg

    def pose(position=None, orientation=None, cov=None):
        msg = marker_msg(t, *marker(camera, geometry, x_q, x_m, params, rng), params)
        if position is not None:
            msg.pose.pose.position.x = position
        if orientation is not None:
            o = msg.pose.pose.orientation
            o.x, o.y, o.z, o.w = orientation
        if cov is not None:
            msg.pose.covariance = cov
        return msg

    buffered = len(rig.node._quad)
    for msg in (quad(pose__pose__orientation__x=1e200), quad(twist__twist__linear__x=1e300),
                quad(twist__twist__angular__y=1e300), quad(pose__pose__position__z=1e5)):
        rig.send_quad(msg)
    bad_cov = list(np.diag([1e-4, 1e-4, 1e-4, -1e-3, 1e-3, 1e-3]).ravel())
    for msg in (pose(orientation=(1e200, 0.0, 0.0, 1.0)), pose(position=1e5), pose(cov=bad_cov)):
        rig.send_marker(msg)
    rig.send_range(range_msg(t, 1e30, max_range=1e31))  # Range is float32: 1e300 would arrive as inf
    assert rig.node.rejected == {"quad_state.quaternion": 1, "quad_state.range": 3, "marker.quaternion": 1,
                                 "marker.range": 2, "range.invalid": 1}
    assert len(rig.node._quad) == buffered and rig.node.ukf.accepted["marker"] == 9
    t, _ = drive(rig, models, 0.2, t_start=t + DT, x_m=MobileRobotModel.step(x_m, U, DT))
    assert rig.node.ukf.accepted["marker"] == 15 and rig.node.ukf.healthy and rig.node.resets == 0


def test_a_non_finite_state_resets_from_the_next_marker_pose_and_says_so(rig, models):
    t, x_m = drive(rig, models, 0.5)
    rig.node.ukf.ukf.x[6] = math.nan  # forced: v gone non-finite
    t, x_m = drive(rig, models, 0.2, t_start=t + DT, x_m=MobileRobotModel.step(x_m, U, DT))
    assert rig.node.resets == 1 and "non-finite" in rig.node.last_reset_reason
    ukf = rig.node.ukf
    assert ukf is not None and ukf.finite  # started again from a marker pose
    assert np.linalg.norm(ukf.robot_state()[0][0:3] - x_m[0:3]) < 0.1
    rig.set_time(t + 1.1)
    assert rig.spin_until(lambda: rig.diagnostics and values_of(rig.diagnostics[-1])["resets"] == "1")
    assert "non-finite" in values_of(rig.diagnostics[-1])["last_reset_reason"]
    assert all(math.isfinite(m.pose.pose.position.x) for m in rig.states)  # nothing non-finite went out
