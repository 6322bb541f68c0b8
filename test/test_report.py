"""uav-landing-report: a flight report from a FlightLog fed with real messages, and from a bag.

The flight is synthetic, so every number is known: the plant clock runs from 0, the scenario
starts at T0 = 2 s, the drone flies straight to the platform in 1 s and lands. The robot drives
at 0.5 m/s heading 30 deg on flat ground; the drone holds roll 0, pitch -10 deg, yaw 30 deg. The
estimates are the truth in an odom frame offset by ODOM (world minus odom).
"""

import importlib
import json
import math
import struct
import sys
import types

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Int32, String

from conftest import CONFIG

from uav_landing.flight_log import (GRAPH_ACCEPTANCE, TOPICS, FlightLog, flight_metrics, meets_graph_acceptance,
                                    rms_errors, summary)
from uav_landing.geometry import euler_to_R
from uav_landing.models import PlatformGeometry
from uav_landing.nodes.common import quaternion_xyzw
from uav_landing.report import (CLEARANCE_WINDOW_S, FIGURES, INPUTS, clearance_errors, main, plot_inputs,
                                 report_data, write_report)

T0 = 2.0          # scenario start on the plant clock [s]
FLIGHT = 0.96     # touchdown, scenario time [s]: 12 control periods of 0.08 s
TRUTH_DT = 0.02
V_M = 0.5
PSI = math.radians(30.0)
EULER_Q = np.radians([0.0, -10.0, 30.0])
ODOM = np.array([1.0, -2.0, 0.0])
COMMAND = (-0.5, 0.1, 0.3, 0.0)  # zdot, phi, theta, r
SOLVE_MS = [10.0, 20.0, 30.0, 40.0, 50.0]
K_OPT = [10, 10, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1]  # per flying period; 10 = K_max: APPROACH, below: LANDING
MARKER_LOST = 0.72  # marker poses come each flying period before this scenario time
PNGS = [f"{name}.png" for name in FIGURES]


def _stamp(t: float) -> Time:
    sec = math.floor(t + 1e-9)
    return Time(sec=sec, nanosec=int(round((t - sec) * 1e9)))


def _odom(t: float, P, R, v_body, w_body) -> Odometry:
    m = Odometry()
    m.header.stamp = _stamp(t)
    m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z = (float(v) for v in P)
    o = m.pose.pose.orientation
    o.x, o.y, o.z, o.w = quaternion_xyzw(R)
    m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z = (float(v) for v in v_body)
    m.twist.twist.angular.x, m.twist.twist.angular.y, m.twist.twist.angular.z = (float(v) for v in w_body)
    return m


def robot_position(t: float) -> np.ndarray:
    return V_M * t * np.array([math.cos(PSI), math.sin(PSI), 0.0])


def _tick_messages(tk: float, dt: float) -> list[tuple[str, object]]:
    """What nmpc_controller sends at control tick ``tk``: the command (the previous period's plan,
    hover until there is one), its status, the horizon and the solve time when flying; the
    detector's marker pose of that image."""
    flying = T0 - 1e-9 <= tk < T0 + FLIGHT - 1e-9
    done = tk >= T0 + FLIGHT - 1e-9
    j = round((tk - T0) / dt)  # the flying period
    cmd = TwistStamped()
    cmd.header.stamp = _stamp(tk)
    if (flying and j > 0) or done:
        cmd.twist.linear.z, cmd.twist.angular.x, cmd.twist.angular.y, cmd.twist.angular.z = COMMAND
    out: list[tuple[str, object]] = [("/uav_landing/command", cmd)]
    if flying:
        K = K_OPT[j]
        out += [("/uav_landing/status", String(data="APPROACH" if K == 10 else "LANDING")),
                ("/uav_landing/horizon", Int32(data=K))]
        diag = DiagnosticArray()
        diag.header.stamp = _stamp(tk)
        values = [KeyValue(key="K_opt", value=str(K))]
        if j < len(SOLVE_MS):
            values.append(KeyValue(key="solve_ms", value=str(SOLVE_MS[j])))
        diag.status = [DiagnosticStatus(name="nmpc_controller", values=values)]
        out.append(("/diagnostics", diag))
        if tk < T0 + MARKER_LOST - 1e-9:
            pose = PoseStamped()
            pose.header.stamp = _stamp(tk)
            out.append(("/uav_landing/marker_pose", pose))
    else:
        out += [("/uav_landing/status", String(data="COMPLETE" if done else "IDLE"))]
        if done:
            out.append(("/uav_landing/horizon", Int32(data=0)))
    return out


