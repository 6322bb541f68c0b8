"""The typed, validated parameter schema shared by every node and tool.

Each parameter group is a frozen dataclass whose fields carry their unit, range and
description (:func:`spec`). The same metadata validates ROS 2 parameter YAML files here, and
later declares the nodes' ROS parameters with descriptors, so a value is checked in one place.

Values live in the YAML files under ``config/`` (ROS 2 format: ``node: ros__parameters: ...``);
the schema itself holds no physical values, so a file that omits one is refused rather than
silently completed.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, get_args, get_origin, get_type_hints

import yaml


class ParameterError(ValueError):
    """A parameter file or value was refused; the message names every offending parameter."""


def spec(unit: str, lo: float | None = None, hi: float | None = None, desc: str = "", *,
         length: int | None = None, choices: tuple[str, ...] | None = None,
         default: Any = dataclasses.MISSING) -> Any:
    """A schema field: unit, inclusive range [lo, hi], description, fixed array length, choices."""
    meta = {"unit": unit, "lo": lo, "hi": hi, "desc": desc, "length": length, "choices": choices}
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class QuadrotorParams:
    """Rigid-body parameters of the quadrotor, eqs (1)."""

    mass: float = spec("kg", 0.05, 20.0, "total mass, hull and battery included")
    Ixx: float = spec("kg m^2", 1e-5, 1.0, "principal moment of inertia about body x")
    Iyy: float = spec("kg m^2", 1e-5, 1.0, "principal moment of inertia about body y")
    Izz: float = spec("kg m^2", 1e-5, 1.0, "principal moment of inertia about body z")
    drag_linear: tuple[float, ...] = spec("N s/m", 0.0, 10.0, "d_u, d_v, d_w: body-frame linear drag", length=3)
    drag_angular: tuple[float, ...] = spec("N m s/rad", 0.0, 1.0, "d_p, d_q, d_r: body-frame rotational drag", length=3)
    gravity: float = spec("m/s^2", 9.0, 10.0, "magnitude of gravity, acting along world -z")


@dataclass(frozen=True)
class LowLevelGains:
    """Gains of the on-board controller, eqs (2)."""

    K_zdot: float = spec("1/s", 0.1, 50.0, "vertical-speed loop gain")
    K_phi: float = spec("1/s^2", 0.1, 500.0, "roll angle gain")
    K_p: float = spec("1/s", 0.0, 100.0, "roll rate damping gain")
    K_theta: float = spec("1/s^2", 0.1, 500.0, "pitch angle gain")
    K_q: float = spec("1/s", 0.0, 100.0, "pitch rate damping gain")
    K_r: float = spec("1/s", 0.1, 100.0, "yaw rate loop gain")


@dataclass(frozen=True)
class InputBounds:
    """Bounds u_B of the low-level controller's inputs, eq (3), and the superellipse (14)."""

    zdot_B: float = spec("m/s", 0.01, 5.0, "bound on the commanded vertical speed")
    phi_B: float = spec("rad", 0.01, 1.2, "bound on the commanded roll")
    theta_B: float = spec("rad", 0.01, 1.2, "bound on the commanded pitch")
    r_B: float = spec("rad/s", 0.01, 10.0, "bound on the commanded yaw rate")
    mu: int = spec("-", 1, 50, "exponent of the input superellipse g_b (14)")

    @property
    def u_B(self) -> tuple[float, float, float, float]:
        return (self.zdot_B, self.phi_B, self.theta_B, self.r_B)


@dataclass(frozen=True)
class CameraParams:
    """The front camera: pinhole intrinsics and its fixed mounting on the body."""

    width: int = spec("px", 16, 8192, "image width")
    height: int = spec("px", 16, 8192, "image height")
    fx: float = spec("px", 1.0, 1e5, "focal length along x")
    fy: float = spec("px", 1.0, 1e5, "focal length along y")
    cx: float = spec("px", 0.0, 8192.0, "principal point x")
    cy: float = spec("px", 0.0, 8192.0, "principal point y")
    offset_m: tuple[float, ...] = spec("m", -1.0, 1.0, "camera origin in the body frame (FLU)", length=3)
    rpy_deg: tuple[float, ...] = spec("deg", -360.0, 360.0, "optical frame orientation in the body frame, roll-pitch-yaw", length=3)


@dataclass(frozen=True)
class SuperellipsoidParams:
    """The quadrotor's bounding superellipsoid |x/a|^(2nu) + |y/b|^(2nu) + |z/c|^(2nu) <= 1."""

    nu: int = spec("-", 1, 20, "superellipsoid order (2 nu is the exponent)")
    a: float = spec("m", 0.01, 2.0, "semi-axis along body x")
    b: float = spec("m", 0.01, 2.0, "semi-axis along body y")
    c: float = spec("m", 0.01, 2.0, "semi-axis along body z")


