"""The variable-horizon NMPC: the inner NLP, the horizon search, warm starts and the fail-safes."""

import dataclasses

import numpy as np
import pytest

from uav_landing.models import MobileRobotModel, QuadrotorModel
from uav_landing.models.mobile_robot import attitude_on_ground, ground_normal
from uav_landing.nmpc import NmpcController
from uav_landing.nmpc.problem import InnerSolution, InnerSolver, predict_platform
from uav_landing.params import ParameterError

V_ROBOT = 0.25


@pytest.fixture(scope="module")
def model_params(model_params):
    """The shipped model with commands acting at once, as fly_nominal flies them."""
    return dataclasses.replace(model_params, latency=dataclasses.replace(model_params.latency, command_s=0.0))


@pytest.fixture(scope="module")
def controller(model_params, mpc_params):
    return NmpcController(model_params, mpc_params)


def paper_like_start(controller, behind=1.5, above=0.3):
    """The paper's geometry: robot climbing 13 deg, drone behind and above the platform centre."""
    x_m = MobileRobotModel.state([0, 0, 0], attitude_on_ground(ground_normal(np.radians(13), 0.0), 0.0),
                                 (V_ROBOT, 0.0))
    P_p, _ = controller.geometry.pose(x_m)
    x_q = np.zeros(12)
    x_q[0:3] = P_p + [-behind, 0.0, above]
    x_q[3] = V_ROBOT
    return x_q, x_m, np.array([V_ROBOT, 0.0])


def fly_nominal(controller, x_q, x_m, u_m, periods):
    """Perfect model: the plant is the controller's own model, integrated finely."""
    plant = QuadrotorModel(controller.model.quadrotor, controller.model.low_level)
    controller.reset(x_q, x_m, u_m, np.zeros(4))
    u = np.zeros(4)
    outs = []
    for _ in range(periods):
        out = controller.step(x_q, x_m, u_m)
        outs.append((x_q.copy(), u.copy(), out))
        x_q = plant.step(x_q, u, dt=controller.dt, integrator="rk4", substeps=40)
        x_m = MobileRobotModel.step(x_m, u_m, controller.dt)
        u = out.u_q
    return outs


def test_inner_solution_obeys_the_model_the_bounds_and_the_fixed_first_input(controller):
    x_q, x_m, u_m = paper_like_start(controller, behind=0.8, above=0.25)
    K = 8
    pred = predict_platform(x_m, u_m, controller.geometry, controller.dt, K, controller.c_land)
    u0 = np.array([0.1, 0.05, 0.1, 0.0])
    sol = controller.solvers[K].solve(x_q, u0, pred, 0.8, np.zeros((K, 4)), max_iter=500)
    assert sol.usable and sol.status == "converged"
    np.testing.assert_allclose(sol.U[0], u0, atol=1e-9)  # (9d): u_q(0) is the applied command
    np.testing.assert_allclose(sol.X[0], x_q, atol=1e-9)
    f = controller.terms.f_z
    for k in range(K):  # (9c) with the shared model, to the solver's tolerance
        np.testing.assert_allclose(sol.X[k + 1], np.asarray(f(sol.X[k], sol.U[k])).ravel(), atol=1e-6)
    assert np.all(np.abs(sol.U) <= controller.u_B + 1e-6)
    lam = controller.terms.g_c_map(sol.X[2:], pred, range(2, K + 1))
    assert np.all(lam <= 1e-4)  # never through the platform plane