def flight(model_params, outcome: dict | None = None, estimates: bool = True) -> list[tuple[str, object]]:
    """The graph's messages of the synthetic flight, in the order they arrive."""
    geometry = PlatformGeometry.from_params(model_params.platform)
    R_m = euler_to_R(np.array([0.0, 0.0, PSI]))
    R_q = euler_to_R(EULER_Q)
    x_m = lambda t: np.concatenate([robot_position(t), np.zeros(3), [0.0, 0.0, PSI], np.zeros(3)])  # noqa: E731
    hold = R_m @ np.array([-1.5, 0.0, 1.0])  # the drone's station behind and above the platform
    start = geometry.pose(x_m(T0))[0] + hold
    end = geometry.landing_target(x_m(T0 + FLIGHT), model_params.superellipsoid.c)
    dt = model_params.dt
    events: list[tuple[float, int, str, object]] = []  # (time, order within that time, topic, message)
    for i in range(round((T0 + FLIGHT) / TRUTH_DT) + 1):
        t = i * TRUTH_DT
        if t < T0:
            P_q, V_q = geometry.pose(x_m(t))[0] + hold, R_m @ np.array([V_M, 0.0, 0.0])
        else:
            P_q, V_q = start + (end - start) * (t - T0) / FLIGHT, (end - start) / FLIGHT
        events.append((t, 0, "/sim/quad_state", _odom(t, P_q, R_q, R_q.T @ V_q, np.zeros(3))))
        events.append((t, 0, "/sim/platform_state", _odom(t, robot_position(t), R_m, (V_M, 0, 0), np.zeros(3))))
        if estimates and t >= 0.5:
            events.append((t, 1, "/uav_landing/quad_state", _odom(t, P_q - ODOM, R_q, R_q.T @ V_q, np.zeros(3))))
            if t >= 1.0 and i % 2 == 0:
                events.append((t, 1, "/uav_landing/platform_state",
                               _odom(t, robot_position(t) - ODOM, R_m, (V_M, 0, 0), np.zeros(3))))
    for k in range(1, round((T0 + FLIGHT) / dt) + 1):
        events += [(k * dt, 2 + n, topic, msg) for n, (topic, msg) in enumerate(_tick_messages(k * dt, dt))]
    if outcome is None:
        outcome = {"kind": "landed", "time": FLIGHT, "reason": "", "start_time_s": T0, "min_clearance_m": 0.004,
                   "motors_off_time_s": FLIGHT, "position_error_m": 0.05, "velocity_error_mps": 0.4,
                   "attitude_error_deg": 6.0, "tilt_error_deg": 5.5, "contact_point_platform_m": [0.01, -0.02, 0.0]}
    events.append((T0 + FLIGHT, 99, "/sim/outcome", String(data=json.dumps(outcome))))
    return [(topic, msg) for _, _, topic, msg in sorted(events, key=lambda e: (round(e[0], 9), e[1]))]


def fed(events) -> FlightLog:
    log = FlightLog()
    for topic, msg in events:
        log.feed(topic, msg)
    return log


def png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def assert_pngs(paths, out):
    for name in PNGS:
        assert paths[name] == out / name
        w, h = png_size(out / name)
        assert 600 <= w <= 2000 and 300 <= h <= 2000, (name, w, h)
        assert (out / name).stat().st_size > 10_000, name


