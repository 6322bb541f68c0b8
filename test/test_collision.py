"""lambda_qp against brute force over the superellipsoid surface, and the input superellipse g_b."""

import casadi as ca
import numpy as np
import pytest

from uav_landing.collision import g_b, lambda_qp, support_value
from uav_landing.geometry import euler_to_R
from uav_landing.params import SuperellipsoidParams


def surface_points(a, b, c, nu, n_eta=500, n_omega=1000):
    """Dense points of |x/a|^n + |y/b|^n + |z/c|^n = 1 (n = 2 nu), by the signed-power parametrisation."""
    eps = 2.0 / (2 * nu)
    eta = np.linspace(-np.pi / 2, np.pi / 2, n_eta)[:, None]
    om = np.linspace(-np.pi, np.pi, n_omega)[None, :]
    spow = lambda t: np.sign(t) * np.abs(t) ** eps  # noqa: E731
    x = a * spow(np.cos(eta)) * spow(np.cos(om))
    y = b * spow(np.cos(eta)) * spow(np.sin(om))
    z = c * spow(np.sin(eta)) * np.ones_like(om)
    pts = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    # the parametrisation really lies on the surface
    assert np.allclose(np.abs(pts[:, 0] / a) ** (2 * nu) + np.abs(pts[:, 1] / b) ** (2 * nu)
                       + np.abs(pts[:, 2] / c) ** (2 * nu), 1.0, atol=1e-9)
    return pts


def brute_force_lambda(x_q, P_p, n_p, se, pts):
    """max over surface points of the depth past the plane: -min_i n_p . (P_q + R_q y_i - P_p)."""
    R_q = euler_to_R(x_q[6:9])
    world = x_q[0:3] + pts @ R_q.T
    return -np.min((world - P_p) @ n_p)


def random_case(rng, nu, radii, depth):
    """A random pose whose exact lambda_qp is ``depth`` (+ crossing, - clear)."""
    se = SuperellipsoidParams(nu=nu, a=radii[0], b=radii[1], c=radii[2])
    x_q = np.zeros(12)
    x_q[6:9] = [rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8), rng.uniform(-np.pi, np.pi)]
    n_p = rng.normal(size=3)
    n_p /= np.linalg.norm(n_p)
    P_p = rng.normal(size=3)
    # place the centre so that h(V) - D = depth
    V = euler_to_R(x_q[6:9]).T @ n_p
    h = support_value(V, radii, nu)
    x_q[0:3] = P_p + (h - depth) * n_p + np.cross(n_p, rng.normal(size=3))
    return x_q, P_p, n_p, se


@pytest.mark.parametrize("nu", [1, 2, 3, 4])
def test_lambda_qp_agrees_with_brute_force(rng, nu):
    for _ in range(12):
        radii = tuple(rng.uniform(0.05, 0.6, 3))
        pts = surface_points(*radii, nu)
        depth = rng.choice([-1, 1]) * rng.choice([0.002, 0.01, 0.1, 0.5])
        x_q, P_p, n_p, se = random_case(rng, nu, radii, depth)
        lam = lambda_qp(x_q, P_p, n_p, se)
        bf = brute_force_lambda(x_q, P_p, n_p, se, pts)
        assert lam == pytest.approx(depth, abs=1e-12)
        # sampling can only miss the deepest point, never go past it
        assert bf <= lam + 1e-9
        assert lam - bf < 5e-4 * max(radii), (nu, radii, lam, bf)
        # the sign is the intersection test: surface points on both sides iff lambda > 0
        assert (lam > 0) == (bf > 0)


