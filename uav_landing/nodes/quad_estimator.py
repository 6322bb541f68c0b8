"""quad_estimator (UKF 1): the drone's sensors -> /uav_landing/quad_state, a thin wrapper over QuadUKF.

Message stamps drive the filter (``header.stamp``), the node clock (``use_sim_time`` follows
``/clock``) only the publishing timer, so the node runs the same on hardware, the sim or a bag.

- Start: on the first well-formed IMU message: attitude and body rates from it, position
  (0, 0, h) with h the last altitude range received before it (0 if none), zero velocity, P0
  from ``ukf.initial_std``; the command is the last ``command_applied`` seen, else all-zero
  (the drone's hover). Velocity messages before the start are not fused.
- Commands (``/uav_landing/command_applied``, stamped when the bridge sent them) drive the
  model from their stamp plus ``model.latency.command_s``, when they act on the drone; a
  resent, unchanged command changes nothing. IMU samples are fused at most
  ``imu_fusion_rate_hz`` (default: every one; the specific force of those in between averaged
  into the next).
- Altitude: fused as the vertical range to the ground, a plane through (0, 0,
  ``altitude.surface_height_m``) in ``odom`` (the point below the drone at the start) rising by
  ``altitude.ground_slope_deg`` towards ``altitude.ground_slope_heading_deg`` (odom heading,
  0 = +x, counter-clockwise); level by default. Over the platform the sonar sees the platform:
  those ranges fail the filter's innovation gate (``ukf.altitude_gate_sigma``) and are not fused,
  as the paper ignores the altimeter there. Ranges beyond ``altitude.max_range_m`` (or the
  message's own ``max_range``) are ignored.
- IMU: orientation and body rates are fused; the specific force (``linear_acceleration``)
  drives the translation with ``ukf.use_accelerometer`` (QuadUKF says why). A message whose
  orientation covariance starts with -1 (REP 145: no orientation) is dropped; one whose
  linear_acceleration covariance starts with -1, is exactly zero (a driver that leaves it unset),
  or is not finite, is fused without it (the last counted and warned as ``imu.specific_force``).
- Output: ``nav_msgs/Odometry`` at ``publish_rate_hz`` on a node-clock timer, the filter
  predicted to the clock's now *without moving it* (``QuadUKF.transform``), at most
  ``max_prediction_s`` ahead; further ahead (a clock far ahead of the stamps) or behind it, the
  filter's own state at its own time is published. Stamp = the time the state is for.
  ``pose`` = position and orientation in ``odom``; ``twist`` is in the child frame
  ``ardrone_base_link`` as ROS wants it: body-frame velocity R^T V and body rates. Covariances
  are the unscented transform of the 12x12 filter covariance into the two 6x6 blocks; the
  rotation part of the pose covariance is the ZYX Euler-angle covariance (roll, pitch, yaw),
  an approximation of the rotation-vector covariance (exact at small angles, level flight).
- Malformed messages (NaN/inf fields, zero or negative stamps, zero-norm quaternion) are dropped
  with a throttled warning and counted (on sim time before the first /clock a zero stamp is dropped
  quietly and not counted: :class:`uav_landing.nodes.common.ClockWait`); the filter's own drop
  counters (stale, nan, rejected)
  go to ``/diagnostics`` at 1 Hz with the accepted counts and the age of the last update.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.time import Time
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import Imu, Range

from uav_landing.estimation import QuadUKF
from uav_landing.geometry import R_to_euler, euler_to_R
from uav_landing.models import QuadrotorModel
from uav_landing.models.mobile_robot import ground_normal
from uav_landing.nodes.common import (create_publisher, ClockWait, COMMAND_QOS, SENSOR_QOS, declare_from_schema,
                                      float_range, read_params, spin_node, stamp_s, ThrottledWarner)
from uav_landing.params import (LatencyParams, LowLevelGains, QuadEstimatorParams, QuadrotorParams, config_dir,
                                read_ros_yaml)

NAME = "quad_estimator"
UKF_PREFIX = "ukf."
FRAME_ID = "odom"
CHILD_FRAME_ID = "ardrone_base_link"
POSE_IDX = [0, 1, 2, 6, 7, 8]  # x y z roll pitch yaw in x_q


def output_of(x: np.ndarray) -> np.ndarray:
    """[P, euler, R^T V, omega]: what the Odometry carries, from a state x_q."""
    return outputs_of(np.asarray(x, dtype=float)[None, :])[0]


def outputs_of(sigmas: np.ndarray) -> np.ndarray:
    """:func:`output_of` of every row of ``sigmas`` at once (the publisher's unscented transform:
    one call per sigma point was a fifth of the node's CPU at 50 Hz)."""
    X = np.asarray(sigmas, dtype=float)
    R = np.asarray(euler_to_R(X[:, 6:9].T))  # 3 x 3 x n
    v_body = np.einsum("jin,nj->ni", R, X[:, 3:6])  # R^T V per row
    return np.hstack([X[:, 0:3], X[:, 6:9], v_body, X[:, 9:12]])


def _finite(*values) -> bool:
    return all(math.isfinite(v) for v in values)


def _double(desc: str, lo: float, hi: float) -> ParameterDescriptor:
    return ParameterDescriptor(description=desc, read_only=True,
                               floating_point_range=[float_range(lo, hi)])


class QuadEstimatorNode(Node):
    """Fuses /ardrone/imu, /ardrone/altitude, /ardrone/velocity and the applied command."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NAME, **kwargs)
        est = read_ros_yaml(config_dir() / "estimators.yaml", NAME).get("ukf", {})
        model = read_ros_yaml(config_dir() / "ardrone_pioneer.yaml", NAME).get("model", {})
        # Live: noise, tolerances and the altitude gate (QuadUKF.retune, state kept). The sigma
        # points are built into the filter, and the initial std is used only at its start.
        self.params: QuadEstimatorParams = declare_from_schema(self, QuadEstimatorParams, UKF_PREFIX, est,
                                                               ["ukf.sigma_points", "ukf.initial_std"])
        body = declare_from_schema(self, QuadrotorParams, "model.quadrotor.", model.get("quadrotor", {}), ["model"])
        gains = declare_from_schema(self, LowLevelGains, "model.low_level.", model.get("low_level", {}), ["model"])
        # The command acts this long after the bridge sent it (the same value the NMPC compensates
        # and sim_plant flies): the filter's model must switch inputs when the drone does.
        self.latency: LatencyParams = declare_from_schema(self, LatencyParams, "model.latency.", model.get(
            "latency", {}), ["model.latency"])
        # The model's dt/integrator are unused: QuadUKF integrates with its own max_step_s.
        self.model = QuadrotorModel(body, gains, 0.08, "rk2", 1)
        self.declare_parameter("altitude.surface_height_m", 0.0, _double(
            "[m] height in odom of the ground below the drone's start (odom's origin is above it)",
            -100.0, 100.0))
        self.declare_parameter("altitude.ground_slope_deg", 0.0, _double(
            "[deg] slope of the (planar) ground the altimeter sees", 0.0, 45.0))
        self.declare_parameter("altitude.ground_slope_heading_deg", 0.0, _double(
            "[deg] odom heading of the ground's steepest ascent, 0 = +x, counter-clockwise", -360.0, 360.0))
        self.declare_parameter("altitude.max_range_m", 6.0, _double(
            "[m] altitude ranges beyond this are ignored", 0.1, 100.0))
        self.declare_parameter("publish_rate_hz", 50.0, _double("[Hz] rate of /uav_landing/quad_state", 1.0, 500.0))
        self.declare_parameter("imu_fusion_rate_hz", 0.0, _double(
            "[Hz] IMU samples are fused at most this often (0: every one); the specific force of "
            "the samples in between is averaged into the next fused one, which drives the "
            "prediction over their interval. Each fused sample is a UKF update, most of this "
            "node's CPU; but fused at 50 Hz from the sim's 100, the clearance estimate of "
            "paper.yaml's last 0.6 s came out 0.9 cm low in 2 of 3 lockstep flights", 0.0, 1000.0))
        self.declare_parameter("max_prediction_s", 0.2, _double(
            "[s] the published state is predicted at most this far past the last measurement", 0.0, 5.0))
        g = self.get_parameter
        self.surface_height = g("altitude.surface_height_m").value
        normal = ground_normal(math.radians(g("altitude.ground_slope_deg").value),
                               math.radians(g("altitude.ground_slope_heading_deg").value))
        self.ground = (np.array([0.0, 0.0, self.surface_height]), normal)
        self.max_range = g("altitude.max_range_m").value
        self.max_prediction = g("max_prediction_s").value
        rate = g("imu_fusion_rate_hz").value
        self.imu_period = 1.0 / rate if rate > 0.0 else 0.0
        self._imu_next = -math.inf  # stamp from which the next IMU sample is fused
        self._imu_fused = -math.inf  # stamp of the last one fused
        self._f_skipped: list[np.ndarray] = []  # specific forces of the samples not fused since the last

        self.warner = ThrottledWarner(self.get_logger().warning)
        self.clock_wait = ClockWait(self)
        self.ukf: QuadUKF | None = None
        self.malformed: Counter[str] = Counter()  # node-side drops by "<stream>.<reason>"
        self.received: Counter[str] = Counter()
        self._last_range: float | None = None
        self._last_command: tuple[float, np.ndarray] | None = None
        self._last_update: Time | None = None  # node clock at the last accepted measurement
        self.skipped_imu = 0  # IMU samples not fused (imu_fusion_rate_hz)

        self.state_pub = create_publisher(self, Odometry, "uav_landing/quad_state", SENSOR_QOS)
        self.diag_pub = create_publisher(self, DiagnosticArray, "/diagnostics", COMMAND_QOS)
        self.create_subscription(Imu, "ardrone/imu", self._on_imu, SENSOR_QOS)
        self.create_subscription(Range, "ardrone/altitude", self._on_altitude, SENSOR_QOS)
        self.create_subscription(TwistStamped, "ardrone/velocity", self._on_velocity, SENSOR_QOS)
        self.create_subscription(TwistStamped, "uav_landing/command_applied", self._on_command, COMMAND_QOS)
        self.create_timer(1.0 / g("publish_rate_hz").value, self._publish)
        self.create_timer(1.0, self._diagnose)
        self.add_post_set_parameters_callback(self._on_params_set)

    def _on_params_set(self, params) -> None:
        if any(p.name.startswith(UKF_PREFIX) for p in params):
            self.params = read_params(self, QuadEstimatorParams, UKF_PREFIX)  # validated already
            if self.ukf is not None:
                self.ukf.retune(self.params)
            self.get_logger().info("parameters changed: " + ", ".join(p.name for p in params))

    # -- input checks ------------------------------------------------------------------------
    def _drop(self, stream: str, reason: str, detail: str) -> None:
        key = f"{stream}.{reason}"
        self.malformed[key] += 1
        self.warner.warn(key, f"dropped a message ({stream}): {detail}")

    def _stamp(self, stream: str, header) -> float | None:
        t = stamp_s(header.stamp)
        if header.stamp.sec < 0 or t <= 0.0:
            # On sim time before /clock runs these are the plant's t = 0 (or a source as unstarted
            # as the clock): not malformed, and nothing to warn about yet.
            if not self.clock_wait.waiting():
                self._drop(stream, "stamp", f"stamp {header.stamp.sec}.{header.stamp.nanosec:09d} is not positive")
            return None
        return t

    def _accepted(self, ok: bool) -> None:
        if ok:
            self._last_update = self.get_clock().now()

    # -- callbacks ---------------------------------------------------------------------------
    def _on_imu(self, msg: Imu) -> None:
        self.received["imu"] += 1
        t = self._stamp("imu", msg.header)
        if t is None:
            return
        o, w = msg.orientation, msg.angular_velocity
        q = np.array([o.x, o.y, o.z, o.w])
        omega = np.array([w.x, w.y, w.z])
        if not _finite(*q, *omega):
            return self._drop("imu", "nan", "non-finite orientation or angular velocity")
        if msg.orientation_covariance[0] == -1.0:
            return self._drop("imu", "no_orientation", "orientation_covariance[0] = -1 (no orientation)")
        n = float(np.linalg.norm(q))
        if n < 1e-6:
            return self._drop("imu", "quaternion", "orientation quaternion of zero norm")
        R = Rotation.from_quat(q / n).as_matrix()
        if self.ukf is None:
            self._start(t, R, omega)
            return
        # sensor_msgs/Imu: covariance[0] = -1 says the field is not filled in
        a = msg.linear_acceleration
        f = None if msg.linear_acceleration_covariance[0] == -1.0 else np.array([a.x, a.y, a.z])
        if f is not None and not _finite(*f):
            self.malformed["imu.specific_force"] += 1
            self.warner.warn("imu.specific_force", "non-finite linear_acceleration: orientation and rates "
                             "fused, the model predicts the translation")
            f = None
        elif f is not None and not np.any(f):
            # a running accelerometer never reads exactly zero: a driver that leaves the field unset
            # without the -1 covariance (free fall would be the only other reading)
            self.warner.warn("imu.zero_specific_force", "linear_acceleration is exactly zero: taken as not "
                             "filled in; the model predicts the translation")
            f = None
        if self.imu_period > 0.0 and t >= self._imu_fused:  # in order (a late sample is fused as it is)
            if t < self._imu_next - 1e-6:
                if f is not None:  # between two fused samples: its force goes into the next one
                    self._f_skipped.append(f)
                self.skipped_imu += 1
                return
            if f is not None and self._f_skipped:
                f = np.mean([*self._f_skipped, f], axis=0)
            self._f_skipped = []
            # on the schedule, but after a gap from the sample that ends it (no burst)
            self._imu_next = max(self._imu_next + self.imu_period, t + 0.5 * self.imu_period)
            self._imu_fused = t
        self._accepted(self.ukf.update_imu(t, R, omega, f))

    def _start(self, t: float, R: np.ndarray, omega: np.ndarray) -> None:
        h = self.surface_height + (self._last_range or 0.0)
        x0 = np.concatenate([[0.0, 0.0, h], np.zeros(3), R_to_euler(R), omega])
        u0 = None if self._last_command is None else self._last_command[1]
        self.ukf = QuadUKF(self.model, self.params, x0, t0=t, u0=u0)
        self._last_update = self.get_clock().now()
        self.get_logger().info(f"filter started at t = {t:.3f} s, height {h:.2f} m")

    def _on_altitude(self, msg: Range) -> None:
        self.received["altitude"] += 1
        t = self._stamp("altitude", msg.header)
        if t is None:
            return
        r = msg.range
        if not math.isfinite(r) or r < 0.0:
            # +inf is REP 117's "no return": not malformed, but nothing to fuse either.
            return self._drop("altitude", "invalid", f"range {r}")
        limit = min(self.max_range, msg.max_range) if msg.max_range > 0.0 else self.max_range
        if r > limit:
            return self._drop("altitude", "out_of_range", f"range {r:.2f} m beyond {limit:.2f} m")
        if self.ukf is None:
            self._last_range = r
            return
        self._accepted(self.ukf.update_altitude(t, r, self.ground))

    def _on_velocity(self, msg: TwistStamped) -> None:
        self.received["velocity"] += 1
        t = self._stamp("velocity", msg.header)
        if t is None:
            return
        v = msg.twist.linear
        if not _finite(v.x, v.y, v.z):
            return self._drop("velocity", "nan", "non-finite velocity")
        if self.ukf is not None:
            self._accepted(self.ukf.update_velocity(t, [v.x, v.y, v.z]))

    def _on_command(self, msg: TwistStamped) -> None:
        self.received["command"] += 1
        t = self._stamp("command", msg.header)
        if t is None:
            return
        tw = msg.twist
        u = np.array([tw.linear.z, tw.angular.x, tw.angular.y, tw.angular.z])
        if not _finite(*u):
            return self._drop("command", "nan", "non-finite command")
        t += self.latency.command_s  # when it acts on the drone
        previous = self._last_command
        self._last_command = (t, u)
        # The bridge resends the flying command at its own rate: an unchanged one changes nothing
        # the filter predicts with, and fusing it would move the filter's clock without a measurement.
        if self.ukf is not None and not (previous is not None and np.array_equal(previous[1], u)
                                         and t >= previous[0]):
            self.ukf.set_command(t, u)

    # -- output ------------------------------------------------------------------------------
    def _publish(self) -> None:
        ukf = self.ukf
        if ukf is None:
            return
        now = self.get_clock().now().nanoseconds * 1e-9
        ahead = now - ukf.t
        t = now if 0.0 < ahead <= self.max_prediction else ukf.t
        if ahead > self.max_prediction and self._last_update is not None:
            self.warner.warn("stale", f"no measurement for {ahead:.2f} s of node clock: publishing the "
                             f"filter's state at its own time (use_sim_time mismatch or sensors down?)")
        y, C = ukf.transform(outputs_of, angles=(3, 4, 5), t=t if t > ukf.t else None, rows=True)
        C = 0.5 * (C + C.T)
        msg = Odometry()
        msg.header.frame_id, msg.child_frame_id = FRAME_ID, CHILD_FRAME_ID
        msg.header.stamp = Time(nanoseconds=int(round(t * 1e9))).to_msg()
        p, o = msg.pose.pose.position, msg.pose.pose.orientation
        p.x, p.y, p.z = (float(v) for v in y[0:3])
        q = Rotation.from_matrix(euler_to_R(y[3:6])).as_quat()
        o.x, o.y, o.z, o.w = (float(v) for v in (-q if q[3] < 0 else q))
        lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
        lin.x, lin.y, lin.z = (float(v) for v in y[6:9])
        ang.x, ang.y, ang.z = (float(v) for v in y[9:12])
        msg.pose.covariance = [float(v) for v in C[0:6, 0:6].ravel()]
        msg.twist.covariance = [float(v) for v in C[6:12, 6:12].ravel()]
        self.state_pub.publish(msg)

    def _diagnose(self) -> None:
        ukf = self.ukf
        now = self.get_clock().now()
        age = math.nan if self._last_update is None else (now - self._last_update).nanoseconds * 1e-9
        status = DiagnosticStatus(name=f"{NAME}: UKF 1", hardware_id="ardrone")
        if ukf is None:
            status.level, status.message = DiagnosticStatus.WARN, "waiting for the first IMU message"
        elif not age <= 0.5:
            status.level, status.message = DiagnosticStatus.WARN, f"no measurement fused for {age:.2f} s"
        else:
            status.level, status.message = DiagnosticStatus.OK, "ok"
        fmt = lambda c: ", ".join(f"{k}: {n}" for k, n in sorted(c.items()))  # noqa: E731
        status.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ("started", ukf is not None), ("received", fmt(self.received)),
            ("accepted", fmt(ukf.accepted) if ukf else ""), ("dropped_by_filter", fmt(ukf.dropped) if ukf else ""),
            ("dropped_malformed", fmt(self.malformed)), ("imu_not_fused", self.skipped_imu),
            ("last_update_age_s", f"{age:.3f}"),
            ("filter_time_s", f"{ukf.t:.3f}" if ukf else "nan"))]
        array = DiagnosticArray(status=[status])
        array.header.stamp = now.to_msg()
        self.diag_pub.publish(array)


def main(args: list[str] | None = None) -> int:
    return spin_node(QuadEstimatorNode, args)
