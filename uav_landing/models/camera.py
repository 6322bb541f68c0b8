"""The front camera: its pose from the quadrotor state, P_pc, the cone quantity of (11a), projection.

The optical frame is z forward, x right, y down. The visible space is approximated, as in the
paper, by an elliptic cone with its apex at the camera; here the cone is the one inscribed in
the image rectangle, computed from the intrinsics, so its axis passes through the image centre
rather than the principal point (the AR.Drone's cy = 135.9 of 360 rows puts the optical axis
well above the image centre).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from uav_landing.geometry import euler_to_R, rpy_deg_to_R
from uav_landing.ops import NUMPY, ops_for
from uav_landing.params import CameraParams


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera rigidly mounted on the quadrotor: T_c (body) and R_bc (optical to body)."""

    params: CameraParams

    @property
    def T_c(self) -> np.ndarray:
        return np.asarray(self.params.offset_m, dtype=float)

    @property
    def R_bc(self) -> np.ndarray:
        return rpy_deg_to_R(self.params.rpy_deg)

    @property
    def K(self) -> np.ndarray:
        p = self.params
        return np.array([[p.fx, 0.0, p.cx], [0.0, p.fy, p.cy], [0.0, 0.0, 1.0]])

    @property
    def cone(self) -> tuple[float, float, float, float]:
        """(alpha, beta, x0, y0): half-angle tangents and axis direction of the inscribed cone."""
        p = self.params
        return (p.width / (2.0 * p.fx), p.height / (2.0 * p.fy),
                (p.width / 2.0 - p.cx) / p.fx, (p.height / 2.0 - p.cy) / p.fy)

    def pose(self, x_q: Any) -> tuple[Any, Any]:
        """P_c = P_q + R_q T_c and R_c = R_q R_bc, in the world."""
        R_q = euler_to_R(x_q[6:9])
        return x_q[0:3] + R_q @ self.T_c, R_q @ self.R_bc

    def point_in_camera(self, x_q: Any, P_world: Any) -> Any:
        """P_pc = R_c^T (P - P_c): a world point in the optical frame."""
        o = ops_for(x_q, P_world)
        P_c, R_c = self.pose(x_q)
        return o.transpose(R_c) @ (P_world - P_c)

    def cone_quantity(self, P_pc: Any, eps: float = 0.0) -> Any:
        """The cone's equation at P_pc, < 1 inside: ((x - x0 z)/(alpha|z| + eps))^2 + (... y ...)^2."""
        o = ops_for(P_pc)
        alpha, beta, x0, y0 = self.cone
        x, y, z = P_pc[0], P_pc[1], P_pc[2]
        az = o.fabs(z)
        return ((x - x0 * z) / (alpha * az + eps)) ** 2 + ((y - y0 * z) / (beta * az + eps)) ** 2

    def project(self, P_pc: np.ndarray) -> np.ndarray:
        """Pixel coordinates (u, v) of points in the optical frame, shape (..., 3) -> (..., 2)."""
        P_pc = np.asarray(P_pc, dtype=float)
        p = self.params
        z = P_pc[..., 2]
        return np.stack([p.fx * P_pc[..., 0] / z + p.cx, p.fy * P_pc[..., 1] / z + p.cy], axis=-1)

    def in_image(self, P_pc: np.ndarray) -> np.ndarray:
        """True where points are in front of the camera and project inside the image."""
        P_pc = np.atleast_2d(np.asarray(P_pc, dtype=float))
        uv = self.project(P_pc)
        p = self.params
        return ((P_pc[:, 2] > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] <= p.width)
                & (uv[:, 1] >= 0) & (uv[:, 1] <= p.height))


__all__ = ["CameraModel", "NUMPY"]
