"""UKF 1 on the simulated plant's sensor stream: convergence, 3-sigma consistency, dropouts, bad messages,
late messages and commands.

The stream: the mismatched plant (sim.yaml: heavier, draggier, other gains) with gusts, over
8 deg sloped ground, flown through a sequence of roll, pitch, climb and yaw-rate commands for
8 s, the yaw crossing +-pi; the nominal sensor noise of estimators.yaml. The filter starts
0.4-0.5 m, 0.2-0.4 m/s and 0.3 rad (yaw) off.
"""

import copy
import dataclasses
import math

import numpy as np
import pytest

from uav_landing.estimation import QuadUKF
from uav_landing.estimation.timed_ukf import angle_mean, angle_residual, wrap
from uav_landing.models import QuadrotorModel
from uav_landing.params import QuadEstimatorParams, SensorParams, load_group, load_sim_params
from uav_landing.sim.plant import Plant
from uav_landing.sim.scenario import parse_scenario
from uav_landing.sim.sensors import AltitudeReading, ImuReading, SimulatedSensors, VelocityReading

from conftest import CONFIG

ESTIMATORS = CONFIG / "estimators.yaml"
DURATION = 8.0
T_CONVERGED = 1.0  # s after the start, for every observable state
INSIDE = 0.97  # fraction of per-axis samples within 3 sigma after T_CONVERGED (Gaussian: 0.9973)
GUESS_ERROR = np.array([0.4, -0.5, 0.3, 0.3, -0.2, 0.15, 0.05, -0.05, 0.3, 0.0, 0.0, 0.0])
COMMANDS = [(1.0, [0.0, 0.0, 0.15, 0.0]), (2.0, [0.3, 0.1, -0.15, 0.8]), (3.0, [-0.3, -0.15, 0.0, 0.8]),
            (4.0, [0.0, 0.1, 0.1, -0.8]), (5.0, [0.2, 0.0, -0.1, 0.0]), (6.0, [0.0, 0.0, 0.0, 0.0])]
SCENARIO = {
    "name": "estimator", "duration_s": 20.0, "seed": 3,
    "ground": {"slope_deg": 8.0, "slope_heading_deg": 30.0},
    "platform": {"size_m": [1.0, 0.7], "tilt_deg": 10.0, "tilt_axis": "pitch", "offset_m": [0.0, 0.0, 0.45],
                 "marker": {"dictionary": "DICT_4X4_50", "id": 0, "size_m": 0.3}},
    "robot": {"trajectory": [{"v_mps": 0.0, "omega_radps": 0.0, "duration_s": 1.0}]},
    # far from the platform: the altimeter sees the ground throughout
    "quad": {"start_relative_m": [-3.0, 2.0, 1.2], "start_velocity_mps": [0.2, 0.0, 0.0], "start_yaw_deg": 170.0},
    "disturbances": {"wind_mps": [0.0, 0.0, 0.0], "gust_std_mps": 0.05, "sensor_noise": "nominal"},
}


@pytest.fixture(scope="module")
def flight(model_params):
    """(events, truth, ground normal): time-ordered ("command" | "reading", t, payload); true x_q by IMU time."""
    plant = Plant(parse_scenario(copy.deepcopy(SCENARIO)), model_params,
                  load_sim_params([CONFIG / "ardrone_pioneer.yaml", CONFIG / "sim.yaml"]))
    sensors = SimulatedSensors.for_plant(plant, load_group(SensorParams, ESTIMATORS, "sensors", "sim_plant"))
    for t, u in COMMANDS:
        plant.send(np.array(u), t)
    pending = [(0.0, plant.initial.u_trim)] + [(t, np.array(u)) for t, u in COMMANDS]
    events, truth = [], {}
    while plant.t < DURATION:
        while pending and pending[0][0] <= plant.t + 1e-9:
            events.append(("command",) + pending.pop(0))
        for r in sensors.read_plant(plant):
            events.append(("reading", r.t, r))
            if isinstance(r, ImuReading):
                truth[r.t] = plant.x_q.copy()
        assert plant.step() is None
    return events, truth, plant.n_ground


