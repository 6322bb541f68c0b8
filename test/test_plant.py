"""The simulated plant: mismatched quadrotor, steady start, robot trajectory, contact and its judgement."""

import copy
import math

import numpy as np
import pytest

from uav_landing.geometry import euler_to_R
from uav_landing.models import MobileRobotModel, QuadrotorModel
from uav_landing.params import SuperellipsoidParams, load_sim_params
from uav_landing.sim.plant import (GaussMarkovGust, Plant, compiled_quad_step, compiled_robot_step, contact_point,
                                   motors_off, true_quadrotor)
from uav_landing.sim.scenario import ScenarioError, load_scenario, parse_scenario

from conftest import CONFIG

G = 9.81
C = 0.075  # the superellipsoid's c: a level drone's centre sits this high above the plane it touches
FLAT = {
    "name": "test", "duration_s": 5.0, "seed": 0,
    "ground": {"slope_deg": 0.0, "slope_heading_deg": 0.0},
    "platform": {"size_m": [1.0, 0.7], "tilt_deg": 0.0, "tilt_axis": "pitch", "offset_m": [0.0, 0.0, 0.45],
                 "marker": {"dictionary": "DICT_4X4_50", "id": 0, "size_m": 0.3}},
    "robot": {"trajectory": [{"v_mps": 0.0, "omega_radps": 0.0, "duration_s": 1.0}]},
    "quad": {"start_relative_m": [0.0, 0.0, 1.0], "start_velocity_mps": [0.0, 0.0, 0.0], "start_yaw_deg": 0.0},
    "disturbances": {"wind_mps": [0.0, 0.0, 0.0]},
}


def scenario(**edits):
    """FLAT with edits given as section=dict (merged) or key=value."""
    doc = copy.deepcopy(FLAT)
    for key, value in edits.items():
        if isinstance(value, dict):
            doc[key].update(value)
        else:
            doc[key] = value
    return parse_scenario(doc, "test")


@pytest.fixture(scope="module")
def sim_params():
    return load_sim_params([CONFIG / "ardrone_pioneer.yaml", CONFIG / "sim.yaml"])


def fall(h, k):
    """Time and speed after falling h from rest against linear drag k = d/m: v = (g/k)(1 - e^-kt)."""
    lo, hi = 0.0, 2.0
    for _ in range(60):  # bisection on the distance fallen, (g/k) t - (g/k^2)(1 - e^-kt)
        T = (lo + hi) / 2
        lo, hi = (T, hi) if G / k * T - G / k**2 * (1.0 - math.exp(-k * T)) < h else (lo, T)
    return T, G / k * (1.0 - math.exp(-k * T))


def fly(plant, t_max=10.0):
    """Step until an outcome (or t_max); the outcome."""
    while plant.t < t_max:
        outcome = plant.step()
        if outcome is not None:
            return outcome
    raise AssertionError(f"no outcome within {t_max} s")


def test_plant_parameters_are_the_mismatched_ones(model_params, sim_params):
    quad = true_quadrotor(model_params, sim_params)
    m, b, g = sim_params.mismatch, model_params.quadrotor, model_params.low_level
    assert quad.body.mass == pytest.approx(b.mass * m.mass_scale)
    assert (quad.body.Ixx, quad.body.Iyy, quad.body.Izz) == pytest.approx(
        (b.Ixx * m.inertia_scale, b.Iyy * m.inertia_scale, b.Izz * m.inertia_scale))
    assert quad.body.drag_linear == pytest.approx([d * m.drag_scale for d in b.drag_linear])
    assert quad.body.drag_angular == pytest.approx([d * m.drag_scale for d in b.drag_angular])
    names = ("K_zdot", "K_phi", "K_p", "K_theta", "K_q", "K_r")
    for name, scale in zip(names, m.gain_scale):
        assert getattr(quad.gains, name) == pytest.approx(getattr(g, name) * scale)
    # and every one of them really differs from the controller's model
    nominal = QuadrotorModel.from_params(model_params)
    for name in names:
        assert getattr(quad.gains, name) != getattr(nominal.gains, name), name
    for name in ("mass", "Ixx", "Iyy", "Izz", "drag_linear", "drag_angular"):
        assert getattr(quad.body, name) != getattr(nominal.body, name), name
    assert (quad.dt, quad.integrator, quad.substeps) == (1.0 / sim_params.rate_hz, "rk4", 1)


