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
- Output: ``nav_msgs/Odometry`` at ``publish_rate_hz`` on a node-clock timer. Stamp = the time
  the state is for, and only measurements move it (docs/design.md section 3, "Freshness"): while
  the newest fused measurement (IMU, altitude or velocity; a command is none) is at most
  ``max_prediction_s`` older than the clock, the filter predicted to the clock's now *without
  moving it* (``QuadUKF.transform``; the filter's own state where a command's latency took it
  past now); once it is older, the state the filter had just after that measurement, at its
  stamp (``TimedUKF.state_after``), so the stamp's age is the measurement's and a consumer's
  stale check trips. Commands keep moving the model meanwhile: the flight resumes from it when a
  sensor does. ``pose`` = position and orientation in ``odom``; ``twist`` is in the child frame
  ``ardrone_base_link`` as ROS wants it: body-frame velocity R^T V and body rates. Covariances
  are the unscented transform of the 12x12 filter covariance into the two 6x6 blocks; the
  rotation part of the pose covariance is the ZYX Euler-angle covariance (roll, pitch, yaw),
  an approximation of the rotation-vector covariance (exact at small angles, level flight).
- Malformed messages are dropped with a throttled warning and counted by ``<stream>.<reason>``:
  NaN/inf fields (``nan``), a quaternion of zero norm or a norm outside [0.5, 2]
  (``quaternion``), a magnitude beyond any physical value (``range``: rates over 50 rad/s,
  velocities over 50 m/s, a specific force over 200 m/s^2 is fused without it as a non-finite
  one is; :mod:`uav_landing.estimation.guards`), a stamp that is not positive, more than
  ``max_future_s`` ahead of the node clock or more than ``ukf.replay_window_s +
  ukf.late_tolerance_s + max_lag_s`` behind it (``stamp``; on sim time before the first /clock
  such stamps are dropped quietly and not counted: :class:`uav_landing.nodes.common.ClockWait`).
  What the filter itself refuses (a prediction longer than its bound: ValueError) is dropped as
  ``<stream>.refused``; a filter that is that far behind a good stamp (its sensors were silent
  that long), or whose state went non-finite, is reset and starts again from the next IMU
  message (``resets`` and ``last_reset_reason`` on /diagnostics; x and y kept from the last
  finite estimate, z from the newest altitude range). Nothing raises out of a callback.
- ``/diagnostics`` at 1 Hz: the filter's own drop counters (stale, nan, rejected), the accepted
  counts, the age of the newest fused measurement, and each sensor stream that is silent (no
  usable message for ``SILENT_S``), by name and for how long.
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
from uav_landing.estimation.guards import (MAX_PREDICTION_S, accel_reason, angle_reason, first_reason, rate_reason,
                                           speed_reason, stamp_reason, unit_quaternion)
