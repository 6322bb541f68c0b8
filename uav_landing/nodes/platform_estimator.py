"""platform_estimator (UKF 2): marker poses + the quadrotor estimate -> the mobile robot's state and inputs.

A thin wrapper over :class:`uav_landing.estimation.PlatformUKF`; the filter, its models and its
gating (stale / NaN / numerically rejected updates) live there.

- Marker poses: ``/uav_landing/marker_pose_cov`` (PoseWithCovarianceStamped, the detector's own
  covariance, converted to the filter's right-perturbation convention) or, with
  ``use_marker_covariance: false``, ``/uav_landing/marker_pose`` (PoseStamped, the configured
  ``ukf.marker_*_std``). Both are C_p in the camera optical frame, stamped with the image time.
- Quadrotor state: ``/uav_landing/quad_state`` (Odometry, pose in ``odom``, twist in the body
  frame). The last ``QUAD_BUFFER`` states are kept, and each marker pose (and altimeter range) is
  paired with the quad state at its stamp: interpolated between the states either side of it, or
  carried from the nearest one with its velocity and rates
  (:class:`uav_landing.estimation.quad_history.QuadHistory`). A marker pose without a quad state
  within ``max_quad_state_gap_s`` of its stamp is dropped, and so is one paired with a quad state
  whose height std exceeds ``max_quad_height_std_m``: quad_estimator starts at the height of the
  last altitude range before its first IMU message, 0 m (std 1 m) if none had come, and a graph
  flight whose first marker pose met such a state started the robot 1 m low, then flew with a
  robot velocity settled at 0 instead of 0.25 m/s and landed 25 cm from the target.
- Altimeter: ``/ardrone/altitude`` (Range, the range along world -z to whatever is below). A
  range is fused once the marker is out of view, when the estimate puts the platform under the
  drone and the range passes the filter's gate (``PlatformUKF.update_range``): the height above
  the landing surface in the last tenths of a second. Elsewhere (``ukf.altitude_ground_gate_sigma``)
  a range is the height above the ground the robot drives on, which holds the robot's estimate to
  the drone's through the blind approach. Ranges before initialisation, negative,
  non-finite or beyond the message's ``max_range`` are not fused.
- A marker pose far outside the filter's prediction (``ukf.marker_gate_chi2``, IPPE's mirrored
  pose or a misdetection) is not fused (``filter.marker.gated``); after ``ukf.marker_gate_reset_s``
  of nothing but such poses the filter restarts from the next one (``filter.marker.gate_reset``).
- Initialisation: from the first marker pose with a quad state paired to it, the robot's pose is
  ``robot_pose_from_marker`` (exact inversion of the measurement), v = omega = 0, P0 from
  ``ukf.initial_std``; the filter's clock starts at that image stamp. Nothing is published
  before. A change of the filter's noise or tolerance (``ukf.*``; ``ukf.sigma_points`` is
  read-only) takes effect at once and keeps the estimate; a change of ``model.platform.*`` /
  ``model.camera.*`` rebuilds the models and re-initialises at the next marker pose.
- Outputs at ``publish_rate_hz`` on the node clock's now (``robot_state(now)`` / ``inputs(now)``,
  which predict without moving the filter): the robot keeps being published, with growing
  covariance, through marker loss, for at most ``max_coast_s`` after the newest fused marker pose
  (the last half second before touchdown is flown blind, docs/design.md section 8). Past that,
  platform_state and platform_input carry the state the filter had just after that marker pose,
  at its stamp (``TimedUKF.state_after``), so their stamps' age is the marker's and the
  controller's stale check trips (docs/design.md section 3, "Freshness"). Ranges move the
  filter, but not this: they hold the height, not the robot's position along the ground.

Malformed inputs are dropped with a throttled warning and counted in /diagnostics, never raised:
NaN / inf (``nan``), a quaternion of zero norm or a norm outside [0.5, 2] (``quaternion``), a
magnitude beyond any physical value or a negative or huge covariance (``range``;
:mod:`uav_landing.estimation.guards`), a stamp that is not positive, more than ``max_future_s``
ahead of the node clock or more than ``ukf.replay_window_s + ukf.late_tolerance_s + max_lag_s``
behind it (``stamp``); on sim time before the first /clock, when no stamp can be judged, such
stamps are dropped quietly and not counted (:class:`uav_landing.nodes.common.ClockWait`). What the
filter refuses (a prediction longer than its bound: ValueError) is dropped as
``<stream>.refused``; a filter whose state went non-finite, or that is that far behind a good
stamp, is reset and starts again from the next marker pose (``resets``, ``last_reset_reason``).
"""