@pytest.fixture
def landed(model_params):
    return fed(flight(model_params))


def test_summary_json_is_flight_metrics_of_the_same_log_exactly(tmp_path, landed, model_params):
    paths = write_report(landed, model_params, "synthetic", tmp_path)
    expected = flight_metrics(landed, model_params, "synthetic")
    assert json.loads((tmp_path / "summary.json").read_text()) == json.loads(json.dumps(expected))
    assert set(paths) == {"summary.json", "summary.md", *PNGS}
    # the known numbers of the synthetic flight
    assert expected["landed"] and expected["flight_time_s"] == FLIGHT and expected["start_time_s"] == T0
    assert expected["input_bound_max"] == pytest.approx(COMMAND[2] / model_params.input_bounds.theta_B)
    assert expected["solve_ms"]["median"] == 30.0 and expected["solve_ms"]["max"] == 50.0
    assert expected["periods"] == len(K_OPT) and expected["horizons"] == K_OPT + [0]
    # a period sees the marker when a pose came in it (t - dt, t]: the last pose, at 0.64 s, is
    # seen by the periods of 0.64 and 0.72 s
    assert expected["marker_in_view_fraction"] == pytest.approx(10 / 12)
    assert expected["marker_lost_before_touchdown_s"] == pytest.approx(FLIGHT - 0.72)
    # the last period (0.88 s, K_opt 1) put the contact at 0.96 s: on time
    assert expected["contact_after_plan_s"] == pytest.approx(FLIGHT - (0.88 + K_OPT[-1] * 0.08), abs=1e-9)
    assert expected["estimator"]["odom_offset_m"] == pytest.approx(ODOM)
    assert expected["estimator"]["quad_position_rms_m"] == pytest.approx(0.0, abs=1e-9)
    assert expected["estimator"]["platform_position_rms_m"] == pytest.approx(0.0, abs=1e-9)


def test_the_plan_ticks_are_the_flying_periods_that_planned(model_params):
    """contact_after_plan_s reads /diagnostics' K_opt at its stamp; a period that hovered on stale
    estimates repeats the last K_opt without planning, and one that is not flying has none."""
    log = FlightLog()

    def diag(t, **values):
        d = DiagnosticArray()
        d.header.stamp = _stamp(t)
        d.status = [DiagnosticStatus(name="nmpc_controller",
                                     values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])]
        return d

    log.feed("/diagnostics", diag(0.9, K_opt=5, stale_reason=""))  # IDLE: not a flight's period
    log.feed("/uav_landing/status", String(data="LANDING"))
    log.feed("/diagnostics", diag(1.0, K_opt=3, stale_reason=""))
    log.feed("/diagnostics", diag(1.08, K_opt=3, stale_reason="quad_state 0.50 s old"))
    log.feed("/diagnostics", diag(1.16, K_opt="", stale_reason=""))  # no K_opt yet: dropped
    log.feed("/diagnostics", diag(1.24, K_opt=2))
    assert log.plan_ticks == [(1.0, 3), (1.24, 2)]


def test_an_estimate_before_the_filters_first_altitude_does_not_set_the_odom_offset(model_params):
    # On a slow machine quad_estimator can start after the scenario's start: its first estimates
    # say height 0 with a std of 1 m until the first altitude is fused (a CI run aligned on one
    # and put every replayed figure 1.05 m off).
    late = T0 + 0.03
    events = []
    for topic, msg in flight(model_params):
        if topic == "/uav_landing/quad_state":
            t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            if t < T0 - 1e-9:
                continue
            msg.pose.covariance[14] = 1.0 if t < late - 1e-9 else 0.23 ** 2
            if t < late - 1e-9:
                msg.pose.pose.position.z = 0.0
        events.append((topic, msg))
    log = fed(events)
    m = flight_metrics(log, model_params, "synthetic")
    assert m["estimator"]["odom_offset_m"] == pytest.approx(ODOM)
    # the unsettled estimates still count in the RMS: they are what the filter said
    assert 0.0 < m["estimator"]["quad_position_rms_m"] < 0.5
    assert rms_errors(log.est_q, log.truth_q, T0 + FLIGHT, ODOM, late)[0] == pytest.approx(0.0, abs=1e-9)