def test_lambda_qp_is_the_closed_form_for_an_ellipsoid(rng):
    a, b, c = 0.3, 0.2, 0.1
    se = SuperellipsoidParams(nu=1, a=a, b=b, c=c)
    for _ in range(50):
        x_q, P_p, n_p, _ = random_case(rng, 1, (a, b, c), rng.uniform(-1, 1))
        V = euler_to_R(x_q[6:9]).T @ n_p
        D = n_p @ (x_q[0:3] - P_p)
        expected = np.sqrt((a * V[0]) ** 2 + (b * V[1]) ** 2 + (c * V[2]) ** 2) - D
        assert lambda_qp(x_q, P_p, n_p, se) == pytest.approx(expected, abs=1e-12)


def test_level_drone_over_level_plane_touches_at_c():
    se = SuperellipsoidParams(nu=2, a=0.25, b=0.25, c=0.075)
    x_q = np.zeros(12)
    n_p = np.array([0.0, 0.0, 1.0])
    for height in (0.5, 0.075, 0.07):
        x_q[2] = height
        assert lambda_qp(x_q, np.zeros(3), n_p, se) == pytest.approx(0.075 - height, abs=1e-14)


def test_smoothed_lambda_is_within_a_fraction_of_a_millimetre(rng):
    """The MPC's smooth lambda_qp is never below the exact one and at most 0.15 mm above it."""
    se = SuperellipsoidParams(nu=2, a=0.25, b=0.25, c=0.075)
    errors = []
    for _ in range(500):
        x_q, P_p, n_p, _ = random_case(rng, 2, (0.25, 0.25, 0.075), rng.uniform(-0.3, 0.3))
        if rng.uniform() < 0.5:  # half the cases near the aligned touchdown
            n_p = euler_to_R(x_q[6:9]) @ (np.array([0, 0, 1.0]) + rng.normal(scale=1e-3, size=3))
            n_p /= np.linalg.norm(n_p)
        errors.append(lambda_qp(x_q, P_p, n_p, se, eps=1e-3) - lambda_qp(x_q, P_p, n_p, se))
    assert min(errors) >= -1e-12
    assert max(errors) < 1.5e-4


def test_symbolic_lambda_matches_numeric(rng):
    se = SuperellipsoidParams(nu=2, a=0.25, b=0.25, c=0.075)
    x = ca.SX.sym("x", 12)
    P = ca.SX.sym("P", 3)
    n = ca.SX.sym("n", 3)
    f = ca.Function("lam", [x, P, n], [lambda_qp(x, P, n, se, eps=1e-3)])
    for _ in range(20):
        x_q, P_p, n_p, _ = random_case(rng, 2, (0.25, 0.25, 0.075), rng.uniform(-0.3, 0.3))
        assert float(f(x_q, P_p, n_p)) == pytest.approx(lambda_qp(x_q, P_p, n_p, se, eps=1e-3), abs=1e-12)
    # and its Hessian is finite at the aligned touchdown, where |s|^(4/3) is not twice differentiable
    H = ca.Function("H", [x, P, n], [ca.hessian(lambda_qp(x, P, n, se, eps=1e-3), x)[0]])
    x_q = np.zeros(12)
    x_q[2] = 0.075
    assert np.all(np.isfinite(np.asarray(H(x_q, np.zeros(3), [0, 0, 1.0]))))


def test_input_superellipse_approximates_the_box():
    u_B = (1.0, 0.35, 0.35, np.pi / 2)
    assert g_b([0, 0, 0, 0], u_B, 8) == -1.0
    # on an axis the superellipse meets the box exactly
    assert g_b([0, 0.35, 0, 0], u_B, 8) == pytest.approx(0.0, abs=1e-12)
    assert g_b([0, 0.36, 0, 0], u_B, 8) > 0
    # a corner of the box is outside; 91.7 % of every bound at once is still inside for mu = 8
    corner = np.array(u_B)
    assert g_b(corner, u_B, 8) > 0
    assert g_b(0.917 * corner, u_B, 8) < 0 < g_b(0.92 * corner, u_B, 8)
    # closed form: the diagonal point on the boundary is u_B * 4^(-1/(2 mu))
    assert g_b(corner * 4 ** (-1 / 16), u_B, 8) == pytest.approx(0.0, abs=1e-12)
