"""sim_plant: the simulated hardware on the ardrone_autonomy / Pioneer topics (docs/design.md sections 3, 7, 8).

The node owns time. A wall timer (``TICK_S``; never sim time) advances the :class:`Plant` by
whole physics steps (``sim.rate_hz``); after each step it publishes ``/clock`` (every
``clock_rate_hz``), the sensor messages that fell due and the ground truth (every
``truth_rate_hz``), all stamped with the plant's time (``stamp_clock``, below).

- Latency (``model_latency``, default on; free run only): each sensor message (IMU, altitude,
  velocity, the camera's image with its camera_info) is stamped with its capture time, the
  plant time it was sampled (the image rendered from the state then), but goes out only once
  the plant reaches capture + ``model.latency.<stream>_s`` + a jitter drawn per message,
  uniform in +-half of ``sim.latency.<stream>_jitter_s`` (:mod:`uav_landing.sim.delay`: one generator
  per stream, seeded by the scenario's seed). The streams interleave out of capture order, as
  the drone's Wi-Fi makes them, but each keeps its own order. Each command (cmd_vel, land,
  reset) acts ``model.latency.command_s`` +- half of ``sim.latency.command_jitter_s``
  after it arrives, never before an earlier one, in place of the scenario's
  ``disturbances.latency_s`` (uav-landing-sim's). ``model.latency.*`` are read-only parameters
  with the installed ardrone_pioneer.yaml's values as defaults, so that one
  ``/**: model: latency:`` in a parameter file sets the plant and nmpc_controller alike.
  Lockstep flies no latency (its contract, below: a period's command flies from the period's
  start, and the sensors of the start are out while it waits); commands there still take the
  scenario's ``disturbances.latency_s``, as without ``model_latency``.
- Stamps (``stamp_clock``): ``sim`` (default) stamps the plant's time and publishes it on
  ``/clock``. ``wall`` stamps as a driver on the hardware does, with the system clock: its
  reading at the plant's t = 0 plus the plant's time, and publishes no ``/clock`` (the graph
  then runs without use_sim_time). It needs a free run at real_time_factor 1; a machine too
  slow for that stamps ever later than the wall clock (a throttled warning says by how much).

- Free run (``lockstep`` false): each tick advances ``real_time_factor`` times the wall time
  elapsed since the last tick (at most ``MAX_CATCH_UP_S`` of sim time per tick);
  ``real_time_factor`` 0 advances one control period (model ``dt``) per tick, as fast as the
  executor spins.
- Lockstep: a control period k is the sim-time interval [k dt, (k + 1) dt). The plant stops at
  t_k = k dt (``/clock`` and the sensors of t_k are out) and waits. The first ``/ardrone/cmd_vel``
  received while it waits (the newest, if several arrive before the next tick) is the command of
  period k: it is sent with t_issue = t_k and the plant advances to t_(k+1), then waits again.
  ``real_time_factor`` is ignored. With ``lockstep_tick_topic`` (``/uav_landing/bridge_tick``,
  geometry_msgs/TwistStamped, which driver_bridge sends once per controller tick: the cmd_vel
  it sent for that tick, stamped with the tick's time, ``frame_id`` ``reset`` or ``land`` when
  that tick also cut the motors or landed) the plant instead waits at t_k for the tick of t_k (a
  tick of an earlier period, from a controller whose clock lags, does not count), then flies the
  tick's own command, and advances through the period at ``real_time_factor`` (0: at once), so
  the estimators see their sensors at the pace they would in free run but the sim never runs
  ahead of the controller. ``/ardrone/cmd_vel`` is then only counted: DDS keeps no order across
  topics, and a tick taken before its cmd_vel flew the previous period's command (a test caught
  the tick arriving first). ``/ardrone/reset`` and ``/ardrone/land`` still act on arrival (an
  operator's emergency cut must), which at a period's start is when the tick would. Once the node
  flies on its own (motors cut, or landing) no command can change the plant, so it runs freely,
  paced as in free run.
- Start (``start_when_subscribed``, default empty): the plant can wait at t = 0, publishing
  nothing, not even ``/clock``, until its publishers have the subscribers a harness expects
  (uav-landing-stack passes every subscription it discovered in the graph, its recorder's
  included), so that the first message of every stream reaches them all: a recorder that
  discovered the plant late held bags whose replays started the filters elsewhere.
- Hold (``hold_until_command``, default on): until the first ``/ardrone/cmd_vel`` that is not
  hover, the drone is held on station at the scenario's start relative to the moving platform
  (:meth:`Plant.hold_step`), as an operator would hold it before starting the landing. Time runs
  freely (paced as in free run) until the first tick on ``lockstep_tick_topic``; from then on
  the hold waits at each period's start for the tick too (the controller ticks in IDLE as well),
  so the first command (a tick's that is not hover) releases the drone exactly at its tick. Released from a
  free-running hold, a sim that lagged behind its real-time factor (a slow machine) started the
  scenario a quarter of a second after the controller and the quad estimator had started flying
  it, and the drone hit the platform at 3 m/s. Without a tick for ``HOLD_TICK_TIMEOUT_S`` the
  hold runs freely again. The scenario's clock (robot trajectory, timeout, outcome times)
  starts at the release, so a graph that takes seconds to come up flies the scenario as written.

- Fault injection (``sensors_off_after_s``, default -1: never): this many seconds of scenario time
  after the release the drone's sensors stop: no IMU, altitude, velocity, image or camera_info
  goes out from then on (those still held for their latency included), as when the drone's
  Wi-Fi link drops its navdata and video; ``/clock`` and the ground truth go on. The flight is
  then an aborted one (:meth:`Plant.abort`, below).

Commands: ``/ardrone/cmd_vel`` through :func:`cmd_vel_to_command` with ``limits.*`` (all-zero =
hover = zero u_q; a non-finite field drops the message); ``/ardrone/reset`` cuts the motors (the
emergency toggle; for good); ``/ardrone/land`` commands zdot = -0.3 m/s and ignores cmd_vel from
then on: the flight ends at the first contact (the plant's judgement), and the motors are cut
there; the bridge sends it only when the controller aborted or was lost, so from then on the
flight is an aborted one (:meth:`Plant.abort`): it ends ``aborted`` where the drone comes down in
that landing routine (on the ground beside the robot, or on the platform within the touchdown
limits) and ``collided`` where the platform meets it otherwise, ``landed`` and ``crashed``
staying a normal flight's; ``/ardrone/takeoff`` is logged only (the scenario starts airborne). When the plant reports
an outcome, ``/sim/outcome`` goes out once and the node stops advancing: JSON with kind, time and
reason, the scenario's start on the stamps' clock (``start_time_s``: the plant's time, or
with ``stamp_clock`` wall the wall clock), ``min_clearance_m`` and ``motors_off_time_s`` as
uav-landing-sim reports them, the touchdown figures (:func:`touchdown_metrics`), and for an
aborted flight ``abort_time_s`` / ``abort_reason`` (its first cause), ``landing_routine_time_s``
(``/ardrone/land`` received), ``surface`` (ground or platform) and ``contact_speed_mps``;
``sensors_off_time_s`` when the fault was injected. Times are
scenario time (since the start) unless named otherwise.

Topics are named relative to the node's namespace (``/clock`` excepted: one clock per system), and
so are ``start_when_subscribed``'s and ``lockstep_tick_topic``'s when given relative: ``-r
__ns:=/drone1`` publishes ``/drone1/ardrone/imu`` and listens to ``/drone1/uav_landing/bridge_tick``.
The names above are those of the default namespace.

Model values come from the package's ardrone_pioneer.yaml (file, not parameters), all but
``model.latency.*``; those, ``sim.*`` and ``sensors.*`` are declared from their schemas with
ardrone_pioneer.yaml / sim.yaml / estimators.yaml as defaults.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time

import numpy as np
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, Imu, Range
from std_msgs.msg import Empty, String

from uav_landing.drivers.ardrone import cmd_vel_to_command
from uav_landing.drivers.params import DriverLimits
from uav_landing.geometry import euler_to_R
from uav_landing.models.camera import CameraModel
from uav_landing.nodes.common import (create_publisher, COMMAND_QOS, SENSOR_QOS, declare_from_schema,
                                      float_range, quaternion_xyzw, spin_node, ThrottledWarner)
from uav_landing.params import (LatencyParams, ParameterError, SensorParams, SimParams, config_dir, latency_problem,
                                load_model_params, read_ros_yaml)
from uav_landing.sim.closed_loop import touchdown_metrics
from uav_landing.sim.delay import DelayQueue, StreamDelays
from uav_landing.sim.plant import Plant
from uav_landing.sim.render import render_camera_image
from uav_landing.sim.scenario import load_scenario, scenarios_dir
from uav_landing.sim.sensors import AltitudeReading, ImuReading, SimulatedSensors, VelocityReading

NAME = "sim_plant"
TICK_S = 0.005
MAX_CATCH_UP_S = 0.1
HOLD_TICK_TIMEOUT_S = 1.0  # wall time: a hold waiting this long for a tick runs freely again
LAND_ZDOT = -0.3
BASE, CAM, WORLD, ROBOT = "ardrone_base_link", "ardrone_base_frontcam", "odom", "pioneer/base_link"
STAMP_CLOCKS = ("sim", "wall")
WALL_LAG_WARN_S = 0.1  # stamp_clock wall: a plant this far behind the wall clock stamps its messages late
STREAM_OF = {ImuReading: "imu", AltitudeReading: "altitude", VelocityReading: "velocity"}


def _stamp(t: float):
    return Time(nanoseconds=int(round(t * 1e9))).to_msg()


def _quat(R: np.ndarray, o) -> None:
    o.x, o.y, o.z, o.w = quaternion_xyzw(R)


def _odometry(t: float, child: str, P, R, v_child, w_child) -> Odometry:
    msg = Odometry()
    msg.header.stamp, msg.header.frame_id, msg.child_frame_id = _stamp(t), WORLD, child
    p = msg.pose.pose.position
    p.x, p.y, p.z = (float(v) for v in P)
    _quat(R, msg.pose.pose.orientation)
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    lin.x, lin.y, lin.z = (float(v) for v in v_child)
    ang.x, ang.y, ang.z = (float(v) for v in w_child)
    return msg


class SimPlant(Node):
    """The plant, its sensors and camera, behind the drivers' topics."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NAME, **kwargs)
        ro = dict(read_only=True)
        self.declare_parameter("scenario", str(scenarios_dir() / "paper.yaml"), ParameterDescriptor(
            description="scenario YAML file (config/scenarios/ format) that the plant flies", **ro))
        self.declare_parameter("real_time_factor", 1.0, ParameterDescriptor(
            description="[-] sim time per wall time in free run; 0 = one control period per tick, "
                        "as fast as the node spins", floating_point_range=[float_range(0.0, 100.0)], **ro))
        self.declare_parameter("lockstep", False, ParameterDescriptor(
            description="advance one control period per /ardrone/cmd_vel received (results do not "
                        "depend on CPU speed); the hold before the start runs freely, or with "
                        "lockstep_tick_topic on the ticks once they flow", **ro))
        self.declare_parameter("lockstep_tick_topic", "", ParameterDescriptor(
            description="lockstep on the controller's ticks: at each period's start wait for a "
                        "geometry_msgs/TwistStamped stamped with that period's start on this topic "
                        "(driver_bridge's /uav_landing/bridge_tick: the cmd_vel of each controller tick), "
                        "then fly its twist, advancing at real_time_factor within the period "
                        "(0: at once); cmd_vel is then ignored. Empty: one period per cmd_vel received", **ro))
        self.declare_parameter("hold_until_command", True, ParameterDescriptor(
            description="hold the drone on station at the scenario's start (moving with the "
                        "platform) until the first cmd_vel that is not hover", **ro))
        self.declare_parameter("render_camera", True, ParameterDescriptor(
            description="render and publish the front camera image and camera_info", **ro))
        self.declare_parameter("clock_rate_hz", 100.0, ParameterDescriptor(
            description="[Hz] rate of /clock (a divisor of sim.rate_hz): every node with use_sim_time "
                        "takes each message, and at the physics rate they cost the graph more CPU "
                        "than all its maths", floating_point_range=[float_range(10.0, 10000.0)], **ro))
        self.declare_parameter("truth_rate_hz", 100.0, ParameterDescriptor(
            description="[Hz] rate of /sim/quad_state, /sim/platform_state and /pioneer/odom (a "
                        "divisor of sim.rate_hz); the outcome is judged at every physics step anyway",
            floating_point_range=[float_range(1.0, 10000.0)], **ro))
        self.declare_parameter("camera_rate_hz", 30.0, ParameterDescriptor(
            description="[Hz] front camera frame rate", floating_point_range=[float_range(1.0, 120.0)], **ro))
        # Declared by type, so that unset (and `start_when_subscribed:=[]`) means start at once.
        wait_for = self.declare_parameter("start_when_subscribed", Parameter.Type.STRING_ARRAY, ParameterDescriptor(
            type=ParameterType.PARAMETER_STRING_ARRAY, description="'TOPIC:N' entries: time stays at 0 and "
            "nothing is published until each of this node's publishers on TOPIC has N matched "
            "subscriptions (a recorder or a test harness then sees the flight from its first message), "
            "at most start_wait_timeout_s of wall time. Empty or unset: start at once", **ro))
        self.declare_parameter("start_wait_timeout_s", 30.0, ParameterDescriptor(
            description="[s] wall time start_when_subscribed waits at most; then the sim starts "
                        "anyway, with a warning naming what was missing",
            floating_point_range=[float_range(0.0, 3600.0)], **ro))
        self.declare_parameter("model_latency", True, ParameterDescriptor(
            description="in free run, fly the drone's latencies (model.latency.*, jittered by "
                        "sim.latency.*): a sensor message goes out its stream's latency after its "
                        "capture, stamped with the capture time, and a command acts "
                        "model.latency.command_s after it arrives (in place of the scenario's "
                        "disturbances.latency_s). Lockstep never does: a period's command flies from "
                        "the period's start, and the sensors of its start are out when it waits", **ro))
        self.declare_parameter("stamp_clock", "sim", ParameterDescriptor(
            description="the clock of every stamp: 'sim', the plant's time, published on /clock; "
                        "'wall', as a driver on the hardware stamps: the wall clock at the plant's "
                        "t = 0 plus the plant's time, and no /clock (needs lockstep false and "
                        "real_time_factor 1)", additional_constraints="one of " + ", ".join(STAMP_CLOCKS), **ro))
        self.declare_parameter("sensors_off_after_s", -1.0, ParameterDescriptor(
            description="[s] fault injection: this long after the release (scenario time) the drone's "
                        "sensors stop (IMU, altitude, velocity, camera image and camera_info; the truth and "
                        "/clock go on), and the flight is judged as an aborted one; negative: never",
            floating_point_range=[float_range(-1.0, 3600.0)], **ro))
        sim = declare_from_schema(self, SimParams, "sim.", read_ros_yaml(config_dir() / "sim.yaml", NAME).get("sim", {}), ["sim"])
        model_file = config_dir() / "ardrone_pioneer.yaml"
        latency: LatencyParams = declare_from_schema(self, LatencyParams, "model.latency.", read_ros_yaml(
            model_file, NAME).get("model", {}).get("latency", {}), ["model.latency"])
        sensors = declare_from_schema(self, SensorParams, "sensors.", read_ros_yaml(
            config_dir() / "estimators.yaml", NAME).get("sensors", {}), ["sensors"])
        self.limits: DriverLimits = declare_from_schema(self, DriverLimits, "limits.", {}, ["limits"])
        g = lambda name: self.get_parameter(name).value  # noqa: E731
        self.rtf = float(g("real_time_factor"))
        self.lockstep = bool(g("lockstep"))
        self.holding = bool(g("hold_until_command"))
        self.render = bool(g("render_camera"))
        self.sensors_off_after_s = float(g("sensors_off_after_s"))
        self.sensors_off_time: float | None = None  # scenario time the sensors stopped
        self.stamp_clock = str(g("stamp_clock"))
        if self.stamp_clock not in STAMP_CLOCKS:
            raise ParameterError(f"parameter 'stamp_clock': {self.stamp_clock!r} is not one of {', '.join(STAMP_CLOCKS)}")
        if self.stamp_clock == "wall" and (self.lockstep or self.rtf != 1.0):
            raise ParameterError(f"parameter 'stamp_clock': 'wall' stamps with the wall clock, so the plant must keep "
                                 f"its pace: it needs lockstep false and real_time_factor 1 (got lockstep "
                                 f"{str(self.lockstep).lower()}, real_time_factor {self.rtf:g})")
        scenario = load_scenario(g("scenario"))
        model = load_model_params(model_file)
        problem = latency_problem(latency.command_s, model.dt)
        if problem:
            raise ParameterError(problem)
        self.plant = Plant(scenario, dataclasses.replace(model, latency=latency), sim)
        self.sensors = SimulatedSensors.for_plant(self.plant, sensors)
        # Lockstep keeps its contract (see the module docstring): no latency, no jitter.
        self.latency_on = bool(g("model_latency")) and not self.lockstep
        j = sim.latency
        if self.latency_on:
            delays = StreamDelays({"imu": latency.imu_s, "altitude": latency.altitude_s, "velocity": latency.velocity_s,
                                   "camera": latency.camera_s, "command": latency.command_s},
                                  {"imu": j.imu_jitter_s, "altitude": j.altitude_jitter_s, "velocity": j.velocity_jitter_s,
                                   "camera": j.camera_jitter_s, "command": j.command_jitter_s}, scenario.seed)
            if scenario.disturbances.latency_s > 0.0:
                self.get_logger().info(f"commands act model.latency.command_s = {latency.command_s:g} s (+- "
                                       f"{j.command_jitter_s / 2:g} s) after they arrive, not the scenario's "
                                       f"disturbances.latency_s = {scenario.disturbances.latency_s:g} s")
        else:
            delays = StreamDelays(dict.fromkeys(("imu", "altitude", "velocity", "camera", "command"), 0.0))
        self.delays = delays
        self.outbox = DelayQueue(delays)
        self._t0_stamp = 0.0  # stamp of the plant's t = 0 (stamp_clock wall: the wall clock then)
        mp = self.plant.model_params
        self.n_period = max(1, round(mp.dt * sim.rate_hz))
        self.n_clock = self._divisor(sim.rate_hz, float(g("clock_rate_hz")), "clock_rate_hz")
        self.n_truth = self._divisor(sim.rate_hz, float(g("truth_rate_hz")), "truth_rate_hz")
        if self.n_period % self.n_clock:
            raise ValueError(f"clock_rate_hz {g('clock_rate_hz')}: the control period {mp.dt} s must be a "
                             "whole number of clock periods (the controller's timer fires on /clock)")
        self.camera = CameraModel(mp.camera)
        self.cam_period = 1.0 / float(g("camera_rate_hz"))
        self._next_cam = 0.0
        self._rng = np.random.default_rng(scenario.seed)
        self.warner = ThrottledWarner(self.get_logger().warning)
        self.outcome = None
        self.motors_cut = False
        self.landing = False
        self._pending: tuple[float, float, float, float] | None = None  # lockstep: command for the waiting period
        self.tick_topic = str(g("lockstep_tick_topic"))
        # lockstep on ticks: at a period's start, its tick not yet seen (so from the start, unless held)
        self._waiting_tick = self._on_ticks and not self.holding
        self._ticked = False
        self._ticks_seen = False  # the hold is lockstepped once the ticks flow
        self._waiting_since: float | None = None
        self._budget = 0.0
        self._last_wall: float | None = None
        self.n_commands = 0
        self.n_cmd_vel = 0  # received while the ticks carry the commands

        pub = lambda t, name, q=SENSOR_QOS: create_publisher(self, t, name, q)  # noqa: E731
        # on the wall clock a /clock would only mislead: the graph runs on system time, as on the hardware
        self.clock_pub = pub(Clock, "/clock", COMMAND_QOS) if self.stamp_clock == "sim" else None
        self.imu_pub, self.alt_pub = pub(Imu, "ardrone/imu"), pub(Range, "ardrone/altitude")
        self.vel_pub = pub(TwistStamped, "ardrone/velocity")
        self.image_pub, self.info_pub = pub(Image, "ardrone/front/image_raw"), pub(CameraInfo, "ardrone/front/camera_info")
        self.odom_pub, self.quad_pub = pub(Odometry, "pioneer/odom"), pub(Odometry, "sim/quad_state")
        self.platform_pub = pub(Odometry, "sim/platform_state")
        self.outcome_pub = pub(String, "sim/outcome", COMMAND_QOS)
        self.create_subscription(Twist, "ardrone/cmd_vel", self._on_cmd_vel, COMMAND_QOS)
        self.create_subscription(Empty, "ardrone/reset", self._on_reset, COMMAND_QOS)
        if self._on_ticks:
            self.create_subscription(TwistStamped, self.tick_topic, self._on_tick_message, COMMAND_QOS)
        self.create_subscription(Empty, "ardrone/land", self._on_land, COMMAND_QOS)
        self.create_subscription(Empty, "ardrone/takeoff",
                                 lambda _m: self.get_logger().info("takeoff ignored: the scenario starts airborne"), COMMAND_QOS)
        self._waiting_for = self._parse_wait_for(list(wait_for.value or []))
        self._wait_until = time.monotonic() + float(g("start_wait_timeout_s"))
        if not self._waiting_for:
            self._start()
        else:
            self.get_logger().info("waiting for subscribers before the start: " + self._missing_subscribers())
        self.create_timer(TICK_S, self._tick)  # the node's clock: wall time (never use_sim_time here)

    # -- start -------------------------------------------------------------------------------
    def _parse_wait_for(self, entries: list[str]) -> dict[str, tuple[object, int]]:
        publishers = {p.topic_name: p for p in self.publishers if p.topic_name != "/rosout" and
                      not p.topic_name.startswith("/parameter_events")}
        out: dict[str, tuple[object, int]] = {}
        for entry in entries:
            name, sep, n = entry.rpartition(":")
            if not sep or not n.strip().isdigit():
                raise ValueError(f"start_when_subscribed: {entry!r} is not 'TOPIC:N' (N a whole number)")
            try:
                # relative to the node's namespace, as its publishers' names are
                topic = self.resolve_topic_name(name.strip())
            except Exception as exc:  # noqa: BLE001 - rclpy's several kinds of invalid name
                raise ValueError(f"start_when_subscribed: {name!r} is not a valid topic name ({exc})") from exc
            if topic not in publishers:
                raise ValueError(f"start_when_subscribed: {topic!r} is not a topic sim_plant publishes "
                                 f"({', '.join(sorted(publishers))})")
            out[topic] = (publishers[topic], int(n))
        return out

    def _missing_subscribers(self) -> str:
        return ", ".join(f"{t} {p.get_subscription_count()} of {n}" for t, (p, n) in self._waiting_for.items()
                         if p.get_subscription_count() < n)

    def _ready_to_start(self) -> bool:
        """Whether the plant runs: False while start_when_subscribed waits, and on the tick that
        ends the wait, which publishes t = 0 and nothing more."""
        if not self._waiting_for:
            return True
        missing = self._missing_subscribers()
        if missing and time.monotonic() < self._wait_until:
            return False
        if missing:
            self.get_logger().warning(f"started without every subscriber after start_wait_timeout_s: {missing}")
        else:
            self.get_logger().info("every subscriber is there: the sim starts")
        self._waiting_for = {}
        self._last_wall = None  # no catch-up for the wait
        self._start()
        return False

    def _start(self) -> None:
        """t = 0: fix the stamps' origin and publish the first step."""
        if self.stamp_clock == "wall":
            self._t0_stamp = time.time()
        self._publish_step()

    # -- commands ----------------------------------------------------------------------------
    @property
    def _on_ticks(self) -> bool:
        """Lockstep on the bridge's ticks: the ticks carry the commands."""
        return self.lockstep and bool(self.tick_topic)

    def _on_cmd_vel(self, msg: Twist) -> None:
        if self._on_ticks:
            self.n_cmd_vel += 1
            return
        self._command(msg, "cmd_vel")

    def _command(self, msg: Twist, source: str) -> bool:
        """Take a normalised cmd_vel as the drone would; False if it is not finite."""
        fields = (msg.linear.x, msg.linear.y, msg.linear.z, msg.angular.x, msg.angular.y, msg.angular.z)
        if not all(math.isfinite(v) for v in fields):
            self.warner.warn("non-finite", f"dropped a {source} with non-finite fields {fields}")
            return False
        if self.motors_cut or self.landing or self.outcome is not None:
            return True
        u_q = cmd_vel_to_command(fields[0:3], fields[3:6], self.limits)
        released = False
        if self.holding:
            if not any(u_q):
                return True  # hover: still held on station
            self.holding, released = False, True
            self.get_logger().info(f"released at t = {self.plant.t:.3f} s: the scenario starts")
        self.n_commands += 1
        if self._on_ticks and released:
            self.plant.send(np.array(u_q), self.plant.t_scenario)  # flies from the release on
        elif self.lockstep:
            self._pending = u_q
        else:
            self.plant.send(np.array(u_q), self.plant.t_scenario, self._command_latency())
        return True

    def _command_latency(self) -> float | None:
        """How long after its arrival the next command acts; None: the scenario's disturbances.latency_s."""
        return self.delays.draw("command") if self.latency_on else None

    def _on_tick_message(self, msg: TwistStamped) -> None:
        self._ticks_seen = True
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        if not (self._waiting_tick and stamp >= self.plant.t - 0.5 * self.plant.h):
            return  # a tick of an earlier period, or one the plant is not waiting for
        if not self._command(msg.twist, "tick"):
            return  # not this period's command: keep waiting
        self._ticked = True
        if msg.header.frame_id == "reset":
            self._on_reset(Empty())
        elif msg.header.frame_id == "land":
            self._on_land(Empty())

    def _on_reset(self, _msg: Empty) -> None:
        if not self.motors_cut and self.outcome is None:
            self.motors_cut = True
            self.holding = False
            self.plant.cut_motors(self.plant.t_scenario, self._command_latency())
            self.get_logger().info(f"reset: motors off at t = {self.plant.t:.3f} s")

    def _on_land(self, _msg: Empty) -> None:
        if not (self.motors_cut or self.landing) and self.outcome is None:
            self.landing, self.holding = True, False
            self.plant.abort(f"ardrone/land at {self.plant.t_scenario:.2f} s", landing=True)
            self.plant.send(np.array([LAND_ZDOT, 0.0, 0.0, 0.0]), self.plant.t_scenario, self._command_latency())
            self.get_logger().info(f"land at t = {self.plant.t:.3f} s: descending at {-LAND_ZDOT} m/s until contact")

    # -- time --------------------------------------------------------------------------------
    def _steps_this_tick(self) -> int:
        now = time.monotonic()
        elapsed = 0.0 if self._last_wall is None else now - self._last_wall
        self._last_wall = now
        held_in_step = self.holding and self._ticks_seen and self._on_ticks
        if self.lockstep and not (self.motors_cut or self.landing) and (held_in_step or not self.holding):
            to_boundary = self.n_period - self.plant.i % self.n_period
            if self.tick_topic:
                # Wait at each period's start for the controller's tick (as the bridge relays it),
                # then fly the command it carried (_on_tick_message left it pending).
                if self.plant.i % self.n_period == 0 and self._waiting_tick:
                    if not self._ticked:
                        self._waiting_since = self._waiting_since or now
                        if self.holding and now - self._waiting_since > HOLD_TICK_TIMEOUT_S:
                            self._ticks_seen = self._waiting_tick = False  # the controller is gone
                            self._waiting_since = None
                            return 0
                        self._budget, self._last_wall = 0.0, now
                        return 0
                    self._waiting_since = None
                    if self._pending is not None:
                        self.plant.send(np.array(self._pending), self.plant.t_scenario)
                        self._pending = None
                    self._waiting_tick = self._ticked = False
                if self.rtf <= 0.0:
                    return to_boundary
                self._budget = min(self._budget + self.rtf * elapsed, MAX_CATCH_UP_S)
                n = min(int(self._budget / self.plant.h + 1e-9), to_boundary)
                self._budget -= n * self.plant.h
                return n
            if self._pending is None:
                return 0
            self.plant.send(np.array(self._pending), self.plant.t_scenario)
            self._pending = None
            return to_boundary  # to the next period's start
        if self.rtf <= 0.0:
            return self.n_period
        if self.stamp_clock == "wall":
            # The plant's time is the wall clock's: a plant held up (a slow tick, a loaded machine)
            # catches up over the next ticks instead of dropping the time, which would leave every
            # later stamp that much old and every estimate stale for good.
            behind = time.time() - self._stamp_s(self.plant.t)
            return max(min(int(behind / self.plant.h + 1e-9), int(MAX_CATCH_UP_S / self.plant.h)), 0)
        self._budget = min(self._budget + self.rtf * elapsed, MAX_CATCH_UP_S)
        n = int(self._budget / self.plant.h + 1e-9)
        self._budget -= n * self.plant.h
        return n

    def _tick(self) -> None:
        if self.outcome is not None or not self._ready_to_start():
            return
        for _ in range(self._steps_this_tick()):
            if self.holding:
                self.plant.hold_step()
                self._publish_step()
                continue
            outcome = self.plant.step()
            self._publish_step()
            if outcome is not None:
                self._finish(outcome)
                return
        if self.stamp_clock == "wall":
            lag = time.time() - self._stamp_s(self.plant.t)
            if lag > WALL_LAG_WARN_S:
                self.warner.warn("wall-lag", f"the plant runs {lag:.2f} s behind the wall clock (a machine too "
                                             "slow for real time): its stamps are that much older than the wall clock")

    def _finish(self, outcome) -> None:
        self.outcome = outcome
        if self.plant.motors_on and not self.motors_cut:
            self.motors_cut = True
            self.plant.cut_motors(self.plant.t)  # at contact (the node stops advancing anyway)
        plant = self.plant
        report = {"kind": outcome.kind, "time": outcome.time_s, "reason": outcome.reason,
                  "start_time_s": self._stamp_s(plant.i0 * plant.h), "min_clearance_m": plant.min_clearance,
                  "motors_off_time_s": plant.motors_off_time,
                  **({} if plant.abort_time is None else {
                      "abort_time_s": plant.abort_time, "abort_reason": plant.abort_reason,
                      "landing_routine_time_s": plant.landing_routine_time, "surface": outcome.surface,
                      "contact_speed_mps": outcome.speed_mps}),
                  **({} if self.sensors_off_time is None else {"sensors_off_time_s": self.sensors_off_time}),
                  **touchdown_metrics(plant.scenario, plant.model_params, outcome, plant.x_q, plant.x_m)}
        self.outcome_pub.publish(String(data=json.dumps(report)))
        self.get_logger().info(f"outcome: {outcome.kind} {outcome.time_s:.3f} s after the start {outcome.reason}")

    # -- output ------------------------------------------------------------------------------
    @staticmethod
    def _divisor(rate_hz: float, wanted_hz: float, name: str) -> int:
        n = round(rate_hz / wanted_hz)
        if n < 1 or abs(n * wanted_hz - rate_hz) > 1e-6 * rate_hz:
            raise ValueError(f"{name} {wanted_hz:g} Hz does not divide sim.rate_hz {rate_hz:g} Hz")
        return n

    def _stamp_s(self, t: float) -> float:
        """The stamp [s] of plant time t on the stamp_clock."""
        return self._t0_stamp + t

    def _sensors_off(self) -> bool:
        """Whether the fault sensors_off_after_s holds now (the first time: the plant's abort)."""
        if self.sensors_off_time is not None:
            return True
        if self.sensors_off_after_s < 0.0 or self.holding or \
                self.plant.t_scenario < self.sensors_off_after_s - 0.5 * self.plant.h:
            return False
        self.sensors_off_time = self.plant.t_scenario
        self.plant.abort(f"sensors off at {self.sensors_off_time:.2f} s")
        self.get_logger().warning(f"fault: the sensors stop at t = {self.plant.t:.3f} s "
                                  f"({self.sensors_off_time:.3f} s after the release; sensors_off_after_s)")
        return True

    def _publish_step(self) -> None:
        """Publish what the step that just ended produced: /clock, the truth, and the sensor messages
        captured now into the outbox, from which every message that fell due goes out."""
        plant, t = self.plant, self.plant.t
        sensors_on = not self._sensors_off()
        stamp_t = self._stamp_s(t)
        if self.tick_topic and plant.i % self.n_period == 0 and (
                plant.i > plant.i0 or (self.holding and self._ticks_seen)):
            self._waiting_tick, self._ticked = True, False  # before its /clock: the tick comes after
        if self.clock_pub is not None and plant.i % self.n_clock == 0:
            self.clock_pub.publish(Clock(clock=_stamp(stamp_t)))
        readings = self.sensors.read_plant(plant)  # read even when off: the noise draws stay the same
        if sensors_on:
            for r in readings:
                self.outbox.push(STREAM_OF[type(r)], t, r)
            self._release(t)
        if plant.i % self.n_truth == 0:
            x_q, x_m = plant.x_q, plant.x_m
            R_q, R_m = euler_to_R(x_q[6:9]), euler_to_R(x_m[6:9])
            self.quad_pub.publish(_odometry(stamp_t, BASE, x_q[0:3], R_q, R_q.T @ x_q[3:6], x_q[9:12]))
            robot = _odometry(stamp_t, ROBOT, x_m[0:3], R_m, (plant.u_m[0], 0.0, 0.0), (0.0, 0.0, plant.u_m[1]))
            self.platform_pub.publish(robot)
            self.odom_pub.publish(robot)
        if self.render and sensors_on and t >= self._next_cam - 1e-9:
            self._next_cam = max(self._next_cam + self.cam_period, t)
            # rendered from the state at its capture, however late it goes out
            self.outbox.push("camera", t, self._camera_messages(_stamp(stamp_t)))
            self._release(t)

    def _release(self, t: float) -> None:
        """Publish every held message due by plant time t, stamped with its capture time."""
        for d in self.outbox.pop_due(t):
            if d.stream == "camera":
                img, info = d.payload
                self.image_pub.publish(img)
                self.info_pub.publish(info)
                continue
            r, stamp = d.payload, _stamp(self._stamp_s(d.t_capture))
            if isinstance(r, ImuReading):
                m = Imu()
                m.header.stamp, m.header.frame_id = stamp, BASE
                q = r.quaternion_xyzw
                m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w = (float(v) for v in q)
                m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = (float(v) for v in r.omega)
                a = m.linear_acceleration
                a.x, a.y, a.z = (float(v) for v in r.specific_force)
                self.imu_pub.publish(m)
            elif isinstance(r, AltitudeReading):
                m = Range(radiation_type=Range.ULTRASOUND, field_of_view=0.5, min_range=0.0, max_range=6.0,
                          range=float(r.range_m))
                m.header.stamp, m.header.frame_id = stamp, BASE
                self.alt_pub.publish(m)
            elif isinstance(r, VelocityReading):
                m = TwistStamped()
                m.header.stamp, m.header.frame_id = stamp, BASE
                m.twist.linear.x, m.twist.linear.y, m.twist.linear.z = (float(v) for v in r.v_body)
                self.vel_pub.publish(m)

    def _camera_messages(self, stamp) -> tuple[Image, CameraInfo]:
        """The front camera's image and camera_info now, stamped ``stamp``."""
        plant = self.plant
        P_p, R_p = plant.platform_pose()
        frame = render_camera_image(plant.x_q, P_p, R_p, plant.scenario.platform, self.camera,
                                    ground_normal=plant.n_ground, background_seed=plant.scenario.seed, rng=self._rng)
        img = Image(height=frame.shape[0], width=frame.shape[1], encoding="bgr8", is_bigendian=0,
                    step=frame.shape[1] * 3, data=frame.tobytes())
        img.header.stamp, img.header.frame_id = stamp, CAM
        p = self.camera.params
        K = self.camera.K
        info = CameraInfo(height=p.height, width=p.width, distortion_model="plumb_bob", d=[0.0] * 5,
                          k=[float(v) for v in K.ravel()], r=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                          p=[float(v) for v in np.hstack([K, np.zeros((3, 1))]).ravel()])
        info.header.stamp, info.header.frame_id = stamp, CAM
        return img, info


def main(args: list[str] | None = None) -> int:
    return spin_node(SimPlant, args)