def test_the_in_place_solve_is_the_keyword_call_to_the_last_bit(controller):
    """InnerSolver solves through bound arrays (BufferedCall); a plain keyword call of the same
    solver on the same guess and parameters is the reference."""
    x_q, x_m, u_m = paper_like_start(controller, behind=0.8, above=0.25)
    K = 6
    solver = controller.solvers[K]
    pred = predict_platform(x_m, u_m, controller.geometry, controller.dt, K, controller.c_land)
    u0 = np.array([0.1, 0.05, 0.1, 0.0])
    job = solver.prepare(x_q, u0, pred, 0.8, np.tile(u0, (K, 1)))
    sol = solver.finish(solver.run(job))
    ref = solver.solver(x0=job.w0, p=job.p, lbg=solver.lbg, ubg=solver.ubg)
    assert sol.iterations == solver.solver.stats()["iter_count"] > 0
    np.testing.assert_array_equal(job.w, ref["x"].full().ravel())
    assert sol.cost == float(ref["f"])
    # the guess's roll-out through bound arrays is the model stepped by hand
    X = [x_q]
    for k in range(K):
        X.append(np.asarray(controller.terms.f_z(X[-1], job.U[k])).ravel())
    np.testing.assert_allclose(job.X, np.array(X), atol=1e-12)


def test_horizon_search_keeps_the_cheapest_candidate_and_recentres(controller):
    x_q, x_m, u_m = paper_like_start(controller, behind=0.6, above=0.2)
    controller.reset(x_q, x_m, u_m, np.zeros(4))
    controller.K_mean = 5
    out = controller.step(x_q, x_m, u_m)
    assert set(out.candidates) == {4, 5, 6}
    assert out.K_opt == min(out.candidates, key=out.candidates.get)
    assert out.cost == pytest.approx(out.candidates[out.K_opt])
    assert controller.K_mean == out.K_opt
    # the plan has K_opt steps and the command sent is its u_q(1)
    assert out.plan.shape == (out.K_opt + 1, 12)
    np.testing.assert_allclose(out.u_q, controller.plan.U[1])


def test_candidates_are_clipped_to_zero_and_k_max(controller, mpc_params):
    K_max = mpc_params.horizon.K_max
    controller.K_mean = K_max
    assert controller._candidates() == [K_max - 1, K_max]
    controller.K_mean = 0
    assert controller._candidates() == [0, 1]


def test_next_period_is_warm_started_from_the_shifted_plans(controller, monkeypatch):
    x_q, x_m, u_m = paper_like_start(controller)
    controller.reset(x_q, x_m, u_m, np.zeros(4))
    first = controller.step(x_q, x_m, u_m)
    plan_U = controller.plan.U.copy()
    previous = {K: sol.U.copy() for K, sol in controller._previous.items()}
    guesses = {}
    original = InnerSolver.prepare

    def spy(self, x_q0, u_q0, pred, d_init, V_guess, max_iter=None):
        guesses[self.K] = (u_q0.copy(), V_guess.copy())
        return original(self, x_q0, u_q0, pred, d_init, V_guess, max_iter)

    monkeypatch.setattr(InnerSolver, "prepare", spy)
    x_next = QuadrotorModel.from_params(controller.model).step(x_q, np.zeros(4))
    controller.step(x_next, MobileRobotModel.step(x_m, u_m, controller.dt), u_m)
    assert guesses
    for K, (u0, V) in guesses.items():
        np.testing.assert_allclose(u0, first.u_q)  # u_q(0) is what was sent last period
        # the plan of last period that ends when this one does (K + 1 steps), else the chosen one
        source = previous.get(K + 1, plan_U)
        n = min(K, len(source) - 2)
        np.testing.assert_allclose(V[:n], source[2:2 + n])  # u_q(1..) = its u_q(2..)
        np.testing.assert_allclose(V[n:], np.broadcast_to(source[-1], V[n:].shape))  # then held
    # far out K_opt = K_max: K_max - 1 starts from the chosen plan's tail, and it had the match
    assert controller.mpc.horizon.K_max - 1 in guesses and controller.mpc.horizon.K_max in previous