@pytest.fixture(scope="module")
def params():
    return load_group(QuadEstimatorParams, ESTIMATORS, "ukf", "quad_estimator")


def run(flight, model_params, params, drop=lambda t, reading: False, specific_force=True):
    """Feed the stream less the readings ``drop`` selects: (times, errors, sigmas, heights) by IMU time, the filter.

    specific_force: the IMU readings carry the accelerometer's (as /ardrone/imu does), else only
    orientation and rates.

    Where an IMU reading is dropped, the filter predicts to its time instead (as a node's timer would).
    heights: (estimate, its std, truth) of the height above the ground, h = n . P_q / n_z, what the
    altimeter observes on the slope (x_q, y_q and z_q alone are not observable there).
    """
    events, truth, n_ground = flight
    ukf = QuadUKF(QuadrotorModel.from_params(model_params), params, truth[min(truth)] + GUESS_ERROR, t0=0.0)
    a = np.concatenate([n_ground / n_ground[2], np.zeros(9)])
    ts, errors, sigmas, heights = [], [], [], []
    for kind, t, payload in events:
        if kind == "command":
            ukf.set_command(t, payload)
            continue
        r = payload
        if drop(t, r):
            if not isinstance(r, ImuReading):
                continue
            ukf.predict(t)
        elif isinstance(r, ImuReading):
            ukf.update_imu(t, r.R, r.omega, r.specific_force if specific_force else None)
        elif isinstance(r, AltitudeReading):
            ukf.update_altitude(t, r.range_m, surface=(np.zeros(3), n_ground))
        else:
            ukf.update_velocity(t, r.v_body)
        if isinstance(r, ImuReading):
            x, P = ukf.state, ukf.covariance
            e = x - truth[t]
            e[6:9] = wrap(e[6:9])
            ts.append(t)
            errors.append(e)
            sigmas.append(np.sqrt(np.diag(P)))
            heights.append((a @ x, math.sqrt(a @ P @ a), a @ truth[t]))
    return np.array(ts), np.array(errors), np.array(sigmas), np.array(heights), ukf


def test_converges_from_a_wrong_guess_and_stays_within_3_sigma(flight, model_params, params):
    ts, E, S, H, ukf = run(flight, model_params, params)
    # the test flight does cross the yaw wrap-around
    yaw = np.array([flight[1][t][8] for t in ts])
    assert yaw.min() < math.pi < yaw.max()

    after = ts >= T_CONVERGED
    inside = np.mean(np.abs(E[after]) <= 3.0 * S[after], axis=0)
    assert np.all(inside >= INSIDE), inside
    # the bounds are tight where the sensors observe: velocity, attitude, rates, height
    sig = S[after].max(axis=0)
    assert np.all(sig[3:6] < 0.1) and np.all(sig[6:8] < 0.006) and sig[8] < 0.01 and np.all(sig[9:12] < 0.005), sig
    rms = np.sqrt(np.mean(E[after] ** 2, axis=0))
    assert np.all(rms[3:6] < 0.06) and np.all(rms[6:9] < 0.007) and np.all(rms[9:12] < 0.003), rms
    h_err, h_sig = (H[:, 0] - H[:, 2])[after], H[after, 1]
    assert np.all(h_sig < 0.02) and np.mean(np.abs(h_err) <= 3.0 * h_sig) >= INSIDE
    # x and y are dead-reckoned: the initial error stays, inside a covariance that grows
    assert np.all(S[-1, 0:2] > S[after][0, 0:2]) and np.all(np.abs(E[:, 0:2]) <= 3.0 * S[:, 0:2])
    assert ukf.dropped == {} and ukf.accepted["imu"] == len(ts)