@pytest.mark.parametrize("off", [False, True], ids=["motors on", "motors off"])
def test_the_compiled_steps_are_the_models_numpy_steps(model_params, sim_params, rng, off):
    """What the plant integrates is the models' own steps, whatever the state, command and wind."""
    quad = true_quadrotor(model_params, sim_params)
    quad = motors_off(quad) if off else quad
    step, robot_step = compiled_quad_step(quad), compiled_robot_step()
    for _ in range(20):
        x = np.concatenate([rng.normal(0, 1, 3), rng.normal(0, 1, 3), rng.normal(0, 0.4, 3), rng.normal(0, 1, 3)])
        u, wind = rng.uniform(-1, 1, 4), rng.normal(0, 1, 3)
        np.testing.assert_allclose(step.evaluate(x, u, wind), quad.step(x, u, wind=wind), rtol=1e-13, atol=1e-13)
        # the robot: turning, and straight (omega = 0 takes the arc's small-angle branch)
        u_m, dt = np.array([rng.normal(0.3, 0.2), rng.choice([0.0, rng.normal(0, 0.5)])]), rng.uniform(1e-4, 0.1)
        np.testing.assert_allclose(robot_step.evaluate(x, u_m, dt), MobileRobotModel.step(x, u_m, dt), rtol=1e-13,
                                   atol=1e-13)


@pytest.mark.parametrize("case", ["paper", "steep", "turning", "climb", "sideways"])
def test_the_start_is_steady_flight(model_params, sim_params, case):
    if case in ("climb", "sideways"):
        v = [0.2, 0.0, 0.3] if case == "climb" else [0.1, -0.4, 0.0]
        s = scenario(quad={"start_velocity_mps": v, "start_yaw_deg": 30.0},
                     disturbances={"wind_mps": [0.5, 0.3, 0.0]})
    else:
        s = load_scenario(CONFIG / "scenarios" / f"{case}.yaml")
    plant = Plant(s, model_params, sim_params)
    x_q, u = plant.initial.x_q, plant.initial.u_trim
    xdot = plant.quad.xdot(x_q, u, plant.wind())
    np.testing.assert_allclose(xdot[3:], 0.0, atol=1e-9)  # no acceleration, no rotation
    assert u[3] == 0.0 and (u[1], u[2]) == (x_q[6], x_q[7])  # the attitude loop holds the trim attitude
    # zdot_des is the vertical velocity but for the vertical share of the drag, which the
    # proportional speed loop holds with an error: mm/s when flying level, more when climbing
    if case == "climb":
        assert x_q[5] < u[0] < x_q[5] + 0.1
    else:
        assert abs(u[0] - x_q[5]) < 5e-3
    if s.disturbances.gust_std_mps == 0:  # and the integrated plant keeps it for 0.5 s
        v0 = x_q[3:6].copy()
        for _ in range(250):
            plant.step()
        np.testing.assert_allclose(plant.x_q[3:6], v0, atol=1e-9)


def test_level_trim_pitch_is_the_hand_formula(model_params, sim_params):
    """Level at v along x, pitch theta: thrust F along body z, drag -d_u v_x' and -d_w v_z' along the body axes.

    With v' = (v cos, 0, v sin): horizontally F sin = v (d_u cos^2 + d_w sin^2), vertically
    F cos = m g + v sin cos (d_w - d_u); eliminating F leaves m g tan(theta) = d_u v exactly.
    """
    v = 0.4
    plant = Plant(scenario(quad={"start_velocity_mps": [v, 0.0, 0.0]}), model_params, sim_params)
    b = plant.quad.body
    theta = plant.initial.x_q[7]
    assert math.tan(theta) == pytest.approx(b.drag_linear[0] * v / (b.mass * G), rel=1e-9)
    assert theta > 0  # nose down to fly forward