def test_a_warm_solve_needs_far_fewer_iterations_than_a_cold_one(controller):
    x_q, x_m, u_m = paper_like_start(controller, behind=1.0, above=0.25)
    K = 10
    pred = predict_platform(x_m, u_m, controller.geometry, controller.dt, K, controller.c_land)
    cold = controller.solvers[K].solve(x_q, np.zeros(4), pred, 1.0, np.zeros((K, 4)), max_iter=500)
    guess = np.vstack([cold.U[2:], cold.U[-1:], cold.U[-1:]])  # shifted by one period
    x_next = QuadrotorModel.from_params(controller.model).step(x_q, np.zeros(4))
    pred_next = predict_platform(MobileRobotModel.step(x_m, u_m, controller.dt), u_m, controller.geometry,
                                 controller.dt, K, controller.c_land)
    warm = controller.solvers[K].solve(x_next, cold.U[1], pred_next, 1.0, guess)
    # the same problem from the all-zero guess, as the first solve was
    again = controller.solvers[K].solve(x_next, cold.U[1], pred_next, 1.0, np.zeros((K, 4)), max_iter=500)
    assert cold.usable and warm.usable and again.usable
    # measured 24 against 43 (with the paper's J_L, 23 against 48)
    assert warm.iterations <= 0.6 * again.iterations


def test_a_failed_period_flies_the_shifted_plan_then_hovers(controller, monkeypatch, mpc_params):
    x_q, x_m, u_m = paper_like_start(controller)
    controller.reset(x_q, x_m, u_m, np.zeros(4))
    controller.step(x_q, x_m, u_m)
    plan_U = controller.plan.U.copy()
    monkeypatch.setattr(InnerSolver, "finish", lambda self, job: InnerSolution(
        self.K, np.zeros((self.K + 1, 12)), np.zeros((self.K, 4)), np.inf, 30, False, "failed"))
    out = controller.step(x_q, x_m, u_m)
    assert out.status.startswith("fallback") and "shifted plan" in out.status
    # its u_q(2), clipped: the solver may leave an input a tolerance beyond its bound
    np.testing.assert_allclose(out.u_q, np.clip(plan_U[2], -controller.u_B, controller.u_B))
    assert out.K_opt >= 1  # a fallback never cuts the motors
    statuses = [controller.step(x_q, x_m, u_m).status for _ in range(mpc_params.solver.max_failures)]
    assert statuses[-1].startswith("hover")
    assert np.all(controller.step(x_q, x_m, u_m).u_q == 0.0)


def test_periods_flown_without_a_solve_count_the_horizon_down(controller):
    # A caller whose solve overran its period flew the plan's own inputs meanwhile: the next
    # solve searches around the horizon that is left, from the plan shifted as far.
    x_q, x_m, u_m = paper_like_start(controller)
    controller.reset(x_q, x_m, u_m, np.zeros(4))
    controller.step(x_q, x_m, u_m)
    K, U = controller.K_mean, controller.plan.U.copy()
    controller.advance(2)
    assert controller.K_mean == K - 2 and controller.plan.K == controller.plan.U.shape[0] == U.shape[0] - 2
    np.testing.assert_array_equal(controller.plan.U, U[2:])
    assert controller._candidates() == [K - 3, K - 2, K - 1]
    controller.advance(0)
    assert controller.K_mean == K - 2


@pytest.mark.parametrize("field, index", [("x_q", 7), ("x_m", 0), ("u_m", 1)])
def test_non_finite_inputs_never_reach_the_solver_or_the_drone(controller, monkeypatch, field, index):
    x_q, x_m, u_m = paper_like_start(controller)
    controller.reset(x_q, x_m, u_m, np.zeros(4))
    controller.step(x_q, x_m, u_m)
    called = []
    monkeypatch.setattr(InnerSolver, "prepare", lambda self, *a, **k: called.append(self.K))
    args = {"x_q": x_q.copy(), "x_m": x_m.copy(), "u_m": u_m.copy()}
    args[field][index] = np.nan
    out = controller.step(**args)
    assert not called
    assert out.status.startswith("refused")
    assert np.all(np.isfinite(out.u_q)) and np.all(np.abs(out.u_q) <= controller.u_B)
    with pytest.raises(ValueError, match="non-finite"):
        controller.reset(**args, u_applied=np.zeros(4))


def test_commands_are_clipped_to_the_bounds(controller):
    u = controller._clip(np.array([3.0, -1.0, 0.2, 9.0]))
    np.testing.assert_allclose(u, [1.0, -0.35, 0.2, np.pi / 2])