from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.time import Time
from sensor_msgs.msg import Range

from uav_landing.estimation import PlatformUKF
from uav_landing.estimation.guards import (MAX_POSITION_M, MAX_PREDICTION_S, covariance_reason, first_reason,
                                           position_reason, rate_reason, speed_reason, stamp_reason)
from uav_landing.estimation.timed_ukf import FilterState
from uav_landing.estimation.quad_history import QuadHistory
from uav_landing.geometry import E_inv, R_to_euler, euler_to_R
from uav_landing.models import CameraModel, PlatformGeometry
from uav_landing.nodes.common import (create_publisher, ClockWait, COMMAND_QOS, SENSOR_QOS, declare_from_schema,
                                      float_range, quaternion_xyzw, read_params, rotation_of, spin_node,
                                      stamp_s, ThrottledWarner)
from uav_landing.params import CameraParams, PlatformEstimatorParams, PlatformParams, config_dir, read_ros_yaml

NAME = "platform_estimator"
UKF_PREFIX = "ukf."
PLATFORM_PREFIX = "model.platform."
CAMERA_PREFIX = "model.camera."
WORLD_FRAME = "odom"
ROBOT_FRAME = "pioneer/base_link"
QUAD_BUFFER = 50  # quad states kept for pairing: 0.5 s at 100 Hz
_POSE = [0, 1, 2, 6, 7, 8]  # P and euler in x_q / x_m
CORE_ERRORS = (ValueError, ArithmeticError, RuntimeError)  # what a filter call may raise (LinAlgError is a ValueError)


def euler_from_world_rotvec(euler: np.ndarray) -> np.ndarray:
    """J with d euler = J delta for a small world-frame rotation exp([delta]x) R (ROS pose covariance's)."""
    return E_inv(euler) @ euler_to_R(euler).T