def test_the_start_is_placed_about_the_platform_in_the_robots_heading_frame(model_params, sim_params):
    s = scenario(ground={"slope_deg": 10.0, "slope_heading_deg": 40.0},
                 quad={"start_relative_m": [-1.0, 0.5, 0.3], "start_velocity_mps": [0.2, 0.0, 0.0],
                       "start_yaw_deg": 20.0})
    plant = Plant(s, model_params, sim_params)
    psi = plant.x_m[8]
    assert psi != 0.0  # on this slope the robot's heading is +x projected into the plane
    c, s_ = math.cos(psi), math.sin(psi)
    P_p = plant.platform_pose()[0]
    np.testing.assert_allclose(plant.x_q[0:3] - P_p, [-1.0 * c - 0.5 * s_, -1.0 * s_ + 0.5 * c, 0.3], atol=1e-12)
    np.testing.assert_allclose(plant.x_q[3:6], [0.2 * c, 0.2 * s_, 0.0], atol=1e-12)
    assert plant.x_q[8] == pytest.approx(psi + math.radians(20.0))


def test_a_start_that_needs_more_than_the_input_bounds_is_refused(model_params, sim_params):
    s = scenario(quad={"start_velocity_mps": [5.0, 0.0, 0.0]}, disturbances={"wind_mps": [-10.0, 0.0, 0.0]})
    with pytest.raises(ScenarioError, match="quad.start_velocity_mps"):
        Plant(s, model_params, sim_params)


def test_the_robot_follows_its_trajectory_to_the_closed_form_arc_end(model_params, sim_params):
    # segment ends that fall between physics steps: the plant splits the step there
    t1, t2, v, w = 1.0007, 2.0003, 0.3, 0.5
    s = scenario(robot={"trajectory": [{"v_mps": v, "omega_radps": 0.0, "duration_s": t1},
                                       {"v_mps": v, "omega_radps": w, "duration_s": t2},
                                       {"v_mps": 0.0, "omega_radps": 0.0, "duration_s": 1.0}]},
                 quad={"start_relative_m": [0.0, 0.0, 1.5]})
    plant = Plant(s, model_params, sim_params)
    while plant.t < 3.5 - 1e-9:
        assert plant.step() is None
    R, a = v / w, w * t2
    expected = [v * t1 + R * math.sin(a), R * (1.0 - math.cos(a)), 0.0]
    np.testing.assert_allclose(plant.x_m[0:3], expected, atol=1e-12)
    assert plant.x_m[8] == pytest.approx(a, abs=1e-12)
    np.testing.assert_allclose(plant.u_m, [0.0, 0.0])  # the last segment holds


def test_on_a_slope_the_robot_stays_on_the_ground_plane(model_params, sim_params):
    s = scenario(ground={"slope_deg": 13.0, "slope_heading_deg": 60.0},
                 robot={"trajectory": [{"v_mps": 0.3, "omega_radps": 0.4, "duration_s": 2.0}]},
                 quad={"start_relative_m": [0.0, 0.0, 1.5]})
    plant = Plant(s, model_params, sim_params)
    n = s.ground_normal()
    for _ in range(1000):
        plant.step()
        assert abs(plant.x_m[0:3] @ n) < 1e-9
    assert np.linalg.norm(plant.x_m[0:3]) > 0.5
    np.testing.assert_allclose(euler_to_R(plant.x_m[6:9])[:, 2], n, atol=1e-9)


def surface_points(r, nu, n=300):
    """Dense superellipsoid surface samples (signed-power parametrisation)."""
    e = 1.0 / nu
    eta = np.linspace(-np.pi / 2, np.pi / 2, n)[:, None]
    om = np.linspace(-np.pi, np.pi, 2 * n)[None, :]
    spow = lambda t: np.sign(t) * np.abs(t) ** e  # noqa: E731
    return np.stack([(r[0] * spow(np.cos(eta)) * spow(np.cos(om))).ravel(),
                     (r[1] * spow(np.cos(eta)) * spow(np.sin(om))).ravel(),
                     (r[2] * spow(np.sin(eta)) * np.ones_like(om)).ravel()], axis=1)


