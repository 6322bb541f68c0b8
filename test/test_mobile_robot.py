"""The mobile robot on inclined ground and the platform, eqs (5)-(8)."""

import casadi as ca
import numpy as np
import pytest

from uav_landing.geometry import euler_to_R, rotation_angle
from uav_landing.models import MobileRobotModel, PlatformGeometry
from uav_landing.models.mobile_robot import attitude_on_ground, ground_normal, platform_tilt_R

SLOPE = np.radians(13.0)


def drive(x, u, dt, n):
    xs = [x]
    for _ in range(n):
        x = MobileRobotModel.step(x, u, dt)
        xs.append(x)
    return np.array(xs)


@pytest.mark.parametrize("u", [(0.5, 0.0), (0.6, 0.3), (0.3, -0.8)])
def test_robot_on_a_13_degree_slope_stays_on_the_slope_plane(u):
    n = ground_normal(SLOPE, np.radians(30.0))
    x0 = MobileRobotModel.state([0, 0, 0], attitude_on_ground(n, 0.0), u)
    xs = drive(x0, np.array(u), 0.08, 250)  # 20 s
    assert np.abs(xs[:, 0:3] @ n).max() < 1e-9  # position in the plane
    assert np.abs(xs[:, 3:6] @ n).max() < 1e-9  # velocity along it
    for x in xs[::10]:
        np.testing.assert_allclose(euler_to_R(x[6:9])[:, 2], n, atol=1e-9)  # body z = normal
    # and it drove: the path is v t long (chords of 0.08 s arcs, within 0.1 %)
    assert np.linalg.norm(np.diff(xs[:, 0:3], axis=0), axis=1).sum() == pytest.approx(u[0] * 20.0, rel=1e-3)


def test_exact_step_matches_the_continuous_model():
    """The closed-form step equals a fine RK4 integration of (5)-(6)."""
    n = ground_normal(SLOPE, 0.0)
    u = np.array([0.6, 0.4])
    x = MobileRobotModel.state([0, 0, 0], attitude_on_ground(n, 0.2), u)
    h = 1e-3
    x_fine = x.copy()
    for _ in range(800):
        k1 = MobileRobotModel.xdot(x_fine, u)
        k2 = MobileRobotModel.xdot(x_fine + h / 2 * k1, u)
        k3 = MobileRobotModel.xdot(x_fine + h / 2 * k2, u)
        k4 = MobileRobotModel.xdot(x_fine + h * k3, u)
        x_fine = x_fine + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    x_fine[3:6] = euler_to_R(x_fine[6:9]) @ [u[0], 0, 0]  # V follows the pose (6a)
    x_exact = MobileRobotModel.step(x, u, 0.8)
    np.testing.assert_allclose(x_exact, x_fine, atol=1e-9)


def test_platform_velocity_8b_is_the_derivative_of_8a():
    n = ground_normal(SLOPE, np.radians(-20.0))
    geo = PlatformGeometry(np.array([0.1, -0.05, 0.45]), platform_tilt_R(18.5, "pitch"))
    u = np.array([0.5, 0.6])
    h = 1e-4
    x = MobileRobotModel.state([0, 0, 0], attitude_on_ground(n, 0.3), u)
    for _ in range(20):
        x = MobileRobotModel.step(x, u, 0.05)
        P_plus = geo.pose(MobileRobotModel.step(x, u, h))[0]
        P_minus = geo.pose(MobileRobotModel.step(x, u, -h))[0]
        V_p, omega_p = geo.velocity(x)
        np.testing.assert_allclose(V_p, (P_plus - P_minus) / (2 * h), atol=1e-8)
        # (8c): the platform turns at omega about the ground normal, in its own frame
        np.testing.assert_allclose(geo.pose(x)[1] @ omega_p, u[1] * n, atol=1e-12)


def test_paper_platform_on_the_uphill_slope_leans_back_by_31_5_degrees():
    n = ground_normal(SLOPE, 0.0)
    x_m = MobileRobotModel.state([0, 0, 0], attitude_on_ground(n, 0.0), (0.3, 0.0))
    geo = PlatformGeometry(np.array([0, 0, 0.45]), platform_tilt_R(18.5, "pitch"))
    normal = geo.normal(x_m)
    assert np.degrees(np.arccos(normal[2])) == pytest.approx(31.5, abs=1e-9)
    assert normal[0] < 0  # leans backwards, towards a drone coming from behind
    assert rotation_angle(geo.pose(x_m)[1]) == pytest.approx(np.radians(31.5), abs=1e-9)
    # a roll tilt raises the left edge: the normal leans to the right (-y)
    assert platform_tilt_R(10.0, "roll")[1, 2] < 0
    # the landing target sits c along the normal
    np.testing.assert_allclose(geo.landing_target(x_m, 0.075) - geo.pose(x_m)[0], 0.075 * normal, atol=1e-15)


def test_symbolic_and_numeric_robot_models_agree(rng):
    x = ca.SX.sym("x", 12)
    u = ca.SX.sym("u", 2)
    geo = PlatformGeometry(np.array([0.1, 0.0, 0.45]), platform_tilt_R(18.5, "pitch"))
    f = ca.Function("f", [x, u], [MobileRobotModel.step(x, u, 0.08), geo.velocity(x)[0],
                                  geo.pose(x)[0], MobileRobotModel.xdot(x, u)])
    for omega in (0.0, 1e-8, 0.5, -1.2):
        x0 = MobileRobotModel.state(rng.normal(size=3), attitude_on_ground(ground_normal(0.2, 1.0), 0.4),
                                    (0.7, omega))
        u0 = np.array([0.7, omega])
        out = [np.asarray(v).ravel() for v in f(x0, u0)]
        np.testing.assert_allclose(out[0], MobileRobotModel.step(x0, u0, 0.08), atol=1e-9)
        np.testing.assert_allclose(out[1], geo.velocity(x0)[0], atol=1e-9)
        np.testing.assert_allclose(out[2], geo.pose(x0)[0], atol=1e-9)
        np.testing.assert_allclose(out[3], MobileRobotModel.xdot(x0, u0), atol=1e-9)