@dataclass(frozen=True)
class MarkerParams:
    """The fiducial at the platform's centre (docs/design.md section 8 gives its orientation)."""

    dictionary: str = spec("-", desc="OpenCV ArUco dictionary name", choices=(
        "DICT_4X4_50", "DICT_4X4_100", "DICT_5X5_50", "DICT_5X5_100", "DICT_6X6_50",
        "DICT_6X6_250", "DICT_7X7_50", "DICT_ARUCO_ORIGINAL", "DICT_APRILTAG_36h11"))
    id: int = spec("-", 0, 1023, "marker id")
    size_m: float = spec("m", 0.02, 2.0, "side of the marker's black square")


@dataclass(frozen=True)
class PlatformParams:
    """The landing platform carried by the mobile robot, eqs (8)."""

    size_m: tuple[float, ...] = spec("m", 0.05, 5.0, "length (along the robot's x) and width", length=2)
    tilt_deg: float = spec("deg", -45.0, 45.0, "tilt of the platform on the robot")
    tilt_axis: str = spec("-", desc="pitch raises the front edge, roll raises the left edge", choices=("pitch", "roll"))
    offset_m: tuple[float, ...] = spec("m", -2.0, 2.0, "T_p: platform centre in the robot frame", length=3)
    marker: MarkerParams = spec("-", desc="the marker at the platform centre")


@dataclass(frozen=True)
class LatencyParams:
    """The drone's delays: its commands' on the way in, its measurements' on the way out.

    A measurement's message carries its capture time as its stamp and arrives its latency later;
    sim_plant holds each back that long (plus its sim.latency jitter), and the NMPC plans from the
    state its command will act on.
    """

    command_s: float = spec("s", 0.0, 0.5, "time from a control period's start to its command acting on the "
                            "drone (bridge, Wi-Fi, firmware); each plan starts from the state predicted that "
                            "far ahead under the command still flying; shorter than model.dt")
    imu_s: float = spec("s", 0.0, 1.0, "time from an /ardrone/imu sample's capture (its stamp) to its message arriving")
    altitude_s: float = spec("s", 0.0, 1.0, "time from an /ardrone/altitude range's capture (its stamp) to its message arriving")
    velocity_s: float = spec("s", 0.0, 1.0, "time from an /ardrone/velocity sample's capture (its stamp) to its message arriving")
    camera_s: float = spec("s", 0.0, 1.0, "time from a front camera frame's capture (its stamp) to its image arriving")


def latency_problem(command_s: float, dt: float, prefix: str = "model.") -> str | None:
    """Why a command latency cannot be flown out, or None: it must end within its control period."""
    if command_s < dt:
        return None
    return (f"parameter '{prefix}latency.command_s': {command_s:g} s must be shorter than "
            f"the control period {prefix}dt = {dt:g} s")


@dataclass(frozen=True)
class ModelParams:
    """Everything the models need: the one set that the MPC, the UKFs and the plant share."""

    quadrotor: QuadrotorParams = spec("-", desc="quadrotor rigid body")
    low_level: LowLevelGains = spec("-", desc="on-board low-level controller")
    input_bounds: InputBounds = spec("-", desc="input bounds of the low-level controller")
    camera: CameraParams = spec("-", desc="front camera")
    superellipsoid: SuperellipsoidParams = spec("-", desc="bounding superellipsoid")
    platform: PlatformParams = spec("-", desc="landing platform")
    dt: float = spec("s", 0.005, 1.0, "control period, the MPC's time step")
    integrator: str = spec("-", desc="in-period integrator of the discrete model (4)", choices=("euler", "rk2", "rk4"))
    substeps: int = spec("-", 1, 20, "integrator steps per period")
    latency: LatencyParams = spec("-", desc="command and sensor latencies")

    def cross_check(self, prefix: str) -> list[str]:
        problem = latency_problem(self.latency.command_s, self.dt, prefix)
        return [problem] if problem else []


@dataclass(frozen=True)
class HorizonParams:
    """The outer horizon search of Section III-D."""

    K_max: int = spec("steps", 1, 50, "largest prediction horizon K_max (9g)")
    K_init: int = spec("steps", 1, 50, "initial guess of K_opt, K_mean's start value")
    search_radius: int = spec("steps", 0, 10, "r: candidates are K_mean - r .. K_mean + r")
    touchdown_hold_s: float = spec("s", 0.0, 1.0, "after K_opt = 0 the last command keeps flying this long (whole "
                                   "periods, rounded up) before the manoeuvre is complete and the motors stop, so that "
                                   "a contact later than estimated comes under power, not in free fall; 0: motors off "
                                   "at K_opt = 0, as in the paper")

    def cross_check(self, prefix: str) -> list[str]:
        if self.K_init > self.K_max:
            return [f"parameter '{prefix}K_init': {self.K_init} exceeds {prefix}K_max = {self.K_max}"]
        return []


