"""The closed-loop runner, its metrics, and the uav-landing-sim command, flown with a scripted test double."""

import copy
import json
import math

import numpy as np
import pytest

from uav_landing.control import ControlOutput, contact_after_plan
from uav_landing.params import load_sim_params
from uav_landing.sim.cli import format_summary, main, plot_flight
from uav_landing.sim.closed_loop import controller_model, run
from uav_landing.sim.scenario import parse_scenario

from conftest import CONFIG
from test_plant import FLAT, G, fall

C = 0.075
HOVER = [0.0, 0.0, 0.0, 0.0]


class Scripted:
    """Test double of a LandingController: ``script(self, k) -> (u_q, K_opt)``; it records every call."""

    def __init__(self, script, dt=0.08):
        self.dt, self.script = dt, script
        self.resets, self.calls = [], []

    def reset(self, x_q, x_m, u_m, u_applied):
        self.resets.append((x_q.copy(), x_m.copy(), u_m.copy(), u_applied.copy()))

    def step(self, x_q, x_m, u_m):
        k = len(self.calls)
        self.calls.append((x_q.copy(), x_m.copy(), u_m.copy()))
        u, K = self.script(self, k)
        return ControlOutput(u_q=np.array(u, dtype=float), K_opt=K, status="ok", solve_ms=float(k))


def scenario(quad=None, robot_v=0.0, **top):
    doc = copy.deepcopy(FLAT)
    doc["quad"].update(quad or {})
    doc["robot"]["trajectory"][0]["v_mps"] = robot_v
    doc.update(top)
    return parse_scenario(doc, "test")


@pytest.fixture(scope="module")
def sim_params():
    return load_sim_params([CONFIG / "ardrone_pioneer.yaml", CONFIG / "sim.yaml"])


def vertical_drag(model_params, sim_params):
    """The plant's d_w / m."""
    q, m = model_params.quadrotor, sim_params.mismatch
    return q.drag_linear[2] * m.drag_scale / (q.mass * m.mass_scale)


def test_timing_follows_the_controller_interface(model_params, sim_params):
    commands = [[0.1, 0.0, 0.0, 0.0], [0.2, 0.0, 0.0, 0.0], [0.3, 0.0, 0.0, 0.0], [0.4, 0.0, 0.0, 0.0]]
    ctrl = Scripted(lambda self, k: (commands[k], 5))
    s = scenario(quad={"start_velocity_mps": [0.3, 0.0, 0.0]}, duration_s=0.32)
    r = run(s, model_params, sim_params, ctrl)
    assert r.outcome.kind == "timeout" and r.outcome.time_s == pytest.approx(0.32)
    # reset once, before the flight, with the start and the trim command the drone is flying
    (x_q0, x_m0, u_m0, u_trim), = ctrl.resets
    np.testing.assert_array_equal(x_q0, r.steps.x_q[0])
    assert u_trim[2] > 0 and np.array_equal(u_trim, r.steps.u_applied[0])
    # the controller sees the true state at t_k = k dt (steps are logged at every physics step)
    assert len(ctrl.calls) == 4 and np.allclose(r.periods.t, [0.0, 0.08, 0.16, 0.24])
    for k, (x_q, x_m, u_m) in enumerate(ctrl.calls):
        np.testing.assert_array_equal(x_q, r.steps.x_q[40 * k])
        np.testing.assert_array_equal(x_m, r.steps.x_m[40 * k])
        np.testing.assert_array_equal(u_m, [0.0, 0.0])  # the robot stands still in this scenario
    # during [t_k, t_k+1) the plant flies the command returned at k - 1 (the trim at k = 0)
    u = r.steps.u_applied  # row i: the command of the step that ended at i / 500 s
    np.testing.assert_array_equal(u[1:41], np.tile(u_trim, (40, 1)))
    for k in (1, 2, 3):
        np.testing.assert_array_equal(u[40 * k + 1:40 * k + 41], np.tile(commands[k - 1], (40, 1)))


@pytest.mark.parametrize("latency", [0.0, 0.05])
def test_k_opt_zero_cuts_the_motors_at_t_k_and_ends_the_calls(model_params, sim_params, latency):
    ctrl = Scripted(lambda self, k: (HOVER, 0 if k == 3 else 4))
    s = scenario(quad={"start_relative_m": [0.0, 0.0, 1.0]},
                 disturbances={"wind_mps": [0, 0, 0], "latency_s": latency})
    r = run(s, model_params, sim_params, ctrl)
    assert len(ctrl.calls) == 4  # the manoeuvre is complete: no more calls
    t_off = 3 * 0.08 + latency
    assert r.motors_off_time_s == pytest.approx(t_off)
    off = np.isnan(r.steps.u_applied[:, 0])
    assert not off[r.steps.t <= t_off + 1e-9].any() and off[r.steps.t > t_off + 1e-9].all()
    # a 0.925 m drop onto the platform: 4.2 m/s
    T, _ = fall(1.0 - C, vertical_drag(model_params, sim_params))
    assert r.outcome.kind == "crashed" and "contact speed" in r.outcome.reason
    assert r.outcome.time_s == pytest.approx(t_off + T, abs=2.5e-3)
    assert list(r.periods.controller_called) == [True] * 4 + [False] * (len(r.periods.t) - 4)
    assert r.metrics()["horizons"] == [4, 4, 4, 0]