def test_the_specific_force_drives_the_velocity_better_than_the_mismatched_model(flight, model_params, params):
    """The plant is heavier, draggier and gusty: the model's thrust and drag are off, the accelerometer is not."""
    ts, E_f, S_f, *_ = run(flight, model_params, params)
    _, E_m, S_m, *_, ukf = run(flight, model_params, params, specific_force=False)
    assert not ukf.accelerometer_driven  # without specific forces the model drives
    after = ts >= T_CONVERGED
    rms_f = np.sqrt(np.mean(E_f[after, 3:6] ** 2, axis=0))
    rms_m = np.sqrt(np.mean(E_m[after, 3:6] ** 2, axis=0))
    assert np.all(rms_f < 0.02) and np.all(rms_f < 0.5 * rms_m), (rms_f, rms_m)
    # and each filter's covariance says so: within 3 sigma, at a smaller sigma
    for E, S in ((E_f, S_f), (E_m, S_m)):
        assert np.mean(np.abs(E[after, 3:6]) <= 3.0 * S[after, 3:6]) >= INSIDE
    assert S_f[after, 3:6].mean() < 0.5 * S_m[after, 3:6].mean()


def test_the_specific_force_drives_only_short_steps_after_a_fresh_sample(model_params, params):
    """A prediction over a gap longer than accelerometer_max_age_s is the model's, noise included."""
    model = QuadrotorModel.from_params(model_params)
    x0 = model.hover_state((0.0, 0.0, 1.0))
    hover_f = [0.0, 0.0, model_params.quadrotor.gravity]
    with_f, without = QuadUKF(model, params, x0), QuadUKF(model, params, x0)
    with_f.update_imu(0.01, np.eye(3), np.zeros(3), hover_f)
    without.update_imu(0.01, np.eye(3), np.zeros(3))
    assert with_f.accelerometer_driven and not without.accelerometer_driven
    gap = 0.01 + 2.0 * params.accelerometer_max_age_s
    for f in (with_f, without):
        f.predict(gap)
    np.testing.assert_allclose(with_f.covariance, without.covariance, rtol=1e-9, atol=1e-15)
    # one IMU period instead, from a settled filter: the accelerometer's smaller velocity noise
    P0 = np.diag(np.full(12, 1e-4))
    a, b = QuadUKF(model, params, x0, P0=P0), QuadUKF(model, params, x0, P0=P0)
    a.update_imu(0.01, np.eye(3), np.zeros(3), hover_f)
    b.update_imu(0.01, np.eye(3), np.zeros(3))
    a.predict(0.02)
    b.predict(0.02)
    assert np.all(np.diag(a.covariance)[3:6] < np.diag(b.covariance)[3:6])


@pytest.mark.parametrize("lost", [(AltitudeReading, VelocityReading), (ImuReading, AltitudeReading, VelocityReading)])
def test_a_one_second_dropout_predicts_with_growing_covariance(flight, model_params, params, lost):
    gap = (4.0, 5.0)
    ts, E, S, H, ukf = run(flight, model_params, params,
                           drop=lambda t, r: gap[0] <= t < gap[1] and isinstance(r, lost))
    in_gap = (ts >= gap[0]) & (ts < gap[1])
    S_gap = S[in_gap]
    # without the altimeter and the optical flow, the velocity's and the height's uncertainty grow
    # all through the gap; with nothing at all, so do the position's and the attitude's, and the
    # rates' ends higher (the low-level controller's damping pulls the rates to the command, so
    # their spread may shrink for a step)
    grows = slice(0, 9) if ImuReading in lost else slice(3, 6)
    assert np.all(np.diff(S_gap[:, grows], axis=0) >= -1e-12)
    assert ImuReading not in lost or np.all(S_gap[-1] > S[ts < gap[0]][-1])
    assert np.all(np.diff(H[in_gap, 1]) >= -1e-12) and H[in_gap, 1][-1] > 2.0 * H[in_gap, 1][0]
    assert np.all(np.abs(E[in_gap]) <= 3.0 * S_gap)
    # and the filter settles again afterwards
    after = ts >= T_CONVERGED
    assert np.all(np.mean(np.abs(E[after]) <= 3.0 * S[after], axis=0) >= INSIDE)
    assert S[-1, 3] < 0.1


