"""The simulated plant: the true quadrotor, the robot on its ground plane, contact and its judgement.

The quadrotor is :class:`QuadrotorModel` with the plant's own parameters (the nominal ones
scaled by ``SimParams.mismatch``), integrated by RK4 at ``SimParams.rate_hz``, in constant wind
plus Gauss-Markov gusts. The robot follows the scenario's trajectory with the exact
:meth:`MobileRobotModel.step`, split where a segment changes. After every physics step the
plant checks for an outcome; the first contact decides (docs/design.md section 8).

An aborted flight (:meth:`Plant.abort`: a fault injected, or the drone's own landing routine
commanded, which the bridge sends only when the controller aborted or was lost) is judged
differently from then on (:meth:`Plant.judge`): it is no longer a landing on the platform but a
recovery, so it ends ``aborted`` where the drone came down in its landing routine (on the ground
beside the robot, or on the platform within the touchdown limits), ``collided`` where the
platform met the drone before its landing routine (the hover or the climb), came down on it
beyond the touchdown limits or passed over it, and ``crashed`` as before for the ground before
the landing routine or a tip-over. A flight never aborted is judged as always.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from uav_landing.collision import lambda_qp, support_value
from uav_landing.geometry import euler_to_R, rot_z
from uav_landing.models import MobileRobotModel, PlatformGeometry, QuadrotorModel
from uav_landing.models.mobile_robot import attitude_on_ground
from uav_landing.ops import BufferedCall
from uav_landing.params import ModelParams, SimParams, SuperellipsoidParams
from uav_landing.sim.scenario import Scenario, ScenarioError

GUST_TIME_CONSTANT_S = 1.0
TIP_OVER_DEG = 75.0
E3 = np.array([0.0, 0.0, 1.0])


def true_quadrotor(model: ModelParams, sim: SimParams) -> QuadrotorModel:
    """The plant's quadrotor: the nominal parameters with ``sim.mismatch`` applied, RK4 at the physics rate."""
    m = sim.mismatch
    b = model.quadrotor
    body = dataclasses.replace(
        b, mass=b.mass * m.mass_scale, Ixx=b.Ixx * m.inertia_scale, Iyy=b.Iyy * m.inertia_scale,
        Izz=b.Izz * m.inertia_scale, drag_linear=tuple(d * m.drag_scale for d in b.drag_linear),
        drag_angular=tuple(d * m.drag_scale for d in b.drag_angular))
    names = ("K_zdot", "K_phi", "K_p", "K_theta", "K_q", "K_r")
    gains = dataclasses.replace(model.low_level, **{
        n: getattr(model.low_level, n) * s for n, s in zip(names, m.gain_scale)})
    return QuadrotorModel(body, gains, dt=1.0 / sim.rate_hz, integrator="rk4", substeps=1)


class MotorsOffQuadrotor(QuadrotorModel):
    """The same rigid body with the rotors stopped: free fall with drag, no thrust and no torque."""

    def thrust_torque(self, x: Any, u: Any) -> tuple[float, float, float, float]:
        return 0.0, 0.0, 0.0, 0.0


def motors_off(quad: QuadrotorModel) -> MotorsOffQuadrotor:
    return MotorsOffQuadrotor(quad.body, quad.gains, quad.dt, quad.integrator, quad.substeps)


@functools.lru_cache(maxsize=16)
def _quad_step_function(quad: QuadrotorModel) -> ca.Function:
    x, u, wind = ca.SX.sym("x", 12), ca.SX.sym("u", 4), ca.SX.sym("wind", 3)
    return ca.Function("plant_step", [x, u, wind], [quad.step(x, u, wind=wind)], ["x", "u", "wind"], ["x_next"])


@functools.lru_cache(maxsize=1)
def _robot_step_function() -> ca.Function:
    x, u, dt = ca.SX.sym("x", 12), ca.SX.sym("u", 2), ca.SX.sym("dt")
    return ca.Function("robot_step", [x, u, dt], [MobileRobotModel.step(x, u, dt)], ["x", "u", "dt"], ["x_next"])


