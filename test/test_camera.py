"""The camera pose, P_pc, the field-of-view cone of (11a) and projection."""

import casadi as ca
import numpy as np
import pytest

from uav_landing.models import CameraModel


@pytest.fixture(scope="module")
def cam(model_params):
    return CameraModel(model_params.camera)


def test_point_ahead_of_a_level_drone_lies_on_the_optical_axis(cam):
    x_q = np.zeros(12)
    x_q[0:3] = [1.0, 2.0, 1.5]
    P_pc = cam.point_in_camera(x_q, np.array([4.0, 2.0, 1.5]))
    np.testing.assert_allclose(P_pc, [0.0, 0.0, 3.0 - 0.21], atol=1e-12)
    np.testing.assert_allclose(cam.project(P_pc), [331.4, 135.9], atol=1e-9)


def test_camera_follows_yaw_and_pitch(cam):
    x_q = np.zeros(12)
    x_q[8] = np.pi / 2  # facing +y
    P_c, R_c = cam.pose(x_q)
    np.testing.assert_allclose(P_c, [0, 0.21, 0], atol=1e-12)
    np.testing.assert_allclose(R_c[:, 2], [0, 1, 0], atol=1e-12)
    x_q[8] = 0.0
    x_q[7] = 0.3  # nose down: a point below the horizon moves up in the image, towards the axis
    below = np.array([2.0, 0.0, -0.6])
    v_level = cam.project(cam.point_in_camera(np.zeros(12), below))[1]
    v_pitched = cam.project(cam.point_in_camera(x_q, below))[1]
    assert v_pitched < v_level


def test_cone_is_the_ellipse_inscribed_in_the_image(cam, rng):
    """Cone quantity = 1 exactly where a point projects onto the ellipse through the edge midpoints."""
    p = cam.params
    for _ in range(100):
        t = rng.uniform(0, 2 * np.pi)
        scale = rng.choice([0.5, 1.0, 1.5])
        u = p.width / 2 + scale * p.width / 2 * np.cos(t)
        v = p.height / 2 + scale * p.height / 2 * np.sin(t)
        z = rng.uniform(0.5, 5.0)
        P_pc = np.array([(u - p.cx) / p.fx * z, (v - p.cy) / p.fy * z, z])
        assert cam.cone_quantity(P_pc) == pytest.approx(scale**2, rel=1e-9)
        if scale <= 1.0:  # the inscribed ellipse lies inside the image
            assert cam.in_image(P_pc)[0]


def test_image_corners_are_outside_the_cone_and_centre_inside(cam):
    p = cam.params
    for u, v in [(0, 0), (p.width, 0), (0, p.height), (p.width, p.height)]:
        P_pc = np.array([(u - p.cx) / p.fx, (v - p.cy) / p.fy, 1.0])
        assert cam.cone_quantity(P_pc) == pytest.approx(2.0, rel=1e-9)
    assert cam.cone_quantity(np.array([(p.width / 2 - p.cx) / p.fx, (p.height / 2 - p.cy) / p.fy, 1.0])) == 0.0


def test_symbolic_camera_matches_numeric(cam, rng):
    x = ca.SX.sym("x", 12)
    P = ca.SX.sym("P", 3)
    P_pc = cam.point_in_camera(x, P)
    f = ca.Function("f", [x, P], [P_pc, cam.cone_quantity(P_pc, eps=0.05)])
    for _ in range(20):
        xv = np.concatenate([rng.normal(size=6), rng.uniform(-0.5, 0.5, 3), rng.normal(size=3)])
        Pv = xv[0:3] + np.array([2.0, 0.3, -0.5])
        a, b = (np.asarray(v).ravel() for v in f(xv, Pv))
        np.testing.assert_allclose(a, cam.point_in_camera(xv, Pv), atol=1e-12)
        assert float(b[0]) == pytest.approx(cam.cone_quantity(cam.point_in_camera(xv, Pv), eps=0.05), rel=1e-10)