def test_nan_and_stale_messages_are_dropped_counted_and_leave_no_trace(model_params, params):
    model = QuadrotorModel.from_params(model_params)
    x0 = model.hover_state((0.0, 0.0, 1.0))
    R0, w0 = np.eye(3), np.zeros(3)
    good, bad, in_order = (QuadUKF(model, params, x0) for _ in range(3))
    for f in (good, bad, in_order):
        f.set_command(0.0, [0.1, 0.0, 0.0, 0.0])
        f.update_imu(0.01, R0, w0)
        f.update_altitude(0.01, 1.0)
    tol, window = params.late_tolerance_s, params.replay_window_s
    # what `bad` also receives, none of which may change it or raise
    assert not bad.update_imu(0.02, R0, [np.nan, 0.0, 0.0])
    assert not bad.update_velocity(0.02, [0.0, np.inf, 0.0])
    assert not bad.update_altitude(math.nan, 1.0)
    assert not bad.update_altitude(-tol - 1e-3, 1.0)  # before the filter's start, by more than the tolerance
    assert not bad.set_command(-0.5, [0.5, 0.0, 0.0, 0.0])  # before the start, and older than the window
    assert not bad.set_command(0.02, [np.nan] * 4)
    assert not bad.update_altitude(0.01, 1.0, surface=((0.0, 0.0, 0.0), (1.0, 0.0, 0.0)))  # a vertical "floor"
    bad.predict(0.0)  # backwards: a no-op
    np.testing.assert_array_equal(bad.state, good.state)
    np.testing.assert_array_equal(bad.covariance, good.covariance)
    assert bad.dropped == {"imu.nan": 1, "velocity.nan": 1, "altitude.nan": 1, "altitude.stale": 1,
                           "command.stale": 1, "command.nan": 1, "altitude.rejected": 1}
    # a late message is fused at its own stamp: the state of a filter that got it in order
    in_order.update_velocity(0.04, np.zeros(3))
    for f in (good, bad, in_order):
        f.update_imu(0.05, R0, w0)
    assert bad.update_velocity(0.04, np.zeros(3))
    assert bad.t == 0.05 and bad.accepted["velocity"] == 1 and bad.accepted["imu"] == 2
    np.testing.assert_allclose(bad.state, in_order.state, rtol=0, atol=1e-12)
    np.testing.assert_allclose(bad.covariance, in_order.covariance, rtol=0, atol=1e-15)
    assert np.trace(bad.covariance[3:6, 3:6]) < np.trace(good.covariance[3:6, 3:6])
    # one older than the window is dropped
    for f in (good, bad):
        f.update_imu(0.5, R0, w0)
    x, P = bad.state, bad.covariance
    assert not bad.update_velocity(0.5 - window - tol - 1e-3, np.zeros(3))
    assert bad.dropped["velocity.stale"] == 1
    np.testing.assert_array_equal(bad.state, x)
    np.testing.assert_array_equal(bad.covariance, P)


def test_angle_means_and_residuals_take_the_short_way_round():
    sig = np.array([[3.1], [-3.1], [3.0], [-3.0]])  # about pi, either side
    m = angle_mean([0])(sig, np.full(4, 0.25))
    assert abs(wrap(m[0] - math.pi)) < 1e-12
    assert angle_residual([0])(np.array([3.1]), np.array([-3.1]))[0] == pytest.approx(6.2 - 2 * math.pi)


