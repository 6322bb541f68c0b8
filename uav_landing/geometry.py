"""Rotations, ZYX Euler angles and their kinematics (docs/design.md section 4).

Frames follow REP-103: world ENU (z up), bodies FLU. Euler angles are ZYX,
``R = Rz(psi) @ Ry(theta) @ Rx(phi)``, so positive pitch is nose down and positive roll is
right side down. Every function works on numpy arrays and on CasADi expressions.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from uav_landing.ops import NUMPY, ops_for


def rot_x(a: Any) -> Any:
    """Rotation about x by ``a`` [rad]."""
    o = ops_for(a)
    c, s = o.cos(a), o.sin(a)
    return o.matrix([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: Any) -> Any:
    """Rotation about y by ``a`` [rad]."""
    o = ops_for(a)
    c, s = o.cos(a), o.sin(a)
    return o.matrix([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: Any) -> Any:
    """Rotation about z by ``a`` [rad]."""
    o = ops_for(a)
    c, s = o.cos(a), o.sin(a)
    return o.matrix([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_to_R(euler: Any) -> Any:
    """R(phi, theta, psi) = Rz(psi) Ry(theta) Rx(phi): body-to-world for ZYX Euler angles.

    Written out rather than as a product so the symbolic graph stays small. One set of angles in
    numpy goes through Python floats (the same expression): the plant, the sensors and both
    UKFs call this tens of thousands of times a flight, and numpy's scalar functions made it
    13 us a call against 7.
    """
    o = ops_for(euler)
    if o is NUMPY and np.ndim(euler) == 1:
        f, t, p = np.asarray(euler, dtype=float).tolist()[:3]
        rows = _R_rows(math.cos(f), math.sin(f), math.cos(t), math.sin(t), math.cos(p), math.sin(p))
        return np.array(rows[0] + rows[1] + rows[2]).reshape(3, 3)
    return o.matrix(_R_rows(o.cos(euler[0]), o.sin(euler[0]), o.cos(euler[1]), o.sin(euler[1]),
                            o.cos(euler[2]), o.sin(euler[2])))


def _R_rows(cf: Any, sf: Any, ct: Any, st: Any, cp: Any, sp: Any) -> list[list[Any]]:
    """The rows of R(phi, theta, psi) from the cosines and sines of phi, theta and psi."""
    return [
        [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
        [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
        [-st, ct * sf, ct * cf],
    ]


def R_to_euler(R: Any) -> Any:
    """ZYX Euler angles [phi, theta, psi] of a rotation matrix (theta in [-pi/2, pi/2])."""
    o = ops_for(R)
    if o is NUMPY:
        R = np.asarray(R, dtype=float)
        return np.array([np.arctan2(R[2, 1], R[2, 2]), -np.arcsin(np.clip(R[2, 0], -1.0, 1.0)),
                         np.arctan2(R[1, 0], R[0, 0])])
    return o.vec(o.atan2(R[2, 1], R[2, 2]), -o.asin(R[2, 0]), o.atan2(R[1, 0], R[0, 0]))


def euler_rates(euler: Any, omega_body: Any) -> Any:
    """E^-1(euler) @ omega: Euler angle rates from body rates [p, q, r] (eq. (1b))."""
    o = ops_for(euler, omega_body)
    sf, cf = o.sin(euler[0]), o.cos(euler[0])
    tt, ct = o.tan(euler[1]), o.cos(euler[1])
    p, q, r = omega_body[0], omega_body[1], omega_body[2]
    return o.vec(
        p + (q * sf + r * cf) * tt,
        q * cf - r * sf,
        (q * sf + r * cf) / ct,
    )


def E_inv(euler: Any) -> Any:
    """The matrix E^-1(euler) that maps body rates to ZYX Euler angle rates."""
    o = ops_for(euler)
    sf, cf = o.sin(euler[0]), o.cos(euler[0])
    tt, ct = o.tan(euler[1]), o.cos(euler[1])
    return o.matrix([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def skew(w: Any) -> Any:
    """The cross-product matrix [w]x."""
    o = ops_for(w)
    return o.matrix([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def axis_angle_to_R(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' formula for a unit ``axis`` (numpy)."""
    k = np.asarray(axis, dtype=float)
    k = k / np.linalg.norm(k)
    K = skew(k)
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def rotation_angle(R: np.ndarray) -> float:
    """Angle [rad] of the rotation R (the geodesic distance from the identity)."""
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def rpy_deg_to_R(rpy_deg: Any) -> np.ndarray:
    """Fixed-axis roll-pitch-yaw in degrees (as ROS/URDF write them) to a rotation matrix."""
    return euler_to_R(np.radians(np.asarray(rpy_deg, dtype=float)))


__all__ = [
    "rot_x", "rot_y", "rot_z", "euler_to_R", "R_to_euler", "euler_rates", "E_inv", "skew",
    "axis_angle_to_R", "rotation_angle", "rpy_deg_to_R", "NUMPY",
]