@dataclass(frozen=True)
class CostWeights:
    """Weights of J = J_L + J_A + J_V (9b)-(12), with docs/design.md's terminal clearance term."""

    Q_A: tuple[float, ...] = spec("-", 0.0, 1e4, "diagonal of Q_A over x_A = [P_q - P_p, V_q, euler_q, omega_q] (10a)", length=12)
    R_A: tuple[float, ...] = spec("-", 0.0, 1e4, "diagonal of R_A over Delta u_q (10a)", length=4)
    delta: float = spec("-", 0.0, 1.0, "delta of w_a (10b): J_A's share left when the robots meet")
    d_aref: float = spec("m", 0.01, 100.0, "d_a,ref of w_a (10b)")
    W_V: float = spec("-", 0.0, 1e4, "W_V of w_v: weight of the field-of-view cost J_V (11)")
    d_vref: float = spec("m", 0.01, 100.0, "d_v,ref of w_v")
    eps_cone: float = spec("m", 1e-4, 1.0, "eps of J_V's cone quantity, keeps it finite at z_pc = 0")
    W_L: float = spec("-", 0.0, 100.0, "W_L: price per squared step of the horizon in J_L (12)")
    Q_L_position: float = spec("1/m^2", 0.0, 1e6, "J_L weight on P_q - P_target")
    position_huber_m: float = spec("m", 0.0, 10.0, "J_L's position term turns from quadratic to linear beyond this error (0: quadratic throughout)")
    Q_L_velocity: float = spec("s^2/m^2", 0.0, 1e6, "J_L weight on V_q - V_p")
    Q_L_alignment: float = spec("-", 0.0, 1e6, "J_L weight on 2 (1 - cos gamma_i), the smooth alignment of each axis")
    Q_L_rate: float = spec("s^2", 0.0, 1e6, "J_L weight on omega_q - R_q^T R_p omega_p")
    Q_lambda: float = spec("1/m^2", 0.0, 1e8, "terminal clearance weight on lambda_qp(x_K)^2: touch down, do not hover above")
    touchdown_speed_mps: float = spec("m/s", 0.0, 1.0, "J_L's velocity term pulls V_q - V_p at touchdown towards this "
                                      "speed into the platform, along -n_p (0: towards V_q = V_p, the paper's)")
    Q_L_normal_acceleration: float = spec("s^4/m^2", 0.0, 1e6, "J_L weight on the squared acceleration relative to the "
                                          "platform along its normal at touchdown, under the command flown into it "
                                          "(which horizon.touchdown_hold_s keeps flying); 0: the paper's J_L")
    slack_penalty: float = spec("1/m", 0.0, 1e8, "L1 price of softening the collision constraint g_c")
    marker_view_penalty: float = spec("1/m", 1.0, 1e8, "L1 price per metre by which a marker corner lies outside the image (across the optical axis, at its depth), at the steps before a plan's last constraints.blind_landing_s")


@dataclass(frozen=True)
class SolverSettings:
    """How the inner NLPs are solved."""

    backend: str = spec("-", desc="NLP solver: fatrop (structure-exploiting) or ipopt (reference)", choices=("fatrop", "ipopt"))
    max_iter: int = spec("-", 1, 1000, "iteration cap of one inner solve; a feasible iterate at the cap is used")
    tol: float = spec("-", 1e-10, 1.0, "convergence tolerance of one inner solve")
    mu_init: float = spec("-", 1e-8, 10.0, "initial barrier parameter; small, because every solve is warm-started")
    feasibility_tol: float = spec("-", 1e-9, 1.0, "largest constraint violation of an iterate still accepted")
    cold_max_iter: int = spec("-", 1, 5000, "iteration cap of the cold solve before the manoeuvre")
    max_failures: int = spec("-", 1, 100, "periods of failed solves flown on the shifted plan before hovering")
    lambda_eps: float = spec("-", 0.0, 0.1, "smoothing of the support value in g_c (collision.support_value)")
    jit: bool = spec("-", desc="compile the NLP functions to C (cached on disk; needs gcc)")
    threads: int = spec("-", 1, 64, "candidate horizons of one period solved at once, one thread each "
                        "(the solvers run outside Python's lock); 1: one after another")