def test_a_range_to_something_else_than_the_ground_is_gated_out(flight, model_params, params):
    """Over the platform the sonar sees a surface 0.3-0.5 m above the ground: not fused once settled;
    the same jump from an unsettled start (sigma_z = 1 m) is fused."""
    *_, ukf = run(flight, model_params, params)
    n_ground = flight[2]
    t = ukf.t + 0.01
    x = ukf.state
    h = (n_ground @ x[0:3]) / n_ground[2]  # the height above the ground the filter believes
    before = ukf.dropped["altitude.gated"]
    assert not ukf.update_altitude(t, h - 0.4, surface=(np.zeros(3), n_ground))
    assert ukf.dropped["altitude.gated"] == before + 1
    assert ukf.update_altitude(t, h + 0.02, surface=(np.zeros(3), n_ground))  # noise passes
    # a drifted height: after altitude_gate_reset_s of nothing but gated ranges they are fused again
    # (short here: without the IMU the prediction alone would soon widen sigma_z past the jump)
    ukf.params = dataclasses.replace(params, altitude_gate_reset_s=0.3)
    t_reset = t + 0.35
    for tt in np.arange(t + 0.04, t_reset, 0.04):
        assert not ukf.update_altitude(tt, h - 0.4, surface=(np.zeros(3), n_ground))
    assert ukf.update_altitude(t_reset, h - 0.4, surface=(np.zeros(3), n_ground))
    assert ukf.dropped["altitude.gate_reset"] == 1
    assert abs(ukf.state[2] - (x[2] - 0.4)) < 0.02  # sigma_z widened to the jump: pulled all the way
    fresh = QuadUKF(QuadrotorModel.from_params(model_params), params, x, t0=t)  # P0: 1 m in z
    assert fresh.update_altitude(t, h - 0.4, surface=(np.zeros(3), n_ground))
    assert fresh.state[2] < x[2] - 0.3


def _feed(ukf, events, n_ground):
    """Apply (kind, t, payload) events to a QuadUKF as the node does; the return values."""
    out = []
    for kind, t, r in events:
        if kind == "command":
            out.append(ukf.set_command(t, r))
        elif isinstance(r, ImuReading):
            out.append(ukf.update_imu(t, r.R, r.omega, r.specific_force))
        elif isinstance(r, AltitudeReading):
            out.append(ukf.update_altitude(t, r.range_m, surface=(np.zeros(3), n_ground)))
        else:
            out.append(ukf.update_velocity(t, r.v_body))
    return out


# after capture: navdata 25-65 ms, the velocity 40 ms behind the IMU; the applied command 50 ms
LATENCY = {ImuReading: 0.025, AltitudeReading: 0.035, VelocityReading: 0.065, "command": 0.075}


