"""The differential-drive mobile robot on (inclined) ground and its platform, eqs (5)-(8).

State x_m = [P_m (world), V_m (world), euler_m (ZYX), omega_mb (body)] (12); input
u_m = [v, omega]. Inclined ground is the robot's roll and pitch; turning is rotation about the
body z axis, the ground normal. Instead of the paper's forward-Euler (7), :meth:`step` is the
exact solution for inputs held over the step (a circular arc in the ground plane), so the
prediction over the MPC's horizon never leaves the plane, whatever dt.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from uav_landing.geometry import R_to_euler, euler_rates, euler_to_R, rot_x, rot_y, rot_z
from uav_landing.ops import NUMPY, ops_for
from uav_landing.params import PlatformParams

NX = 12
NU = 2
E3 = np.array([0.0, 0.0, 1.0])


def _arc_coefficients(a: Any) -> tuple[Any, Any]:
    """sin(a)/a and (1 - cos a)/a, finite and smooth through a = 0."""
    o = ops_for(a)
    if o is NUMPY:
        if abs(a) < 1e-6:
            return 1.0 - a * a / 6.0, a / 2.0
        return np.sin(a) / a, (1.0 - np.cos(a)) / a
    small = o.fabs(a) < 1e-6
    a_safe = o.if_else(small, 1.0, a)
    return (o.if_else(small, 1.0 - a * a / 6.0, o.sin(a_safe) / a_safe),
            o.if_else(small, a / 2.0, (1.0 - o.cos(a_safe)) / a_safe))


class MobileRobotModel:
    """Kinematics (5)-(6) of the ground robot; its on-board velocity controller is taken as ideal."""

    @staticmethod
    def xdot(x: Any, u: Any) -> Any:
        """Continuous model: P' = R_m [v, 0, 0], euler' = E^-1 [0, 0, omega]; V and omega follow u."""
        o = ops_for(x, u)
        R = euler_to_R(x[6:9])
        omega_b = o.vec(0.0, 0.0, u[1])
        return o.concat(R @ o.vec(u[0], 0.0, 0.0), o.vec(0.0, 0.0, 0.0),
                        euler_rates(x[6:9], omega_b), o.vec(0.0, 0.0, 0.0))

    @staticmethod
    def step(x: Any, u: Any, dt: float) -> Any:
        """Exact discrete model (7) for u = [v, omega] held over dt."""
        o = ops_for(x, u)
        R0 = euler_to_R(x[6:9])
        a = u[1] * dt
        S, C = _arc_coefficients(a)
        P1 = x[0:3] + u[0] * dt * (S * R0[:, 0] + C * R0[:, 1])
        R1 = R0 @ rot_z(a)
        return o.concat(P1, R1 @ o.vec(u[0], 0.0, 0.0), R_to_euler(R1), o.vec(0.0, 0.0, u[1]))

    @staticmethod
    def state(position: Any, euler: Any, u: Any) -> Any:
        """A consistent state at a pose, moving with inputs u = [v, omega]."""
        o = ops_for(position, euler, u)
        if o is NUMPY:
            position, euler = np.asarray(position, dtype=float), np.asarray(euler, dtype=float)
        R = euler_to_R(euler)
        return o.concat(position, R @ o.vec(u[0], 0.0, 0.0), euler, o.vec(0.0, 0.0, u[1]))


def ground_normal(slope: float, slope_heading: float) -> np.ndarray:
    """Unit normal of ground rising by ``slope`` [rad] towards world heading ``slope_heading`` [rad]."""
    return np.array([-np.sin(slope) * np.cos(slope_heading), -np.sin(slope) * np.sin(slope_heading),
                     np.cos(slope)])


def attitude_on_ground(normal: np.ndarray, heading: float) -> np.ndarray:
    """ZYX Euler angles of a robot standing on ground with ``normal``, facing world ``heading`` [rad].

    Body x is the world direction ``heading`` projected into the ground plane, body z the normal.
    """
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    h = np.array([np.cos(heading), np.sin(heading), 0.0])
    x = h - np.dot(h, n) * n
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(n, x), n])
    return R_to_euler(R)


@dataclass(frozen=True)
class PlatformGeometry:
    """The platform's fixed mounting on the robot: T_p and R_mp of eqs (8)."""

    T_p: np.ndarray
    R_mp: np.ndarray

    @classmethod
    def from_params(cls, p: PlatformParams) -> "PlatformGeometry":
        return cls(np.asarray(p.offset_m, dtype=float), platform_tilt_R(p.tilt_deg, p.tilt_axis))

    def pose(self, x_m: Any) -> tuple[Any, Any]:
        """P_p and R_p (8a): platform centre and orientation in the world."""
        R_m = euler_to_R(x_m[6:9])
        return x_m[0:3] + R_m @ self.T_p, R_m @ self.R_mp

    def velocity(self, x_m: Any) -> tuple[Any, Any]:
        """V_p (8b), world frame, and omega_p (8c), platform frame."""
        o = ops_for(x_m)
        R_m = euler_to_R(x_m[6:9])
        omega_mb = x_m[9:12]
        V_p = x_m[3:6] + R_m @ o.cross(omega_mb, o.vec(*self.T_p) if o is not NUMPY else self.T_p)
        return V_p, o.transpose(self.R_mp) @ omega_mb

    def normal(self, x_m: Any) -> Any:
        """The platform's outward normal in the world, R_p e3."""
        return self.pose(x_m)[1][:, 2]

    def landing_target(self, x_m: Any, c_land: float) -> Any:
        """P_target = P_p + R_p [0, 0, c_land]: where the quadrotor's centre sits when landed."""
        P_p, R_p = self.pose(x_m)
        return P_p + c_land * R_p[:, 2]


