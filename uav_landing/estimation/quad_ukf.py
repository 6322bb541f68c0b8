"""UKF 1: the quadrotor's 12 states x_q from its own sensors (paper Section IV-A).

The process model is the MPC's :class:`QuadrotorModel` (rigid body and low-level controller)
driven by the applied command u_q, integrated over each variable step by the model's own
``step`` (split into steps of at most ``max_step_s``) for all sigma points at once. The measurements:

- IMU: the reported orientation as ZYX Euler angles and the body rates, z = [euler_q, omega_q].
- altitude: the vertical range to the surface below, h = z_q - z_s(x_q, y_q), gated: a range
  whose innovation is beyond ``altitude_gate_sigma`` sigma is dropped (``altitude.gated``),
  since a sonar that suddenly sees something else (the platform) is not noise, until
  ``altitude_gate_reset_s`` of nothing but gated ranges: then the height is wrong, not the
  range, and the gate re-opens. The caller names
  the surface: a height (a level floor), or a plane (point, normal), e.g. the ground, or the
  platform plane estimated by UKF 2 when the drone is over the platform; ``surface_var`` adds
  the surface's own uncertainty along z to the measurement noise.
- velocity: the velocity over ground in the body frame, h = R_q^T V_q.

With ``use_accelerometer`` the IMU's specific force f drives the translation instead of the
model (an inertial prediction): V_q' = R(euler_q) f + g, P_q' = V_q, the mean of two successive
samples over the interval between them. The model's thrust and drag are off by the plant's mass,
gain and drag errors (5 %, 5-10 %, 30 % in sim.yaml) and know no wind: 5 % of the thrust is
0.5 m/s^2, and a landing's 0.2 s flare then leaves the velocity 5-13 cm/s off between two
optical-flow samples, which the platform estimate inherits once the marker is out of view. The
accelerometer's own error is its noise (0.1 m/s^2 per 100 Hz sample: 1 cm/s after a second)
and the attitude error times g. Attitude and rates still follow the model under the command.
When no specific force came for ``accelerometer_max_age_s`` (an IMU dropout), or the step is
longer than that, the model drives the translation again, with its own process noise.

P_q (x and y) is observed by nothing here: it is dead-reckoned, and its covariance grows.
Time stamps (every measurement and command fused at its own, whatever the order they arrive in)
and bad values follow :mod:`uav_landing.estimation.timed_ukf`: a prediction is split into steps
of ``max_step_s``, and one longer than ``max_prediction_s`` (5 s, 500 steps of 10 ms, 40 ms of
CPU) is refused with a ValueError instead of looping (a stamp 1e5 s ahead was ten million steps).
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

from uav_landing.estimation.guards import MAX_PREDICTION_S
from uav_landing.estimation.timed_ukf import FilterState, TimedUKF
from uav_landing.geometry import R_to_euler, euler_to_R
from uav_landing.models import QuadrotorModel
from uav_landing.ops import BufferedCall
from uav_landing.params import QuadEstimatorParams

EULER_IDX = (6, 7, 8)
E3 = np.array([0.0, 0.0, 1.0])


class QuadUKF(TimedUKF):
    """State x_q = [P_q, V_q, euler_q, omega_q] (world, ZYX, body rates), as the MPC's model."""

    # _q is not among them: _drive_to sets it from _driven and the noise in force before every use
    _replayed = ("u_q", "t_command", "_f", "_t_f", "_driven", "_gated_since")

    def __init__(self, model: QuadrotorModel, params: QuadEstimatorParams, x0: Any, t0: float = 0.0,
                 P0: Any = None, u0: Any = None, max_prediction_s: float = MAX_PREDICTION_S):
        self.model = model
        self.params = params
        self.u_q = np.zeros(4) if u0 is None else np.array(u0, dtype=float)  # all-zero: the drone's hover
        self.t_command = -math.inf
        self._f: np.ndarray | None = None  # specific force driving the prediction, and its stamp
        self._t_f = -math.inf
        self._driven = False  # whether the prediction under way uses _f
        self._gated_since: float | None = None  # time of the first of the ranges gated out in a row
        p = params
        P0 = np.diag(np.asarray(p.initial_std) ** 2) if P0 is None else P0
        super().__init__(self._fx_batch, x0, P0, t0, self._process_noise(p), p.sigma_points, EULER_IDX,
                         p.late_tolerance_s, p.replay_window_s, max_prediction_s)
        # The model's own step, built once in CasADi and mapped over the sigma points: the same
        # expressions as model.step on numpy, 15x faster than one call per point.
        x, u, h = ca.SX.sym("x", 12), ca.SX.sym("u", 4), ca.SX.sym("h")
        step = ca.Function("f_q", [x, u, h], [model.step(x, u, dt=h, substeps=1)], ["x", "u", "h"], ["x_next"])
        # called in place on arrays bound once (BufferedCall): the conversions of a plain call
        # were 0.3 of this step's 2 ms
        self._step_all = BufferedCall(step.map(self.points.num_sigmas()))
        self.retune(p)

    @staticmethod
    def _process_noise(p: QuadEstimatorParams) -> np.ndarray:
        return np.concatenate([p.process_noise_position, p.process_noise_velocity,
                               p.process_noise_attitude, p.process_noise_rate])

    def retune(self, params: QuadEstimatorParams) -> None:
        """New noise, tolerances, replay window and gate from the next predict or update on, keeping
        the state (a replay applies them to the kept events too).

        The sigma-point scaling is built in (a change is refused: ValueError); the initial
        std only matters at a start.
        """
        if params.sigma_points != self.params.sigma_points:
            raise ValueError("ukf.sigma_points cannot change while the filter runs")
        self.params = p = params
        self.set_process_noise(self._process_noise(p), p.late_tolerance_s, p.replay_window_s)
        self._q_model = self._q.copy()
        self._q_accel = self._q.copy()
        self._q_accel[3:6] = np.asarray(p.process_noise_velocity_accelerometer, dtype=float) ** 2
        self._R_imu = np.diag(np.concatenate([p.attitude_std_rad, [p.rate_std_radps] * 3]) ** 2)
        self._R_velocity = np.diag(np.asarray(p.velocity_std_mps) ** 2)

    @property
    def accelerometer_driven(self) -> bool:
        """Whether a prediction from the filter's time is driven by the specific force (it is fresh)."""
        return (self.params.use_accelerometer and self._f is not None
                and self.t - self._t_f <= self.params.accelerometer_max_age_s)

    def _drive_to(self, t: float | None) -> None:
        # a gap longer than the age limit is the model's, even if a sample came just before it
        self._driven = (self.accelerometer_driven and t is not None
                        and t - self.t <= self.params.accelerometer_max_age_s)
        self._q = self._q_accel if self._driven else self._q_model

    def _predict(self, t: float) -> None:
        self._drive_to(t)
        super()._predict(t)

    def transform(self, g: Any, angles: tuple[int, ...] = (), t: float | None = None,
                  rows: bool = False, at: FilterState | None = None) -> tuple[np.ndarray, np.ndarray]:
        self._drive_to(None if at is not None else t)
        return super().transform(g, angles, t, rows, at)

    def _fx_batch(self, sigmas: np.ndarray, dt: float) -> np.ndarray:
        # the step count is bounded whoever calls: a long or non-finite dt is refused, never looped over
        if not 0.0 <= dt <= self.max_prediction_s:
            raise ValueError(f"a prediction over {dt:.6g} s is refused (at most {self.max_prediction_s:g} s)")
        n = max(1, math.ceil(dt / self.params.max_step_s - 1e-9))
        h = dt / n
        X = sigmas.T
        f = self._f if self._driven else None
        g = np.array([0.0, 0.0, -self.model.body.gravity])
        for _ in range(n):
            # the mapped Function takes one u and h per point, all points column-major
            X1 = self._step_all.evaluate(X.ravel(order="F"), np.tile(self.u_q, X.shape[1]), h).reshape(
                X.shape, order="F")
            if f is not None:
                # the model's attitude, the measured force: a = R f + g, with R averaged over the step
                R = 0.5 * (np.asarray(euler_to_R(X[6:9])) + np.asarray(euler_to_R(X1[6:9])))  # 3 x 3 x n
                a = np.einsum("ijn,j->in", R, f) + g[:, None]
                X1[0:3] = X[0:3] + h * X[3:6] + 0.5 * h * h * a
                X1[3:6] = X[3:6] + h * a
            X = X1
        return np.array(X).T

    def set_command(self, t: float, u_q: Any) -> bool:
        """The command applied from time t on; the filter predicts to t with the command before it first.

        An input event, applied at its stamp like a measurement (module docstring of
        :mod:`~uav_landing.estimation.timed_ukf`): one stamped before the filter's time acts from
        t on, the later measurements re-applied under it, even if it is older than the command in
        force; one older than the history reaches is dropped (``command.stale``).
        """
        u_q = np.array(u_q, dtype=float)
        return self._event("command", t, (u_q,), "_command", t, u_q)

    def _command(self, t: float, u_q: np.ndarray) -> bool:
        self._predict(t)
        self.u_q, self.t_command = u_q.copy(), float(t)
        self.accepted["command"] += 1
        return True

    def update_imu(self, t: float, R: Any, omega: Any, specific_force: Any = None) -> bool:
        """Orientation R (body to ENU world), body rates omega [rad/s] and, if given, the specific
        force [m/s^2] (body frame, +g on z when level): it drives the prediction from t on, and the
        mean of it and the previous sample the interval up to t (``use_accelerometer``)."""
        f = None
        if specific_force is not None:
            f = np.array(specific_force, dtype=float)
            if f.shape != (3,) or not np.all(np.isfinite(f)):
                self.dropped["imu.specific_force"] += 1  # the attitude and rates are still good
                f = None
        R, omega = np.array(R, dtype=float), np.array(omega, dtype=float)
        return self._event("imu", t, (R, omega), "_imu", t, R, omega, f)

    def _imu(self, t: float, R: np.ndarray, omega: np.ndarray, f: np.ndarray | None) -> bool:
        if f is not None and self._f is not None and t > self.t:
            self._f = 0.5 * (self._f + f)  # the interval since the last sample
        self._advance(t)
        if f is not None:
            self._f, self._t_f = f, float(t)
        z = np.concatenate([R_to_euler(R), omega])
        return self._update("imu", z, self._R_imu, lambda x: x[6:12], z_angles=(0, 1, 2))

    def update_altitude(self, t: float, range_m: float, surface: float | tuple[Any, Any] = 0.0,
                        surface_var: float = 0.0) -> bool:
        """Vertical range [m] to the surface below: a height [m], or a plane (point, upward normal)."""
        point, normal = ((0.0, 0.0, surface), E3) if np.isscalar(surface) else surface
        point, normal = np.array(point, dtype=float), np.array(normal, dtype=float)
        return self._event("altitude", t, (range_m, point, normal, surface_var), "_altitude",
                           t, range_m, point, normal, surface_var)

    def _altitude(self, t: float, range_m: float, point: np.ndarray, normal: np.ndarray,
                  surface_var: float) -> bool:
        self._advance(t)
        if abs(normal[2]) < 1e-6:  # a vertical "floor": no height above it
            self.dropped["altitude.rejected"] += 1
            return False

        def hx(x: np.ndarray) -> np.ndarray:
            # height of the plane n . (X - point) = 0 above (x_q, y_q)
            z_s = point[2] - (normal[0] * (x[0] - point[0]) + normal[1] * (x[1] - point[1])) / normal[2]
            return np.array([x[2] - z_s])

        R = np.array([[self.params.altitude_std_m ** 2 + surface_var]])
        gate = self.params.altitude_gate_sigma
        if gate > 0.0:
            # hx is linear: S = H P H^T + R exactly, no sigma points needed.
            H = np.zeros(len(self.ukf.x))
            H[0:3] = normal[0] / normal[2], normal[1] / normal[2], 1.0
            nu = range_m - float(hx(self.ukf.x)[0])
            S = float(H @ self.ukf.P @ H) + float(R[0, 0])
            if nu * nu > gate * gate * S:
                if self._gated_since is None:
                    self._gated_since = t
                if t - self._gated_since < self.params.altitude_gate_reset_s:
                    self.dropped["altitude.gated"] += 1
                    return False
                # Everything gated for too long: the filter's height is what is wrong. Re-open
                # the gate with z's variance widened to the innovation, so the range pulls it back.
                self.ukf.P[2, 2] += nu * nu
                # the update's gain comes from the sigma points, not from P: spread them anew
                self.ukf.sigmas_f = self.points.sigma_points(self.ukf.x, self.ukf.P)
                self.dropped["altitude.gate_reset"] += 1
            self._gated_since = None
        return self._update("altitude", np.array([range_m], dtype=float), R, hx)

    def update_velocity(self, t: float, v_body: Any) -> bool:
        """Velocity over ground in the body frame [m/s] (optical flow)."""
        v_body = np.array(v_body, dtype=float)
        return self._event("velocity", t, (v_body,), "_velocity", t, v_body)

    def _velocity(self, t: float, v_body: np.ndarray) -> bool:
        self._advance(t)
        return self._update("velocity", v_body, self._R_velocity, lambda x: euler_to_R(x[6:9]).T @ x[3:6])