def test_late_measurements_and_commands_are_fused_at_their_stamps(flight, model_params, params):
    """The flight's stream delivered with each stream's latency (velocity 40 ms behind the IMU,
    commands 50 ms): the filter ends where the same stream in stamp order takes it, to 1e-9, with
    every message counted once."""
    events, truth, n_ground = flight
    arrival = [t + LATENCY["command" if kind == "command" else type(r)] for kind, t, r in events]
    delivered = [events[i] for i in sorted(range(len(events)), key=lambda i: (arrival[i], i))]
    # equal stamps in arrival order, as the filter orders them
    stamp_order = [events[i] for i in sorted(range(len(events)), key=lambda i: (events[i][1], arrival[i], i))]
    newest, late = -math.inf, 0
    for _, t, _ in delivered:
        late += t < newest
        newest = max(newest, t)
    assert late > 150  # every velocity and command, a fifth of the altitudes
    x0 = truth[min(truth)] + GUESS_ERROR
    model = QuadrotorModel.from_params(model_params)
    ref, ukf = QuadUKF(model, params, x0, t0=0.0), QuadUKF(model, params, x0, t0=0.0)
    assert all(_feed(ref, stamp_order, n_ground))
    assert all(_feed(ukf, delivered, n_ground))
    assert ukf.t == ref.t == max(t for _, t, _ in events)
    np.testing.assert_allclose(ukf.state, ref.state, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ukf.covariance, ref.covariance, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(ukf.u_q, ref.u_q)
    # each message counted once, however many replays went over it
    counts = {"imu": sum(isinstance(r, ImuReading) for k, _, r in events if k == "reading"),
              "altitude": sum(isinstance(r, AltitudeReading) for k, _, r in events if k == "reading"),
              "velocity": sum(isinstance(r, VelocityReading) for k, _, r in events if k == "reading"),
              "command": sum(k == "command" for k, _, _ in events)}
    assert ukf.accepted == ref.accepted == counts
    assert ukf.dropped == ref.dropped == {}


def test_a_late_command_acts_from_its_stamp(model_params, params):
    """Two commands that arrive 0.1-0.2 s late, the newer one first: the filter ends as one that got
    them in stamp order, under the newer one; without them it would be elsewhere."""
    model = QuadrotorModel.from_params(model_params)
    x0 = model.hover_state((0.0, 0.0, 1.0))
    commands = [(0.205, np.array([0.2, 0.3, 0.0, 0.0])), (0.305, np.array([0.0, -0.2, 0.1, 0.5]))]
    imu = [(0.01 * k, np.eye(3), np.zeros(3)) for k in range(1, 61)]
    in_order, late, without = (QuadUKF(model, params, x0) for _ in range(3))
    pending = list(commands)
    for t, R, w in imu:
        while pending and pending[0][0] <= t:
            assert in_order.set_command(*pending.pop(0))
        for f in (in_order, late, without):
            assert f.update_imu(t, R, w)
        if t == 0.4:  # the newer one first, then the older one
            assert late.set_command(*commands[1]) and late.set_command(*commands[0])
    assert late.t == in_order.t == 0.6
    np.testing.assert_allclose(late.state, in_order.state, rtol=0, atol=1e-9)
    np.testing.assert_allclose(late.covariance, in_order.covariance, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(late.u_q, commands[1][1])
    assert late.t_command == 0.305 and late.accepted == in_order.accepted == {"imu": 60, "command": 2}
    assert np.max(np.abs(late.state - without.state)) > 0.01


def test_a_measurement_just_before_the_start_is_fused_at_the_start(model_params, params):
    model = QuadrotorModel.from_params(model_params)
    x0 = model.hover_state((0.0, 0.0, 1.0))
    ukf = QuadUKF(model, params, x0, t0=1.0)
    assert ukf.update_imu(1.01, np.eye(3), np.zeros(3))
    assert ukf.update_altitude(1.0 - params.late_tolerance_s / 2, 1.05)
    assert not ukf.update_altitude(1.0 - 2.0 * params.late_tolerance_s, 1.05)
    assert ukf.t == 1.01 and ukf.accepted["altitude"] == 1 and ukf.dropped == {"altitude.stale": 1}
    assert ukf.state[2] > 1.0


def test_the_state_after_a_measurement_leaves_the_later_commands_out(model_params, params):
    """quad_estimator publishes it, at the measurement's stamp, once the newest measurement is too old
    to predict from: commands alone must not make an estimate look fresh (docs/design.md section 3)."""
    model = QuadrotorModel.from_params(model_params)
    x0 = model.hover_state((0.0, 0.0, 1.0))
    R0, w0 = np.eye(3), np.zeros(3)
    commanded, measured = QuadUKF(model, params, x0), QuadUKF(model, params, x0)
    for f in (commanded, measured):
        f.update_imu(0.01, R0, w0)
    # the bridge's command acts 50 ms after it was sent: it takes the filter past the IMU
    commanded.set_command(0.06, [0.5, 0.0, 0.1, 0.0])
    commanded.set_command(0.14, [0.4, 0.0, 0.1, 0.0])
    assert commanded.update_imu(0.02, R0, w0)  # late: fused before the commands, which are re-applied
    measured.update_imu(0.02, R0, w0)
    assert commanded.t == 0.14
    at = commanded.state_after(0.02)
    assert at.t == 0.02
    np.testing.assert_allclose(at.x, measured.state, rtol=0, atol=1e-12)
    np.testing.assert_allclose(at.P, measured.covariance, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(at.extra["u_q"], np.zeros(4))  # the command in force then
    # the output of that state, not of the commanded one
    y, _ = commanded.transform(lambda s: s[:, 2:3], rows=True, at=at)
    assert y[0] == pytest.approx(measured.state[2], abs=1e-9)
    # with no event after it, the current state; beyond the history's reach, None
    assert measured.state_after(0.02).t == 0.02
    for t in np.arange(0.03, 1.0, 0.01):
        commanded.update_imu(t, R0, w0)
    assert commanded.state_after(0.02) is None
