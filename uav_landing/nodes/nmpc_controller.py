"""nmpc_controller: the estimates -> the variable-horizon NMPC -> /uav_landing/command (docs/design.md 3).

- Parameters: ``model.*`` (ModelParams) and ``mpc.*`` (MpcParams), defaults from the installed
  ardrone_pioneer.yaml; one NmpcController is built from them at start-up. Live, from the next
  period on (``ros2 param set``, validated against the schema's ranges): ``mpc.weights.*``,
  ``model.input_bounds.{zdot,phi,theta,r}_B``, ``mpc.horizon.search_radius`` and
  ``model.latency.command_s`` (refused unless shorter than ``model.dt``); the rest is
  read-only (built into the solvers, or the model the estimators share). ``stale_timeout_s``
  (read at every tick).
- Inputs, all SENSOR_QOS (best effort: matches a reliable or best-effort publisher, only the
  newest sample matters): ``/uav_landing/quad_state`` (Odometry, pose in odom, twist in the
  body frame), ``/uav_landing/platform_state`` (Odometry: the robot's pose, twist linear.x = v,
  angular.z = omega), ``/uav_landing/platform_input`` (TwistStamped, u_m = [v, omega]).
  Dropped with a throttled warning and counted (``dropped`` on /diagnostics): non-finite fields,
  a quaternion of zero norm or a norm outside [0.5, 2], a magnitude beyond any physical value
  (positions over 1e4 m, velocities over 50 m/s, rates over 50 rad/s;
  :mod:`uav_landing.estimation.guards`), a stamp that is not positive or more than
  ``max_future_s`` ahead of the node clock. An old stamp is kept, and judged stale: it means
  hover, and the estimators publish one on purpose when their measurements stop.
- A node-clock timer of model.dt (use_sim_time honoured) runs the state machine
  IDLE -> (~/start) APPROACH -> LANDING (K_opt < K_max; after K_opt = 0 the last command flies
  on for mpc.horizon.touchdown_hold_s) -> COMPLETE (motors off), ~/abort -> ABORT,
  and publishes every period: command (hover = all zero unless flying on fresh estimates),
  status, plan (empty when not solving), /diagnostics; horizon whenever there is a K_opt
  (flying periods and COMPLETE); ``/uav_landing/markers`` (RViz MarkerArray in odom: plan,
  platform, camera field of view, hull; :mod:`uav_landing.nodes.rviz`) once every estimate
  has arrived.
- Timing: a tick first publishes the command of this period, the u_q(1) the previous tick's
  solve planned for it (hover on the first flying tick), then solves from the estimates
  predicted to the tick (the quad with the command that flew since the last tick, the robot
  with its u_m) with that command fixed as u_q(0) (9d); the new u_q(1) is the next tick's
  command. The solve runs beside the executor (:class:`uav_landing.nmpc.scheduler.PeriodScheduler`,
  ``solve_in_background``): a tick whose previous solve has not finished sends the newest plan's
  own input for its period. So the solve time never delays a command, and a command never flies
  a period early.
  Where commands take ``model.latency.command_s`` to act (sim_plant in free run delays them by
  the same parameter), the plan starts that much later, from the state the previous command
  carries the drone to.
- An estimate older than ``stale_timeout_s`` (header stamp vs node clock) or missing: hover, the
  reason in /diagnostics (and a throttled warning in flight); the state is kept, so the flight
  resumes once the estimates are fresh again. The stamps are the measurements' (docs/design.md
  section 3, "Freshness"): quad_state's is never more than quad_estimator's ``max_prediction_s``
  past its newest IMU, altitude or velocity sample, and falls back to that sample's stamp after,
  so this check trips ``stale_timeout_s`` after the drone's sensors stop, commands or not;
  platform_state's likewise after ``max_coast_s`` without a marker pose. ~/start is refused until
  all are fresh and the platform estimate's std of v and omega (its twist covariance) are within
  ``start_max_input_std``.
- Lost (``abort_after_stale_s``, default 1 s, read at every tick; 0: never): estimates stale
  without a break for that long while flying (APPROACH or LANDING; from the first stale tick,
  node clock) end the manoeuvre in ABORT, as ~/abort does: the status says ABORT from that
  tick on, /diagnostics says why (``abort_reason``, and a warning in the log), the commands stay
  hover, and fresh estimates no longer resume the flight. The bridge's supervisor answers an
  ABORT by climbing clear and landing (:mod:`uav_landing.drivers.supervisor`); it would land
  after its own ``lost_timeout_s`` of the controller's hover anyway, but the ABORT says why, and
  holds where the supervisor's hover would not escalate.
"""