@dataclass(frozen=True)
class ConstraintSettings:
    """How the constraints (9e)-(9f) are posed."""

    input_constraint: str = spec("-", desc="input bound on the free inputs: the box (3) or the superellipse g_b (14)", choices=("box", "superellipse"))
    approach_speed_mps: float = spec("m/s", 0.01, 5.0, "funnel of g_c: the hull keeps v (K - k) dt clear of the plane at step k")
    clearance_margin_m: float = spec("m", 0.0, 1.0, "largest clearance the funnel asks for")
    blind_landing_s: float = spec("s", 0.0, 10.0, "a plan keeps the whole marker in the image (softened, priced by weights.marker_view_penalty) except in its last blind_landing_s; K_max dt or more: nothing is asked, as in the paper, whose J_V only pulls the marker towards the image centre")
    marker_margin_px: float = spec("px", 0.0, 100.0, "how far inside the image edges a plan keeps the marker's corners")
    marker_view_until_m: float = spec("m", 0.0, 10.0, "closer than this to the landing target the marker may leave the image (the price fades in over the next 0.2 m); 0: kept in view at any distance (before the blind window)")


@dataclass(frozen=True)
class MpcParams:
    """Everything the nmpc_controller node needs beyond the shared model."""

    horizon: HorizonParams = spec("-", desc="outer horizon search")
    weights: CostWeights = spec("-", desc="cost weights")
    constraints: ConstraintSettings = spec("-", desc="constraints")
    solver: SolverSettings = spec("-", desc="inner solver")

    def cross_check(self, prefix: str) -> list[str]:
        return solver_compatibility(self.solver.backend, self.constraints.input_constraint, prefix)


def solver_compatibility(backend: str, input_constraint: str, prefix: str = "mpc.") -> list[str]:
    """Combinations of backend and formulation that are known not to work, with the reason."""
    if backend == "fatrop" and input_constraint == "superellipse":
        # Measured: from an all-zero input guess (hover), the gradient of sum (u/u_B)^16
        # vanishes and fatrop never returns; a hang is no fallback for a flying drone.
        return [f"parameter '{prefix}constraints.input_constraint': 'superellipse' needs "
                f"{prefix}solver.backend 'ipopt' (fatrop stalls where g_b's gradient vanishes, at u = 0)"]
    return []


@dataclass(frozen=True)
class PlantMismatch:
    """How the simulated plant differs from the controller's model (multiplicative errors)."""

    mass_scale: float = spec("-", 0.5, 2.0, "true mass / model mass")
    inertia_scale: float = spec("-", 0.5, 2.0, "true inertia / model inertia")
    drag_scale: float = spec("-", 0.0, 5.0, "true drag / model drag")
    gain_scale: tuple[float, ...] = spec("-", 0.5, 2.0, "true / model low-level gains, order K_zdot K_phi K_p K_theta K_q K_r", length=6)


@dataclass(frozen=True)
class TouchdownLimits:
    """How a touchdown is judged (docs/design.md section 8)."""

    rect_margin_m: float = spec("m", 0.0, 0.5, "contact point must lie inside the platform shrunk by this much")
    max_speed_mps: float = spec("m/s", 0.0, 5.0, "largest speed relative to the platform point at contact")
    max_tilt_deg: float = spec("deg", 0.0, 90.0, "largest angle between body z and the platform normal")


@dataclass(frozen=True)
class LatencyJitter:
    """How much each of the drone's delays (model.latency, their means) varies: per message,
    uniform over a window this wide centred on the mean."""

    imu_jitter_s: float = spec("s", 0.0, 1.0, "width of an /ardrone/imu message's delay spread")
    altitude_jitter_s: float = spec("s", 0.0, 1.0, "width of an /ardrone/altitude message's delay spread")
    velocity_jitter_s: float = spec("s", 0.0, 1.0, "width of an /ardrone/velocity message's delay spread")
    camera_jitter_s: float = spec("s", 0.0, 1.0, "width of a front camera image's (and its camera_info's) delay spread")
    command_jitter_s: float = spec("s", 0.0, 1.0, "width of a command's (cmd_vel, land, reset) delay spread")


@dataclass(frozen=True)
class SimParams:
    """The simulated plant that stands in for the hardware."""

    rate_hz: float = spec("Hz", 50.0, 10000.0, "physics integration rate (RK4)")
    mismatch: PlantMismatch = spec("-", desc="plant parameter errors against the model")
    touchdown: TouchdownLimits = spec("-", desc="touchdown judging")
    latency: LatencyJitter = spec("-", desc="jitter of the drone's latencies (sim_plant in free run)")