def test_with_a_perfect_model_it_lands_and_k_opt_counts_down(controller):
    """Nominal plant: the horizon stays at K_max while far, then falls by one per period."""
    x_q, x_m, u_m = paper_like_start(controller)
    outs = fly_nominal(controller, x_q, x_m, u_m, 30)
    Ks = [o.K_opt for _, _, o in outs]
    K_max = controller.mpc.horizon.K_max
    assert Ks[0] == K_max
    first_drop = next(i for i, K in enumerate(Ks) if K < K_max)
    assert first_drop >= 3
    tail = Ks[first_drop:Ks.index(0) + 1] if 0 in Ks else Ks[first_drop:]
    steps = -np.diff(tail)
    assert np.all(steps >= 0) and np.mean(steps == 1) >= 0.7
    assert 0 in Ks


def test_after_k_opt_zero_the_last_command_flies_on_for_the_hold_then_the_motors_stop(controller):
    """mpc.horizon.touchdown_hold_s: the periods after K_opt = 0 return the command flying then
    (status touchdown, not complete), ceil(hold / dt) of them, then complete with hover. That
    command is the plan's last: at the state it flies into, the drone approaches the plane at
    about weights.touchdown_speed_mps with little acceleration along the normal, so a contact a
    few millimetres off the plan comes at about that speed."""
    from uav_landing.control import TOUCHDOWN

    x_q, x_m, u_m = paper_like_start(controller)
    outs = fly_nominal(controller, x_q, x_m, u_m, 30)
    first = next(i for i, (_, _, o) in enumerate(outs) if o.K_opt == 0)
    hold = int(np.ceil(controller.mpc.horizon.touchdown_hold_s / controller.dt - 1e-9))
    assert hold == 2  # the shipped 0.16 s at dt = 0.08 s
    x_td, u_flying, out = outs[first]
    # the period's own figures: the K = 0 roll-out is its plan (what the node draws)
    assert np.asarray(out.plan).shape == (1, 12) and np.isfinite(out.cost) and out.solve_ms > 0
    assert out.cost == out.candidates[0] == min(out.candidates.values())
    for _, _, out in outs[first:first + hold]:
        assert out.status == TOUCHDOWN and not out.complete
        np.testing.assert_array_equal(out.u_q, u_flying)
    after = outs[first + hold][2]
    assert after.complete and after.K_opt == 0 and not np.any(after.u_q)
    # the touchdown state under the held command, against the platform (straight, at V_ROBOT)
    _, R_p = controller.geometry.pose(MobileRobotModel.step(x_m, u_m, first * controller.dt))
    n = R_p[:, 2]
    V_p = np.asarray(controller.geometry.velocity(x_m)[0], dtype=float)
    v_n = float(n @ (x_td[3:6] - V_p))
    a_n = float(n @ np.asarray(controller.terms.quad.xdot(x_td, u_flying), dtype=float).ravel()[3:6])
    assert -0.3 <= v_n <= -0.05
    # near zero (measured 0.1 m/s^2): the motors cut would make it g cos(tilt), 8.4 m/s^2 on the
    # paper's platform; the paper's J_L (below) brakes into the plane instead
    assert abs(a_n) <= 1.0

    mpc = controller.mpc
    papers = NmpcController(controller.model, dataclasses.replace(
        mpc, horizon=dataclasses.replace(mpc.horizon, touchdown_hold_s=0.0),
        weights=dataclasses.replace(mpc.weights, touchdown_speed_mps=0.0, Q_L_normal_acceleration=0.0)))
    try:
        outs = fly_nominal(papers, x_q, x_m, u_m, 30)
    finally:
        papers.close()
    first = next(i for i, (_, _, o) in enumerate(outs) if o.K_opt == 0)
    assert outs[first][2].complete  # no hold: motors off at K_opt = 0
    x_td, u_flying, _ = outs[first]
    _, R_p = papers.geometry.pose(MobileRobotModel.step(x_m, u_m, first * papers.dt))
    a_n_papers = float(R_p[:, 2] @ np.asarray(papers.terms.quad.xdot(x_td, u_flying), dtype=float).ravel()[3:6])
    # measured 6.3 m/s^2 (approaching at 0.03 m/s): each millimetre of clearance error moves the
    # contact onto a steep slope of the speed
    assert a_n_papers > 3.0