def _shift_quad_estimates(events, model_params, shift_of):
    """The flight with each quad estimate after the scenario's first 0.3 s moved by shift_of(n, t)
    (n: the true platform normal); the odom offset, taken at the start, does not absorb it."""
    geometry = PlatformGeometry.from_params(model_params.platform)
    x_m = np.concatenate([np.zeros(3), np.zeros(3), [0.0, 0.0, PSI], np.zeros(3)])
    n = geometry.pose(x_m)[1][:, 2]
    out = []
    for topic, msg in events:
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 if hasattr(msg, "header") else None
        if topic == "/uav_landing/quad_state" and t >= T0 + 0.3:
            p = msg.pose.pose.position
            p.x, p.y, p.z = (float(v) for v in np.array([p.x, p.y, p.z]) + shift_of(n, t))
        out.append((topic, msg))
    return out


def test_clearance_errors_are_the_estimates_offset_along_the_platform_normal_at_each_late_tick(model_params):
    geometry = PlatformGeometry.from_params(model_params.platform)
    x_m = np.concatenate([np.zeros(3), np.zeros(3), [0.0, 0.0, PSI], np.zeros(3)])
    R_p = geometry.pose(x_m)[1]
    for d in (0.007, -0.012):
        log = fed(_shift_quad_estimates(flight(model_params), model_params, lambda n, t: d * n))
        errors = clearance_errors(report_data(log, model_params, flight_metrics(log, model_params, "synthetic")))
        # a tick every 0.08 s over the window, the touchdown tick included
        assert [round(t, 2) for t, _ in errors] == [round(-CLEARANCE_WINDOW_S + 0.04 + 0.08 * k, 2) for k in range(8)]
        assert np.allclose([e for _, e in errors], d, atol=1e-6)
        m = flight_metrics(log, model_params, "synthetic")["estimator"]
        assert m["clearance_ticks"] == 8 and m["clearance_rms_m"] == pytest.approx(abs(d), abs=1e-6)
        assert m["clearance_mean_m"] == pytest.approx(d, abs=1e-6)
        assert f"RMS {100 * abs(d):.2f} cm, mean {100 * d:+.2f} cm" in summary(flight_metrics(log, model_params, "x"))
    # along the platform's surface the clearance does not change; exact estimates: no error
    along = lambda n, t: 0.05 * R_p[:, 0] + 0.03 * R_p[:, 1]  # noqa: E731
    log = fed(_shift_quad_estimates(flight(model_params), model_params, along))
    assert np.allclose([e for _, e in clearance_errors(report_data(log, model_params, flight_metrics(
        log, model_params, "synthetic")))], 0.0, atol=1e-6)
    # no touchdown, no figure
    crashed = fed(flight(model_params, outcome={"kind": "timeout", "time": FLIGHT, "reason": "", "start_time_s": T0}))
    assert clearance_errors(report_data(crashed, model_params, flight_metrics(crashed, model_params, "x"))) == []


def test_graph_acceptance_is_issue_4s_figures_each_one_deciding(model_params):
    outcome = {"kind": "landed", "time": FLIGHT, "reason": "", "start_time_s": T0, "min_clearance_m": -0.004,
               "position_error_m": 0.07, "velocity_error_mps": 0.29, "attitude_error_deg": 3.9}
    ok = flight_metrics(fed(flight(model_params, outcome=outcome)), model_params, "x")
    assert meets_graph_acceptance(ok)  # the synthetic commands stay within u_B
    assert GRAPH_ACCEPTANCE == {"position_error_m": 0.08, "velocity_error_mps": 0.3, "attitude_error_deg": 4.0}
    for key, bad in (("position_error_m", 0.081), ("velocity_error_mps", 0.31), ("attitude_error_deg", 4.1),
                     ("min_clearance_m", -0.0051), ("input_bound_max", 1.01), ("outcome", "crashed"),
                     ("velocity_error_mps", None)):
        assert not meets_graph_acceptance({**ok, key: bad}), key