@dataclass(frozen=True)
class SensorParams:
    """The simulated quadrotor's sensors (docs/design.md section 8): rates and the ``nominal`` noise level."""

    imu_rate_hz: float = spec("Hz", 50.0, 1000.0, "rate of /ardrone/imu (orientation, body rates, specific force)")
    altitude_rate_hz: float = spec("Hz", 1.0, 200.0, "rate of /ardrone/altitude")
    velocity_rate_hz: float = spec("Hz", 1.0, 200.0, "rate of /ardrone/velocity (optical flow)")
    attitude_std_rad: tuple[float, ...] = spec("rad", 0.0, 0.5, "white noise on the reported roll, pitch, yaw", length=3)
    gyro_std_radps: float = spec("rad/s", 0.0, 1.0, "white noise of one gyro sample")
    gyro_bias_walk: float = spec("rad/s/sqrt(s)", 0.0, 0.1, "random walk of the gyro bias (zero at start: flat trim)")
    accel_std_mps2: float = spec("m/s^2", 0.0, 10.0, "white noise of one accelerometer sample")
    accel_bias_walk: float = spec("m/s^2/sqrt(s)", 0.0, 1.0, "random walk of the accelerometer bias (zero at start)")
    altitude_std_m: float = spec("m", 0.0, 1.0, "white noise of the vertical range")
    velocity_std_mps: tuple[float, ...] = spec("m/s", 0.0, 2.0, "white noise of the body-frame velocity, x y z", length=3)


@dataclass(frozen=True)
class SigmaPointParams:
    """Van der Merwe's scaled sigma points (filterpy ``MerweScaledSigmaPoints``)."""

    alpha: float = spec("-", 1e-4, 1.0, "spread of the sigma points about the mean")
    beta: float = spec("-", 0.0, 10.0, "prior knowledge of the distribution (2 is optimal for a Gaussian)")
    kappa: float = spec("-", -20.0, 20.0, "secondary scaling")


@dataclass(frozen=True)
class QuadEstimatorParams:
    """UKF 1: the quadrotor's 12 states from IMU, altitude and optical-flow velocity."""

    sigma_points: SigmaPointParams = spec("-", desc="sigma point scaling")
    late_tolerance_s: float = spec("s", 0.0, 1.0, "a measurement or command at most this much older than the oldest state the filter can go back to (its start, the replay window's edge) is fused at that state as if taken then; older ones are dropped as stale")
    max_step_s: float = spec("s", 1e-4, 0.1, "longest integration step of the prediction (longer gaps are split)")
    process_noise_position: tuple[float, ...] = spec("m/sqrt(s)", 0.0, 10.0, "white-noise density on P_q, x y z", length=3)
    process_noise_velocity: tuple[float, ...] = spec("m/s/sqrt(s)", 0.0, 10.0, "white-noise density on V_q, x y z, while the model's commanded thrust and drag drive it", length=3)
    use_accelerometer: bool = spec("-", desc="drive V_q and P_q by the IMU's specific force (R f + g) instead of the model's thrust and drag, which the plant's mass, gains and drag do not match; the model takes over when no specific force came for accelerometer_max_age_s")
    accelerometer_max_age_s: float = spec("s", 0.0, 1.0, "a specific force older than this no longer drives the prediction (an IMU dropout): the model does")
    process_noise_velocity_accelerometer: tuple[float, ...] = spec("m/s/sqrt(s)", 0.0, 10.0, "white-noise density on V_q, x y z, while the specific force drives it", length=3)
    process_noise_attitude: tuple[float, ...] = spec("rad/sqrt(s)", 0.0, 10.0, "white-noise density on phi, theta, psi", length=3)
    process_noise_rate: tuple[float, ...] = spec("rad/s/sqrt(s)", 0.0, 100.0, "white-noise density on p, q, r", length=3)
    attitude_std_rad: tuple[float, ...] = spec("rad", 1e-5, 1.0, "std of the IMU's roll, pitch, yaw", length=3)
    rate_std_radps: float = spec("rad/s", 1e-6, 1.0, "std of a gyro sample, bias included")
    altitude_std_m: float = spec("m", 1e-4, 1.0, "std of the vertical range")
    altitude_gate_sigma: float = spec("-", 0.0, 100.0, "a range whose innovation exceeds this many sigma is not fused (the sonar seeing the platform or an obstacle, not the ground); 0 = fuse all")
    altitude_gate_reset_s: float = spec("s", 0.1, 60.0, "after this long with every range gated out, the filter trusts the ranges again (its height had drifted, not the surface)")
    velocity_std_mps: tuple[float, ...] = spec("m/s", 1e-4, 2.0, "std of the body-frame velocity, x y z", length=3)
    initial_std: tuple[float, ...] = spec("SI", 1e-6, 100.0, "initial std of x_q: m (3), m/s (3), rad (3), rad/s (3)", length=12)
    replay_window_s: float = spec("s", 0.0, 2.0, "how far back a late measurement is still fused at its own stamp; older ones are dropped as stale", default=0.3)