@pytest.mark.parametrize("nu", [1, 2, 3])
def test_contact_point_is_the_deepest_surface_point_towards_the_plane(rng, nu):
    radii = (0.25, 0.2, 0.075)
    se = SuperellipsoidParams(nu=nu, a=radii[0], b=radii[1], c=radii[2])
    pts = surface_points(radii, nu)
    for _ in range(8):
        x_q = np.zeros(12)
        x_q[0:3] = rng.normal(size=3)
        x_q[6:9] = rng.uniform(-0.8, 0.8, 3)
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        R_q = euler_to_R(x_q[6:9])
        P_c = contact_point(x_q, n, se)
        y = R_q.T @ (P_c - x_q[0:3])
        assert np.sum(np.abs(y / radii) ** (2 * nu)) == pytest.approx(1.0, abs=1e-9)  # on the surface
        world = x_q[0:3] + pts @ R_q.T
        depth = world @ n
        best = world[np.argmin(depth)]
        assert P_c @ n <= depth.min() + 1e-12  # no sample lies deeper
        assert depth.min() - P_c @ n < 2e-4
        assert np.linalg.norm(best - P_c) < 0.03 * max(radii) * nu  # and it is the same point


@pytest.mark.parametrize("h, kind", [(0.02, "landed"), (0.05, "crashed")])
def test_motors_off_drop_lands_at_the_free_fall_time_and_is_judged_by_speed(model_params, sim_params, h, kind):
    plant = Plant(scenario(quad={"start_relative_m": [0.0, 0.0, C + h]}), model_params, sim_params)
    plant.cut_motors(0.0)
    o = fly(plant)
    step = 1.0 / sim_params.rate_hz
    k = plant.quad.body.drag_linear[2] / plant.quad.body.mass  # the plant's vertical drag
    T, v_T = fall(h, k)
    assert T <= o.time_s <= T + step + 1e-6  # the first step past the plane judges
    assert v_T <= o.contact.relative_speed <= v_T + G * step
    # the drag is small (k T / 6 < 2 % longer, k T / 2 < 4 % slower): free fall within one step
    T_ff, v_ff = math.sqrt(2 * h / G), math.sqrt(2 * G * h)
    assert T_ff <= o.time_s <= 1.02 * T_ff + step
    assert 0.96 * v_ff <= o.contact.relative_speed <= v_ff + G * step
    assert o.kind == kind
    if kind == "crashed":  # 0.99 m/s > 0.75 m/s
        assert "contact speed" in o.reason and "shrunk" not in o.reason and "tilt" not in o.reason
    np.testing.assert_allclose(o.contact.point_platform, 0.0, atol=1e-9)
    assert o.contact.tilt_deg == pytest.approx(0.0, abs=1e-9)


def test_contact_speed_is_relative_to_the_platforms_material_point(model_params, sim_params):
    """The robot turns on the spot at 1 rad/s; a drone at rest drops 2 cm onto a point 0.3 m from
    the axis, which moves at omega r = 0.3 m/s: the contact speed is hypot(v_fall, 0.3)."""
    w, r, h = 1.0, 0.3, 0.02
    s = scenario(robot={"trajectory": [{"v_mps": 0.0, "omega_radps": w, "duration_s": 1.0}]},
                 quad={"start_relative_m": [r, 0.0, C + h]})
    plant = Plant(s, model_params, sim_params)
    plant.cut_motors(0.0)
    o = fly(plant)
    _, v_T = fall(h, plant.quad.body.drag_linear[2] / plant.quad.body.mass)
    assert o.kind == "landed"
    assert math.hypot(v_T, w * r) <= o.contact.relative_speed <= math.hypot(v_T + G / sim_params.rate_hz, w * r)
    # the platform turned by w t under the drone: the contact point sits at -w t in its frame
    a = w * o.time_s
    np.testing.assert_allclose(o.contact.point_platform, [r * math.cos(a), -r * math.sin(a)], atol=1e-9)