def test_summary_md_has_the_metrics_table_the_stack_summary_and_links_to_every_figure(tmp_path, landed,
                                                                                       model_params):
    write_report(landed, model_params, "synthetic", tmp_path)
    md = (tmp_path / "summary.md").read_text()
    assert "| `input_bound_max` | 0.857143 |" in md
    assert "| `estimator.quad_samples` |" in md
    assert "```text\n" + summary(flight_metrics(landed, model_params, "synthetic")) + "\n```" in md
    for name in PNGS:
        assert f"({name})" in md
    assert "## Missing" not in md


def test_every_figure_is_a_png_of_sensible_size(tmp_path, landed, model_params):
    assert_pngs(write_report(landed, model_params, "synthetic", tmp_path), tmp_path)


def test_figures_are_in_scenario_time_with_the_estimates_in_the_world(landed, model_params):
    data = report_data(landed, model_params, flight_metrics(landed, model_params, "synthetic"))
    q, qe, m, p = (data.series[k] for k in ("truth_q", "est_q", "truth_m", "truth_p"))
    assert q.t[0] == pytest.approx(-T0) and q.t[-1] == pytest.approx(FLIGHT)
    assert data.touchdown_s == FLIGHT and data.end_s == FLIGHT
    assert data.flying == [(pytest.approx(0.0), pytest.approx(FLIGHT))]
    # the estimates, shifted by the odom offset, lie on the truth
    j = np.searchsorted(q.t, qe.t)
    assert np.allclose(qe.P, q.P[j], atol=1e-9)
    # Euler angles from the quaternions, velocities rotated into the world
    assert np.allclose(q.euler_deg, np.degrees(EULER_Q), atol=1e-9)
    assert np.allclose(m.V, V_M * np.array([math.cos(PSI), math.sin(PSI), 0.0]), atol=1e-9)
    assert np.allclose(m.P[-1], robot_position(T0 + FLIGHT), atol=1e-9)
    # the platform: the robot's heading, tilted by the platform's pitch (front edge raised)
    tilt = model_params.platform.tilt_deg
    assert np.allclose(p.euler_deg, [0.0, -tilt, 30.0], atol=1e-9)
    assert np.allclose(p.P[:, 2], model_params.platform.offset_m[2], atol=1e-9)
    # commands in scenario time, as sent: hover each period until the first plan, then the plan
    dt = model_params.dt
    assert np.allclose(data.command_t, np.arange(1, 38) * dt - T0)
    flown = data.command_t > 1e-9
    assert np.allclose(data.commands[~flown], 0.0) and np.allclose(data.commands[flown], COMMAND)
    assert list(data.horizons) == K_OPT + [0]


def test_inputs_figure_draws_the_commands_and_the_bounds_u_B(landed, model_params):
    metrics = flight_metrics(landed, model_params, "synthetic")
    data = report_data(landed, model_params, metrics)
    fig = plot_inputs(data, metrics)
    u_B = model_params.input_bounds.u_B
    axes = [ax for ax in fig.axes]
    assert len(axes) == 4
    for i, (ax, (_, scale)) in enumerate(zip(axes, INPUTS)):
        dashed = sorted(float(line.get_ydata()[0]) for line in ax.lines if line.get_linestyle() == "--")
        assert dashed == pytest.approx([-u_B[i] * scale, u_B[i] * scale])
        (cmd,) = [line for line in ax.lines if line.get_label() == "command"]
        assert np.allclose(cmd.get_xdata(), data.command_t)
        assert np.allclose(cmd.get_ydata(), data.commands[:, i] * scale)
        assert cmd.get_ydata()[-1] == pytest.approx(COMMAND[i] * scale)
        assert len(ax.patches) == 1  # the flying interval, shaded