def test_biased_feedback_moves_the_seen_drone_along_the_platform_normal(model_params, sim_params):
    """What bench_sensitivity.py flies: the controller sees the drone b further from the (tilted,
    moving) plane and approaching v_b slower; so its lambda_qp is exactly b less than the truth."""
    from uav_landing.collision import lambda_qp
    from uav_landing.models import PlatformGeometry
    from uav_landing.sim.feedback import BiasedFeedback

    b, v_b = 0.012, 0.05
    s = scenario(quad={"start_relative_m": [-0.6, 0.0, 0.5]}, robot_v=0.3,
                 ground={"slope_deg": 13.0, "slope_heading_deg": 0.0}, duration_s=0.24)
    mp = s.model_params(model_params)
    geometry = PlatformGeometry.from_params(mp.platform)
    inner = Scripted(lambda self, k: (HOVER, 5))
    r = run(s, model_params, sim_params, BiasedFeedback(inner, geometry, b, v_b))
    assert len(inner.calls) == 3 and len(inner.resets) == 1
    se = mp.superellipsoid
    for k, (x_seen, x_m, u_m) in enumerate(inner.calls):
        x_true = r.steps.x_q[40 * k]
        np.testing.assert_array_equal(x_m, r.steps.x_m[40 * k])  # the robot passes unchanged
        np.testing.assert_array_equal(u_m, r.periods.u_m[k])
        P_p, R_p = geometry.pose(x_m)
        n = R_p[:, 2]
        np.testing.assert_allclose(x_seen[0:3] - x_true[0:3], b * n, atol=1e-12)
        np.testing.assert_allclose(x_seen[3:6] - x_true[3:6], v_b * n, atol=1e-12)
        np.testing.assert_array_equal(x_seen[6:12], x_true[6:12])
        assert lambda_qp(x_seen, P_p, n, se) == pytest.approx(lambda_qp(x_true, P_p, n, se) - b, abs=1e-12)
        # the approach speed along the normal it sees is v_b less than the true one
        V_p, _ = geometry.velocity(x_m)
        assert -(x_seen[3:6] - V_p) @ n == pytest.approx(-(x_true[3:6] - V_p) @ n - v_b, abs=1e-12)
    x_seen0 = inner.resets[0][0]
    np.testing.assert_allclose(x_seen0[0:3] - r.steps.x_q[0][0:3], b * geometry.normal(r.steps.x_m[0]), atol=1e-12)
    with pytest.raises(ValueError, match="finite"):
        BiasedFeedback(inner, geometry, float("nan"))


def test_a_non_finite_command_is_refused(model_params, sim_params):
    ctrl = Scripted(lambda self, k: ([0.0, float("nan"), 0.0, 0.0] if k == 2 else HOVER, 5))
    with pytest.raises(ValueError, match="controller returned"):
        run(scenario(), model_params, sim_params, ctrl)