def test_superellipse_inputs_are_selectable_and_inside_g_b(model_params, mpc_params):
    # IPOPT's first warm solves with the superellipse need 49-57 iterations (the touchdown terms
    # of J_L; 30, the shipped cap, is what fatrop needs with the box)
    mpc = dataclasses.replace(mpc_params, constraints=dataclasses.replace(
        mpc_params.constraints, input_constraint="superellipse"),
        solver=dataclasses.replace(mpc_params.solver, max_iter=60))
    ctrl = NmpcController(model_params, mpc, backend="ipopt")
    x_q, x_m, u_m = paper_like_start(ctrl)
    ctrl.reset(x_q, x_m, u_m, np.zeros(4))
    out = ctrl.step(x_q, x_m, u_m)
    assert out.status == "ok"
    g = np.sum((ctrl.plan.U[1:] / ctrl.u_B) ** (2 * model_params.input_bounds.mu), axis=1) - 1.0
    assert np.all(g <= 1e-6)
    # and it uses the bound: a far target asks for nearly full inputs
    assert g.max() > -0.3


def test_superellipse_with_fatrop_is_refused_with_the_reason(model_params, mpc_params):
    mpc = dataclasses.replace(mpc_params, constraints=dataclasses.replace(
        mpc_params.constraints, input_constraint="superellipse"))
    with pytest.raises(ParameterError, match="'mpc.constraints.input_constraint'.*needs mpc.solver.backend 'ipopt'"):
        NmpcController(model_params, mpc)


@pytest.mark.parametrize("omega", [0.3, 0.0], ids=["turning", "straight"])
def test_platform_prediction_is_the_robot_model_stepped_with_u_m_held(controller, omega):
    """The prediction equals (7) stepped K times and mapped through (8); straight, the arc's
    small-angle branch."""
    x_m = MobileRobotModel.state([0.3, -0.2, 0.05], attitude_on_ground(ground_normal(0.2, 1.0), 0.4), (0.4, omega))
    u_m = np.array([0.4, omega])
    geo, dt = controller.geometry, controller.dt
    pred = predict_platform(x_m, u_m, geo, dt, 10, 0.075)
    x = x_m
    for k in range(11):
        P, R = geo.pose(x)
        V, omega_p = geo.velocity(x)
        np.testing.assert_allclose(pred.P_p[k], P, atol=1e-12)
        np.testing.assert_allclose(pred.R_p[k], R, atol=1e-12)
        np.testing.assert_allclose(pred.P_target[k], geo.landing_target(x, 0.075), atol=1e-12)
        np.testing.assert_allclose(pred.omega_p[k], R @ omega_p, atol=1e-12)
        # the target's velocity: platform velocity (8b) plus the turn about the target's lever arm
        np.testing.assert_allclose(pred.V_target[k], V + np.cross(R @ omega_p, pred.P_target[k] - P), atol=1e-12)
        x = MobileRobotModel.step(x, u_m, dt)



@pytest.fixture(scope="module")
def view_controller(controller):
    """The shipped settings keep the marker in view (mpc.constraints.blind_landing_s 0.4 s)."""
    return controller


@pytest.fixture(scope="module")
def horizon_controller(model_params):
    """The controller with config/paper_horizon.yaml over the shipped settings, interpreted."""
    from uav_landing.params import load_mpc_params

    from conftest import CONFIG

    mpc = load_mpc_params([CONFIG / "ardrone_pioneer.yaml", CONFIG / "paper_horizon.yaml"])
    return NmpcController(model_params, dataclasses.replace(mpc, solver=dataclasses.replace(mpc.solver, jit=False)))


def _corner_pixels(controller, x_q, pred, k):
    from uav_landing.models import CameraModel
    from uav_landing.models.mobile_robot import marker_corners

    cam = CameraModel(controller.model.camera)
    P_c, R_c = cam.pose(x_q)
    corners = marker_corners(pred.P_p[k], pred.R_p[k], controller.model.platform.marker.size_m)
    return cam.project((corners - P_c) @ R_c)