@pytest.mark.parametrize("x, kind", [(0.43, "landed"), (0.47, "crashed"), (-0.47, "crashed")])
def test_contact_outside_the_shrunk_rectangle_crashes(model_params, sim_params, x, kind):
    # 1 cm drops (0.44 m/s) 7 cm and 3 cm from the front/back edge; the margin is 5 cm
    plant = Plant(scenario(quad={"start_relative_m": [x, 0.0, C + 0.01]}), model_params, sim_params)
    plant.cut_motors(0.0)
    o = fly(plant)
    assert o.kind == kind
    assert o.contact.point_platform[0] == pytest.approx(x, abs=1e-9)
    if kind == "crashed":
        assert "shrunk by 0.05 m" in o.reason and "speed" not in o.reason


def test_crossing_the_plane_beside_the_platform_is_no_contact_and_the_ground_crashes(model_params, sim_params):
    # 0.8 m left of the centre: the rotors (a = 0.25) stay clear of the 0.35 m half width
    plant = Plant(scenario(quad={"start_relative_m": [0.0, 0.8, 0.1]}), model_params, sim_params)
    plant.cut_motors(0.0)
    o = fly(plant)
    assert o.kind == "crashed" and o.reason == "hit the ground"
    T, _ = fall(0.45 + 0.1 - C, plant.quad.body.drag_linear[2] / plant.quad.body.mass)  # to z = c
    assert T <= o.time_s <= T + 1.0 / sim_params.rate_hz + 1e-6


def test_flying_under_the_platform_plane_into_its_footprint_crashes(model_params, sim_params):
    # 15 cm below the platform level, 0.9 m behind its centre, flying at it at 1 m/s
    plant = Plant(scenario(quad={"start_relative_m": [-0.9, 0.0, -0.15], "start_velocity_mps": [1.0, 0.0, 0.0]}),
                  model_params, sim_params)
    o = fly(plant)
    assert o.kind == "crashed" and "under the platform" in o.reason
    assert o.time_s == pytest.approx(0.4, abs=2.0 / sim_params.rate_hz)  # the back edge is 0.4 m away


def test_tipping_over_crashes(model_params, sim_params):
    plant = Plant(scenario(), model_params, sim_params)
    plant.send(np.array([0.0, 1.45, 0.0, 0.0]), 0.0)  # 83 deg roll command
    o = fly(plant, 2.0)
    assert o.kind == "crashed" and o.reason.startswith("tipped over")


def test_below_the_tilted_planes_extension_in_front_is_no_contact_until_the_timeout(model_params, sim_params):
    # the 30 deg platform's plane rises ahead: 1.5 m in front it is 0.87 m above the centre, the drone at 0.3
    s = scenario(platform={"tilt_deg": 30.0}, quad={"start_relative_m": [1.5, 0.0, 0.3]}, duration_s=0.5)
    plant = Plant(s, model_params, sim_params)
    assert plant.lambda_platform() > 0  # "past" the infinite plane...
    o = fly(plant)
    assert o.kind == "timeout" and o.time_s == pytest.approx(0.5)  # ...but nowhere near the platform
    assert o.contact is None


def test_latency_delays_the_effect_of_a_command(model_params, sim_params):
    def climb(latency):
        plant = Plant(scenario(disturbances={"wind_mps": [0, 0, 0], "latency_s": latency}), model_params, sim_params)
        plant.send(np.array([0.5, 0.0, 0.0, 0.0]), 0.0)
        zs = [plant.x_q[2]]
        for _ in range(200):
            plant.step()
            zs.append(plant.x_q[2])
        return np.array(zs)

    z0, z_late = climb(0.0), climb(0.1)
    assert z0[10] > z0[0] + 1e-5  # without latency it climbs at once
    np.testing.assert_array_equal(z_late[:51], z_late[0])  # hover holds for 0.1 s = 50 steps
    np.testing.assert_allclose(z_late[50:], z0[:151], atol=1e-12)  # then the same climb, 0.1 s late