@dataclass(frozen=True)
class PlatformEstimatorParams:
    """UKF 2: the mobile robot's pose and inputs u_m = [v, omega] from the marker pose."""

    sigma_points: SigmaPointParams = spec("-", desc="sigma point scaling")
    late_tolerance_s: float = spec("s", 0.0, 1.0, "a marker pose or range at most this much older than the oldest state the filter can go back to (its start, the replay window's edge) is fused at that state as if taken then; older ones are dropped as stale")
    process_noise_position: float = spec("m/sqrt(s)", 0.0, 10.0, "white-noise density on P_m (wheel slip)")
    process_noise_attitude: tuple[float, ...] = spec("rad/sqrt(s)", 0.0, 10.0, "white-noise density on the robot's roll, pitch, yaw", length=3)
    process_noise_speed: float = spec("m/s/sqrt(s)", 0.0, 10.0, "random walk of v")
    process_noise_turn_rate: float = spec("rad/s/sqrt(s)", 0.0, 10.0, "random walk of omega")
    marker_position_std_m: tuple[float, ...] = spec("m", 1e-5, 1.0, "std of the marker position, optical frame x y z (z is depth)", length=3)
    marker_rotation_std_rad: float = spec("rad", 1e-5, 1.0, "std of the marker rotation, per axis")
    initial_std: tuple[float, ...] = spec("SI", 1e-6, 100.0, "initial std of [P_m (m, 3), euler_m (rad, 3), v (m/s), omega (rad/s)]", length=8)
    altitude_std_m: float = spec("m", 1e-4, 1.0, "std of an /ardrone/altitude range to the platform plane")
    altitude_gate_sigma: float = spec("-", 0.0, 100.0, "a range further than this many sigma from the predicted range to the platform is the ground's and is not fused (0: altitude ranges are not fused)")
    altitude_edge_margin_m: float = spec("m", 0.0, 1.0, "a range is fused only when the point below the drone lies this far inside the platform's rectangle (at the estimate)")
    altitude_ground_gate_sigma: float = spec("-", 0.0, 100.0, "where the platform is not under the drone, a range within this many sigma of the predicted height above the ground the robot stands on is fused as that (0: ranges off the platform are not fused)", default=0.0)
    marker_gate_chi2: float = spec("-", 0.0, 1e6, "a marker pose whose innovation has a squared Mahalanobis distance above this is not fused (a mirrored IPPE pose, a misdetection; 0: every pose is fused)", default=50.0)
    marker_gate_reset_s: float = spec("s", 0.0, 60.0, "after this long with nothing but gated marker poses the filter is wrong, not the poses: it restarts from the next one (0: at the first gated pose)", default=0.5)
    replay_window_s: float = spec("s", 0.0, 2.0, "how far back a late measurement is still fused at its own stamp; older ones are dropped as stale", default=0.3)


# --------------------------------------------------------------------------------------
# Generic machinery: walk the dataclass schema, check a nested mapping against it.


@dataclass(frozen=True)
class ParamInfo:
    """One leaf of the schema, as a ROS parameter would be declared."""

    name: str
    type: type
    unit: str
    lo: float | None
    hi: float | None
    desc: str
    length: int | None
    choices: tuple[str, ...] | None

    def describe(self) -> str:
        parts = [self.desc, f"[{self.unit}]" if self.unit != "-" else ""]
        if self.lo is not None or self.hi is not None:
            parts.append(f"range {self.lo} .. {self.hi}")
        if self.choices:
            parts.append("one of " + ", ".join(self.choices))
        return " ".join(p for p in parts if p)


def _leaf_info(f: dataclasses.Field, t: Any, name: str) -> tuple[ParamInfo, type]:
    m = f.metadata
    is_array = get_origin(t) is tuple
    info = ParamInfo(name, tuple if is_array else t, m["unit"], m["lo"], m["hi"], m["desc"],
                     m["length"], m["choices"])
    return info, (get_args(t)[0] if is_array else t)


def iter_params(cls: type, prefix: str = "") -> Iterator[ParamInfo]:
    """Every leaf parameter of a schema dataclass, with its dotted ROS name."""
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        if dataclasses.is_dataclass(t):
            yield from iter_params(t, prefix + f.name + ".")
        else:
            yield _leaf_info(f, t, prefix + f.name)[0]


def _check_leaf(info: ParamInfo, elem_type: type, value: Any, errors: list[str]) -> Any:
    name = info.name

    def scalar(v: Any) -> Any:
        if elem_type is bool:
            if not isinstance(v, bool):
                raise TypeError(f"expected true/false, got {v!r}")
            return v
        if elem_type is int:
            if isinstance(v, bool) or not isinstance(v, int):
                raise TypeError(f"expected an integer, got {v!r}")
        elif elem_type is float:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise TypeError(f"expected a number, got {v!r}")
            v = float(v)
            if not math.isfinite(v):
                raise ValueError(f"must be finite, got {v!r}")
        elif elem_type is str:
            if not isinstance(v, str):
                raise TypeError(f"expected a string, got {v!r}")
            if info.choices and v not in info.choices:
                raise ValueError(f"{v!r} is not one of {', '.join(info.choices)}")
            return v
        if info.lo is not None and v < info.lo or info.hi is not None and v > info.hi:
            raise ValueError(f"{v!r} is outside {info.lo} .. {info.hi} {info.unit}")
        return v

    try:
        if info.type is tuple:
            if not isinstance(value, (list, tuple)):
                raise TypeError(f"expected a list of {info.length}, got {value!r}")
            if info.length is not None and len(value) != info.length:
                raise ValueError(f"expected {info.length} values, got {len(value)}")
            return tuple(scalar(v) for v in value)
        return scalar(value)
    except (TypeError, ValueError) as exc:
        errors.append(f"parameter '{name}': {exc} ({info.describe()})")
        return None