def test_path3d_draws_the_platform_at_touchdown_and_camera_cones(landed, model_params):
    data = report_data(landed, model_params, flight_metrics(landed, model_params, "synthetic"))
    assert data.platform_at == pytest.approx(FLIGHT)
    p = data.series["truth_p"]
    j = int(np.argmin(np.abs(p.t - FLIGHT)))
    corners = data.platform_outline
    assert np.allclose(corners.mean(axis=0), p.P[j])
    L, W = model_params.platform.size_m
    assert np.linalg.norm(corners[0] - corners[1]) == pytest.approx(W)
    assert np.linalg.norm(corners[1] - corners[2]) == pytest.approx(L)
    assert len(data.cones) == 4
    assert data.cones[0]["t"] == pytest.approx(0.0) and data.cones[-1]["t"] == pytest.approx(FLIGHT)
    camera_offset = euler_to_R(EULER_Q) @ np.asarray(model_params.camera.offset_m)
    q = data.series["truth_q"]
    k = int(np.argmin(np.abs(q.t)))
    assert np.allclose(data.cones[0]["apex"], q.P[k] + camera_offset)


def test_an_empty_log_still_gives_a_report_that_says_what_is_missing(tmp_path, model_params):
    log = FlightLog()
    paths = write_report(log, model_params, "nothing", tmp_path)
    assert_pngs(paths, tmp_path)
    assert json.loads((tmp_path / "summary.json").read_text()) == json.loads(
        json.dumps(flight_metrics(log, model_params, "nothing")))
    md = (tmp_path / "summary.md").read_text()
    for gap in ("no quadrotor ground truth", "no quadrotor estimate", "no commands", "no outcome"):
        assert gap in md


def test_a_crashed_flight_without_estimates_after_a_failure_still_gives_a_report(tmp_path, model_params):
    crash = {"kind": "crashed", "time": 0.7, "reason": "contact speed 1.2 m/s > 0.75 m/s", "start_time_s": T0}
    log = fed(flight(model_params, outcome=crash, estimates=False))
    metrics = flight_metrics(log, model_params, "synthetic", failure="node died: quad_estimator (exit 1)")
    paths = write_report(log, model_params, "synthetic", tmp_path, metrics)
    assert_pngs(paths, tmp_path)
    assert json.loads((tmp_path / "summary.json").read_text()) == json.loads(json.dumps(metrics))
    md = (tmp_path / "summary.md").read_text()
    assert "**crashed**" in md and "contact speed 1.2 m/s" in md
    assert "no quadrotor estimate" in md and "node died: quad_estimator" in md
    data = report_data(log, model_params, metrics)
    assert data.touchdown_s == pytest.approx(0.7) and data.platform_at == pytest.approx(0.7)


def test_an_unreadable_outcome_is_reported_not_raised(tmp_path, model_params):
    events = flight(model_params)
    events[-1] = ("/sim/outcome", String(data="not json"))
    paths = write_report(fed(events), model_params, "synthetic", tmp_path)
    assert_pngs(paths, tmp_path)
    assert "unreadable outcome" in (tmp_path / "summary.md").read_text()


# -- main, with a reader standing in for uav_landing.bag.reader -------------------------------
class FakeBagError(Exception):
    pass


def fake_reader(events, custom_data, fail: str | None = None) -> types.ModuleType:
    """The bag reader's API over ``events``, each message serialized as a bag holds it."""
    mod = types.ModuleType("uav_landing.bag.reader")
    mod.BagError = FakeBagError

    def bag_info(path):
        if fail:
            raise FakeBagError(fail)
        return {"custom_data": dict(custom_data)}

    def read_messages(path, topics=None):
        for i, (topic, msg) in enumerate(events):
            if topics is None or topic in topics:
                yield topic, TOPICS[topic], i * 1000, serialize_message(msg)

    def deserialize(msgtype, raw):
        pkg, _, name = msgtype.split("/")
        return deserialize_message(raw, getattr(importlib.import_module(f"{pkg}.msg"), name))

    mod.bag_info, mod.read_messages, mod.deserialize = bag_info, read_messages, deserialize
    return mod


