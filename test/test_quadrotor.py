"""The quadrotor with its low-level controller, eqs (1)-(2), and the discrete model (4)."""

import casadi as ca
import numpy as np
import pytest

from uav_landing.models import QuadrotorModel


@pytest.fixture(scope="module")
def quad(model_params):
    return QuadrotorModel.from_params(model_params)


def simulate(quad, x, u, t_end, h=1e-3):
    for _ in range(int(round(t_end / h))):
        x = quad.step(x, u, dt=h, integrator="rk4", substeps=1)
    return x


def test_hover_holds_with_zero_input(quad):
    x0 = quad.hover_state((1.0, -2.0, 1.5), yaw=0.7)
    np.testing.assert_allclose(quad.xdot(x0, np.zeros(4)), 0.0, atol=1e-14)
    x = x0
    for _ in range(100):
        x = quad.step(x, np.zeros(4))
    np.testing.assert_allclose(x, x0, atol=1e-12)


def test_constant_pitch_command_settles_at_that_pitch_and_flies_forward(quad, model_params):
    theta_des = 0.2
    x = simulate(quad, quad.hover_state(), np.array([0.0, 0.0, theta_des, 0.0]), 3.0)
    assert x[7] == pytest.approx(theta_des, abs=1e-4)  # no steady-state error in (2c)
    assert x[3] > 0.5  # positive pitch = nose down: accelerates along +x
    # the vertical-speed loop holds the height; drag tilted with the body leaves a small sink,
    # the steady error of a proportional loop
    assert abs(x[5]) < 0.05
    # Right after settling (little drag yet), the horizontal acceleration is g tan(theta):
    # F_z cos(theta) = m g holds the height, F_z sin(theta) pushes forward.
    xs = quad.hover_state()
    xs[7] = theta_des
    a = quad.xdot(xs, np.array([0.0, 0.0, theta_des, 0.0]))[3:6]
    assert a[0] == pytest.approx(model_params.quadrotor.gravity * np.tan(theta_des), rel=1e-12)
    assert a[2] == pytest.approx(0.0, abs=1e-12)


def test_positive_roll_command_accelerates_to_the_right(quad):
    x = simulate(quad, quad.hover_state(), np.array([0.0, 0.2, 0.0, 0.0]), 3.0)
    assert x[6] == pytest.approx(0.2, abs=1e-4)
    assert x[4] < -1.0  # right is -y in FLU/ENU with yaw 0


def test_vertical_speed_is_first_order_with_the_closed_form_time_constant(quad, model_params):
    """z'' = K (z'_des - z') - (d_w / m) z' when level: z'(t) = z'_ss (1 - exp(-(K + d_w/m) t))."""
    K = model_params.low_level.K_zdot
    k_drag = model_params.quadrotor.drag_linear[2] / model_params.quadrotor.mass
    zdot_des = 0.5
    x = quad.hover_state()
    for t in (0.2, 0.5, 1.0):
        x_t = simulate(quad, x, np.array([zdot_des, 0.0, 0.0, 0.0]), t)
        expected = K * zdot_des / (K + k_drag) * (1.0 - np.exp(-(K + k_drag) * t))
        assert x_t[5] == pytest.approx(expected, abs=1e-6)


def test_yaw_rate_command_is_tracked(quad, model_params):
    x = simulate(quad, quad.hover_state(), np.array([0.0, 0.0, 0.0, 1.0]), 3.0)
    d = model_params.quadrotor.drag_angular[2] / model_params.quadrotor.Izz
    K_r = model_params.low_level.K_r
    assert x[11] == pytest.approx(K_r / (K_r + d), abs=1e-4)


def test_drag_opposes_velocity(quad, rng):
    for _ in range(20):
        x = quad.hover_state(yaw=rng.uniform(-np.pi, np.pi))
        x[3:5] = rng.normal(size=2)
        a = quad.xdot(x, np.zeros(4))[3:6]
        assert a[0:2] @ x[3:5] < 0
        # level attitude: the drag force is -diag(d) R^T V, here a pure horizontal brake
        np.testing.assert_allclose(np.cross(np.append(a[0:2], 0), np.append(x[3:5], 0)), 0, atol=1e-12)


def test_wind_makes_drag_airspeed_based(quad):
    x = quad.hover_state()
    x[3] = 2.0
    assert np.allclose(quad.xdot(x, np.zeros(4), wind=np.array([2.0, 0, 0]))[3:6], 0.0, atol=1e-12)


def test_symbolic_and_numeric_models_agree(quad, rng):
    x = ca.SX.sym("x", 12)
    u = ca.SX.sym("u", 4)
    f_cont = ca.Function("f", [x, u], [quad.xdot(x, u)])
    f_disc = quad.casadi_step()
    for _ in range(50):
        xv = np.concatenate([rng.normal(size=6), rng.uniform(-0.6, 0.6, 2), rng.uniform(-3, 3, 1),
                             rng.normal(size=3)])
        uv = rng.uniform(-1, 1, 4)
        np.testing.assert_allclose(np.asarray(f_cont(xv, uv)).ravel(), quad.xdot(xv, uv), rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.asarray(f_disc(xv, uv)).ravel(), quad.step(xv, uv), rtol=0, atol=1e-9)


def test_rk2_is_the_accurate_cheap_choice(quad, capsys):
    """Over 0.8 s at dt = 0.08 s (K_max periods), against RK4 at 0.4 ms steps.

    Two input sequences: a step to full pitch held (an approach) and full bang-bang with a
    reversal halfway (the worst the bounds allow). The paper's forward Euler (4) is off by
    5-13 cm and 8-14 deg; one explicit-midpoint (RK2) step per period, two model evaluations,
    is 7-20x closer. RK4 is closer still but costs twice as much in every solver iteration;
    the MPC replans every period, so RK2 is the shipped default.
    """
    x0 = quad.hover_state((0.0, 0.0, 1.5))
    x0[3:6] = [1.0, 0.2, -0.3]
    profiles = {
        "step": [np.array([-0.5, 0.1, 0.35, 0.3])] * 10,
        "bang-bang": [np.array([-0.8, 0.2, 0.35, 0.5])] * 5 + [np.array([0.5, -0.3, -0.35, -0.5])] * 5,
    }

    def run(U, method, substeps):
        xs, x = [x0], x0
        for u in U:
            x = quad.step(x, u, dt=0.08, integrator=method, substeps=substeps)
            xs.append(x)
        return np.array(xs)

    err = {}
    for name, U in profiles.items():
        ref = run(U, "rk4", 200)
        for method in ("euler", "rk2", "rk4"):
            X = run(U, method, 1)
            err[name, method] = (np.linalg.norm(X[:, 0:3] - ref[:, 0:3], axis=1).max(),
                                 np.degrees(np.abs(X[:, 6:9] - ref[:, 6:9]).max()))
    with capsys.disabled():
        print("\nintegrator error over 0.8 s vs fine RK4 (position, attitude):")
        for (name, method), (p, a) in err.items():
            print(f"  {name:9s} {method:5s} {p * 1000:6.1f} mm {a:6.2f} deg")
    assert err["step", "rk2"][0] < 0.006 and err["step", "rk2"][1] < 1.0
    assert err["bang-bang", "rk2"][0] < 0.02 and err["bang-bang", "rk2"][1] < 2.5
    for name in profiles:
        assert err[name, "euler"][0] > 5 * err[name, "rk2"][0]
        assert err[name, "euler"][1] > 5 * err[name, "rk2"][1]
    assert quad.integrator == "rk2" and quad.substeps == 1
