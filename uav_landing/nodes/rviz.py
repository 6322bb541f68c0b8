"""RViz markers of a landing: the plan, the platform, the camera's field of view and the hull.

The geometry is plain numpy (:func:`superellipsoid_mesh`, :func:`frustum_lines`), the same
models the controller uses (PlatformGeometry, CameraModel, the superellipsoid of
``model.superellipsoid``); :func:`landing_markers` wraps it in a
``visualization_msgs/MarkerArray`` in ``odom``. Namespaces: ``plan`` (LINE_STRIP of the
planned positions), ``platform`` (CUBE, 1 cm thick, with the platform's pose), ``camera``
(LINE_LIST: the image's four corner rays to ``FRUSTUM_DEPTH_M`` and the far rectangle), ``hull``
(TRIANGLE_LIST of the superellipsoid at the drone's pose, the shape lambda_qp keeps off the
platform).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from geometry_msgs.msg import Point
from visualization_msgs.msg import Marker, MarkerArray

from uav_landing.geometry import euler_to_R
from uav_landing.models import CameraModel, PlatformGeometry
from uav_landing.nodes.common import quaternion_xyzw
from uav_landing.params import CameraParams, ModelParams, SuperellipsoidParams

FRUSTUM_DEPTH_M = 1.5


def superellipsoid_mesh(se: SuperellipsoidParams, n_lon: int = 16, n_lat: int = 8) -> np.ndarray:
    """Triangles (3 vertices each, shape (3 T, 3), body frame) on |x/a|^2nu + |y/b|^2nu + |z/c|^2nu = 1.

    Each vertex is a unit-sphere direction (longitude u, latitude v) scaled to unit 2nu-norm,
    then by the semi-axes: it lies exactly on the surface.
    """
    u = np.linspace(-np.pi, np.pi, n_lon + 1)
    v = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 1)
    U, V = np.meshgrid(u, v, indexing="ij")
    cv = np.cos(V)
    x, y, z = cv * np.cos(U), cv * np.sin(U), np.sin(V)
    n = (np.abs(x) ** (2 * se.nu) + np.abs(y) ** (2 * se.nu) + np.abs(z) ** (2 * se.nu)) ** (1.0 / (2 * se.nu))
    P = np.stack([se.a * x / n, se.b * y / n, se.c * z / n], axis=-1)
    tris = []
    for i in range(n_lon):
        for j in range(n_lat):
            a, b, c, d = P[i, j], P[i + 1, j], P[i + 1, j + 1], P[i, j + 1]
            tris += [a, b, c, a, c, d]
    return np.array(tris)


def frustum_lines(camera: CameraParams, depth: float = FRUSTUM_DEPTH_M) -> np.ndarray:
    """Pairs of points (shape (16, 3), optical frame): the apex to each image corner at ``depth``,
    and the rectangle joining those corners."""
    corners = [(0.0, 0.0), (camera.width, 0.0), (camera.width, camera.height), (0.0, camera.height)]
    far = [np.array([(u - camera.cx) / camera.fx * depth, (v - camera.cy) / camera.fy * depth, depth])
           for u, v in corners]
    pts = []
    for k in range(4):
        pts += [np.zeros(3), far[k], far[k], far[(k + 1) % 4]]
    return np.array(pts)


def _marker(stamp, frame_id: str, ns: str, kind: int, rgba: tuple[float, float, float, float]) -> Marker:
    m = Marker()
    m.header.stamp, m.header.frame_id = stamp, frame_id
    m.ns, m.id, m.type, m.action = ns, 0, kind, Marker.ADD
    m.color.r, m.color.g, m.color.b, m.color.a = rgba
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = m.scale.z = 1.0
    return m


def _set_pose(m: Marker, P: np.ndarray, R: np.ndarray) -> None:
    m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in P)
    o = m.pose.orientation
    o.x, o.y, o.z, o.w = quaternion_xyzw(R)


def _points(rows: Any) -> list[Point]:
    return [Point(x=float(r[0]), y=float(r[1]), z=float(r[2])) for r in rows]


class LandingMarkers:
    """Builds the MarkerArray each period; the meshes are computed once."""

    def __init__(self, model: ModelParams, frame_id: str = "odom") -> None:
        self.frame_id = frame_id
        self.geometry = PlatformGeometry.from_params(model.platform)
        self.camera = CameraModel(model.camera)
        self.size = model.platform.size_m
        self.hull = _points(superellipsoid_mesh(model.superellipsoid))
        self.frustum = _points(frustum_lines(model.camera))

    def build(self, stamp, x_q: np.ndarray, x_m: np.ndarray, plan: np.ndarray | None) -> MarkerArray:
        out = MarkerArray()
        m = _marker(stamp, self.frame_id, "plan", Marker.LINE_STRIP, (0.1, 0.6, 1.0, 1.0))
        m.scale.x = 0.01  # line width
        if plan is not None and len(plan):
            m.points = _points(np.asarray(plan)[:, 0:3])
        else:
            m.action = Marker.DELETE
        out.markers.append(m)

        m = _marker(stamp, self.frame_id, "platform", Marker.CUBE, (0.9, 0.5, 0.1, 0.6))
        P_p, R_p = self.geometry.pose(x_m)
        _set_pose(m, P_p, R_p)
        m.scale.x, m.scale.y, m.scale.z = float(self.size[0]), float(self.size[1]), 0.01
        out.markers.append(m)

        m = _marker(stamp, self.frame_id, "camera", Marker.LINE_LIST, (1.0, 1.0, 0.2, 0.8))
        P_c, R_c = self.camera.pose(x_q)
        _set_pose(m, P_c, R_c)
        m.scale.x = 0.005
        m.points = self.frustum
        out.markers.append(m)

        m = _marker(stamp, self.frame_id, "hull", Marker.TRIANGLE_LIST, (0.3, 0.9, 0.3, 0.5))
        _set_pose(m, x_q[0:3], euler_to_R(x_q[6:9]))
        m.points = self.hull
        out.markers.append(m)
        return out