def compiled_quad_step(quad: QuadrotorModel) -> BufferedCall:
    """``quad.step(x, u, wind=wind)`` as ``f.evaluate(x, u, wind)``: the same expressions, built once in CasADi.

    In numpy one RK4 step of the quadrotor took 0.7 ms, two thirds of a ROS-free flight's time at
    500 Hz; this takes 14 us, with results equal to about 1e-18.
    """
    return BufferedCall(_quad_step_function(quad))


def compiled_robot_step() -> BufferedCall:
    """``MobileRobotModel.step(x, u, dt)`` as ``f.evaluate(x, u, dt)``, likewise."""
    return BufferedCall(_robot_step_function())


def contact_point(x_q: np.ndarray, n: np.ndarray, se: SuperellipsoidParams) -> np.ndarray:
    """World point of the superellipsoid deepest along -n: where it first meets a plane of normal n.

    The support function h(V) = max_y V.y is the norm dual to the superellipsoid's, and its
    maximiser is its gradient: y* = grad h(V), y*_i = r_i sign(V_i) |r_i V_i|^(p-1) / h^(p-1),
    p = 2 nu / (2 nu - 1). The deepest point towards the plane is -y* for V = R_q^T n.
    """
    R_q = euler_to_R(x_q[6:9])
    V = R_q.T @ n
    r = np.array([se.a, se.b, se.c])
    p = 2.0 * se.nu / (2.0 * se.nu - 1.0)
    h = support_value(V, r, se.nu)
    y = r * np.sign(V) * np.abs(r * V) ** (p - 1.0) / h ** (p - 1.0)
    return x_q[0:3] - R_q @ y


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip(np.dot(a, b), -1.0, 1.0))))


def trim(quad: QuadrotorModel, P: np.ndarray, V: np.ndarray, yaw: float,
         wind: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x_q, u_trim): steady flight of ``quad`` at velocity V and heading ``yaw`` in constant ``wind``.

    Solves roll, pitch and zdot_des for zero acceleration with the model itself (Newton, finite
    differences). zdot_des is V_z plus the offset that the proportional vertical-speed loop needs
    against the vertical share of the drag: a fraction of a mm/s in level flight.
    """
    def state(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.concatenate([P, V, [z[0], z[1], yaw], np.zeros(3)])
        return x, np.array([z[2], z[0], z[1], 0.0])

    def accel(z: np.ndarray) -> np.ndarray:
        return quad.xdot(*state(z), wind)[3:6]

    z = np.array([0.0, 0.0, V[2]])
    for _ in range(30):
        a = accel(z)
        if np.max(np.abs(a)) < 1e-12:
            break
        J = np.column_stack([(accel(z + 1e-7 * e) - a) / 1e-7 for e in np.eye(3)])
        z = z - np.linalg.solve(J, a)
    if np.max(np.abs(accel(z))) > 1e-9:
        raise ScenarioError(f"quad.start_velocity_mps: no steady flight found at {V.tolist()} m/s")
    return state(z)


class GaussMarkovGust:
    """Gusts g (3 axes): first-order Gauss-Markov, g' = -g / tau + white noise, stationary std ``std``.

    Discretised exactly at step h: g_{k+1} = a g_k + std sqrt(1 - a^2) w_k, a = exp(-h / tau).
    It starts calm (g = 0), so a scenario's start is the steady flight it claims to be.
    """

    def __init__(self, std: float, tau: float, h: float, rng: np.random.Generator):
        self.a = math.exp(-h / tau)
        self.b = std * math.sqrt(1.0 - self.a**2)
        self.rng = rng
        self.value = np.zeros(3)

    def step(self) -> np.ndarray:
        self.value = self.a * self.value + self.b * self.rng.standard_normal(3)
        return self.value


@dataclass(frozen=True)
class Contact:
    """The touchdown quantities at one instant, against the platform."""

    point: np.ndarray
    """The superellipsoid's support point towards the platform plane, world."""
    point_platform: np.ndarray
    """Its (x, y) in the platform frame."""
    relative_velocity: np.ndarray
    """V_q minus the platform's material-point velocity at ``point``, world."""
    relative_speed: float
    tilt_deg: float
    """Angle between body z and the platform normal."""


