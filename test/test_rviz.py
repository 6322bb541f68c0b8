"""RViz markers: the hull mesh lies on the superellipsoid, the frustum on the image's corner rays,
and the MarkerArray carries the estimates' poses."""

import numpy as np
import pytest

from uav_landing.geometry import euler_to_R
from uav_landing.models import CameraModel, PlatformGeometry
from uav_landing.models.mobile_robot import MobileRobotModel
from uav_landing.nodes.common import rotation_of
from uav_landing.nodes.rviz import LandingMarkers, frustum_lines, superellipsoid_mesh


def test_hull_mesh_vertices_lie_on_the_superellipsoid(model_params):
    se = model_params.superellipsoid
    V = superellipsoid_mesh(se)
    assert len(V) % 3 == 0 and len(V) > 100
    f = (np.abs(V[:, 0] / se.a) ** (2 * se.nu) + np.abs(V[:, 1] / se.b) ** (2 * se.nu)
         + np.abs(V[:, 2] / se.c) ** (2 * se.nu))
    np.testing.assert_allclose(f, 1.0, atol=1e-9)
    # it spans the whole body: the extremes are the semi-axes
    np.testing.assert_allclose(np.abs(V).max(axis=0), [se.a, se.b, se.c], rtol=1e-6)


def test_frustum_far_corners_project_to_the_image_corners(model_params):
    cam = model_params.camera
    pts = frustum_lines(cam, depth=2.0)
    far = pts[1::4]  # the end of each apex ray
    np.testing.assert_allclose(far[:, 2], 2.0)
    uv = CameraModel(cam).project(far)
    np.testing.assert_allclose(uv, [[0, 0], [cam.width, 0], [cam.width, cam.height], [0, cam.height]], atol=1e-9)
    np.testing.assert_allclose(pts[0::4], 0.0)  # the rays start at the optical centre


def test_marker_array_poses_are_the_estimates(model_params):
    x_q = np.zeros(12)
    x_q[0:3], x_q[6:9] = [1.0, -0.5, 1.2], [0.1, -0.2, 0.7]
    x_m = MobileRobotModel.state([2.0, 0.0, 0.0], [0.0, -0.2, 0.3], (0.25, 0.0))
    plan = np.tile(x_q, (4, 1))
    plan[:, 0] += np.arange(4) * 0.1
    arr = LandingMarkers(model_params).build(None, x_q, x_m, plan)
    by_ns = {m.ns: m for m in arr.markers}
    assert set(by_ns) == {"plan", "platform", "camera", "hull"}
    assert all(m.header.frame_id == "odom" for m in arr.markers)
    assert [p.x for p in by_ns["plan"].points] == pytest.approx(plan[:, 0])
    P_p, R_p = PlatformGeometry.from_params(model_params.platform).pose(x_m)
    pose = by_ns["platform"].pose
    assert [pose.position.x, pose.position.y, pose.position.z] == pytest.approx(P_p)
    np.testing.assert_allclose(rotation_of(pose.orientation), R_p, atol=1e-9)
    hull = by_ns["hull"].pose
    np.testing.assert_allclose(rotation_of(hull.orientation), euler_to_R(x_q[6:9]), atol=1e-9)
    P_c, _ = CameraModel(model_params.camera).pose(x_q)
    cam = by_ns["camera"].pose.position
    assert [cam.x, cam.y, cam.z] == pytest.approx(P_c)
    # no plan: the plan marker is deleted, the rest stay
    assert {m.ns: m.action for m in LandingMarkers(model_params).build(None, x_q, x_m, None).markers}["plan"] == 2