from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from std_msgs.msg import Int32, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from uav_landing.control import TOUCHDOWN, ControlOutput
from uav_landing.estimation.guards import first_reason, position_reason, rate_reason, speed_reason, stamp_reason
from uav_landing.geometry import R_to_euler
from uav_landing.models import MobileRobotModel, QuadrotorModel
from uav_landing.nmpc import NmpcController
from uav_landing.nmpc.scheduler import PeriodScheduler
from uav_landing.nodes.common import (create_publisher, ClockWait, COMMAND_QOS, FLYING, SENSOR_QOS,
                                      declare_from_schema, float_range, read_params, rotation_of, spin_node,
                                      stamp_s, ThrottledWarner)
from uav_landing.nodes.rviz import LandingMarkers
from uav_landing.params import InputBounds, LatencyParams, ModelParams, MpcParams, config_dir, read_ros_yaml

NAME = "nmpc_controller"
FRAME_ID = "odom"
HOVER = np.zeros(4)
STREAMS = ("quad_state", "platform_state", "platform_input")
MAX_EXTRAPOLATION_S = 0.1  # an estimate is predicted to the tick at most this far (older: as is)


def quad_state_of(msg: Odometry) -> np.ndarray | str:
    """x_q = [P, V world, euler, body rates] of a quad_state Odometry, or why it is unusable."""
    p, tw = msg.pose.pose.position, msg.twist.twist
    R = rotation_of(msg.pose.pose.orientation)
    v_b = np.array([tw.linear.x, tw.linear.y, tw.linear.z])
    w = np.array([tw.angular.x, tw.angular.y, tw.angular.z])
    problem = R if isinstance(R, str) else first_reason(position_reason([p.x, p.y, p.z]), speed_reason(v_b),
                                                         rate_reason(w))
    if problem is not None:
        return problem
    return np.concatenate([[p.x, p.y, p.z], R @ v_b, R_to_euler(R), w])


def platform_state_of(msg: Odometry) -> np.ndarray | str:
    """x_m of a platform_state Odometry (twist linear.x = v, angular.z = omega), or why it is unusable."""
    p, tw = msg.pose.pose.position, msg.twist.twist
    R = rotation_of(msg.pose.pose.orientation)
    problem = R if isinstance(R, str) else first_reason(position_reason([p.x, p.y, p.z]),
                                                         speed_reason(tw.linear.x, "v"),
                                                         rate_reason(tw.angular.z, "omega"))
    if problem is not None:
        return problem
    return MobileRobotModel.state([p.x, p.y, p.z], R_to_euler(R), (tw.linear.x, tw.angular.z))


def platform_input_of(msg: TwistStamped) -> np.ndarray | str:
    """u_m = [v, omega] of a platform_input, or why it is unusable."""
    u = np.array([msg.twist.linear.x, msg.twist.angular.z])
    return first_reason(speed_reason(u[0], "v"), rate_reason(u[1], "omega")) or u


