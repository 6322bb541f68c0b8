"""quad_estimator in-process: the simulated plant's sensor stream in, a converging Odometry out; bad messages dropped.

The probe plays sim_plant: it publishes /clock (use_sim_time) and the drone's sensor topics from
the mismatched plant (sim.yaml) in flight over flat ground, 2 s of a pitch and roll manoeuvre
from 0.3 m/s; the filter starts with zero velocity on the first IMU message.
"""

import copy
import math

import numpy as np
import pytest
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import Log
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import Imu, Range

from conftest import CONFIG, ProbeRig
from uav_landing.estimation.timed_ukf import wrap
from uav_landing.geometry import R_to_euler, euler_to_R
from uav_landing.nodes.common import COMMAND_QOS, SENSOR_QOS
from uav_landing.nodes.quad_estimator import QuadEstimatorNode, output_of
from uav_landing.params import SensorParams, load_group, load_sim_params
from uav_landing.sim.plant import Plant
from uav_landing.sim.scenario import parse_scenario
from uav_landing.sim.sensors import AltitudeReading, ImuReading, SimulatedSensors

T0 = 100.0  # stamps start here: a zero stamp is malformed
DURATION = 2.0
COMMANDS = [(0.5, [0.0, 0.1, 0.15, 0.3]), (1.2, [0.1, -0.1, 0.0, 0.0])]
SCENARIO = {
    "name": "quad_estimator_node", "duration_s": 10.0, "seed": 5,
    "ground": {"slope_deg": 0.0, "slope_heading_deg": 0.0},
    "platform": {"size_m": [1.0, 0.7], "tilt_deg": 0.0, "tilt_axis": "pitch", "offset_m": [0.0, 0.0, 0.45],
                 "marker": {"dictionary": "DICT_4X4_50", "id": 0, "size_m": 0.3}},
    "robot": {"trajectory": [{"v_mps": 0.0, "omega_radps": 0.0, "duration_s": 1.0}]},
    # far from the platform: the altimeter sees the ground throughout
    "quad": {"start_relative_m": [-3.0, 2.0, 1.2], "start_velocity_mps": [0.3, 0.0, 0.0], "start_yaw_deg": 20.0},
    "disturbances": {"wind_mps": [0.0, 0.0, 0.0], "gust_std_mps": 0.0, "sensor_noise": "nominal"},
}


def stamp(t):
    return TimeMsg(sec=int(t), nanosec=int(round((t % 1.0) * 1e9)) % 1_000_000_000)


@pytest.fixture(scope="module")
def flight(model_params):
    """Time-ordered (t, message) from the plant, stamps T0 + t; and the true x_q by stamp."""
    plant = Plant(parse_scenario(copy.deepcopy(SCENARIO)), model_params,
                  load_sim_params([CONFIG / "ardrone_pioneer.yaml", CONFIG / "sim.yaml"]))
    sensors = SimulatedSensors.for_plant(plant, load_group(SensorParams, CONFIG / "estimators.yaml",
                                                           "sensors", "sim_plant"))
    pending = [(0.0, plant.initial.u_trim)] + [(t, np.array(u)) for t, u in COMMANDS]
    for t, u in COMMANDS:
        plant.send(np.array(u), t)
    events, truth = [], {}
    while plant.t < DURATION:
        while pending and pending[0][0] <= plant.t + 1e-9:
            t, u = pending.pop(0)
            events.append((T0 + t, command_msg(T0 + t, u)))
        for r in sensors.read_plant(plant):
            t = T0 + r.t
            if isinstance(r, ImuReading):
                truth[t] = plant.x_q.copy()
                events.append((t, imu_msg(t, r.quaternion_xyzw, r.omega, f=r.specific_force)))
            elif isinstance(r, AltitudeReading):
                events.append((t, range_msg(t, r.range_m)))
            else:
                events.append((t, velocity_msg(t, r.v_body)))
        assert plant.step() is None
    return events, truth


def imu_msg(t, q, omega, cov0=0.0, f=(0.0, 0.0, 9.81)):
    """f: the specific force (hovering by default), None: none (linear_acceleration_covariance[0] = -1)."""
    msg = Imu()
    msg.header.stamp, msg.header.frame_id = stamp(t), "ardrone_base_link"
    o, w = msg.orientation, msg.angular_velocity
    o.x, o.y, o.z, o.w = (float(v) for v in q)
    w.x, w.y, w.z = (float(v) for v in omega)
    if f is None:
        msg.linear_acceleration_covariance[0] = -1.0
    else:
        a = msg.linear_acceleration
        a.x, a.y, a.z = (float(v) for v in f)
    msg.orientation_covariance[0] = cov0
    return msg