class PlatformEstimatorNode(Node):
    """Publishes /uav_landing/platform_state and /uav_landing/platform_input (module docstring)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NAME, **kwargs)
        est = read_ros_yaml(config_dir() / "estimators.yaml", NAME)
        model = read_ros_yaml(config_dir() / "ardrone_pioneer.yaml", NAME).get("model", {})
        declare_from_schema(self, PlatformEstimatorParams, UKF_PREFIX, est.get("ukf", {}), ["ukf.sigma_points"])
        declare_from_schema(self, PlatformParams, PLATFORM_PREFIX, model.get("platform", {}))
        declare_from_schema(self, CameraParams, CAMERA_PREFIX, model.get("camera", {}))
        d = self.declare_parameter
        d("use_marker_covariance", True, ParameterDescriptor(
            read_only=True, description="subscribe /uav_landing/marker_pose_cov and fuse its covariance; "
                                        "false: /uav_landing/marker_pose with the configured stds"))
        d("publish_rate_hz", 25.0, ParameterDescriptor(read_only=True, description="output rate [Hz]"))
        d("max_quad_state_gap_s", 0.2, ParameterDescriptor(
            description="[s] a marker pose is fused only with a quad state stamped this close to it"))
        d("max_quad_height_std_m", 0.5, ParameterDescriptor(
            description="[m] marker poses and ranges are fused only with a quad state whose height std "
                        "is at most this: before its first altitude range quad_estimator holds the "
                        "height it started with (0 m, std 1 m), and a robot placed from it is that far "
                        "off. After it the std is a few cm over level ground and 0.23 m on the paper's "
                        "13 deg ramp (the ground's height below an odom x known to 1 m)",
            floating_point_range=[float_range(0.001, 100.0)]))
        d("max_future_s", 1.0, ParameterDescriptor(
            description="[s] a message stamped further ahead of the node clock is dropped (stamps of another "
                        "clock: the wall clock while the node runs on sim time)",
            floating_point_range=[float_range(0.0, 60.0)]))
        d("max_lag_s", 0.5, ParameterDescriptor(
            description="[s] a message stamped more than ukf.replay_window_s + ukf.late_tolerance_s + this "
                        "behind the node clock is dropped: older than any state the filter goes back to, or "
                        "of another clock", floating_point_range=[float_range(0.0, 60.0)]))
        d("max_coast_s", 1.5, ParameterDescriptor(
            description="[s] the outputs are predicted at most this far past the newest fused marker pose "
                        "(the blind approach before touchdown: about 0.5 s in paper.yaml); past it they carry "
                        "the state just after that pose, at its stamp, so their age is the marker's",
            floating_point_range=[float_range(0.0, MAX_PREDICTION_S)]))
        self.warner = ThrottledWarner(self.get_logger().warning)
        self.clock_wait = ClockWait(self)
        self.ukf: PlatformUKF | None = None
        self._build_models()
        self.ranges = 0
        self._quad = QuadHistory(QUAD_BUFFER)
        self.markers = 0
        self.rejected: dict[str, int] = {}  # by the node (malformed, no quad state), before the filter
        self._last_marker: Time | None = None
        # freshness: the stamp of the newest fused marker pose, the filter just after it, and the
        # outputs published from that state once it is older than max_coast_s
        self._t_marker = -math.inf
        self._marker_state: FilterState | None = None
        self._held: tuple[Odometry, TwistStamped] | None = None
        self.resets = 0
        self.last_reset_reason = ""
        self._retired: dict[str, int] = {}  # the dropped counts of the filters reset, for /diagnostics

        self.state_pub = create_publisher(self, Odometry, "uav_landing/platform_state", COMMAND_QOS)
        self.input_pub = create_publisher(self, TwistStamped, "uav_landing/platform_input", COMMAND_QOS)
        self.diag_pub = create_publisher(self, DiagnosticArray, "/diagnostics", COMMAND_QOS)
        if self.get_parameter("use_marker_covariance").value:
            self.create_subscription(PoseWithCovarianceStamped, "uav_landing/marker_pose_cov",
                                     self._on_marker_cov, SENSOR_QOS)
        else:
            self.create_subscription(PoseStamped, "uav_landing/marker_pose", self._on_marker, SENSOR_QOS)
        self.create_subscription(Odometry, "uav_landing/quad_state", self._on_quad_state, SENSOR_QOS)
        self.create_subscription(Range, "ardrone/altitude", self._on_range, SENSOR_QOS)
        self.create_timer(1.0 / float(self.get_parameter("publish_rate_hz").value), self._publish)
        self.create_timer(1.0, self._diagnose)
        self.add_post_set_parameters_callback(self._on_params_set)

    # -- parameters -------------------------------------------------------------------------

    def _build_models(self) -> None:
        self.params: PlatformEstimatorParams = read_params(self, PlatformEstimatorParams, UKF_PREFIX)
        platform = read_params(self, PlatformParams, PLATFORM_PREFIX)
        self.platform_size = platform.size_m
        self.geometry = PlatformGeometry.from_params(platform)
        self.camera = CameraModel(read_params(self, CameraParams, CAMERA_PREFIX))
        # A throw-away filter for robot_pose_from_marker (it needs only the models).
        self._init_helper = PlatformUKF(self.geometry, self.camera, self.params, np.zeros(8))

    def _on_params_set(self, params) -> None:
        names = [p.name for p in params]
        if any(n.startswith((PLATFORM_PREFIX, CAMERA_PREFIX)) for n in names) or self.ukf is None:
            # Validated already by the schema's on-set callback. New geometry makes the state's
            # meaning change: start again from the next marker pose.
            if any(n.startswith((UKF_PREFIX, PLATFORM_PREFIX, CAMERA_PREFIX)) for n in names):
                self._build_models()
                self._discard()
                self.get_logger().info("parameters changed: re-initialising at the next marker pose")
        elif any(n.startswith(UKF_PREFIX) for n in names):
            self._build_models()
            self.ukf.retune(self.params)  # noise only: the estimate goes on
            self.get_logger().info("parameters changed: " + ", ".join(names))

    # -- inputs -----------------------------------------------------------------------------

    def _reject(self, key: str, message: str) -> None:
        self.rejected[key] = self.rejected.get(key, 0) + 1
        self.warner.warn(key, message)

    def _discard(self) -> None:
        """No filter: the next marker pose with a quad state starts one."""
        if self.ukf is not None:
            for k, n in self.ukf.dropped.items():
                self._retired[f"filter.{k}"] = self._retired.get(f"filter.{k}", 0) + n
        self.ukf = None
        self._t_marker, self._marker_state, self._held = -math.inf, None, None

    def _reset(self, reason: str) -> None:
        self._discard()
        self.resets += 1
        self.last_reset_reason = reason
        self.get_logger().error(f"filter reset ({self.resets} so far): {reason}; it starts again from the "
                                f"next marker pose")

    def _core(self, stream: str, t: float, call) -> bool:
        """``call()`` on the filter: what it raises becomes a dropped message (``<stream>.refused``), a
        filter too far behind a good stamp or gone non-finite is reset. True when fused."""
        ukf = self.ukf
        try:
            ok = bool(call())
        except CORE_ERRORS as exc:
            ok = False
            self._reject(f"{stream}.refused", f"the filter refused a {stream} at {t:.3f}: {exc}")
            if self.ukf is ukf and ukf is not None and t - ukf.t > ukf.max_prediction_s:
                self._reset(f"a {stream} {t - ukf.t:.2f} s after the filter's time: {exc}")
                return False
            if self.ukf is ukf and ukf is not None and not ukf.healthy:
                self._reset(ukf.unhealthy_reason + f" (at a {stream} stamped {t:.3f} s: {exc})")
                return False
        if self.ukf is not None and not self.ukf.finite:
            self._reset(f"the state went non-finite (at a {stream} stamped {t:.3f} s)")
            return False
        return ok

    def _stamp_ok(self, t: float, stream: str, what: str) -> bool:
        """Whether stamp t can be used; if not, the drop is counted and warned as ``<stream>.stamp``."""
        now = self.get_clock().now().nanoseconds * 1e-9
        behind = self.params.replay_window_s + self.params.late_tolerance_s + float(
            self.get_parameter("max_lag_s").value)
        problem = stamp_reason(t, now, float(self.get_parameter("max_future_s").value), behind)
        if problem is None:
            return True
        # On sim time before /clock runs every stamp is zero or ahead of a clock at 0: nothing is
        # wrong with the input yet.
        if not self.clock_wait.waiting():
            self._reject(f"{stream}.stamp", f"dropped {what}: {problem}")
        return False

    def _on_quad_state(self, msg: Odometry) -> None:
        t = stamp_s(msg.header.stamp)
        if not self._stamp_ok(t, "quad_state", "a quad state"):
            return
        p, v, w = msg.pose.pose.position, msg.twist.twist.linear, msg.twist.twist.angular
        R = rotation_of(msg.pose.pose.orientation)
        if isinstance(R, str):
            self._reject("quad_state.quaternion", f"dropped a quad state: {R}")
            return
        if not all(math.isfinite(a) for a in (p.x, p.y, p.z, v.x, v.y, v.z, w.x, w.y, w.z)):
            self._reject("quad_state.nan", "dropped a quad state with a NaN or infinite field")
            return
        C = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
        problem = first_reason(position_reason([p.x, p.y, p.z]), speed_reason([v.x, v.y, v.z]),
                               rate_reason([w.x, w.y, w.z]), covariance_reason(C, "pose covariance"))
        if problem is not None:
            if problem.startswith("non-finite"):
                self._reject("quad_state.nan", "dropped a quad state with a NaN or infinite field")
            else:
                self._reject("quad_state.range", f"dropped a quad state: {problem}")
            return
        euler = R_to_euler(R)
        # x_q = [P, V (world), euler, omega (body)]; the Odometry twist is in the body frame.
        x_q = np.concatenate([[p.x, p.y, p.z], R @ np.array([v.x, v.y, v.z]), euler, [w.x, w.y, w.z]])
        T = np.eye(6)
        T[3:, 3:] = euler_from_world_rotvec(euler)
        P_q = np.zeros((12, 12))
        P_q[np.ix_(_POSE, _POSE)] = T @ C @ T.T
        # (the twist covariance is not used by the filter: only position and attitude enter)
        if not (np.all(np.isfinite(x_q)) and np.all(np.isfinite(P_q))):
            self._reject("quad_state.nan", "dropped a quad state with a NaN or infinite field")
            return
        self._quad.add(t, x_q, P_q)

    def _quad_at(self, t: float, stream: str) -> tuple[np.ndarray, np.ndarray] | None:
        """The quad state at t, if one was buffered within max_quad_state_gap_s of it and its
        height is settled (max_quad_height_std_m); else None, the drop counted for ``stream``."""
        quad = self._quad.at(t, float(self.get_parameter("max_quad_state_gap_s").value))
        if quad is None:
            self._reject(f"{stream}.no_quad_state", f"dropped a {stream} at {t:.3f}: no quad state near its stamp")
            return None
        sd_z, limit = math.sqrt(max(quad[1][2, 2], 0.0)), float(self.get_parameter("max_quad_height_std_m").value)
        if not sd_z <= limit:
            self._reject(f"{stream}.quad_unsettled", f"dropped a {stream} at {t:.3f}: the quad state's height "
                                                     f"std is {sd_z:.3f} m (max {limit:g})")
            return None
        return quad

    def _on_marker_cov(self, msg: PoseWithCovarianceStamped) -> None:
        self._fuse(msg.header, msg.pose.pose, np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6))

    def _on_marker(self, msg: PoseStamped) -> None:
        self._fuse(msg.header, msg.pose, None)

    def _fuse(self, header, pose, cov: np.ndarray | None) -> None:
        self.markers += 1
        t = stamp_s(header.stamp)
        if not self._stamp_ok(t, "marker", "a marker pose"):
            return
        R_cp = rotation_of(pose.orientation)
        if isinstance(R_cp, str):
            self._reject("marker.quaternion", f"dropped a marker pose: {R_cp}")
            return
        P_pc = np.array([pose.position.x, pose.position.y, pose.position.z], dtype=float)
        if not np.all(np.isfinite(P_pc)) or (cov is not None and not np.all(np.isfinite(cov))):
            self._reject("marker.nan", "dropped a marker pose with a NaN or infinite field")
            return
        problem = first_reason(position_reason(P_pc), None if cov is None else covariance_reason(cov))
        if problem is not None:
            self._reject("marker.range", f"dropped a marker pose: {problem}")
            return
        R_marker = None
        if cov is not None and np.all(np.diag(cov) > 0.0):
            # The detector's rotation error is a left perturbation in the optical frame; the filter
            # wants it on the right, in C_p's axes (MarkerObservation.covariance_local).
            T = np.eye(6)
            T[3:, 3:] = R_cp.T
            R_marker = T @ cov @ T.T
        quad = self._quad_at(t, "marker")
        if quad is None:
            return
        x_q, P_q = quad
        if self.ukf is None:
            P_m, euler_m = self._init_helper.robot_pose_from_marker(P_pc, R_cp, x_q)
            self.ukf = PlatformUKF(self.geometry, self.camera, self.params,
                                   np.concatenate([P_m, euler_m, [0.0, 0.0]]), t0=t,
                                   platform_size=self.platform_size)
            self.ukf.P_q_position = P_q[0:3, 0:3].copy()
            self.get_logger().info(f"initialised from a marker pose at {t:.3f}: robot at {np.round(P_m, 3).tolist()}")
        ukf = self.ukf
        if self._core("marker", t, lambda: ukf.update_marker(t, P_pc, R_cp, x_q, P_q, R_marker)):
            self._last_marker = self.get_clock().now()
            if t >= self._t_marker:
                self._t_marker, self._marker_state, self._held = t, self.ukf.state_after(t), None
        elif self.ukf is not None:
            reasons = ", ".join(f"{k}: {n}" for k, n in sorted(self.ukf.dropped.items()))
            self.warner.warn("marker.filter", f"the filter dropped a marker pose at {t:.3f} (so far {reasons})")

    def _on_range(self, msg: Range) -> None:
        self.ranges += 1
        t = stamp_s(msg.header.stamp)
        if not self._stamp_ok(t, "range", "an altitude range"):
            return
        r = msg.range
        if not math.isfinite(r) or r < 0.0 or r > MAX_POSITION_M or (msg.max_range > 0.0 and r > msg.max_range):
            # +inf is REP 117's "no return": nothing to fuse, but not malformed either
            if not (r == math.inf):
                self._reject("range.invalid", f"dropped an altitude range of {r}")
            return
        if self.ukf is None:
            return
        quad = self._quad_at(t, "range")
        if quad is None:
            return
        ukf = self.ukf
        self._core("range", t, lambda: ukf.update_range(t, r, quad[0]))

    # -- outputs ----------------------------------------------------------------------------

    def _publish(self) -> None:
        ukf = self.ukf
        if ukf is None:
            return
        now = self.get_clock().now()
        t = now.nanoseconds * 1e-9
        age = t - self._t_marker
        try:
            if age <= float(self.get_parameter("max_coast_s").value):
                msgs = self._outputs(now.to_msg(), *ukf.robot_state(t), *ukf.inputs(t))
            else:
                self.warner.warn("coast", f"no marker pose fused for {age:.2f} s: platform_state holds the state "
                                          f"at the newest one, stamped {self._t_marker:.3f} s")
                if self._held is None and self._marker_state is not None:
                    at = self._marker_state
                    stamp = Time(nanoseconds=int(round(at.t * 1e9))).to_msg()
                    self._held = self._outputs(stamp, *ukf.robot_state(at=at), *ukf.inputs(at=at))
                msgs = self._held
        except CORE_ERRORS as exc:
            if not ukf.healthy:
                self._reset(ukf.unhealthy_reason + f" (publishing: {exc})")
            else:
                self.warner.warn("publish", f"platform_state not published: {exc}")
            return
        if msgs is None:
            return
        if not all(math.isfinite(v) for v in (msgs[0].pose.pose.position.x, msgs[0].pose.pose.position.y,
                                              msgs[0].pose.pose.position.z, msgs[1].twist.linear.x,
                                              msgs[1].twist.angular.z)):
            return self._reset("the published state went non-finite")
        self.state_pub.publish(msgs[0])
        self.input_pub.publish(msgs[1])

    def _outputs(self, stamp, x_m: np.ndarray, P_x: np.ndarray, u: np.ndarray,
                 P_u: np.ndarray) -> tuple[Odometry, TwistStamped]:
        """platform_state and platform_input of the robot state x_m and inputs u (with covariances), at ``stamp``."""
        R_m = euler_to_R(x_m[6:9])
        odom = Odometry()
        odom.header.stamp = stamp
        odom.header.frame_id = WORLD_FRAME
        odom.child_frame_id = ROBOT_FRAME
        pp = odom.pose.pose
        pp.position.x, pp.position.y, pp.position.z = (float(v) for v in x_m[0:3])
        pp.orientation.x, pp.orientation.y, pp.orientation.z, pp.orientation.w = quaternion_xyzw(R_m)
        J = np.eye(6)
        J[3:, 3:] = np.linalg.inv(euler_from_world_rotvec(x_m[6:9]))  # euler -> world rotation vector
        odom.pose.covariance = [float(v) for v in (J @ P_x[np.ix_(_POSE, _POSE)] @ J.T).ravel()]
        # Twist in the child frame: the unicycle's v along x and omega about z, the filter's inputs.
        tw = odom.twist.twist
        tw.linear.x, tw.angular.z = float(u[0]), float(u[1])
        C = np.zeros((6, 6))
        C[np.ix_([0, 5], [0, 5])] = P_u
        odom.twist.covariance = [float(v) for v in C.ravel()]
        cmd = TwistStamped()
        cmd.header.stamp = odom.header.stamp
        cmd.header.frame_id = ROBOT_FRAME
        cmd.twist.linear.x, cmd.twist.angular.z = float(u[0]), float(u[1])
        return odom, cmd

    def _diagnose(self) -> None:
        age = (math.nan if self._last_marker is None
               else (self.get_clock().now() - self._last_marker).nanoseconds * 1e-9)
        status = DiagnosticStatus(name=f"{NAME}: UKF 2", hardware_id="pioneer")
        ok = self.ukf is not None and age < 1.0
        status.level = DiagnosticStatus.OK if ok else DiagnosticStatus.WARN
        status.message = ("ok" if ok else "not initialised (no marker pose with a quad state yet)"
                          if self.ukf is None else "coasting: no recent marker pose")
        if self.ukf is None and self.resets:
            status.message += f"; reset: {self.last_reset_reason}"
        elif not ok and self.ukf is not None and not age <= float(self.get_parameter("max_coast_s").value):
            status.message += f" for {age:.2f} s: platform_state held at the newest one"
        dropped = {**self.rejected, **self._retired}
        if self.ukf is not None:
            for k, n in self.ukf.dropped.items():
                dropped[f"filter.{k}"] = dropped.get(f"filter.{k}", 0) + n
        now_s = self.get_clock().now().nanoseconds * 1e-9
        marker_age = now_s - self._t_marker
        coast = float(self.get_parameter("max_coast_s").value)
        status.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ("initialised", self.ukf is not None), ("markers_received", self.markers),
            ("markers_accepted", 0 if self.ukf is None else self.ukf.accepted["marker"]),
            ("ranges_received", self.ranges),
            ("ranges_fused", 0 if self.ukf is None else self.ukf.accepted["range"]),
            ("ground_ranges_fused", 0 if self.ukf is None else self.ukf.accepted["range_ground"]),
            ("dropped", ", ".join(f"{k}: {n}" for k, n in sorted(dropped.items()))),
            ("last_marker_age_s", f"{age:.3f}"),
            # the freshness platform_state's stamp stands for (docs/design.md section 3)
            ("marker_age_s", f"{marker_age:.3f}" if self.ukf is not None else "nan"),
            ("newest_marker_stamp_s", f"{self._t_marker:.6f}" if self.ukf is not None else "nan"),
            ("platform_state", "none" if self.ukf is None else "predicted to now" if marker_age <= coast
             else "held at the newest marker pose"),
            ("resets", self.resets), ("last_reset_reason", self.last_reset_reason),
            # against ukf.marker_gate_chi2: how close to the gate the poses come
            ("last_marker_d2", f"{math.nan if self.ukf is None else self.ukf.last_marker_d2:.2f}"),
            ("quad_states_buffered", len(self._quad)))]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(array)


def main(args: list[str] | None = None) -> int:
    return spin_node(PlatformEstimatorNode, args)