class NmpcControllerNode(Node):
    """Runs NmpcController on the estimates (module docstring)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NAME, **kwargs)
        yaml = read_ros_yaml(config_dir() / "ardrone_pioneer.yaml", NAME)
        # Live (take effect at the next period): the cost weights, the input bounds u_B, the
        # search radius and the command latency, all NLP parameters or outer-loop settings (the
        # model's cross-check refuses a command latency of model.dt or more). The rest was built
        # into the solvers or is the model the estimators share; the sensors' latencies are theirs.
        self.model: ModelParams = declare_from_schema(self, ModelParams, "model.", yaml.get("model", {}), [
            "model.quadrotor", "model.low_level", "model.input_bounds.mu", "model.camera", "model.superellipsoid",
            "model.platform", "model.dt", "model.integrator", "model.substeps", "model.latency.imu_s",
            "model.latency.altitude_s", "model.latency.velocity_s", "model.latency.camera_s"])
        self.mpc: MpcParams = declare_from_schema(self, MpcParams, "mpc.", yaml.get("mpc", {}), [
            "mpc.horizon.K_max", "mpc.horizon.K_init", "mpc.solver", "mpc.constraints"])
        self.declare_parameter("stale_timeout_s", 0.3, ParameterDescriptor(
            description="[s] an estimate older than this (header stamp vs node clock) means hover; the "
                        "estimators' stamps are their measurements' (docs/design.md section 3)",
            floating_point_range=[float_range(0.01, 10.0)]))
        self.declare_parameter("abort_after_stale_s", 1.0, ParameterDescriptor(
            description="[s] estimates stale for this long without a break while flying (APPROACH or "
                        "LANDING) end the manoeuvre in ABORT (hover; the bridge's supervisor then climbs "
                        "clear and lands); 0: never, hover until they are fresh again",
            floating_point_range=[float_range(0.0, 60.0)]))
        self.declare_parameter("max_future_s", 1.0, ParameterDescriptor(
            description="[s] an estimate stamped further ahead of the node clock is dropped (stamps of "
                        "another clock: the wall clock while the node runs on sim time)",
            floating_point_range=[float_range(0.0, 60.0)]))
        self.declare_parameter("start_max_input_std", [0.07, 0.07], ParameterDescriptor(
            description="[m/s, rad/s] ~/start is refused until platform_state's std of v and omega "
                        "are at most these: a landing flown on an unsettled robot velocity coasts "
                        "through the marker loss with it (0.05 m/s off is 5 cm at touchdown). The estimate starts at "
                        "0.5 m/s and settles near 0.05 within about 1.5 s of marker poses"))
        self.declare_parameter("solve_in_background", True, ParameterDescriptor(
            read_only=True, description="solve beside the executor: every tick publishes its command on "
                        "time and a solve that overruns its period is replaced by the newest plan's own "
                        "input (as on hardware); false: the tick waits for its solve (a lockstep "
                        "simulation, whose plant waits for the tick)"))
        self.input_std = (math.inf, math.inf)
        self.controller = NmpcController(self.model, self.mpc)
        self.scheduler = PeriodScheduler(self.controller, bool(self.get_parameter("solve_in_background").value))
        self._t0: float | None = None  # node clock at the first tick: period k starts at t0 + k dt
        self.quad_model = QuadrotorModel.from_params(self.model)
        self.K_max = self.mpc.horizon.K_max
        self.warner = ThrottledWarner(self.get_logger().warning)
        self.clock_wait = ClockWait(self)
        self.state = "IDLE"
        self._stale_since: float | None = None  # node clock of the first stale tick of a flying run
        self.abort_reason = ""
        self.est: dict[str, tuple[float, np.ndarray]] = {}  # stream -> (stamp [s], value)
        self.dropped = {s: 0 for s in STREAMS}
        self.last = None  # the newest ControlOutput
        self.sent = HOVER.copy()  # the command published at the last tick: what flies until this one

        self.cmd_pub = create_publisher(self, TwistStamped, "uav_landing/command", COMMAND_QOS)
        self.status_pub = create_publisher(self, String, "uav_landing/status", COMMAND_QOS)
        self.horizon_pub = create_publisher(self, Int32, "uav_landing/horizon", COMMAND_QOS)
        self.plan_pub = create_publisher(self, Path, "uav_landing/plan", COMMAND_QOS)
        self.markers_pub = create_publisher(self, MarkerArray, "uav_landing/markers", COMMAND_QOS)
        self.markers = LandingMarkers(self.model, FRAME_ID)
        self.diag_pub = create_publisher(self, DiagnosticArray, "/diagnostics", COMMAND_QOS)
        for stream, kind, conv in (("quad_state", Odometry, quad_state_of),
                                   ("platform_state", Odometry, platform_state_of),
                                   ("platform_input", TwistStamped, platform_input_of)):
            self.create_subscription(kind, f"uav_landing/{stream}",
                                     lambda msg, s=stream, c=conv: self._on_estimate(s, c, msg), SENSOR_QOS)
        self.create_service(Trigger, "~/start", self._on_start)
        self.create_service(Trigger, "~/abort", self._on_abort)
        self.create_timer(self.model.dt, self._tick)
        self.add_post_set_parameters_callback(self._on_params_set)

    def _on_params_set(self, params) -> None:
        if not any(p.name.startswith(("mpc.", "model.input_bounds.", "model.latency.")) for p in params):
            return
        # Validated already (the schema's on-set callback); the executor runs this between
        # ticks, so the next period solves with the new values.
        self.mpc = read_params(self, MpcParams, "mpc.")
        bounds = read_params(self, InputBounds, "model.input_bounds.")
        with self.scheduler.locked():
            self.controller.retune(self.mpc, bounds, read_params(self, LatencyParams, "model.latency."))
        self.model = self.controller.model
        self.get_logger().info("parameters changed: " + ", ".join(p.name for p in params))

    # -- inputs ------------------------------------------------------------------------------
    def _on_estimate(self, stream: str, conv, msg) -> None:
        t = stamp_s(msg.header.stamp)
        # no limit behind: an old estimate is stale, which means hover
        problem = stamp_reason(t, self.get_clock().now().nanoseconds * 1e-9,
                               float(self.get_parameter("max_future_s").value))
        if problem is not None:
            # on sim time before the first /clock every stamp is ahead of a clock at 0: not malformed
            if not self.clock_wait.waiting():
                self.dropped[stream] += 1
                self.warner.warn(f"stamp.{stream}", f"dropped a /uav_landing/{stream} message: {problem}")
            return
        value = conv(msg)
        if isinstance(value, str):
            self.dropped[stream] += 1
            self.warner.warn(f"invalid.{stream}", f"dropped a /uav_landing/{stream} message: {value}")
            return
        self.est[stream] = (t, value)
        if stream == "platform_state":
            c = msg.twist.covariance  # v is linear.x, omega angular.z (REP 103 twist order)
            # a NaN or negative variance reads as unknown: ~/start waits
            self.input_std = tuple(math.sqrt(v) if math.isfinite(v) and v >= 0.0 else math.inf
                                   for v in (c[0], c[35]))

    def _ages(self) -> dict[str, float]:
        now = self.get_clock().now().nanoseconds * 1e-9
        return {s: (now - self.est[s][0]) if s in self.est else math.inf for s in STREAMS}

    def _stale_reason(self, ages: dict[str, float]) -> str | None:
        limit = self.get_parameter("stale_timeout_s").value
        bad = [f"{s} missing" if not math.isfinite(a) else f"{s} {a:.2f} s old" for s, a in ages.items()
               if not abs(a) <= limit]  # a stamp far in the future is as wrong as an old one
        return f"stale estimates (> {limit:.2f} s): " + ", ".join(bad) if bad else None

    def _estimates(self, u_flying: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The estimates, each predicted from its stamp to the node clock's now.

        The OCP's x(0) is the state at this tick. quad_state arrives at 50 Hz and platform_state
        at the camera's rate, so the newest is up to a few tens of ms old; at 1-2 m/s near the
        platform that is centimetres, which the controller would otherwise fly into. The quad
        is predicted with the model and ``u_flying`` (None: as they are), the robot with its u_m.
        """
        (t_q, x_q), (t_m, x_m), (_, u_m) = (self.est[s] for s in STREAMS)
        if u_flying is None:
            return x_q, x_m, u_m
        now = self.get_clock().now().nanoseconds * 1e-9
        dt_q, dt_m = now - t_q, now - t_m
        if 0.0 < dt_q <= MAX_EXTRAPOLATION_S:
            x_q = self.quad_model.step(x_q, u_flying, dt=dt_q,
                                       substeps=max(1, math.ceil(dt_q / 0.01)))
        if 0.0 < dt_m <= MAX_EXTRAPOLATION_S:
            x_m = MobileRobotModel.step(x_m, u_m, dt_m)
        return np.asarray(x_q, dtype=float), np.asarray(x_m, dtype=float), u_m

    # -- services ----------------------------------------------------------------------------
    def _unsettled_reason(self) -> str | None:
        """Why the robot's motion is not yet known well enough to start a landing, or None."""
        limit_v, limit_w = self.get_parameter("start_max_input_std").value
        sd_v, sd_w = self.input_std
        if not (sd_v <= limit_v and sd_w <= limit_w):
            return (f"platform motion not settled: std v {sd_v:.3f} m/s (max {limit_v:g}), "
                    f"omega {sd_w:.3f} rad/s (max {limit_w:g})")
        return None

    def _on_start(self, _req, res: Trigger.Response) -> Trigger.Response:
        reason = self._stale_reason(self._ages()) or self._unsettled_reason()
        if self.state in FLYING:
            reason = f"already flying ({self.state})"
        if reason is None:
            self.scheduler.drop()
            try:
                with self.scheduler.locked():
                    self.controller.reset(*self._estimates(), HOVER)  # the cold solve, while hovering
            except ValueError as exc:
                reason = str(exc)
        res.success, res.message = reason is None, reason or "started: APPROACH"
        if reason is None:
            self.state, self.last = "APPROACH", None
            self.abort_reason, self._stale_since = "", None
            self.get_logger().info("manoeuvre started")
        else:
            self.get_logger().warning(f"~/start refused: {reason}")
        return res

    def _on_abort(self, _req, res: Trigger.Response) -> Trigger.Response:
        self.state = "ABORT"
        self.abort_reason = self.abort_reason or "~/abort called"
        self.scheduler.drop()
        self.get_logger().warning("aborted: hover (the bridge lands)")
        res.success, res.message = True, "ABORT: hover"
        return res

    # -- the period --------------------------------------------------------------------------
    def _tick(self) -> None:
        now = self.get_clock().now()
        stamp, now_s = now.to_msg(), now.nanoseconds * 1e-9
        if self._t0 is None:
            self._t0 = now_s
        k = int(round((now_s - self._t0) / self.model.dt))  # rcl timers skip the periods they miss
        ages = self._ages()
        reason = self._stale_reason(ages)
        if self.state in FLYING and reason is not None:
            self.warner.warn("stale", f"hovering in {self.state}: {reason}")
            self.scheduler.drop()
            self._stale_since = now_s if self._stale_since is None else self._stale_since
            limit = float(self.get_parameter("abort_after_stale_s").value)
            if limit > 0.0 and now_s - self._stale_since >= limit - 1e-9:
                self.abort_reason = f"lost: {reason} for {now_s - self._stale_since:.2f} s (abort_after_stale_s {limit:g})"
                self.state = "ABORT"
                self.get_logger().error(f"ABORT: {self.abort_reason}: hover (the bridge climbs clear and lands)")
        else:
            self._stale_since = None
        error, self.scheduler.error = self.scheduler.error, None
        if error:
            self.warner.warn("solve", f"a solve failed: {error}")
        # The command of this period goes out first: what the newest plan has for it (u_q(1) of
        # the previous tick's solve, which that solve fixed as this period's u_q(0) only when it
        # finished in time), before anything else is computed. Published after a solve, or the
        # new u_q(1) sent at once (a period early), every command flies late or early, and the
        # loop does not survive either.
        u, out = self.scheduler.command(k)
        self._take(out)
        flying = self.state in FLYING and reason is None
        u = u if flying and u is not None else HOVER
        cmd = TwistStamped()
        cmd.header.stamp, cmd.header.frame_id = stamp, "ardrone_base_link"
        cmd.twist.linear.z, cmd.twist.angular.x, cmd.twist.angular.y, cmd.twist.angular.z = (float(v) for v in u)
        self.cmd_pub.publish(cmd)
        # what flew until now, and what the drone flies from model.latency.command_s on
        flown, self.sent = self.sent, np.array(u, dtype=float)
        if flying:
            # predicted to the tick with what flew since the last one; u_q(0) is what was just sent
            self.scheduler.solve(k, *self._estimates(flown), flown, self.sent)
            if not self.scheduler.background:
                out = out or self._take(self.scheduler.command(k)[1])
        self.status_pub.publish(String(data=self.state))
        if out is not None or self.state == "COMPLETE":
            self.horizon_pub.publish(Int32(data=int(out.K_opt) if out is not None else 0))
        path = Path()
        path.header.stamp, path.header.frame_id = stamp, FRAME_ID
        if out is not None and out.plan is not None:
            for x in np.asarray(out.plan):
                ps = PoseStamped()
                ps.header = path.header
                ps.pose.position.x, ps.pose.position.y, ps.pose.position.z = (float(v) for v in x[0:3])
                ps.pose.orientation.w = 1.0
                path.poses.append(ps)
        self.plan_pub.publish(path)
        # RViz's picture is built and sent only to someone who draws it (a fifth of an idle tick)
        if self.markers_pub.get_subscription_count() > 0 and all(k_ in self.est for k_ in STREAMS):
            x_q, x_m, _ = self._estimates()
            self.markers_pub.publish(self.markers.build(stamp, x_q, x_m, None if out is None else out.plan))
        self._diagnose(stamp, ages, reason, out)

    def _take(self, out: ControlOutput | None) -> ControlOutput | None:
        """A solve's output, newly finished: the state machine moves on with it."""
        if out is None or self.state not in FLYING:
            return None
        self.last = out
        if out.complete:
            self.state = "COMPLETE"
        elif out.K_opt < self.K_max:
            self.state = "LANDING"
        return out

    def _diagnose(self, stamp, ages, reason, out) -> None:
        st = DiagnosticStatus(name=f"{NAME}: NMPC", hardware_id="ardrone")
        solver_ok = out is None or out.status in ("ok", "complete", TOUCHDOWN)
        if reason is not None:
            st.level, st.message = DiagnosticStatus.WARN, f"hover: {reason}"
        elif not solver_ok:
            st.level, st.message = DiagnosticStatus.WARN, out.status
        else:
            st.level, st.message = DiagnosticStatus.OK, self.state
        last = out or self.last
        st.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ("state", self.state),
            ("solve_ms", f"{last.solve_ms:.1f}" if last else "nan"),
            ("K_opt", last.K_opt if last else ""), ("cost", f"{last.cost:.4g}" if last else "nan"),
            ("solver_status", last.status if last else ""),
            ("overruns", self.scheduler.overruns),
            # the period the reported solve planned from (a background solve is reported a tick later)
            ("plan_stamp_s", "" if self.scheduler.reported_tick is None or self._t0 is None
             else f"{self._t0 + self.scheduler.reported_tick * self.model.dt:.6f}"),
            ("iterations", last.iterations if last else 0),
            *((f"age_{s}_s", f"{a:.3f}") for s, a in ages.items()),
            ("dropped", ", ".join(f"{s}: {n}" for s, n in self.dropped.items())),
            ("stale_reason", reason or ""),
            ("abort_reason", self.abort_reason if self.state == "ABORT" else ""))]
        array = DiagnosticArray(status=[st])
        array.header.stamp = stamp
        self.diag_pub.publish(array)


    def destroy_node(self) -> None:
        self.scheduler.close()
        self.controller.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return spin_node(NmpcControllerNode, args)
