"""UKF 2: the mobile robot's pose and inputs from the marker seen by the quadrotor's camera.

State s = [P_m (3), euler_m (3), v, omega] (8). The robot's V_m and omega_mb follow from it
(``MobileRobotModel.state``), so they are not states of their own (they would make P singular).
The process is :meth:`MobileRobotModel.step`, exact for u_m = [v, omega] held over the step,
with u_m a random walk. It predicts through marker loss with growing covariance, as the paper
does in the last steps of the landing.

Measurement: the platform frame C_p in the camera's optical frame, as the marker detector
returns it: position P_pc = R_c^T (P_p - P_c) and rotation R_cp = R_c^T R_p, through
:class:`PlatformGeometry` (T_p, R_mp) and :class:`CameraModel` at the quadrotor estimate. The
rotation enters as the rotation vector of R_ref^T R_cp, with R_ref the prediction at the mean:
near zero for every sigma point, so plain subtraction and averaging hold.

With ``marker_gate_chi2`` set, a pose whose innovation is far outside its covariance (IPPE's
mirrored pose, a misdetection) is not fused; a stream of nothing but such poses for
``marker_gate_reset_s`` means the filter is wrong, and it restarts from the pose.

Second measurement, over the platform only: the altimeter's range along world -z from the
quadrotor's centre down to the platform plane (docs/design.md section 8), h = n_p . (P_q - P_p) / n_p,z.
It is the drone's height above the surface it lands on, the one quantity the motors-off
decision hinges on, measured directly in the last few tenths of a second when the marker is
already out of view. A range is fused only when the point below the drone lies inside the
rectangle (by ``altitude_edge_margin_m``) and the range is within ``altitude_gate_sigma`` of
the prediction: a range to the ground (0.3 m or more lower) fails that gate.

The quadrotor estimate's uncertainty, a documented approximation:

- its attitude error acts like measurement noise (the IMU measures attitude at a high rate, so
  the error decorrelates quickly): its covariance, carried through the measurement model by an
  unscented transform at the filter's mean, is added to R;
- its position error does not: x and y are dead-reckoned and drift slowly, so successive marker
  poses share the same error and fusing it as white noise would make P far too small. The filter
  therefore estimates the robot in the frame of the quadrotor's position estimate (``covariance``
  is that relative uncertainty), and the world-frame outputs (:meth:`robot_state`,
  :meth:`platform_state`) add the quadrotor's position covariance, assumed independent.
"""

from __future__ import annotations

from typing import Any, Callable

import casadi as ca
import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints
from scipy.spatial.transform import Rotation

from uav_landing.estimation.guards import MAX_PREDICTION_S
from uav_landing.estimation.timed_ukf import FilterState, TimedUKF, unscented_transform_rows
from uav_landing.geometry import R_to_euler, euler_to_R
from uav_landing.models import CameraModel, MobileRobotModel, PlatformGeometry
from uav_landing.models.mobile_robot import range_to_plane, range_to_platform
from uav_landing.ops import BufferedCall
from uav_landing.params import PlatformEstimatorParams

EULER_IDX = (3, 4, 5)
# Ranges are fused only from this long after the last marker pose's stamp on: over the platform,
# in the blind approach they are there for, the marker is out of view. The check is made at the
# range's stamp: a marker pose that arrives after newer ranges (its image's latency) drops those
# within this of it when the history is replayed.
RANGE_AFTER_MARKER_S = 0.1


def x_m_of(s: Any) -> Any:
    """x_m (12) of the filter state s = [P_m, euler_m, v, omega] (numpy or CasADi)."""
    return MobileRobotModel.state(s[0:3], s[3:6], s[6:8])


def _log(R: np.ndarray) -> np.ndarray:
    """The rotation vector of R in closed form (scipy's takes 0.1 ms); scipy's near pi, where the form is inaccurate."""
    c = (np.trace(R) - 1.0) / 2.0
    if c < -0.99:
        return Rotation.from_matrix(R).as_rotvec()
    th = np.arccos(min(c, 1.0))
    k = 0.5 + th * th / 12.0 if th < 1e-4 else th / (2.0 * np.sin(th))
    return k * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