@pytest.fixture
def bag(tmp_path):
    path = tmp_path / "flight_bag"
    path.mkdir()
    return path


def _patch(monkeypatch, reader) -> None:
    package = types.ModuleType("uav_landing.bag")
    package.reader = reader
    monkeypatch.setitem(sys.modules, "uav_landing.bag", package)
    monkeypatch.setitem(sys.modules, "uav_landing.bag.reader", reader)


def test_main_writes_the_report_of_a_bag_into_BAG_report(monkeypatch, capsys, bag, model_params):
    events = flight(model_params)
    params_yaml = (CONFIG / "ardrone_pioneer.yaml").read_text()
    _patch(monkeypatch, fake_reader(events, {"params_yaml": params_yaml, "scenario": "synthetic"}))
    assert main([str(bag)]) == 0
    out = bag / "report"
    live = flight_metrics(fed(events), model_params, "synthetic")
    assert json.loads((out / "summary.json").read_text()) == json.loads(json.dumps(live))
    assert_pngs({name: out / name for name in PNGS}, out)
    printed = capsys.readouterr().out
    assert summary(live) in printed and str(out / "path3d.png") in printed


def test_main_takes_the_reader_injected_and_an_output_directory(capsys, bag, tmp_path, model_params):
    params_yaml = (CONFIG / "ardrone_pioneer.yaml").read_text()
    reader = fake_reader(flight(model_params), {"params_yaml": params_yaml, "scenario": "synthetic"})
    out = tmp_path / "elsewhere" / "report"
    assert main([str(bag), "-o", str(out)], reader=reader) == 0
    assert (out / "summary.md").is_file() and not (bag / "report").exists()


def test_main_exits_2_with_one_line_on_a_bag_error(monkeypatch, capsys, bag):
    _patch(monkeypatch, fake_reader([], {}, fail="not a rosbag2 bag: no metadata.yaml"))
    assert main([str(bag)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "uav-landing-report: error:" in err and "no metadata.yaml" in err
    assert not (bag / "report").exists()


def test_main_exits_2_on_bad_input(monkeypatch, capsys, bag, tmp_path):
    _patch(monkeypatch, fake_reader([], {"scenario": "synthetic"}))
    assert main([str(bag)]) == 2
    assert "params_yaml" in capsys.readouterr().err
    _patch(monkeypatch, fake_reader([], {"params_yaml": "/**:\n  ros__parameters:\n    model:\n      dt: -1.0\n"}))
    assert main([str(bag)]) == 2
    assert "model." in capsys.readouterr().err
    assert main([str(tmp_path / "no_such_bag")]) == 2
    assert "no such bag" in capsys.readouterr().err


def test_the_robots_angular_velocity_is_drawn_in_the_drones_body_frame(model_params):
    R_q, R_m = euler_to_R(EULER_Q), euler_to_R(np.array([0.05, -0.1, PSI]))
    log = fed([("/sim/quad_state", _odom(1.0, (0, 0, 1), R_q, (0, 0, 0), (0.1, 0.2, 0.3))),
               ("/sim/platform_state", _odom(1.0, (0, 0, 0), R_m, (V_M, 0, 0), (0, 0, 0.2)))])
    data = report_data(log, model_params, flight_metrics(log, model_params, "synthetic"))
    assert np.allclose(data.series["truth_q"].omega, [[0.1, 0.2, 0.3]])
    assert np.allclose(data.series["truth_m"].omega, [R_q.T @ R_m @ [0.0, 0.0, 0.2]])
    assert np.allclose(data.series["truth_m"].V, [R_m @ [V_M, 0.0, 0.0]])