def test_view_steps_end_blind_landing_s_before_the_plan_ends(view_controller, horizon_controller):
    dt = view_controller.dt
    blind = view_controller.mpc.constraints.blind_landing_s
    for K, solver in view_controller.solvers.items():
        assert solver.view_steps == [k for k in range(2, K + 1) if (K - k) * dt >= blind - 1e-9]
    assert view_controller.solvers[10].view_steps == [2, 3, 4, 5]  # 0.4 s blind at dt = 0.08 s
    assert view_controller.solvers[6].view_steps == []  # the last 0.4 s of a landing may fly blind
    # paper_horizon.yaml (blind_landing_s 0.8 s = its K_max dt) asks nothing: no such rows
    assert max(horizon_controller.solvers) == 10
    assert all(s.view_steps == [] for s in horizon_controller.solvers.values())
    assert horizon_controller.solvers[10].nw == view_controller.solvers[10].nw - 4


def test_the_marker_view_price_fades_out_near_the_platform(view_controller):
    terms = view_controller.terms
    d_off = view_controller.mpc.constraints.marker_view_until_m
    penalty = view_controller.mpc.weights.marker_view_penalty
    assert terms.weight_vector(d_off + 1.0)[29] == penalty
    assert terms.weight_vector(d_off + 0.1)[29] == pytest.approx(0.5 * penalty)
    assert 0.0 < terms.weight_vector(d_off - 0.1)[29] <= 1e-3 * penalty  # small, never free


@pytest.mark.parametrize("penalty, in_view", [(1e4, True), (1.0, False)])
def test_a_plan_keeps_every_marker_corner_in_the_image_before_the_blind_window(view_controller, penalty,
                                                                               in_view):
    """From 1.5 m behind, the fastest plan pitches the marker out of the top of the image by
    step 5; priced high enough, the soft constraint holds it margin pixels inside the edges."""
    ctrl = view_controller
    mpc0 = ctrl.mpc
    mpc = dataclasses.replace(mpc0, weights=dataclasses.replace(mpc0.weights, marker_view_penalty=penalty))
    ctrl.retune(mpc, ctrl.model.input_bounds)
    try:
        x_q, x_m, u_m = paper_like_start(ctrl)
        K = 10
        pred = predict_platform(x_m, u_m, ctrl.geometry, ctrl.dt, K, ctrl.c_land)
        d_init = float(np.linalg.norm(x_q[0:3] - pred.P_target[0]))
        sol = ctrl.solvers[K].solve(x_q, np.zeros(4), pred, d_init, np.zeros((K, 4)), max_iter=500)
        assert sol.usable
        cam, m = ctrl.model.camera, mpc.constraints.marker_margin_px
        inside = []
        for k in ctrl.solvers[K].view_steps:
            uv = _corner_pixels(ctrl, sol.X[k], pred, k)
            inside.append(bool(np.all((uv[:, 0] >= m - 0.5) & (uv[:, 0] <= cam.width - m + 0.5)
                                      & (uv[:, 1] >= m - 0.5) & (uv[:, 1] <= cam.height - m + 0.5))))
        assert all(inside) if in_view else not all(inside)
    finally:
        ctrl.retune(mpc0, ctrl.model.input_bounds)

def test_solving_the_candidates_on_threads_gives_the_same_plans(model_params, mpc_params):
    """Threads change when the candidates are solved, not what is chosen."""
    outputs = {}
    for threads in (1, 2):
        mpc = dataclasses.replace(mpc_params, solver=dataclasses.replace(mpc_params.solver, threads=threads))
        ctrl = NmpcController(model_params, mpc)
        x_q, x_m, u_m = paper_like_start(ctrl, behind=0.6, above=0.2)
        ctrl.reset(x_q, x_m, u_m, np.zeros(4))
        ctrl.K_mean = 5
        outputs[threads] = [ctrl.step(x_q, x_m, u_m) for _ in range(2)]
        ctrl.close()
    assert set(outputs[1][0].candidates) == {4, 5, 6}
    for a, b in zip(outputs[1], outputs[2]):
        assert a.candidates == b.candidates and a.K_opt == b.K_opt
        np.testing.assert_array_equal(a.u_q, b.u_q)