# Where _log hands over to scipy; the batched measurement functions below fall back to it there.
_LOG_NEAR_PI = -0.99


def _log_expr(R: Any) -> tuple[Any, Any]:
    """_log of a CasADi 3 x 3 R, and the cosine of its angle (the closed form only holds above
    _LOG_NEAR_PI, which the caller checks)."""
    c = (ca.trace(R) - 1.0) / 2.0
    th = ca.acos(ca.fmin(ca.fmax(c, -1.0), 1.0))
    k = ca.if_else(th < 1e-4, 0.5 + th * th / 12.0, th / (2.0 * ca.sin(ca.fmax(th, 1e-4))))
    return k * ca.vertcat(R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]), c


class _SigmaFunctions:
    """UKF 2's models built once in CasADi from the same expressions as the numpy ones and mapped
    over the sigma points, as UKF 1 does: one call per step instead of one per point. Sigma points
    are rows, in and out.

    One point at a time in numpy, a marker step (predict, the attitude's unscented transform,
    update) took 7.7-8.8 ms and the outputs 4.4-4.9 ms, at 30 Hz half a core of a two-core machine
    that also runs the controller; mapped and called in place, 1.2-1.3 and 0.5 ms (the two
    filters alternated in one process).
    """

    def __init__(self, geometry: PlatformGeometry, camera: CameraModel, n_sigma: int, n_attitude: int):
        s, dt = ca.SX.sym("s", 8), ca.SX.sym("dt")
        x_q, R_ref, P_q = ca.SX.sym("x_q", 12), ca.SX.sym("R_ref", 3, 3), ca.SX.sym("P_q", 3)
        x_m = x_m_of(s)
        x1 = MobileRobotModel.step(x_m, s[6:8], dt)
        P_p, R_p = geometry.pose(x_m)
        rotvec, c = _log_expr(R_ref.T @ (camera.pose(x_q)[1].T @ R_p))
        V_p, omega_p = geometry.velocity(x_m)
        marker = ca.Function("hx", [s, x_q, R_ref], [ca.vertcat(camera.point_in_camera(x_q, P_p), rotvec, c)])

        def over(f: ca.Function, n: int, *shared: int) -> BufferedCall:
            # mapped over n points, the inputs in ``shared`` given once for all, called in place
            # (the DM conversions of a plain call were a tenth of a marker step)
            reduce_in = [i in shared for i in range(f.n_in())]
            return BufferedCall(f.map(n, reduce_in, [False] * f.n_out()))

        self._process = over(ca.Function("fx", [s, dt], [ca.vertcat(x1[0:3], x1[6:9], s[6:8])]), n_sigma, 1)
        self._marker = over(marker, n_sigma, 1, 2)
        self._marker_attitude = over(marker, n_attitude, 0, 2)
        self._range = over(ca.Function("h_range", [s, P_q], [range_to_plane(P_q, P_p, R_p)]), n_sigma, 1)
        # the robot's frame on the ground: its origin on the plane, its z the plane's normal
        ground = range_to_plane(P_q, x_m[0:3], euler_to_R(x_m[6:9]))
        self._ground = over(ca.Function("h_ground", [s, P_q], [ground]), n_sigma, 1)
        self._robot = over(ca.Function("x_m", [s], [x_m]), n_sigma)
        self._platform = over(ca.Function("x_p", [s], [ca.vertcat(P_p, R_to_euler(R_p), V_p, omega_p)]), n_sigma)

    @staticmethod
    def _rows(call: BufferedCall, points: int, *args: Any) -> np.ndarray:
        """``call`` on the points that are the rows of ``args[points]``; the other arguments are the
        shared ones. CasADi holds points as columns, column-major: the C-order ravel of the rows."""
        n = len(args[points])
        flat = (np.asarray(a, dtype=float).ravel(order="C" if i == points else "F") for i, a in enumerate(args))
        return call.evaluate(*flat).reshape(n, -1)

    def process(self, sigmas: np.ndarray, dt: float) -> np.ndarray:
        return self._rows(self._process, 0, sigmas, dt)

    def marker(self, sigmas: np.ndarray, x_q: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
        """[P_pc, rotation vector of R_ref^T R_cp, its cosine] per robot state, at one quadrotor state."""
        return self._rows(self._marker, 0, sigmas, x_q, R_ref)

    def marker_over_attitude(self, s: np.ndarray, X_q: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
        """The same per quadrotor state (rows of X_q), at one robot state."""
        return self._rows(self._marker_attitude, 1, s, X_q, R_ref)

    def range(self, sigmas: np.ndarray, P_q: np.ndarray) -> np.ndarray:
        return self._rows(self._range, 0, sigmas, P_q)

    def ground_range(self, sigmas: np.ndarray, P_q: np.ndarray) -> np.ndarray:
        return self._rows(self._ground, 0, sigmas, P_q)

    def robot(self, sigmas: np.ndarray) -> np.ndarray:
        return self._rows(self._robot, 0, sigmas)

    def platform(self, sigmas: np.ndarray) -> np.ndarray:
        return self._rows(self._platform, 0, sigmas)


class PlatformUKF(TimedUKF):
    """The robot carrying the platform, seen through the marker (module docstring)."""

    _replayed = ("P_q_position", "last_marker_t", "last_marker_d2", "_gated_since")

    def __init__(self, geometry: PlatformGeometry, camera: CameraModel, params: PlatformEstimatorParams,
                 s0: Any, t0: float = 0.0, P0: Any = None, platform_size: Any = None,
                 max_prediction_s: float = MAX_PREDICTION_S):
        """``platform_size`` [l, w] (m): without it, altimeter ranges are not fused. ``max_prediction_s``:
        the longest prediction taken (:class:`~uav_landing.estimation.timed_ukf.TimedUKF`)."""
        self.geometry = geometry
        self.half_size = None if platform_size is None else np.asarray(platform_size, dtype=float) / 2.0
        self.camera = camera
        self.params = params
        p = params
        P0 = np.diag(np.asarray(p.initial_std) ** 2) if P0 is None else P0
        super().__init__(lambda sigmas, dt: self._batch.process(sigmas, dt), s0, P0, t0,
                         self._process_noise(p), p.sigma_points, EULER_IDX, p.late_tolerance_s,
                         p.replay_window_s, max_prediction_s)
        self.retune(p)
        sp = p.sigma_points
        self._attitude_points = MerweScaledSigmaPoints(3, sp.alpha, sp.beta, sp.kappa)
        self._batch = _SigmaFunctions(geometry, camera, self.points.num_sigmas(),
                                      self._attitude_points.num_sigmas())
        self.P_q_position = np.zeros((3, 3))
        """The quadrotor's position covariance at the last marker update (added to the world-frame outputs)."""
        self.last_marker_t = -np.inf
        """The stamp of the newest marker pose fused (ranges wait RANGE_AFTER_MARKER_S after it)."""
        self.last_marker_d2 = np.nan
        """The squared Mahalanobis distance of the last marker pose's innovation (with the gate on)."""
        self._gated_since: float | None = None  # stamp of the first of the marker poses gated in a row

    @staticmethod
    def _process_noise(p: PlatformEstimatorParams) -> np.ndarray:
        return np.concatenate([[p.process_noise_position] * 3, p.process_noise_attitude,
                               [p.process_noise_speed, p.process_noise_turn_rate]])

    def retune(self, params: PlatformEstimatorParams) -> None:
        """New noise, tolerance and replay window from the next predict or update on, keeping the
        state (a replay applies them to the kept events too).

        The sigma-point scaling is built in (a change is refused: ValueError); the initial
        std only matters at a start.
        """
        if params.sigma_points != self.params.sigma_points:
            raise ValueError("ukf.sigma_points cannot change while the filter runs")
        self.params = p = params
        self.set_process_noise(self._process_noise(p), p.late_tolerance_s, p.replay_window_s)
        std = np.concatenate([p.marker_position_std_m, [p.marker_rotation_std_rad] * 3])
        self._R_marker = np.diag(std ** 2)

    def marker_pose(self, s: np.ndarray, x_q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P_pc, R_cp): the platform frame in the optical frame, for robot state s and quadrotor state x_q."""
        P_p, R_p = self.geometry.pose(x_m_of(s))
        return self.camera.point_in_camera(x_q, P_p), self.camera.pose(x_q)[1].T @ R_p

    def robot_pose_from_marker(self, P_pc: Any, R_cp: Any, x_q: Any) -> tuple[np.ndarray, np.ndarray]:
        """(P_m, euler_m) that a marker pose implies at the quadrotor state x_q: a start from a first detection."""
        P_c, R_c = self.camera.pose(np.asarray(x_q, dtype=float))
        R_m = R_c @ np.asarray(R_cp, dtype=float) @ self.geometry.R_mp.T
        return P_c + R_c @ np.asarray(P_pc, dtype=float) - R_m @ self.geometry.T_p, R_to_euler(R_m)

    def update_marker(self, t: float, P_pc: Any, R_cp: Any, x_q: Any, P_q: Any = None,
                      R_marker: Any = None) -> bool:
        """Fuse a marker pose (P_pc [m], R_cp) taken at quadrotor estimate x_q with covariance P_q (12 x 12).

        ``R_marker``: the detector's own 6 x 6 covariance over [P_pc, rotation vector delta with
        R_true = R_cp exp([delta]x)] (the residual's space; ``MarkerObservation.covariance_local``);
        by default the configured stds. False: dropped (counted in ``dropped``), including a pose the
        gate keeps out (:meth:`_gate`).
        """
        P_pc, R_cp, x_q = (np.array(v, dtype=float) for v in (P_pc, R_cp, x_q))
        P_q, R_marker = (None if v is None else np.array(v, dtype=float) for v in (P_q, R_marker))
        values = (P_pc, R_cp, x_q) + tuple(v for v in (P_q, R_marker) if v is not None)
        return self._event("marker", t, values, "_marker", t, P_pc, R_cp, x_q, P_q, R_marker)

    def _marker(self, t: float, P_pc: np.ndarray, R_cp: np.ndarray, x_q: np.ndarray, P_q: np.ndarray | None,
                R_marker: np.ndarray | None) -> bool:
        return self._update_marker(t, P_pc, R_cp, x_q, P_q, R_marker, self.params.marker_gate_chi2 > 0.0)

    def _update_marker(self, t: float, P_pc: np.ndarray, R_cp: np.ndarray, x_q: np.ndarray,
                       P_q: np.ndarray | None, R_marker: np.ndarray | None, gate: bool) -> bool:
        self._advance(t)
        R_ref = self.marker_pose(self.ukf.x, x_q)[1]

        def hx_point(s: np.ndarray, x_q: np.ndarray) -> np.ndarray:
            P, R = self.marker_pose(s, x_q)
            return np.concatenate([P, _log(R_ref.T @ R)])

        def checked(Z: np.ndarray, point: Callable[[int], np.ndarray]) -> np.ndarray:
            # rows rotated near pi from the prediction need scipy's form (never in a sane flight)
            for i in np.flatnonzero(Z[:, 6] < _LOG_NEAR_PI):
                Z[i, :6] = point(i)
            return Z[:, :6]

        def hx(sigmas: np.ndarray) -> np.ndarray:
            return checked(self._batch.marker(sigmas, x_q, R_ref), lambda i: hx_point(sigmas[i], x_q))

        R = self._R_marker if R_marker is None else R_marker
        if P_q is not None:
            att = self._attitude_points
            X_q = np.tile(x_q, (att.num_sigmas(), 1))
            X_q[:, 6:9] = att.sigma_points(x_q[6:9], P_q[6:9, 6:9])
            Z = checked(self._batch.marker_over_attitude(self.ukf.x, X_q, R_ref),
                        lambda i: hx_point(self.ukf.x, X_q[i]))
            # the quadrotor's attitude error, carried through the measurement at the filter's mean
            R = R + unscented_transform_rows(Z, att.Wm, att.Wc)[1]
        z = np.concatenate([P_pc, _log(R_ref.T @ R_cp)])
        Z = hx(self.ukf.sigmas_f)
        if gate:
            verdict = self._gate(t, z, Z, R)
            if verdict == "gated":
                return False
            if verdict == "restart":  # fused into the fresh start, without the gate
                self.restart_from_marker(P_pc, R_cp, x_q)
                return self._update_marker(t, P_pc, R_cp, x_q, P_q, R_marker, gate=False)
        if not self._update("marker", z, R, lambda _sigmas: Z, rows=True):
            return False
        if P_q is not None:
            self.P_q_position = P_q[0:3, 0:3].copy()
        self.last_marker_t = max(self.last_marker_t, float(t))
        return True

    def _gate(self, t: float, z: np.ndarray, Z: np.ndarray, R: np.ndarray) -> str:
        """What to do with a marker pose z, given its sigma-point predictions Z and noise R: "fuse",
        "gated" (counted in ``dropped``) or "restart".

        A consistent filter sees a squared Mahalanobis distance d2 of the 6-dof innovation that is
        chi-square with 6 degrees of freedom. What lies far beyond it is not noise: IPPE's mirrored
        pose (the platform tilted the other way about the line of sight) or a misdetection, which
        would otherwise throw the platform's tilt by degrees, its position by centimetres and v
        with them.
        After ``marker_gate_reset_s`` of nothing but gated poses it is the filter that is wrong
        (a start from a bad pose): it restarts, as from a first detection, from this pose.
        """
        p = self.params
        z_pred, S = unscented_transform_rows(Z, self.ukf.Wm, self.ukf.Wc, R)
        nu = z - z_pred
        try:
            d2 = float(nu @ np.linalg.solve(S, nu))
        except np.linalg.LinAlgError:
            return "fuse"  # _update counts and undoes what cannot be fused
        self.last_marker_d2 = d2
        if not d2 > p.marker_gate_chi2:
            self._gated_since = None
            return "fuse"
        if self._gated_since is None:
            self._gated_since = t
        if t - self._gated_since < p.marker_gate_reset_s:
            self.dropped["marker.gated"] += 1
            return "gated"
        self._gated_since = None
        self.dropped["marker.gate_reset"] += 1
        return "restart"

    def restart_from_marker(self, P_pc: Any, R_cp: Any, x_q: Any) -> None:
        """Start again from the robot pose a marker pose implies, v and omega kept, with the initial std."""
        P_m, euler_m = self.robot_pose_from_marker(P_pc, R_cp, x_q)
        self.ukf.x = np.concatenate([P_m, euler_m, self.ukf.x[6:8]])
        self.ukf.P = np.diag(np.asarray(self.params.initial_std, dtype=float) ** 2)
        self.ukf.sigmas_f = self.points.sigma_points(self.ukf.x, self.ukf.P)

    def range_below(self, s: np.ndarray, P_q: np.ndarray) -> tuple[float, bool]:
        """(range along -z from P_q to the platform plane, whether the point below is on the platform
        by the edge margin), for robot state s."""
        return range_to_platform(P_q, *self.geometry.pose(x_m_of(s)), self.half_size,
                                 self.params.altitude_edge_margin_m)

    def update_range(self, t: float, range_m: float, x_q: Any) -> bool:
        """Fuse an altimeter range [m] taken at quadrotor estimate x_q: to the platform, or to the ground.

        Where the estimate puts the platform under the drone, the range is the height above the
        platform plane (gated by ``altitude_gate_sigma``); elsewhere, with ``altitude_ground_gate_sigma``
        set, the height above the ground the robot stands on (the plane through its origin, normal
        to its z), gated by that: a range to the robot's body or the platform's edge is far shorter.
        Returns False (counted in ``dropped`` as ``range.off_platform``, ``range.gated``,
        ``range.ground_gated`` or ``range.marker_in_view``) for a range that is neither, or one
        within RANGE_AFTER_MARKER_S after the last marker pose stamped before it. Fused ones count
        in ``accepted`` as ``range`` (platform) or ``range_ground``.
        """
        if self.params.altitude_gate_sigma <= 0.0 or self.half_size is None:
            return False
        x_q = np.array(x_q, dtype=float)
        return self._event("range", t, (range_m, x_q), "_range", t, range_m, x_q)

    def _range(self, t: float, range_m: float, x_q: np.ndarray) -> bool:
        # first, whatever becomes of the range: the steps the filter takes then do not depend on
        # a verdict that a replay may change (a late marker pose moves last_marker_t)
        self._advance(t)
        p = self.params
        if p.altitude_gate_sigma <= 0.0:  # turned off since the range came (a replay)
            return False
        if t < self.last_marker_t + RANGE_AFTER_MARKER_S:
            self.dropped["range.marker_in_view"] += 1
            return False
        P_q = x_q[0:3]
        _, inside = self.range_below(self.ukf.x, P_q)
        if inside:
            stream, gate, h_rows = "range", p.altitude_gate_sigma, self._batch.range
        elif p.altitude_ground_gate_sigma > 0.0:
            stream, gate, h_rows = "range_ground", p.altitude_ground_gate_sigma, self._batch.ground_range
        else:
            self.dropped["range.off_platform"] += 1
            return False
        R = np.array([[p.altitude_std_m ** 2]])
        Z = h_rows(self.ukf.sigmas_f, P_q)
        h, S = unscented_transform_rows(Z, self.ukf.Wm, self.ukf.Wc, R)
        if (float(range_m) - float(h[0])) ** 2 > gate ** 2 * float(S[0, 0]):
            self.dropped["range.gated" if inside else "range.ground_gated"] += 1
            return False
        return self._update(stream, np.array([float(range_m)]), R, lambda _sigmas: Z, rows=True)

    def _world(self, g: Any, angles: tuple[int, ...], t: float | None,
               at: FilterState | None) -> tuple[np.ndarray, np.ndarray]:
        y, P = self.transform(g, angles, t, rows=True, at=at)
        P[0:3, 0:3] += self.P_q_position if at is None else at.extra["P_q_position"]
        return y, P

    def robot_state(self, t: float | None = None, at: FilterState | None = None) -> tuple[np.ndarray, np.ndarray]:
        """x_m = [P_m, V_m, euler_m, omega_mb] (12) and its covariance, world frame, at the filter's time or t
        (or of the state ``at``, :meth:`state_after`)."""
        return self._world(self._batch.robot, (6, 7, 8), t, at)

    def platform_state(self, t: float | None = None, at: FilterState | None = None) -> tuple[np.ndarray, np.ndarray]:
        """[P_p, euler_p (ZYX of R_p), V_p (world), omega_p (platform frame)] (12), covariance; as robot_state."""
        return self._world(self._batch.platform, (3, 4, 5), t, at)

    def inputs(self, t: float | None = None, at: FilterState | None = None) -> tuple[np.ndarray, np.ndarray]:
        """u_m = [v, omega] and its covariance, at the filter's time or t (or of the state ``at``)."""
        return self.transform(lambda sigmas: sigmas[:, 6:8], (), t, rows=True, at=at)