from uav_landing.estimation.timed_ukf import FilterState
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
SENSORS = ("imu", "altitude", "velocity")  # the streams whose messages are measurements
SILENT_S = 0.5  # [s] a sensor stream with no usable message for this long is reported silent
CORE_ERRORS = (ValueError, ArithmeticError, RuntimeError)  # what a filter call may raise (LinAlgError is a ValueError)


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
            "[s] the published state is predicted at most this far past the newest fused measurement "
            "(IMU, altitude, velocity; commands move the model, never the stamp); once that is older, "
            "quad_state carries the state just after it, at its stamp, so the stamp's age is the "
            "measurement's", 0.0, MAX_PREDICTION_S))
        self.declare_parameter("max_future_s", 1.0, _double(
            "[s] a message stamped further ahead of the node clock is dropped (stamps of another clock: "
            "the wall clock while the node runs on sim time); the filter would have to predict to it", 0.0, 60.0))
        self.declare_parameter("max_lag_s", 0.5, _double(
            "[s] a message stamped more than ukf.replay_window_s + ukf.late_tolerance_s + this behind the "
            "node clock is dropped: older than any state the filter goes back to, or of another clock", 0.0, 60.0))
        g = self.get_parameter
        self.surface_height = g("altitude.surface_height_m").value
        normal = ground_normal(math.radians(g("altitude.ground_slope_deg").value),
                               math.radians(g("altitude.ground_slope_heading_deg").value))
        self.ground = (np.array([0.0, 0.0, self.surface_height]), normal)
        self.max_range = g("altitude.max_range_m").value
        self.max_prediction = g("max_prediction_s").value
        self.max_future = g("max_future_s").value
        self.max_lag = g("max_lag_s").value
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
        # freshness: the stamp of the newest fused measurement, the filter just after it, and the
        # output published from that state once it is older than max_prediction_s
        self._t_meas = -math.inf
        self._meas_state: FilterState | None = None
        self._held: Odometry | None = None
        self._heard: dict[str, float] = {}  # node clock [s] at the last usable message, by sensor stream
        self.resets = 0
        self.last_reset_reason = ""
        self._last_xy: np.ndarray | None = None  # x, y of the last finite estimate: kept through a reset
        self._retired_accepted: Counter[str] = Counter()  # counts of the filters reset, kept for /diagnostics
        self._retired_dropped: Counter[str] = Counter()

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

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _stamp(self, stream: str, header) -> float | None:
        """The stamp in seconds, or None (counted and warned as ``<stream>.stamp``): not positive,
        too far ahead of the node clock (``max_future_s``) or behind it (beyond the replay window)."""
        t = stamp_s(header.stamp)
        if header.stamp.sec < 0 or t <= 0.0:
            problem = f"stamp {header.stamp.sec}.{header.stamp.nanosec:09d} is not positive"
        else:
            behind = self.params.replay_window_s + self.params.late_tolerance_s + self.max_lag
            problem = stamp_reason(t, self._now(), self.max_future, behind)
        if problem is None:
            return t
        # On sim time before /clock runs these are the plant's t = 0 (or a source as unstarted
        # as the clock), and every stamp is ahead of a clock at 0: not malformed, nothing to warn about yet.
        if not self.clock_wait.waiting():
            self._drop(stream, "stamp", problem)
        return None

    def _heard_from(self, stream: str) -> None:
        self._heard[stream] = self._now()

    def _core(self, stream: str, t: float, call) -> bool:
        """``call()`` on the filter: what it raises becomes a dropped message (``<stream>.refused``), a
        filter too far behind a good stamp or gone non-finite is reset. True when fused."""
        ukf = self.ukf
        try:
            ok = bool(call())
        except CORE_ERRORS as exc:
            ok = False
            self._drop(stream, "refused", f"the filter refused it: {exc}")
            if self.ukf is ukf and ukf is not None and t - ukf.t > ukf.max_prediction_s:
                # the stamp passed the door, so the filter is what is behind: its sensors were silent
                self._reset(f"a {stream} message {t - ukf.t:.2f} s after the filter's time (its sensors "
                            f"were silent that long)")
            elif self.ukf is ukf and ukf is not None and not ukf.healthy:
                self._reset(ukf.unhealthy_reason + f" (at a {stream} message stamped {t:.3f} s: {exc})")
                return False
        if self.ukf is not None and not self.ukf.finite:
            self._reset(f"the state went non-finite (at a {stream} message stamped {t:.3f} s)")
            return False
        if ok and stream in SENSORS:
            self._last_update = self.get_clock().now()
            if t >= self._t_meas:
                self._t_meas = t
                self._meas_state = self.ukf.state_after(t)
                self._held = None
        return ok

    def _reset(self, reason: str) -> None:
        """Discard the filter: it starts again from the next IMU message (x, y kept from the last finite estimate)."""
        if self.ukf is not None:
            self._retired_accepted += self.ukf.accepted
            self._retired_dropped += self.ukf.dropped
            if np.all(np.isfinite(self.ukf.state[0:2])):
                self._last_xy = self.ukf.state[0:2].copy()
        self.ukf = None
        self.resets += 1
        self.last_reset_reason = reason
        self._t_meas, self._meas_state, self._held = -math.inf, None, None
        self._imu_next, self._imu_fused, self._f_skipped = -math.inf, -math.inf, []
        self.get_logger().error(f"filter reset ({self.resets} so far): {reason}; it starts again from the "
                                f"next IMU message")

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
        q = unit_quaternion(q)  # its norm without overflow: (1e200, 0, 0, 1) is refused, not zeroed
        if isinstance(q, str):
            return self._drop("imu", "quaternion", "orientation quaternion of zero norm" if q.startswith("zero")
                              else f"orientation: {q}")
        problem = rate_reason(omega)
        if problem is not None:
            return self._drop("imu", "range", problem)
        R = Rotation.from_quat(q).as_matrix()
        self._heard_from("imu")
        if self.ukf is None:
            self._start(t, R, omega)
            return
        # sensor_msgs/Imu: covariance[0] = -1 says the field is not filled in
        a = msg.linear_acceleration
        f = None if msg.linear_acceleration_covariance[0] == -1.0 else np.array([a.x, a.y, a.z])
        problem = None if f is None else accel_reason(f, "linear_acceleration")
        if problem is not None:
            self.malformed["imu.specific_force"] += 1
            self.warner.warn("imu.specific_force", f"{problem}: orientation and rates fused, the model "
                             "predicts the translation")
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
        ukf = self.ukf
        self._core("imu", t, lambda: ukf.update_imu(t, R, omega, f))
        if self.ukf is None:  # reset by this sample (its filter too far behind): it starts the next one
            self._start(t, R, omega)

    def _start(self, t: float, R: np.ndarray, omega: np.ndarray) -> None:
        h = self.surface_height + (self._last_range or 0.0)
        xy = np.zeros(2) if self._last_xy is None else self._last_xy
        x0 = np.concatenate([xy, [h], np.zeros(3), R_to_euler(R), omega])
        u0 = None if self._last_command is None else self._last_command[1]
        self.ukf = QuadUKF(self.model, self.params, x0, t0=t, u0=u0)
        self._last_update = self.get_clock().now()
        self._t_meas, self._meas_state, self._held = t, self.ukf.state_after(t), None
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
            return self._drop("altitude", "out_of_range", f"range {r:.3g} m beyond {limit:.2f} m")
        self._heard_from("altitude")
        self._last_range = r  # the height a (re)start takes
        if self.ukf is None:
            return
        ukf = self.ukf
        self._core("altitude", t, lambda: ukf.update_altitude(t, r, self.ground))

    def _on_velocity(self, msg: TwistStamped) -> None:
        self.received["velocity"] += 1
        t = self._stamp("velocity", msg.header)
        if t is None:
            return
        v = msg.twist.linear
        if not _finite(v.x, v.y, v.z):
            return self._drop("velocity", "nan", "non-finite velocity")
        problem = speed_reason([v.x, v.y, v.z])
        if problem is not None:
            return self._drop("velocity", "range", problem)
        self._heard_from("velocity")
        if self.ukf is not None:
            ukf = self.ukf
            self._core("velocity", t, lambda: ukf.update_velocity(t, [v.x, v.y, v.z]))

    def _on_command(self, msg: TwistStamped) -> None:
        self.received["command"] += 1
        t = self._stamp("command", msg.header)
        if t is None:
            return
        tw = msg.twist
        u = np.array([tw.linear.z, tw.angular.x, tw.angular.y, tw.angular.z])
        if not _finite(*u):
            return self._drop("command", "nan", "non-finite command")
        problem = first_reason(speed_reason(u[0], "zdot_des"), angle_reason(u[1:3], "phi_des/theta_des"),
                               rate_reason(u[3], "r_des"))
        if problem is not None:
            return self._drop("command", "range", problem)
        t += self.latency.command_s  # when it acts on the drone
        previous = self._last_command
        self._last_command = (t, u)
        # The bridge resends the flying command at its own rate: an unchanged one changes nothing
        # the filter predicts with, and fusing it would move the filter's clock without a measurement.
        if self.ukf is not None and not (previous is not None and np.array_equal(previous[1], u)
                                         and t >= previous[0]):
            ukf = self.ukf
            self._core("command", t, lambda: ukf.set_command(t, u))

    # -- output ------------------------------------------------------------------------------
    def _silent(self, now: float) -> dict[str, float]:
        """The sensor streams with no usable message for SILENT_S, and for how long [s] (inf: never)."""
        ages = {s: now - self._heard[s] if s in self._heard else math.inf for s in SENSORS}
        return {s: a for s, a in ages.items() if not a < SILENT_S}

    def _said(self, now: float) -> str:
        """The silent streams in words: "imu silent for 1.20 s, velocity never heard"."""
        return ", ".join(f"{s} silent for {a:.2f} s" if math.isfinite(a) else f"{s} never heard"
                         for s, a in self._silent(now).items())

    def _publish(self) -> None:
        ukf = self.ukf
        if ukf is None:
            return
        now = self._now()
        age = now - self._t_meas
        # predicted to now, or the filter's own time where a command's latency took it past now
        t = now if now > ukf.t else ukf.t
        try:
            if t - self._t_meas <= self.max_prediction:  # measurement-backed
                msg = self._odometry(t, *ukf.transform(outputs_of, angles=(3, 4, 5),
                                                       t=t if t > ukf.t else None, rows=True))
            else:
                said = self._said(now) or "no stream silent"
                self.warner.warn("stale", f"no measurement fused for {age:.2f} s ({said}): quad_state holds the "
                                 f"state at the newest one, stamped {self._t_meas:.3f} s")
                if self._held is None and self._meas_state is not None:
                    at = self._meas_state
                    self._held = self._odometry(at.t, *ukf.transform(outputs_of, angles=(3, 4, 5), rows=True, at=at))
                msg = self._held
        except CORE_ERRORS as exc:
            if not ukf.healthy:
                self._reset(ukf.unhealthy_reason + f" (publishing: {exc})")
            else:
                self.warner.warn("publish", f"quad_state not published: {exc}")
            return
        if msg is None:
            return  # the state after the newest measurement has left the history (ukf.replay_window_s 0)
        p = msg.pose.pose.position
        if not (math.isfinite(p.x) and math.isfinite(p.y) and math.isfinite(p.z)):
            return self._reset("the published state went non-finite")
        self._last_xy = np.array([p.x, p.y])
        self.state_pub.publish(msg)

    def _odometry(self, t: float, y: np.ndarray, C: np.ndarray) -> Odometry:
        """The quad_state message of the output y and its covariance C at time t."""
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
        return msg

    def _diagnose(self) -> None:
        ukf = self.ukf
        now = self.get_clock().now()
        now_s = now.nanoseconds * 1e-9
        age = math.nan if self._last_update is None else (now - self._last_update).nanoseconds * 1e-9
        meas_age = now_s - self._t_meas
        silent = self._silent(now_s)
        said = self._said(now_s)
        status = DiagnosticStatus(name=f"{NAME}: UKF 1", hardware_id="ardrone")
        if ukf is None:
            status.level = DiagnosticStatus.WARN
            status.message = "waiting for the first IMU message" + (f" (reset: {self.last_reset_reason})"
                                                                    if self.resets else "")
        elif not age <= 0.5:
            status.level, status.message = DiagnosticStatus.WARN, f"no measurement fused for {age:.2f} s"
            status.message += f": {said}" if said else ""
        elif silent:
            status.level, status.message = DiagnosticStatus.WARN, said
        else:
            status.level, status.message = DiagnosticStatus.OK, "ok"
        fmt = lambda c: ", ".join(f"{k}: {n}" for k, n in sorted(c.items()))  # noqa: E731
        accepted = self._retired_accepted + (ukf.accepted if ukf else Counter())
        dropped = self._retired_dropped + (ukf.dropped if ukf else Counter())
        status.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ("started", ukf is not None), ("received", fmt(self.received)),
            ("accepted", fmt(accepted)), ("dropped_by_filter", fmt(dropped)),
            ("dropped_malformed", fmt(self.malformed)), ("imu_not_fused", self.skipped_imu),
            ("last_update_age_s", f"{age:.3f}"),
            # the freshness quad_state's stamp stands for (docs/design.md section 3)
            ("measurement_age_s", f"{meas_age:.3f}" if ukf else "nan"),
            ("newest_measurement_stamp_s", f"{self._t_meas:.6f}" if ukf else "nan"),
            ("quad_state", "none" if ukf is None else "predicted to now" if meas_age <= self.max_prediction
             else "held at the newest measurement"),
            *((f"silent_{s}_s", f"{now_s - self._heard[s]:.3f}" if s in self._heard else "inf") for s in SENSORS),
            ("silent", ", ".join(silent)),
            ("resets", self.resets), ("last_reset_reason", self.last_reset_reason),
            ("filter_time_s", f"{ukf.t:.3f}" if ukf else "nan"))]
        array = DiagnosticArray(status=[status])
        array.header.stamp = now.to_msg()
        self.diag_pub.publish(array)


def main(args: list[str] | None = None) -> int:
    return spin_node(QuadEstimatorNode, args)