def range_msg(t, r):
    msg = Range(radiation_type=Range.ULTRASOUND, min_range=0.0, max_range=6.0, range=float(r))
    msg.header.stamp, msg.header.frame_id = stamp(t), "ardrone_base_link"
    return msg


def velocity_msg(t, v):
    msg = TwistStamped()
    msg.header.stamp, msg.header.frame_id = stamp(t), "ardrone_base_link"
    msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = (float(x) for x in v)
    return msg


def command_msg(t, u):
    msg = TwistStamped()
    msg.header.stamp = stamp(t)
    tw = msg.twist
    tw.linear.z, tw.angular.x, tw.angular.y, tw.angular.z = (float(x) for x in u)
    return msg


class Rig(ProbeRig):
    """The estimator (on sim time) and a probe node that plays the plant and the controller."""

    def __init__(self, context, **params):
        self.node = QuadEstimatorNode(context=context, parameter_overrides=[
            Parameter("use_sim_time", value=True), *(Parameter(k, value=v) for k, v in params.items())])
        self.probe = Node("quad_probe", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.probe)
        self.states, self.diagnostics, self.logs = [], [], []
        p = self.probe
        p.create_subscription(Odometry, "/uav_landing/quad_state", self.states.append, SENSOR_QOS)
        p.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, COMMAND_QOS)
        p.create_subscription(Log, "/rosout", self.logs.append, 100)
        self.clock_pub = p.create_publisher(Clock, "/clock", 10)
        self.pubs = {"imu": p.create_publisher(Imu, "/ardrone/imu", SENSOR_QOS),
                     "altitude": p.create_publisher(Range, "/ardrone/altitude", SENSOR_QOS),
                     "velocity": p.create_publisher(TwistStamped, "/ardrone/velocity", SENSOR_QOS),
                     "command": p.create_publisher(TwistStamped, "/uav_landing/command_applied", COMMAND_QOS)}
        self.now = 0.0

    def ready(self):
        return self.spin_until(lambda: all(pub.get_subscription_count() > 0 for pub in self.pubs.values())
                               and self.clock_pub.get_subscription_count() > 0
                               and self.node.state_pub.get_subscription_count() > 0)

    def clock(self, t):
        """Advance sim time to t and let the node see it."""
        if t > self.now:
            self.now = t
            self.clock_pub.publish(Clock(clock=stamp(t)))
            assert self.spin_until(lambda: self.node.get_clock().now().nanoseconds >= round(t * 1e9) - 1000)

    def send(self, msg, stream=None):
        """Publish one message (the clock at its stamp first) and spin until the node has taken it."""
        if stream is None:
            stream = {Imu: "imu", Range: "altitude"}.get(type(msg)) or (
                "velocity" if msg.header.frame_id else "command")
        self.clock(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
        before = self.node.received[stream]
        self.pubs[stream].publish(msg)
        assert self.spin_until(lambda: self.node.received[stream] > before)



@pytest.fixture
def rig(context):
    r = Rig(context)
    assert r.ready()
    yield r
    r.close()


def odometry(msg):
    """(t, output_of-like vector [P, euler, v_body, omega], pose cov, twist cov) of an Odometry."""
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    euler = R_to_euler(Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix())
    y = np.concatenate([[p.x, p.y, p.z], euler, [lin.x, lin.y, lin.z], [ang.x, ang.y, ang.z]])
    t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
    return t, y, np.array(msg.pose.covariance).reshape(6, 6), np.array(msg.twist.covariance).reshape(6, 6)


def test_output_of_is_the_body_frame_twist():
    x = np.zeros(12)
    x[3:6] = [1.0, 0.0, 0.0]
    x[8] = math.pi / 2  # yawed left: world +x is body -y
    np.testing.assert_allclose(output_of(x)[6:9], [0.0, -1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(euler_to_R(x[6:9]).T @ euler_to_R(x[6:9]), np.eye(3), atol=1e-12)


def test_simulated_flight_converges(rig, flight):
    events, truth = flight
    for _, msg in events:
        rig.send(msg)
    rig.clock(rig.now + 0.01)  # one last timer tick, predicted past the last IMU message
    assert rig.spin_until(lambda: rig.states and odometry(rig.states[-1])[0] > max(truth))
    assert rig.node.ukf is not None and not rig.node.malformed

    errors = []
    for msg in rig.states:
        assert msg.header.frame_id == "odom" and msg.child_frame_id == "ardrone_base_link"
        t, y, C_pose, C_twist = odometry(msg)
        for C in (C_pose, C_twist):
            np.testing.assert_allclose(C, C.T, rtol=0, atol=1e-12)
            assert np.all(np.linalg.eigvalsh(C) > 0.0)
        # compare with the truth of the nearest IMU sample at or before t, after 1 s
        t_true = max((s for s in truth if s <= t + 1e-6), default=None)
        if t_true is None or t_true < T0 + 1.0 or t - t_true > 0.011:
            continue
        e = y - output_of(truth[t_true])
        e[3:6] = wrap(e[3:6])
        assert np.all(np.degrees(np.abs(e[3:6])) < 3.0), (t, np.degrees(e[3:6]))
        assert abs(e[2]) < 0.1, (t, e[2])  # height above the flat ground
        # optical flow at 15 Hz, 6-12 cm/s: the filter's own velocity std is 6-9 cm/s, so single
        # samples are held to 3 sigma of the published covariance, the mean error to 0.1 m/s
        assert np.all(np.abs(e[6:9]) < 3.0 * np.sqrt(np.diag(C_twist)[:3])), (t, e[6:9])
        errors.append(e)
    assert len(errors) > 40  # 50 Hz over the last second
    rms = np.sqrt(np.mean(np.array(errors) ** 2, axis=0))
    assert np.all(rms[6:9] < 0.1) and np.all(np.degrees(rms[3:6]) < 1.5), rms
    # the filter started with zero velocity; the truth flew at 0.3 m/s
    assert np.linalg.norm(truth[min(truth)][3:6]) > 0.25

    assert rig.spin_until(lambda: rig.diagnostics)
    values = {kv.key: kv.value for kv in rig.diagnostics[-1].status[0].values}
    assert values["started"] == "True" and "imu: " in values["accepted"] and "velocity: " in values["accepted"]
    assert float(values["last_update_age_s"]) < 1.0


def test_imu_samples_are_fused_at_the_fusion_rate_their_forces_averaged(context, flight):
    # 100 Hz navdata fused at 50 Hz: every other sample is an update, the one between them only
    # lends its specific force to the next
    rig = Rig(context, imu_fusion_rate_hz=50.0)
    try:
        assert rig.ready()
        events, _ = flight
        imu = [msg for _, msg in events if isinstance(msg, Imu)][:101]
        for msg in imu:
            rig.send(msg, "imu")
        fused = rig.node.ukf.accepted["imu"]
        # the first sample starts the filter; the next 100 span 1 s: 50 fused, give or take the ends
        assert abs(fused - 50) <= 1 and fused + rig.node.skipped_imu == len(imu) - 1
        assert np.all(np.isfinite(rig.node.ukf.state))
    finally:
        rig.close()


def test_bad_messages_are_dropped_with_a_throttled_warning(context):
    rig = Rig(context, imu_fusion_rate_hz=0.0)  # samples 5 ms apart, each fused
    assert rig.ready()
    try:
        _bad_messages(rig)
    finally:
        rig.close()


def _bad_messages(rig):
    t = T0
    level = [0.0, 0.0, 0.0, 1.0]
    bad_imu = [imu_msg(t + 0.01, [math.nan, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0]),
               imu_msg(t + 0.01, [math.nan, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0]),  # twice: throttled
               imu_msg(t + 0.01, [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
               imu_msg(t + 0.01, level, [0.0, math.inf, 0.0]),
               imu_msg(t + 0.01, level, [0.0, 0.0, 0.0], cov0=-1.0),
               imu_msg(0.0, level, [0.0, 0.0, 0.0])]
    for msg in bad_imu:
        rig.send(msg, "imu")
    assert rig.node.ukf is None  # nothing started the filter
    rig.send(range_msg(t + 0.02, 1.0))
    rig.send(imu_msg(t + 0.03, level, [0.0, 0.0, 0.0]))
    assert rig.node.ukf is not None and rig.node.ukf.state[2] == pytest.approx(1.0)
    for msg in [range_msg(t + 0.04, math.nan), range_msg(t + 0.04, 7.5), range_msg(-1.0, 1.0)]:
        rig.send(msg)
    rig.send(velocity_msg(t + 0.05, [0.0, math.nan, 0.0]), "velocity")
    rig.send(command_msg(t + 0.05, [math.nan, 0.0, 0.0, 0.0]), "command")
    rig.send(velocity_msg(t - 0.5, [0.0, 0.0, 0.0]), "velocity")  # stale: the filter's own counter
    # a NaN specific force: orientation and rates still fused, the model predicts the translation
    fused = rig.node.ukf.accepted["imu"]
    rig.send(imu_msg(t + 0.04, level, [0.0, 0.0, 0.0], f=[0.0, math.nan, 9.81]))
    assert rig.node.ukf.accepted["imu"] == fused + 1
    # an unset field (all zero, covariance not -1) is not free fall: the model predicts
    rig.send(imu_msg(t + 0.045, level, [0.0, 0.0, 0.0], f=[0.0, 0.0, 0.0]))
    assert rig.node.ukf.accepted["imu"] == fused + 2 and not rig.node.ukf.accelerometer_driven
    assert rig.node.malformed == {"imu.nan": 3, "imu.quaternion": 1, "imu.no_orientation": 1, "imu.stamp": 1,
                                  "imu.specific_force": 1, "altitude.invalid": 1, "altitude.out_of_range": 1, "altitude.stamp": 1,
                                  "velocity.nan": 1, "command.nan": 1}
    assert rig.node.ukf.dropped["velocity.stale"] == 1
    assert rig.spin_until(lambda: rig.warnings("(imu)") and rig.warnings("zero norm") and rig.warnings("linear_acceleration")
                          and rig.warnings("exactly zero")
                          and rig.warnings("range nan") and rig.warnings("beyond"))
    assert len(rig.warnings("non-finite orientation")) == 1  # the NaN and the inf share one key
    # still alive: a good stream is fused and published
    for i in range(1, 6):
        rig.send(imu_msg(t + 0.03 + 0.01 * i, level, [0.0, 0.0, 0.0]))
    assert rig.spin_until(lambda: rig.states)
    assert np.all(np.isfinite(odometry(rig.states[-1])[1]))
    rig.diagnostics.clear()
    rig.clock(t + 1.5)  # the 1 Hz diagnostics
    assert rig.spin_until(lambda: rig.diagnostics)
    values = {kv.key: kv.value for kv in rig.diagnostics[-1].status[0].values}
    assert "velocity.stale: 1" in values["dropped_by_filter"] and "imu.nan: 3" in values["dropped_malformed"]


def test_noise_is_tuned_live_and_bad_values_refused(rig):
    level = [0.0, 0.0, 0.0, 1.0]
    rig.send(range_msg(T0 + 0.01, 1.0))
    rig.send(imu_msg(T0 + 0.02, level, [0.0, 0.0, 0.0]))
    ukf = rig.node.ukf
    assert ukf is not None
    x = ukf.state.copy()
    res = rig.set_parameter(rig.probe, "quad_estimator", "ukf.velocity_std_mps", [0.2, 0.2, 0.3])
    assert res.successful, res.reason
    assert rig.node.ukf is ukf and np.array_equal(ukf.state, x)  # the estimate goes on
    np.testing.assert_allclose(np.diag(ukf._R_velocity), [0.04, 0.04, 0.09])
    res = rig.set_parameter(rig.probe, "quad_estimator", "ukf.altitude_std_m", -0.1)
    assert not res.successful and "altitude_std_m" in res.reason
    assert rig.node.ukf.params.altitude_std_m == pytest.approx(0.025)
    res = rig.set_parameter(rig.probe, "quad_estimator", "ukf.sigma_points.alpha", 0.5)
    assert not res.successful and "read-only" in res.reason


# -- failing safe: lost sensors, stamps from another clock, absurd values, a lost filter ------------


def values_of(diag):
    return {kv.key: kv.value for kv in diag.status[0].values}


def hover_stream(rig, t0, duration, h=1.0):
    """IMU at 100 Hz, altitude and velocity at 20 Hz, hovering level at height h; the last stamp."""
    level = [0.0, 0.0, 0.0, 1.0]
    t = t0
    for k in range(round(duration / 0.01)):
        t = t0 + 0.01 * k
        rig.send(imu_msg(t, level, [0.0, 0.0, 0.0]))
        if k % 5 == 0:
            rig.send(range_msg(t, h))
            rig.send(velocity_msg(t, [0.0, 0.0, 0.0]), "velocity")
    return t


def next_state(rig, timeout_s=3.0):
    """Advance the clock 20 ms and wait for a quad_state stamped at the new clock (None: none came)."""
    rig.clock(rig.now + 0.02)
    n = len(rig.states)
    return rig.states[-1] if rig.spin_until(lambda: len(rig.states) > n and odometry(rig.states[-1])[0]
                                            >= rig.now - 1e-6, timeout_s) else None


def test_sensors_that_stop_while_commands_go_on_age_quad_state(rig):
    """The review's finding: IMU, altitude and velocity stopped, command_applied went on at 50 Hz,
    and quad_state stayed 3-6 ms old while its height drifted from 1.0 to 2.0 m in 2 s. Commands
    move the model, not the stamp: after max_prediction_s the state after the last measurement is
    published at its stamp, and its age grows with the silence."""
    t_stop = hover_stream(rig, T0, 1.0)
    limit = rig.node.max_prediction
    assert limit == pytest.approx(0.2)
    rig.states.clear()
    for k in range(1, 101):  # 2 s of commands alone, a climb, each a little different
        rig.send(command_msg(t_stop + 0.02 * k, [0.5 + 0.001 * (k % 2), 0.0, 0.0, 0.0]), "command")
    assert rig.node.ukf.t > t_stop + 1.9  # the model did move on
    rig.clock(rig.now + 0.001)
    rig.spin_until(lambda: False, 0.05)
    stamps = [odometry(m)[0] for m in rig.states]
    assert len(stamps) > 80
    assert max(stamps) <= t_stop + limit + 1e-6  # never further than the prediction limit
    held = [m for m in rig.states if odometry(m)[0] == pytest.approx(t_stop, abs=1e-9)]
    assert len(held) > 80  # from t_stop + 0.2 on: the state just after the last IMU sample
    t, y, _, _ = odometry(rig.states[-1])
    assert rig.now - t == pytest.approx(2.0, abs=0.03)  # the age is the measurement's
    assert y[2] == pytest.approx(1.0, abs=0.02)  # not the commands' dead reckoning
    assert rig.spin_until(lambda: rig.diagnostics and "silent" in rig.diagnostics[-1].status[0].message)
    status = rig.diagnostics[-1].status[0]
    values = values_of(rig.diagnostics[-1])
    assert status.level == status.WARN
    for s in ("imu", "altitude", "velocity"):
        assert f"{s} silent for" in status.message and float(values[f"silent_{s}_s"]) > 1.0
    assert float(values["measurement_age_s"]) > 1.0 and values["quad_state"] == "held at the newest measurement"
    assert float(values["newest_measurement_stamp_s"]) == pytest.approx(t_stop, abs=1e-6)
    assert rig.spin_until(lambda: rig.warnings("no measurement fused for"))
    # the sensors come back: fresh again, stamped at the clock
    t_back = rig.now + 0.01
    hover_stream(rig, t_back, 0.1)
    msg = next_state(rig)
    assert msg is not None and odometry(msg)[0] == pytest.approx(rig.now, abs=1e-6)


def test_a_stamp_far_ahead_is_dropped_at_once_and_the_node_keeps_publishing(rig):
    """+1e5 s (or the wall clock on sim time) made UKF 1 predict in ten million steps: 100 % CPU, no
    output. It is refused at the door against the node's clock; the node answers within a second."""
    import time

    t = hover_stream(rig, T0, 0.2)
    level = [0.0, 0.0, 0.0, 1.0]
    # (one warning per stream every 5 s: the one behind the clock comes first on its stream)
    for stream, msg in (("imu", imu_msg(t + 1e5, level, [0.0, 0.0, 0.0])),
                        ("imu", imu_msg(time.time(), level, [0.0, 0.0, 0.0])),
                        ("velocity", velocity_msg(t - 5.0, [0.0, 0.0, 0.0])),  # behind: beyond the window
                        ("velocity", velocity_msg(t + 1e5, [0.0, 0.0, 0.0])),
                        ("altitude", range_msg(t + 1e5, 1.0)),
                        ("command", command_msg(t + 1e5, [0.0, 0.0, 0.0, 0.0]))):
        before, start = rig.node.received[stream], time.monotonic()
        rig.pubs[stream].publish(msg)
        assert rig.spin_until(lambda: rig.node.received[stream] > before, timeout_s=1.0)
        assert time.monotonic() - start < 1.0
    assert rig.node.malformed["imu.stamp"] == 2 and rig.node.malformed["velocity.stamp"] == 2
    assert rig.node.malformed["altitude.stamp"] == 1 and rig.node.malformed["command.stamp"] == 1
    assert rig.node.ukf.t < t + 1.0
    assert rig.spin_until(lambda: rig.warnings("ahead of the clock") and rig.warnings("behind the clock"))
    # still fusing and publishing, within a second of wall time
    start = time.monotonic()
    hover_stream(rig, t + 0.01, 0.05)
    msg = next_state(rig, timeout_s=1.0)
    assert msg is not None and time.monotonic() - start < 1.0
    assert odometry(msg)[0] == pytest.approx(rig.now, abs=1e-6)


def test_absurd_values_are_dropped_with_the_reason_and_the_node_goes_on(rig):
    t = hover_stream(rig, T0, 0.2)
    level = [0.0, 0.0, 0.0, 1.0]
    fused = rig.node.ukf.accepted["imu"]
    t += 0.01
    rig.send(imu_msg(t, [1e200, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0]))  # its norm overflowed to inf
    rig.send(imu_msg(t, [0.0, 0.0, 0.0, 0.2], [0.0, 0.0, 0.0]))  # no rotation
    rig.send(imu_msg(t, level, [1e300, 0.0, 0.0]))
    rig.send(imu_msg(t, level, [0.0, 60.0, 0.0]))
    assert rig.node.ukf.accepted["imu"] == fused
    # an absurd specific force is fused without it, as a non-finite one
    rig.send(imu_msg(t, level, [0.0, 0.0, 0.0], f=[1e300, 0.0, 9.81]))
    assert rig.node.ukf.accepted["imu"] == fused + 1 and rig.node.malformed["imu.specific_force"] == 1
    rig.send(velocity_msg(t, [1e300, 0.0, 0.0]), "velocity")
    rig.send(command_msg(t, [1e300, 0.0, 0.0, 0.0]), "command")
    rig.send(command_msg(t, [0.0, 0.0, 0.0, 1e3]), "command")
    assert rig.node.malformed == {"imu.quaternion": 2, "imu.range": 2, "imu.specific_force": 1,
                                  "velocity.range": 1, "command.range": 2}
    assert rig.spin_until(lambda: rig.warnings("quaternion norm 1e+200 outside [0.5, 2]")
                          and rig.warnings("angular velocity of 1e+300 rad/s beyond 50 rad/s")
                          and rig.warnings("linear_acceleration of 1e+300 m/s^2 beyond 200")
                          and rig.warnings("velocity of 1e+300 m/s beyond 50")
                          and rig.warnings("zdot_des of 1e+300"))
    hover_stream(rig, t + 0.01, 0.1)
    msg = next_state(rig)
    assert msg is not None and rig.node.ukf.healthy and np.all(np.isfinite(odometry(msg)[1]))
    assert rig.node.resets == 0


def test_a_non_finite_state_resets_from_the_next_measurement_and_says_so(rig):
    t = hover_stream(rig, T0, 0.3)
    xy = np.array([0.4, -0.2])
    rig.node.ukf.ukf.x[0:2] = xy  # where the drone is, for the reset to keep
    rig.node.ukf.ukf.x[3] = math.nan  # forced: a state gone non-finite
    level = [0.0, 0.0, 0.0, 1.0]
    rig.send(velocity_msg(t + 0.01, [0.0, 0.0, 0.0]), "velocity")
    assert rig.node.ukf is None and rig.node.resets == 1
    assert "non-finite" in rig.node.last_reset_reason
    rig.send(imu_msg(t + 0.02, level, [0.0, 0.0, 0.0]))  # the next IMU sample starts it again
    ukf = rig.node.ukf
    assert ukf is not None and ukf.finite
    np.testing.assert_allclose(ukf.state[0:2], xy, atol=1e-9)
    assert ukf.state[2] == pytest.approx(1.0)  # the last altitude range
    rig.diagnostics.clear()
    rig.clock(rig.now + 1.0)
    assert rig.spin_until(lambda: rig.diagnostics)
    values = values_of(rig.diagnostics[-1])
    assert values["resets"] == "1" and "non-finite" in values["last_reset_reason"]
    assert "imu: " in values["accepted"]  # the counts of the filter before the reset are kept
    # a filter that fell further behind its sensors than a prediction may go starts again too
    rig.clock(t + 0.02 + 6.0)
    rig.send(imu_msg(t + 6.02, level, [0.0, 0.0, 0.0]))
    assert rig.node.resets == 2 and "silent that long" in rig.node.last_reset_reason
    assert rig.node.malformed["imu.refused"] == 1
    assert rig.node.ukf is not None and rig.node.ukf.t == pytest.approx(t + 6.02)
    msg = next_state(rig)
    assert msg is not None and np.all(np.isfinite(odometry(msg)[1]))
