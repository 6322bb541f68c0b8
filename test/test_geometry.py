"""Rotations, ZYX Euler angles, E^-1 kinematics and the camera optical frame."""

import casadi as ca
import numpy as np
import pytest

from uav_landing.geometry import (E_inv, R_to_euler, euler_rates, euler_to_R, rot_x, rot_y, rot_z,
                                  rpy_deg_to_R, skew)


def random_euler(rng, n):
    return np.column_stack([rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.5, 1.5, n),
                            rng.uniform(-np.pi, np.pi, n)])


def vee(S):
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


def test_euler_to_R_is_the_zyx_product_and_a_rotation(rng):
    for e in random_euler(rng, 50):
        R = euler_to_R(e)
        np.testing.assert_allclose(R, rot_z(e[2]) @ rot_y(e[1]) @ rot_x(e[0]), atol=1e-14)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-13)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)


def test_euler_round_trips(rng):
    for e in random_euler(rng, 200):
        np.testing.assert_allclose(R_to_euler(euler_to_R(e)), e, atol=1e-10)
    for _ in range(50):
        # a random rotation (QR of a Gaussian matrix) survives R -> euler -> R
        Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        Q *= np.sign(np.linalg.det(Q))
        np.testing.assert_allclose(euler_to_R(R_to_euler(Q)), Q, atol=1e-10)


def test_signs_follow_rep103():
    # positive pitch puts the nose (body x) down, positive roll the right side (body -y) down
    assert euler_to_R([0.0, 0.3, 0.0])[:, 0][2] < 0
    assert euler_to_R([0.3, 0.0, 0.0])[:, 1][2] > 0  # left side up = right side down
    assert euler_to_R([0.0, 0.0, 0.3])[:, 0][1] > 0  # positive yaw turns x towards +y


def test_E_inv_matches_finite_differences_of_rotation_matrices(rng):
    """With euler' = E^-1 omega, R^T R' must be [omega]x (omega in the body frame)."""
    h = 1e-6
    for e in random_euler(rng, 100):
        omega = rng.normal(size=3)
        e_dot = euler_rates(e, omega)
        np.testing.assert_allclose(e_dot, E_inv(e) @ omega, atol=1e-12)
        R_dot = (euler_to_R(e + h * e_dot) - euler_to_R(e - h * e_dot)) / (2 * h)
        S = euler_to_R(e).T @ R_dot
        np.testing.assert_allclose(S, -S.T, atol=1e-6)
        np.testing.assert_allclose(vee(S), omega, rtol=1e-6, atol=1e-6 * (1 + np.abs(e_dot).max()))


def test_symbolic_rotation_matches_numeric(rng):
    e = ca.SX.sym("e", 3)
    w = ca.SX.sym("w", 3)
    f = ca.Function("f", [e, w], [ca.reshape(euler_to_R(e), 9, 1), euler_rates(e, w), R_to_euler(euler_to_R(e))])
    for ev in random_euler(rng, 20):
        wv = rng.normal(size=3)
        R_s, rates_s, back_s = (np.asarray(v).ravel() for v in f(ev, wv))
        np.testing.assert_allclose(R_s, euler_to_R(ev).ravel(order="F"), atol=1e-12)
        np.testing.assert_allclose(rates_s, euler_rates(ev, wv), atol=1e-9)
        np.testing.assert_allclose(back_s, ev, atol=1e-10)


def test_skew_is_the_cross_product(rng):
    a, b = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(skew(a) @ b, np.cross(a, b), atol=1e-14)


def test_camera_optical_frame_is_z_forward_x_right_y_down():
    R_bc = rpy_deg_to_R([-90.0, 0.0, -90.0])
    np.testing.assert_allclose(R_bc[:, 2], [1, 0, 0], atol=1e-15)   # optical z = body forward
    np.testing.assert_allclose(R_bc[:, 0], [0, -1, 0], atol=1e-15)  # optical x = body right
    np.testing.assert_allclose(R_bc[:, 1], [0, 0, -1], atol=1e-15)  # optical y = body down