def build(cls: type, values: Mapping[str, Any], *, prefix: str = "", errors: list[str] | None = None,
          source: str = "") -> Any:
    """Build schema dataclass ``cls`` from a nested mapping, refusing missing, unknown or bad values.

    Raises ParameterError naming every offending parameter (all at once, not just the first).
    """
    top = errors is None
    errors = [] if errors is None else errors
    n_before = len(errors)
    if not isinstance(values, Mapping):
        errors.append(f"parameter '{prefix.rstrip('.') or '<root>'}': expected a mapping, got {values!r}")
        values = {}
    hints = get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    known = {f.name for f in dataclasses.fields(cls)}
    for key in values:
        if key not in known:
            errors.append(f"parameter '{prefix}{key}': unknown (known here: {', '.join(sorted(known))})")
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        name = prefix + f.name
        if dataclasses.is_dataclass(t):
            kwargs[f.name] = build(t, values.get(f.name, {}), prefix=name + ".", errors=errors)
            continue
        info, elem = _leaf_info(f, t, name)
        if info.type is tuple and dataclasses.is_dataclass(elem):
            kwargs[f.name] = _build_records(elem, values.get(f.name), name, errors)
            continue
        if f.name not in values or values[f.name] is None:
            if f.default is not dataclasses.MISSING:
                kwargs[f.name] = f.default
                continue
            errors.append(f"parameter '{name}': missing ({info.describe()})")
            kwargs[f.name] = None
            continue
        kwargs[f.name] = _check_leaf(info, elem, values[f.name], errors)
    result = cls(**kwargs)
    # Relations between fields are checked only once each field is valid on its own.
    if len(errors) == n_before and hasattr(result, "cross_check"):
        errors.extend(result.cross_check(prefix))
    if top and errors:
        where = f" in {source}" if source else ""
        raise ParameterError(f"invalid parameters{where}:\n  " + "\n  ".join(errors))
    return result


def _build_records(cls: type, items: Any, name: str, errors: list[str]) -> tuple[Any, ...]:
    """A non-empty list of records, each a ``cls`` mapping, named ``name[i]`` in errors."""
    if not isinstance(items, list) or not items:
        errors.append(f"parameter '{name}': expected a non-empty list of records, got {items!r}")
        return ()
    return tuple(build(cls, item, prefix=f"{name}[{i}].", errors=errors) for i, item in enumerate(items))


def _read_parameter_file(path: Path) -> Mapping[str, Any]:
    """A ROS 2 parameter file's sections; ParameterError naming the file if it is not one."""
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ParameterError(f"cannot read parameter file {path}: {exc}") from exc
    if not isinstance(doc, Mapping):
        raise ParameterError(f"{path}: expected 'node_name: ros__parameters: ...' at the top level")
    for section, body in doc.items():
        if not isinstance(body, Mapping) or "ros__parameters" not in body:
            raise ParameterError(f"{path}: section '{section}' has no 'ros__parameters'")
    return doc