def test_metrics_of_a_scripted_landing_are_the_hand_computed_ones(model_params, sim_params):
    """The robot reverses at 0.25 m/s under a drone hovering 2 cm above the platform level, 0.8 m behind
    its centre; at t = 3.2 s the centre is under the drone and the script cuts the motors."""
    v, h, k_cut = 0.25, 0.02, 40
    ctrl = Scripted(lambda self, k: (HOVER, 0 if k == k_cut else 5))
    s = scenario(quad={"start_relative_m": [-0.8, 0.0, C + h]}, robot_v=-v)
    r = run(s, model_params, sim_params, ctrl, record_every=10)
    m = r.metrics()
    step = 1 / sim_params.rate_hz
    T, v_T = fall(h, vertical_drag(model_params, sim_params))
    t_cut = k_cut * 0.08
    assert m["outcome"] == "landed" and m["landed"] and m["crash_reason"] is None
    assert m["motors_off_time_s"] == pytest.approx(t_cut)
    t_td = m["touchdown_time_s"]
    assert t_cut + T <= t_td <= t_cut + T + step + 1e-9
    # the quad falls straight down; the platform moves -v under it: relative (v, 0, -v_z)
    assert m["velocity_error_mps"] == pytest.approx(math.hypot(v, v_T), abs=G * step)
    dx = v * (t_td - t_cut)  # how far the platform moved during the fall
    assert m["contact_point_platform_m"] == pytest.approx([dx, 0.0], abs=1e-9)
    assert m["position_error_m"] == pytest.approx(dx, abs=(v_T + G * step) * step)  # + the step's depth
    assert m["attitude_error_deg"] == pytest.approx(0.0, abs=1e-9)
    assert m["tilt_error_deg"] == pytest.approx(0.0, abs=1e-9)
    assert -(v_T + G * step) * step <= m["min_clearance_m"] <= 0.0
    assert m["input_bound_max"] == 0.0
    # the marker: the camera is 0.21 m ahead of the centre, level, 0.095 m above the marker; its
    # near right corner (0.15 m right) leaves the image's right edge (u = 640) when its distance
    # d = 0.8 - 0.21 - 0.15 - v t drops below 0.15 fx / (640 - cx) = 0.277 m: after t = 0.652 s,
    # i.e. periods 0..8 are in view, out of the 41 periods k = 0..40
    cam = model_params.camera
    d_min = 0.15 * cam.fx / (cam.width - cam.cx)
    assert d_min > (C + h) * cam.fy / (cam.height - cam.cy)  # the bottom edge is not the limit
    assert (0.8 - 0.21 - 0.15 - d_min) / v == pytest.approx(0.652, abs=1e-3)
    assert m["periods"] == 41
    assert m["marker_in_view_fraction"] == pytest.approx(9 / 41)
    assert m["marker_lost_before_touchdown_s"] == pytest.approx(t_td - 8 * 0.08)
    # the plan put the contact at its K_opt = 0 period, the cut: it came after the fall
    assert m["contact_after_plan_s"] == pytest.approx(t_td - t_cut)
    assert T <= m["contact_after_plan_s"] <= T + step + 1e-9
    assert m["solve_ms"] == {"median": 20.0, "p95": 38.0, "max": 40.0}  # the double reports k ms
    assert m["horizons"] == [5] * 40 + [0]
    assert m["ignored_disturbances"] == []
    json.loads(json.dumps(m))  # plain JSON
    # logs: every 10th physics step and the last
    assert np.allclose(np.diff(r.steps.t[:-1]), 10 * step) and r.steps.t[-1] == pytest.approx(t_td)
    assert r.periods.marker_visible.shape == (41, 4) and r.periods.K_opt.tolist() == m["horizons"]


def test_input_bound_use_is_the_largest_ratio_of_any_command(model_params, sim_params):
    u_B = np.array(model_params.input_bounds.u_B)
    script = {0: [0.2, -0.1, 0.05, 0.3], 1: [-0.25, 0.0, 0.0, 0.0]}
    ctrl = Scripted(lambda self, k: (script.get(k, HOVER), 5))
    m = run(scenario(duration_s=0.3), model_params, sim_params, ctrl).metrics()
    assert m["input_bound_max"] == pytest.approx(0.1 / u_B[1])  # roll 0.1 of 0.35 beats zdot 0.25 of 1 m/s
    assert m["outcome"] == "timeout" and m["touchdown_time_s"] is None and m["position_error_m"] is None
    assert m["marker_lost_before_touchdown_s"] is None and m["contact_after_plan_s"] is None
    json.loads(json.dumps(m))


def test_contact_after_plan_is_measured_from_the_first_k_opt_zero_else_the_last_plan():
    dt = 0.08
    # no K_opt = 0 yet: the last period's plan put the contact K_opt periods on (0.16 + 0.08)
    assert contact_after_plan([(0.0, 3), (0.08, 2), (0.16, 1)], 0.25, dt) == pytest.approx(0.01)
    assert contact_after_plan([(0.0, 3), (0.08, 2), (0.16, 1)], 0.20, dt) == pytest.approx(-0.04)
    # after K_opt = 0 the touchdown hold's periods say 0 too: the first one is the plan's contact
    ticks = [(0.0, 2), (0.08, 1), (0.16, 0), (0.24, 0), (0.32, 0)]
    assert contact_after_plan(ticks, 0.27, dt) == pytest.approx(0.11)
    # periods after the contact do not count; none before it: nothing to compare with
    assert contact_after_plan([(0.0, 2), (0.08, 5)], 0.05, dt) == pytest.approx(0.05 - 0.16)
    assert contact_after_plan([(0.1, 2)], 0.05, dt) is None


