"""The quadrotor's simulated sensors, from the true states (docs/design.md sections 3 and 8).

What ``/ardrone/imu``, ``/ardrone/altitude`` and ``/ardrone/velocity`` carry: the orientation
(body to ENU world), body rates and specific force (+g on body z when level); the vertical
range from the drone's centre down to the platform plane when the vertical line through the
centre meets the platform's rectangle, else to the ground plane; the velocity over ground in the
body frame. The noise-free readings are :func:`specific_force`, :func:`vertical_range` and
:func:`body_velocity`; :class:`SimulatedSensors` adds the ``nominal`` noise (white noise, and
random-walk gyro and accelerometer biases that start at zero as after the drone's flat trim)
and keeps each stream's rate. The marker pose is the camera's, not here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from uav_landing.geometry import euler_to_R
from uav_landing.models import PlatformGeometry
from uav_landing.models.mobile_robot import range_to_platform
from uav_landing.params import SensorParams

E3 = np.array([0.0, 0.0, 1.0])
NOISE_LEVELS = ("none", "nominal")
STREAMS = ("imu", "altitude", "velocity")


@dataclass(frozen=True)
class ImuReading:
    t: float
    R: np.ndarray
    """Orientation, body (FLU) to world (ENU)."""
    omega: np.ndarray
    """Body rates [p, q, r], rad/s."""
    specific_force: np.ndarray
    """Body-frame acceleration minus gravity, m/s^2."""

    @property
    def quaternion_xyzw(self) -> np.ndarray:
        """The orientation as ``sensor_msgs/Imu`` writes it."""
        return Rotation.from_matrix(self.R).as_quat()


@dataclass(frozen=True)
class AltitudeReading:
    t: float
    range_m: float


@dataclass(frozen=True)
class VelocityReading:
    t: float
    v_body: np.ndarray
    """Velocity over ground in the body frame, m/s."""


Reading = ImuReading | AltitudeReading | VelocityReading


def specific_force(x_q: np.ndarray, accel: np.ndarray, gravity: float) -> np.ndarray:
    """f = R_q^T (a - g) with g = [0, 0, -gravity]: what an accelerometer on the body reads."""
    return euler_to_R(x_q[6:9]).T @ (np.asarray(accel, dtype=float) + gravity * E3)


def body_velocity(x_q: np.ndarray) -> np.ndarray:
    """R_q^T V_q: the velocity over ground in the body frame."""
    return euler_to_R(x_q[6:9]).T @ x_q[3:6]


def vertical_range(P_q: np.ndarray, x_m: np.ndarray, geometry: PlatformGeometry,
                   half_size: np.ndarray, n_ground: np.ndarray) -> float:
    """Distance along world -z from P_q to the platform plane if that point is on the platform, else to the ground.

    The ground is the plane through the world origin with normal ``n_ground``.
    """
    s, on_platform = range_to_platform(P_q, *geometry.pose(x_m), half_size)
    if on_platform:
        return s
    return float(n_ground @ P_q) / n_ground[2]


class SimulatedSensors:
    """The three streams at their rates, noise-free (``none``) or with the ``nominal`` noise of ``params``."""

    def __init__(self, params: SensorParams, level: str, geometry: PlatformGeometry, platform_size: Any,
                 n_ground: np.ndarray, gravity: float, seed: int = 0):
        if level not in NOISE_LEVELS:
            raise ValueError(f"sensor noise level must be one of {', '.join(NOISE_LEVELS)}, got {level!r}")
        self.params = params
        self.noisy = level == "nominal"
        self.geometry = geometry
        self.half_size = np.asarray(platform_size, dtype=float) / 2.0
        self.n_ground = np.asarray(n_ground, dtype=float)
        self.gravity = gravity
        self.rng = np.random.default_rng(seed)
        self.period = {"imu": 1.0 / params.imu_rate_hz, "altitude": 1.0 / params.altitude_rate_hz,
                       "velocity": 1.0 / params.velocity_rate_hz}
        self._next: dict[str, float | None] = dict.fromkeys(STREAMS)
        self.gyro_bias = np.zeros(3)
        self.accel_bias = np.zeros(3)
        self._t_imu: float | None = None

    @classmethod
    def for_plant(cls, plant: Any, params: SensorParams, level: str | None = None,
                  seed: int | None = None) -> "SimulatedSensors":
        """Sensors on a simulated :class:`Plant`: its platform, ground and gravity, the scenario's level and seed."""
        sc = plant.scenario
        return cls(params, sc.disturbances.sensor_noise if level is None else level, plant.geometry,
                   sc.platform.size_m, plant.n_ground, plant.model_params.quadrotor.gravity,
                   sc.seed if seed is None else seed)

    def _white(self, std: Any, n: int = 3) -> np.ndarray:
        std = np.broadcast_to(np.asarray(std, dtype=float), (n,))
        return self.rng.normal(0.0, std) if self.noisy else np.zeros(n)

    def imu(self, t: float, x_q: np.ndarray, accel: np.ndarray) -> ImuReading:
        """Orientation, rates and specific force of the state x_q with world acceleration ``accel``."""
        p = self.params
        if self.noisy and self._t_imu is not None:
            root_dt = np.sqrt(max(t - self._t_imu, 0.0))
            self.gyro_bias = self.gyro_bias + self._white(p.gyro_bias_walk * root_dt)
            self.accel_bias = self.accel_bias + self._white(p.accel_bias_walk * root_dt)
        self._t_imu = t
        # navdata reports Euler angles: the noise is on them.
        R = euler_to_R(x_q[6:9] + self._white(p.attitude_std_rad))
        omega = x_q[9:12] + self.gyro_bias + self._white(p.gyro_std_radps)
        f = specific_force(x_q, accel, self.gravity) + self.accel_bias + self._white(p.accel_std_mps2)
        return ImuReading(t, R, omega, f)

    def altitude(self, t: float, x_q: np.ndarray, x_m: np.ndarray) -> AltitudeReading:
        r = vertical_range(x_q[0:3], x_m, self.geometry, self.half_size, self.n_ground)
        return AltitudeReading(t, r + float(self._white(self.params.altitude_std_m, 1)[0]))

    def velocity(self, t: float, x_q: np.ndarray) -> VelocityReading:
        return VelocityReading(t, body_velocity(x_q) + self._white(self.params.velocity_std_mps))

    def due(self, t: float) -> list[str]:
        """The streams whose next sample falls at or before t; their schedules move on one period."""
        out = []
        for name in STREAMS:
            nxt = self._next[name]
            if nxt is None or t >= nxt - 1e-9:
                out.append(name)
                nxt = (t if nxt is None else nxt) + self.period[name]
                # the mean rate holds when sampled finely; no burst of catch-up samples after a coarse step
                self._next[name] = nxt if nxt > t else t + self.period[name]
        return out

    def read(self, t: float, x_q: np.ndarray, accel: np.ndarray, x_m: np.ndarray) -> list[Reading]:
        """Every reading due at t."""
        make = {"imu": lambda: self.imu(t, x_q, accel), "altitude": lambda: self.altitude(t, x_q, x_m),
                "velocity": lambda: self.velocity(t, x_q)}
        return [make[name]() for name in self.due(t)]

    def read_plant(self, plant: Any) -> list[Reading]:
        """Every reading due at the plant's current time, from its true states."""
        quad = plant.quad if plant.motors_on else plant.quad_off
        u = plant.u_applied if plant.motors_on else np.zeros(4)
        accel = quad.xdot(plant.x_q, u, plant.wind())[3:6]
        return self.read(plant.t, plant.x_q, accel, plant.x_m)