def read_ros_yaml(paths: str | Path | Iterable[str | Path], node: str | None = None) -> dict[str, Any]:
    """Merge the ``ros__parameters`` of ROS 2 parameter files, as ``--params-file`` would.

    Sections apply in file order: ``/**`` (every node) first, then ``node`` (with or without a
    leading slash) when given. Later files override earlier ones key by key.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    merged: dict[str, Any] = {}
    for path in paths:
        doc = _read_parameter_file(Path(path))
        wanted = ["/**"] + ([node, "/" + node.lstrip("/")] if node else [])
        for section in wanted:
            if section in doc:
                _deep_merge(merged, doc[section]["ros__parameters"] or {})
    return merged


def _deep_merge(dst: dict[str, Any], src: Mapping[str, Any]) -> None:
    for k, v in src.items():
        if isinstance(v, Mapping) and isinstance(dst.get(k), dict):
            _deep_merge(dst[k], v)
        else:
            dst[k] = copy.deepcopy(v)


def merge_parameter_files(doc: dict[str, Any], paths: Iterable[str | Path]) -> dict[str, Any]:
    """Merge ROS 2 parameter files into ``doc`` (a parameter document, section -> ros__parameters),
    section by section and key by key, later files winning, as repeated ``--params-file`` do.
    Raises ParameterError naming the file for one that cannot be read or is not a parameter file."""
    for path in paths:
        for section, body in _read_parameter_file(Path(path)).items():
            _deep_merge(doc.setdefault(section, {"ros__parameters": {}}), {"ros__parameters": body["ros__parameters"] or {}})
    return doc


def load_group(cls: type, paths: str | Path | Iterable[str | Path], group: str,
               node: str | None = None, source: str | None = None) -> Any:
    """Build schema ``cls`` from the dotted ``group`` (e.g. ``model``) of ROS 2 parameter files;
    errors name ``source`` (default: the files)."""
    paths = [paths] if isinstance(paths, (str, Path)) else list(paths)
    values: Any = read_ros_yaml(paths, node)
    for key in group.split("."):
        values = values.get(key, {}) if isinstance(values, Mapping) else {}
    return build(cls, values, prefix=group + ".", source=source or ", ".join(str(p) for p in paths))


def load_model_params(paths: str | Path | Iterable[str | Path], node: str | None = None) -> ModelParams:
    """The shared model parameters (the ``model`` group, normally under ``/**``)."""
    return load_group(ModelParams, paths, "model", node)


def load_horizon_params(paths: str | Path | Iterable[str | Path], node: str = "nmpc_controller") -> HorizonParams:
    """The horizon search settings (``mpc.horizon`` of the nmpc_controller section)."""
    return load_group(HorizonParams, paths, "mpc.horizon", node)


def load_mpc_params(paths: str | Path | Iterable[str | Path], node: str = "nmpc_controller") -> MpcParams:
    """The controller's own parameters (``mpc`` of the nmpc_controller section)."""
    return load_group(MpcParams, paths, "mpc", node)


def load_sim_params(paths: str | Path | Iterable[str | Path], node: str = "sim_plant") -> SimParams:
    """The simulator's parameters (``sim`` of the sim_plant section)."""
    return load_group(SimParams, paths, "sim", node)


def check_node_parameters(path: str | Path, source: str | None = None) -> None:
    """Validate a stack parameter file as the nodes will, before any starts: the groups that come
    from it whole (the model; the controller's mpc; both UKFs; the bridge; the simulated sensors).
    Raises ParameterError naming the node and every bad or unknown key, and ``source`` (default:
    the file) as where they came from. (sim_plant's ``sim`` group defaults to config/sim.yaml in
    the node, so a file need not carry it.)"""
    from uav_landing.drivers.params import BridgeParams

    for node, cls, group in ((None, ModelParams, "model"), ("nmpc_controller", MpcParams, "mpc"),
                             ("quad_estimator", QuadEstimatorParams, "ukf"),
                             ("platform_estimator", PlatformEstimatorParams, "ukf"),
                             ("driver_bridge", BridgeParams, "bridge"), ("sim_plant", SensorParams, "sensors")):
        try:
            load_group(cls, path, group, node, source)
        except ParameterError as exc:
            raise ParameterError(f"{node or 'every node (/**)'}: {exc}") from exc


def config_dir() -> Path:
    """The package's config directory, found as ``ros2 run`` finds the package (:mod:`uav_landing.paths`)."""
    from uav_landing.paths import config_dir as find

    return find()


def upgrade_recorded_parameters(params_yaml: str) -> str:
    """A parameter file recorded with a flight (a bag's ``params_yaml``) in today's layout.

    Flights recorded before the drone's latencies were part of the model flew none but the
    controller's own ``mpc.horizon.command_latency_s``: that value becomes
    ``/**: model.latency.command_s``, the sensors' latencies 0, so that the model loads and a
    replay flies what the flight flew. A file in today's layout (or not a parameter file) comes
    back as it is.
    """
    import yaml

    try:
        doc = yaml.safe_load(params_yaml)
    except yaml.YAMLError:
        return params_yaml
    if not isinstance(doc, dict):
        return params_yaml
    common = (doc.get("/**") or {}).get("ros__parameters") or {}
    model = common.get("model")
    if not isinstance(model, dict) or "latency" in model:
        return params_yaml
    horizon = (((doc.get("nmpc_controller") or {}).get("ros__parameters") or {}).get("mpc") or {}).get("horizon")
    command_s = 0.0
    if isinstance(horizon, dict) and "command_latency_s" in horizon:
        command_s = float(horizon.pop("command_latency_s"))
    model["latency"] = {"command_s": command_s, "imu_s": 0.0, "altitude_s": 0.0, "velocity_s": 0.0, "camera_s": 0.0}
    return "# upgraded: model.latency from the flight's mpc.horizon.command_latency_s\n" + yaml.safe_dump(doc, sort_keys=False)