def range_to_plane(P_q: Any, P_p: Any, R_p: Any) -> Any:
    """Distance along world -z from P_q to the platform's plane: P_q - h e3 lies in it."""
    o = ops_for(P_q, P_p, R_p)
    n = R_p[:, 2]
    return o.dot(n, P_q - P_p) / n[2]


def range_to_platform(P_q: np.ndarray, P_p: np.ndarray, R_p: np.ndarray,
                      half_size: np.ndarray, margin: float = 0.0) -> tuple[float, bool]:
    """(distance along world -z from P_q to the platform plane, whether that point lies on the
    platform, ``margin`` inside its rectangle): what the altimeter reads over the platform."""
    h = float(range_to_plane(P_q, P_p, R_p))
    foot = R_p.T @ (P_q - h * E3 - P_p)
    return h, bool(h >= 0.0 and np.all(np.abs(foot[:2]) <= np.asarray(half_size) - margin))


def marker_corners(P_p: np.ndarray, R_p: np.ndarray, size_m: float) -> np.ndarray:
    """The marker's corners in the world, OpenCV order (top-left, top-right, bottom-right, bottom-left).

    The marker lies in the platform plane at its centre, top edge towards the platform's front
    (docs/design.md section 8): the marker's x (image right) is -y_p, its y (image top) is +x_p.
    """
    s = size_m / 2.0
    local = np.array([[s, s, 0.0], [s, -s, 0.0], [-s, -s, 0.0], [-s, s, 0.0]])
    return P_p + local @ R_p.T


def platform_tilt_R(tilt_deg: float, tilt_axis: str) -> np.ndarray:
    """R_mp: ``pitch`` raises the front edge (normal leans back), ``roll`` raises the left edge."""
    tilt = np.radians(tilt_deg)
    if tilt_axis == "pitch":
        return np.asarray(rot_y(-tilt))
    if tilt_axis == "roll":
        return np.asarray(rot_x(tilt))
    raise ValueError(f"tilt_axis must be 'pitch' or 'roll', got {tilt_axis!r}")