def test_with_a_command_latency_the_plan_starts_where_the_first_command_acts(model_params, mpc_params):
    """model.latency.command_s = tau: the command of the last period flies for tau more, so x_q(0)
    of the plan is the measured state carried tau ahead under it (checked against a fine RK4 of
    the model), and the command just sent becomes that last command for the next period."""
    tau = 0.03
    model = dataclasses.replace(model_params, latency=dataclasses.replace(model_params.latency, command_s=tau))
    ctrl = NmpcController(model, mpc_params)
    x_q, x_m, u_m = paper_like_start(ctrl, behind=1.0, above=0.3)
    ctrl.reset(x_q, x_m, u_m, np.zeros(4))
    u_prev, u_sent = np.array([-0.3, 0.1, 0.2, 0.5]), np.array([0.2, -0.1, -0.3, 0.0])
    ctrl.u_previous, ctrl.u_applied = u_prev.copy(), u_sent.copy()  # as the node sets them at a tick
    out = ctrl.step(x_q, x_m, u_m)
    fine = QuadrotorModel(ctrl.model.quadrotor, ctrl.model.low_level).step(x_q, u_prev, dt=tau, integrator="rk4",
                                                                          substeps=60)
    np.testing.assert_allclose(out.plan[0], fine, atol=1e-6)
    assert not np.allclose(out.plan[0], x_q, atol=1e-3)  # the drone moves 3 cm in those 30 ms
    np.testing.assert_array_equal(ctrl.u_previous, u_sent)
    np.testing.assert_array_equal(ctrl.u_applied, out.u_q)
    ctrl.close()
    # tau = 0: the plan starts at the measured state
    ctrl0 = NmpcController(model_params, mpc_params)
    ctrl0.reset(x_q, x_m, u_m, np.zeros(4))
    np.testing.assert_array_equal(ctrl0.step(x_q, x_m, u_m).plan[0], x_q)


def test_a_command_latency_of_a_whole_period_is_refused(model_params, mpc_params, controller):
    late = dataclasses.replace(model_params.latency, command_s=model_params.dt)
    with pytest.raises(ValueError, match="command_s.* shorter than the control period model.dt"):
        NmpcController(dataclasses.replace(model_params, latency=late), mpc_params)
    with pytest.raises(ValueError, match="command_s"):
        controller.retune(mpc_params, model_params.input_bounds, late)
    assert controller.model.latency.command_s == 0.0  # the refused value did not stick
    # a latency within the period is taken from the next step on; None keeps the one flying
    controller.retune(mpc_params, model_params.input_bounds, dataclasses.replace(late, command_s=0.02))
    controller.retune(mpc_params, model_params.input_bounds)
    assert controller.model.latency.command_s == 0.02
    controller.retune(mpc_params, model_params.input_bounds, model_params.latency)
    assert controller.model.latency.command_s == 0.0


def test_a_guess_starts_each_marker_view_slack_at_its_steps_largest_violation(view_controller):
    """The initial slacks, one CasADi call for all steps, equal max(0, max of the step's rows)."""
    ctrl = view_controller
    K = 10
    steps = ctrl.solvers[K].view_steps
    x_q, x_m, u_m = paper_like_start(ctrl)
    pred = predict_platform(x_m, u_m, ctrl.geometry, ctrl.dt, K, ctrl.c_land)
    X = np.tile(x_q, (K + 1, 1))
    X[:, 7] = np.radians(np.linspace(-30.0, 30.0, K + 1))  # pitched from nose-up to nose-down
    wv = ctrl.terms.weight_vector(1.5)
    got = np.asarray(ctrl.terms.view_slack_function(len(steps))(X[steps].T, pred.table[steps].T, wv)).ravel()
    want = [max(0.0, float(np.max(np.asarray(ctrl.terms.marker_view(X[k], pred.table[k], wv))))) for k in steps]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert min(want) == 0.0 < max(want)  # some steps see the whole marker, some do not