def test_a_command_can_carry_its_own_latency_and_never_overtakes_an_earlier_one(model_params, sim_params):
    """What sim_plant does with model.latency.command_s and its jitter: the latency per command,
    in place of the scenario's; a command held up longer holds back the ones sent after it."""
    plant = Plant(scenario(disturbances={"wind_mps": [0, 0, 0], "latency_s": 0.1}), model_params, sim_params)
    trim = plant.u_applied.copy()
    a, b, c = (np.array([z, 0.0, 0.0, 0.0]) for z in (0.1, 0.2, 0.3))
    plant.send(a, 0.0, 0.03)  # step 15
    plant.send(b, 0.002, 0.01)  # due at step 6, before a: it waits for a, at step 15
    plant.send(c, 0.004, 0.05)  # step 27
    applied = []
    for _ in range(30):
        applied.append(plant.u_applied.copy())
        plant.step()
    np.testing.assert_array_equal(plant.u_applied, c)
    np.testing.assert_array_equal(applied[:16], np.tile(trim, (16, 1)))  # the trim flies steps 0-14
    np.testing.assert_array_equal(applied[16], b)  # a and b both fell due at step 15: b, sent later, wins
    np.testing.assert_array_equal(applied[27], b)
    np.testing.assert_array_equal(applied[28], c)
    plant.cut_motors(plant.t_scenario, 0.0)
    plant.step()
    assert not plant.motors_on and plant.motors_off_time == pytest.approx(30 * plant.h)
    with pytest.raises(ValueError, match="finite and >= 0"):
        Plant(scenario(), model_params, sim_params).send(a, 0.0, -0.01)


def test_motors_off_is_free_fall_with_drag(model_params, sim_params):
    quad = true_quadrotor(model_params, sim_params)
    off = motors_off(quad)
    x = np.zeros(12)
    x[3:6] = [0.5, 0.0, -1.0]
    x[6:9] = [0.2, -0.1, 0.3]
    x[9:12] = [0.4, -0.2, 0.1]
    xdot = off.xdot(x, np.array([1.0, 0.3, 0.3, 1.0]))  # whatever the command
    R = euler_to_R(x[6:9])
    b = quad.body
    np.testing.assert_allclose(xdot[3:6], [0, 0, -G] - R @ (np.array(b.drag_linear) * (R.T @ x[3:6])) / b.mass,
                               atol=1e-12)
    # no torque: only drag and the gyroscopic term act on the rates
    p, q, r = x[9:12]
    np.testing.assert_allclose(xdot[9] * b.Ixx, -b.drag_angular[0] * p - (b.Izz - b.Iyy) * q * r, atol=1e-12)


def test_gusts_are_gauss_markov_with_the_stated_std_and_time_constant():
    std, tau, h = 0.3, 1.0, 0.02
    gust = GaussMarkovGust(std, tau, h, np.random.default_rng(7))
    g = np.array([gust.step() for _ in range(25000)])  # 500 s, 500 time constants per axis
    assert g.std(axis=0) == pytest.approx([std] * 3, rel=0.1)
    lag = int(tau / h)
    rho = np.mean([np.corrcoef(g[:-lag, i], g[lag:, i])[0, 1] for i in range(3)])
    assert rho == pytest.approx(math.exp(-1.0), abs=0.08)  # correlation e^-1 after one time constant
    again = GaussMarkovGust(std, tau, h, np.random.default_rng(7))
    np.testing.assert_array_equal([again.step() for _ in range(5)], g[:5])  # seeded


def test_the_plant_flies_in_wind_plus_gust(model_params, sim_params):
    s = scenario(disturbances={"wind_mps": [1.0, 0.0, 0.0], "gust_std_mps": 0.2})
    a, b = Plant(s, model_params, sim_params), Plant(s, model_params, sim_params)
    for _ in range(100):
        a.step()
        b.step()
    assert np.linalg.norm(a.gust.value) > 0
    np.testing.assert_allclose(a.wind(), [1.0, 0.0, 0.0] + a.gust.value)
    np.testing.assert_array_equal(a.x_q, b.x_q)  # same seed, same flight