def test_summary_is_readable(model_params, sim_params):
    ctrl = Scripted(lambda self, k: (HOVER, 0 if k == 3 else 10 - k))
    doc_s = scenario(quad={"start_relative_m": [0.0, 0.0, C + 0.05]},
                     disturbances={"wind_mps": [0, 0, 0], "sensor_noise": "nominal"})
    m = run(doc_s, model_params, sim_params, ctrl).metrics()
    text = format_summary(m)
    assert "CRASHED at 0.34 s (contact speed 0.9" in text
    assert "K_opt         10 9 8 0" in text
    assert "perfect state feedback" in text and "sensor_noise=nominal" in text
    assert f"median 1.5 ms, p95 {m['solve_ms']['p95']:.1f} ms, max 3.0 ms" in text  # of 0, 1, 2, 3 ms
    assert "in view 0% of 5 periods\n" in text
    # K_opt = 0 at 0.24 s, the crash 0.1 s on (0.34 above, to the physics step)
    assert f"contact       {m['touchdown_time_s'] - 0.24:+.3f} s later than the last plan's" in text
    assert m["contact_after_plan_s"] == pytest.approx(0.10, abs=0.005)
    ctrl = Scripted(lambda self, k: (HOVER, 10))
    text = format_summary(run(scenario(duration_s=0.3), model_params, sim_params, ctrl).metrics())
    assert "TIMEOUT" in text and "K_opt         10x4" in text and "position -" in text
    assert "contact       -\n" in text


def test_plot_writes_a_png(model_params, sim_params, tmp_path):
    ctrl = Scripted(lambda self, k: (HOVER, 0 if k == 2 else 5))
    r = run(scenario(quad={"start_relative_m": [0.0, 0.0, C + 0.02]}), model_params, sim_params, ctrl)
    plot_flight(r, tmp_path / "flight.png")
    assert (tmp_path / "flight.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("args, expected", [
    (["--scenario", "{tmp}/missing.yaml"], "missing.yaml"),
    (["--scenario", "{tmp}/bad.yaml"], "platform.tilt_deg"),
    (["--scenario", "{paper}", "--params", "{tmp}/nothere.yaml"], "nothere.yaml"),
    (["--scenario", "{paper}", "--json", "{tmp}/no/such/dir/out.json"], "no such directory"),
    ([], "--scenario"),
    (["--scenario", "{paper}", "--latency-error", "-0.01"], "negative"),
    (["--scenario", "{paper}", "--latency-error", "0.08"], "shorter than the control period model.dt"),
])
def test_bad_input_is_a_one_line_error_and_exit_code_2(tmp_path, capsys, args, expected):
    doc = copy.deepcopy(FLAT)
    doc["platform"]["tilt_deg"] = 90.0
    (tmp_path / "bad.yaml").write_text(json.dumps(doc))  # JSON is YAML
    code = main([a.format(tmp=tmp_path, paper=CONFIG / "scenarios" / "paper.yaml") for a in args])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("uav-landing-sim: error: ") and expected in err


def test_the_controller_compensates_the_plants_latency_not_the_files(model_params):
    """Perfect feedback, perfect latency: model.latency.command_s is the scenario's
    disturbances.latency_s (plus a deliberate error), whatever the parameter file says."""
    assert model_params.latency.command_s == 0.05  # the hardware's, in the shipped file
    s = scenario(disturbances={"wind_mps": [0, 0, 0], "latency_s": 0.02})
    m = controller_model(s, model_params)
    assert m.latency.command_s == 0.02
    assert m.platform == s.model_params(model_params).platform  # the scenario's platform, as before
    assert m.latency.imu_s == model_params.latency.imu_s and m.dt == model_params.dt
    assert controller_model(s, model_params, 0.015).latency.command_s == pytest.approx(0.035)
    assert controller_model(scenario(), model_params).latency.command_s == 0.0
    with pytest.raises(ValueError, match="negative"):
        controller_model(s, model_params, -0.03)
    with pytest.raises(ValueError, match="model.latency.command_s.*model.dt"):
        controller_model(s, model_params, 0.07)


@pytest.mark.parametrize("extra, expected", [([], 0.0), (["--latency-error", "0.03"], 0.03)])
def test_uav_landing_sim_hands_the_controller_the_scenarios_latency(monkeypatch, capsys, extra, expected):
    import uav_landing.nmpc

    built = []

    class Fake:
        @staticmethod
        def from_files(paths, model):
            built.append(model)
            return Scripted(lambda self, k: (HOVER, 0))  # complete at once: the drone drops

    monkeypatch.setattr(uav_landing.nmpc, "NmpcController", Fake)
    main(["--scenario", str(CONFIG / "scenarios" / "paper.yaml"), *extra])  # paper.yaml: latency_s 0
    capsys.readouterr()
    assert len(built) == 1 and built[0].latency.command_s == pytest.approx(expected)