@dataclass(frozen=True)
class Outcome:
    """How the flight ended."""

    kind: str
    """'landed', 'crashed' or 'timeout'; after :meth:`Plant.abort` also 'aborted' (came down in the
    landing routine: on the ground, or on the platform within the touchdown limits) or 'collided'
    (the platform met the drone: a failure)."""
    time_s: float
    reason: str = ""
    """Why it crashed (empty otherwise)."""
    contact: Contact | None = None
    """The touchdown quantities at the outcome (None at a timeout, and for an aborted flight's
    landing on the ground: they are the platform's)."""
    surface: str = ""
    """Where an aborted or collided flight came down: 'ground' or 'platform' (empty otherwise)."""
    speed_mps: float | None = None
    """An aborted or collided flight's contact speed (relative to the surface)."""


@dataclass(frozen=True)
class InitialState:
    x_q: np.ndarray
    x_m: np.ndarray
    u_m: np.ndarray
    u_trim: np.ndarray


class Plant:
    """Both robots, stepped at the physics rate; commands arrive through :meth:`send` / :meth:`cut_motors`."""

    def __init__(self, scenario: Scenario, model_params: ModelParams, sim_params: SimParams):
        self.scenario = scenario
        self.model_params = scenario.model_params(model_params)
        self.limits = sim_params.touchdown
        self.se = self.model_params.superellipsoid
        self.quad = true_quadrotor(self.model_params, sim_params)
        self.quad_off = motors_off(self.quad)
        self._step_on, self._step_off = compiled_quad_step(self.quad), compiled_quad_step(self.quad_off)
        self._robot_step = compiled_robot_step()
        # what several checks of one physics step share, keyed by the state it was computed for
        self._pose_key: bytes | None = None
        self._pose: tuple[np.ndarray, np.ndarray] = (np.zeros(3), np.eye(3))
        self._lambda_key: bytes | None = None
        self._lambda = 0.0
        self.geometry = PlatformGeometry.from_params(scenario.platform)
        self.half_size = np.asarray(scenario.platform.size_m) / 2.0
        self.n_ground = scenario.ground_normal()
        self.h = 1.0 / sim_params.rate_hz
        self.n_steps_total = int(round(scenario.duration_s * sim_params.rate_hz))
        d = scenario.disturbances
        self.wind_const = np.asarray(d.wind_mps, dtype=float)
        self.latency_s = d.latency_s
        self.gust = GaussMarkovGust(d.gust_std_mps, GUST_TIME_CONSTANT_S, self.h,
                                    np.random.default_rng(scenario.seed))

        self.i = 0
        self.i0 = 0
        """The physics step at which the scenario's time starts (after :meth:`hold_step`)."""
        u_m = scenario.robot_input(0.0)
        self.x_m = MobileRobotModel.state(np.zeros(3), attitude_on_ground(self.n_ground, 0.0), u_m)
        self.u_m = u_m
        P_p, _ = self.geometry.pose(self.x_m)
        q = scenario.quad
        psi_m = float(self.x_m[8])
        R_h = rot_z(psi_m)  # the robot's heading, world z up
        self.x_q, u_trim = trim(self.quad, P_p + R_h @ np.asarray(q.start_relative_m),
                                R_h @ np.asarray(q.start_velocity_mps), psi_m + math.radians(q.start_yaw_deg),
                                self.wind_const)
        u_B = np.asarray(self.model_params.input_bounds.u_B)
        if np.any(np.abs(u_trim) > u_B):
            raise ScenarioError(f"quad.start_velocity_mps: the steady start needs the command "
                                f"{np.round(u_trim, 3).tolist()}, beyond the input bounds {list(u_B)}")
        self.initial = InitialState(self.x_q.copy(), self.x_m.copy(), u_m.copy(), u_trim.copy())
        self.u_applied: np.ndarray | None = u_trim.copy()  # None: motors off
        self._queue: list[tuple[int, np.ndarray | None]] = []  # (effective step, command or None = off)
        self._cut = False
        self._hold_velocity: np.ndarray | None = None
        self.motors_off_time: float | None = None
        self.min_clearance: float | None = None
        self.abort_time: float | None = None
        """Scenario time of :meth:`abort` (None: a normal flight)."""
        self.abort_reason = ""
        self.landing_routine_time: float | None = None
        """Scenario time the drone's own landing routine was commanded (``abort(landing=True)``)."""
        self._track_clearance()

    @property
    def t(self) -> float:
        """Plant time [s], counting the hold before the scenario's start."""
        return self.i * self.h

    @property
    def t_scenario(self) -> float:
        """Time since the scenario's start [s]: the robot's trajectory, the timeout and outcomes count from it."""
        return (self.i - self.i0) * self.h

    def hold_step(self) -> None:
        """One physics step before the scenario starts: the drone held on station.

        The robot drives its first segment's (v, omega); the drone keeps the scenario's start
        pose relative to the platform (``quad.start_relative_m`` in the robot-heading frame,
        ``start_yaw_deg``), moving with it in the start's steady flight attitude, as if an
        operator had flown it there and held it. Its velocity is the station's, so the sensors
        stay consistent (optical flow, altitude and marker agree). The scenario's clock does
        not run: the first :meth:`step` after a hold starts it, from the held state, with the
        trim command that holds it. Only before the first :meth:`step`.
        """
        if self.i != self.i0:
            raise RuntimeError("hold_step after the scenario started")
        q = self.scenario.quad
        self.x_m = MobileRobotModel.step(self.x_m, self.scenario.robot_input(0.0), self.h)
        self.u_m = self.scenario.robot_input(0.0)
        psi_m = float(self.x_m[8])
        P_p, _ = self.geometry.pose(self.x_m)
        P = P_p + rot_z(psi_m) @ np.asarray(q.start_relative_m)
        V = (P - self.x_q[0:3]) / self.h
        if self._hold_velocity is None or np.linalg.norm(V - self._hold_velocity) > 1e-3:  # re-trim per mm/s
            self.x_q, self.u_applied = trim(self.quad, P, V, psi_m + math.radians(q.start_yaw_deg), self.wind_const)
            self._hold_velocity = V
        else:
            self.x_q = self.x_q.copy()
            self.x_q[0:3] = P
            self.x_q[8] = psi_m + math.radians(q.start_yaw_deg)
        self.x_q[11] = self.u_m[1]  # turning with the robot (about z: the ground's tilt is small)
        self.i += 1
        self.i0 = self.i

    @property
    def motors_on(self) -> bool:
        return self.u_applied is not None

    def _effective_step(self, t_issue: float, latency_s: float | None) -> int:
        delay = self.latency_s if latency_s is None else latency_s
        if not (math.isfinite(delay) and delay >= 0.0):
            raise ValueError(f"a command latency must be finite and >= 0, got {delay!r}")
        step = math.ceil((t_issue + delay) / self.h - 1e-9) + self.i0
        # The link keeps the commands' order: a command held up longer delays the ones after it
        # rather than letting them overtake it.
        return max(step, self._queue[-1][0]) if self._queue else step

    def send(self, u_q: np.ndarray, t_issue: float, latency_s: float | None = None) -> None:
        """Command u_q, issued at t_issue (scenario time); it takes effect ``latency_s`` later (None:
        the scenario's ``disturbances.latency_s``), not before an earlier command; the previous one holds."""
        if self._cut:
            raise RuntimeError("the motors were cut: they stay off")
        self._queue.append((self._effective_step(t_issue, latency_s), np.array(u_q, dtype=float)))

    def cut_motors(self, t_issue: float, latency_s: float | None = None) -> None:
        """Motors off from t_issue + ``latency_s`` (scenario time; None: the scenario's), for good."""
        self._cut = True
        self._queue.append((self._effective_step(t_issue, latency_s), None))

    def abort(self, reason: str, landing: bool = False) -> None:
        """From now on the flight is an aborted one (a fault, the controller lost or aborting),
        judged as a recovery (module docstring); ``landing``: the drone's own landing routine is
        commanded now (contact from then on is its touchdown). Idempotent; the first reason stays."""
        if self.abort_time is None:
            self.abort_time, self.abort_reason = self.t_scenario, reason
        if landing and self.landing_routine_time is None:
            self.landing_routine_time = self.t_scenario

    def platform_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """P_p and R_p now (shared by the checks of a step: do not modify them)."""
        key = self.x_m.tobytes()
        if key != self._pose_key:
            self._pose_key, self._pose = key, self.geometry.pose(self.x_m)
        return self._pose

    def wind(self) -> np.ndarray:
        return self.wind_const + self.gust.value

    def lambda_platform(self) -> float:
        """lambda_qp of the superellipsoid against the platform's plane now (>= 0: touching or through)."""
        key = self.x_q.tobytes() + self.x_m.tobytes()
        if key != self._lambda_key:
            P_p, R_p = self.platform_pose()
            self._lambda_key, self._lambda = key, float(lambda_qp(self.x_q, P_p, R_p[:, 2], self.se))
        return self._lambda

    def contact(self) -> Contact:
        """The touchdown quantities of the current state against the platform."""
        x_q, x_m = self.x_q, self.x_m
        P_p, R_p = self.geometry.pose(x_m)
        n_p = R_p[:, 2]
        P_c = contact_point(x_q, n_p, self.se)
        V_p, omega_p = self.geometry.velocity(x_m)
        v_rel = x_q[3:6] - (V_p + np.cross(R_p @ omega_p, P_c - P_p))
        return Contact(P_c, (R_p.T @ (P_c - P_p))[:2], v_rel, float(np.linalg.norm(v_rel)),
                       _angle_deg(euler_to_R(x_q[6:9])[:, 2], n_p))

    def step(self) -> Outcome | None:
        """Advance one physics step; the outcome if the flight ended in it."""
        while self._queue and self._queue[0][0] <= self.i:
            self.u_applied = self._queue.pop(0)[1]
            if self.u_applied is None:
                self.motors_off_time = self.t_scenario
        wind = self.wind()
        if self.motors_on:
            self.x_q = self._step_on.evaluate(self.x_q, self.u_applied, wind)
        else:
            self.x_q = self._step_off.evaluate(self.x_q, np.zeros(4), wind)
        if not np.all(np.isfinite(self.x_q)):
            raise FloatingPointError(f"plant state not finite at t = {self.t:.3f} s")
        for u_m, dt in self.scenario.robot_pieces(self.t_scenario, self.t_scenario + self.h):
            self.x_m = self._robot_step.evaluate(self.x_m, u_m, dt)
        self.i += 1
        self.u_m = self.scenario.robot_input(self.t_scenario)
        self.gust.step()
        self._track_clearance()
        return self.judge()

    def over_platform(self) -> bool:
        """Whether the centre projects (along the normal) into the rectangle grown by the superellipsoid's a."""
        P_p, R_p = self.platform_pose()
        xy = (R_p.T @ (self.x_q[0:3] - P_p))[:2]
        return bool(np.all(np.abs(xy) <= self.half_size + self.se.a))

    def _track_clearance(self) -> None:
        """The smallest -lambda_qp over the platform (:meth:`over_platform`)."""
        if self.over_platform():
            clearance = -self.lambda_platform()
            self.min_clearance = clearance if self.min_clearance is None else min(self.min_clearance, clearance)

    def judge(self) -> Outcome | None:
        """The outcome at the current state, if any (docs/design.md section 8; after :meth:`abort`,
        :meth:`_judge_aborted`)."""
        if self.abort_time is not None:
            return self._judge_aborted()
        P_p, R_p = self.platform_pose()
        n_p = R_p[:, 2]
        centre = R_p.T @ (self.x_q[0:3] - P_p)
        # lambda_qp >= 0 also holds for a body wholly below the plane: only a centre above it
        # can touch the platform's top face.
        if centre[2] > 0 and self.lambda_platform() >= 0:
            c = self.contact()
            if np.all(np.abs(c.point_platform) <= self.half_size):
                return self._judge_contact(c)
        if centre[2] <= 0 and np.all(np.abs(centre[:2]) <= self.half_size):
            return self._crash("passed under the platform plane inside its footprint")
        if lambda_qp(self.x_q, np.zeros(3), self.n_ground, self.se) >= 0:
            return self._crash("hit the ground")
        tilt = _angle_deg(euler_to_R(self.x_q[6:9])[:, 2], E3)
        if tilt > TIP_OVER_DEG:
            return self._crash(f"tipped over ({tilt:.0f} deg from vertical)")
        if self.i - self.i0 >= self.n_steps_total:
            return Outcome("timeout", self.t_scenario)
        return None

    def _judge_aborted(self) -> Outcome | None:
        """An aborted flight's outcome: where and how it came down (module docstring)."""
        P_p, R_p = self.platform_pose()
        centre = R_p.T @ (self.x_q[0:3] - P_p)
        landing = self.landing_routine_time is not None
        phase = "in its landing routine" if landing else "while it hovered or climbed, before its landing routine"
        if centre[2] > 0 and self.lambda_platform() >= 0:
            c = self.contact()
            if np.all(np.abs(c.point_platform) <= self.half_size):
                normal = self._judge_contact(c)
                if landing and normal.kind == "landed":
                    return Outcome("aborted", self.t_scenario, f"after {self.abort_reason}: came down on the platform "
                                   f"at {c.relative_speed:.2f} m/s, tilt {c.tilt_deg:.1f} deg", c, "platform",
                                   c.relative_speed)
                why = f"; {normal.reason}" if normal.reason else ""
                return Outcome("collided", self.t_scenario, f"after {self.abort_reason}: the platform met the drone "
                               f"{phase} at {c.relative_speed:.2f} m/s{why}", c, "platform", c.relative_speed)
        if centre[2] <= 0 and np.all(np.abs(centre[:2]) <= self.half_size):
            return Outcome("collided", self.t_scenario, f"after {self.abort_reason}: passed under the platform plane "
                           f"inside its footprint {phase}", self.contact(), "platform")
        if lambda_qp(self.x_q, np.zeros(3), self.n_ground, self.se) >= 0:
            speed = float(np.linalg.norm(self.x_q[3:6]))
            tilt = _angle_deg(euler_to_R(self.x_q[6:9])[:, 2], self.n_ground)
            if landing:
                return Outcome("aborted", self.t_scenario, f"after {self.abort_reason}: came down on the ground "
                               f"beside the robot at {speed:.2f} m/s, tilt {tilt:.1f} deg", None, "ground", speed)
            return Outcome("crashed", self.t_scenario, f"after {self.abort_reason}: hit the ground at {speed:.2f} m/s "
                           f"{phase}", None, "ground", speed)
        tilt = _angle_deg(euler_to_R(self.x_q[6:9])[:, 2], E3)
        if tilt > TIP_OVER_DEG:
            return self._crash(f"after {self.abort_reason}: tipped over ({tilt:.0f} deg from vertical)")
        if self.i - self.i0 >= self.n_steps_total:
            return Outcome("timeout", self.t_scenario, f"after {self.abort_reason}")
        return None

    def _judge_contact(self, c: Contact) -> Outcome:
        lim = self.limits
        why = []
        inner = self.half_size - lim.rect_margin_m
        if not np.all(np.abs(c.point_platform) <= inner):
            why.append(f"contact at ({c.point_platform[0]:+.3f}, {c.point_platform[1]:+.3f}) m, outside "
                       f"the platform shrunk by {lim.rect_margin_m:g} m")
        if c.relative_speed > lim.max_speed_mps:
            why.append(f"contact speed {c.relative_speed:.2f} m/s > {lim.max_speed_mps:g} m/s")
        if c.tilt_deg > lim.max_tilt_deg:
            why.append(f"tilt {c.tilt_deg:.1f} deg from the platform normal > {lim.max_tilt_deg:g} deg")
        return Outcome("crashed" if why else "landed", self.t_scenario, "; ".join(why), c)

    def _crash(self, reason: str) -> Outcome:
        return Outcome("crashed", self.t_scenario, reason, self.contact())
