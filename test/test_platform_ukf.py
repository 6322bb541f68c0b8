"""UKF 2: a robot turning on a slope, seen through noisy marker poses from an imperfect quadrotor estimate.

The robot climbs across a 10 deg slope (steepest ascent to its left) at 0.3 m/s carrying the
paper's 18.5 deg platform, and turns at 0.2 rad/s from t = 1 s. The quadrotor flies 1.5 m
behind and 0.4 m above the platform, rolling, pitching and yawing a little. The filter gets the
quadrotor estimate as UKF 1 delivers it: its position drifting as a random walk (x and y are
dead-reckoned), its attitude with white errors, each with its covariance reported; and 30 Hz
marker poses with the noise of estimators.yaml, none from t = 6 s to 7 s. It starts 0.3 m and
0.3 rad (yaw) off, with v = omega = 0.
"""

import copy
import dataclasses
import math

import numpy as np
import pytest

from uav_landing.estimation import PlatformUKF
from uav_landing.estimation.platform_ukf import _log, x_m_of
from uav_landing.estimation.timed_ukf import wrap
from uav_landing.geometry import R_to_euler, axis_angle_to_R, euler_to_R, rot_z
from uav_landing.models import CameraModel, MobileRobotModel, PlatformGeometry
from uav_landing.models.mobile_robot import attitude_on_ground, ground_normal, range_to_plane
from uav_landing.params import PlatformEstimatorParams, load_group

from conftest import CONFIG

DT = 1.0 / 30.0
DURATION = 10.0
LOSS = (6.0, 7.0)
T_CONVERGED = 2.0  # s
INSIDE = 0.97  # fraction of per-axis samples within 3 sigma after T_CONVERGED (Gaussian: 0.9973)
QUAD_DRIFT = 0.02  # m/sqrt(s): random walk of the quadrotor's position estimate
QUAD_ATTITUDE_STD = np.array([0.004, 0.004, 0.006])  # rad: UKF 1's attitude std (test_quad_ukf)
GUESS_ERROR = np.array([0.3, -0.25, 0.1, 0.05, -0.05, 0.3])
NAMES = ["P_m.x", "P_m.y", "P_m.z", "phi_m", "theta_m", "psi_m", "v", "omega",
         "P_p.x", "P_p.y", "P_p.z", "phi_p", "theta_p", "psi_p", "V_p.x", "V_p.y", "V_p.z", "omega_p.z"]


def u_m(t):
    return np.array([0.3, 0.0 if t < 1.0 else 0.2])


@pytest.fixture(scope="module")
def params():
    return load_group(PlatformEstimatorParams, CONFIG / "estimators.yaml", "ukf", "platform_estimator")


@pytest.fixture(scope="module")
def setup(model_params):
    return PlatformGeometry.from_params(model_params.platform), CameraModel(model_params.camera)


def quad_pose(x_m, geometry, t):
    """The true quadrotor state behind the platform, camera towards it."""
    P_p = geometry.pose(x_m)[0]
    psi = x_m[8]
    x_q = np.zeros(12)
    x_q[0:3] = P_p + rot_z(psi) @ np.array([-1.5, 0.1 * math.sin(t), 0.4])
    x_q[6:9] = [0.05 * math.sin(1.3 * t), 0.08 * math.cos(0.9 * t), psi + 0.1 * math.sin(0.5 * t)]
    return x_q


def marker(camera, geometry, x_q, x_m, p, rng):
    """A detector's noisy (P_pc, R_cp) of the true platform from the true camera."""
    P_p, R_p = geometry.pose(x_m)
    w = p.marker_rotation_std_rad * rng.standard_normal(3)
    return (camera.point_in_camera(x_q, P_p) + np.asarray(p.marker_position_std_m) * rng.standard_normal(3),
            camera.pose(x_q)[1].T @ R_p @ axis_angle_to_R(w, np.linalg.norm(w)))


def outputs(ukf, x_m, geometry, t):
    """Errors and stds of [P_m, euler_m, v, omega, P_p, euler_p, V_p, omega_p.z] (18)."""
    xm, P_xm = ukf.robot_state()
    u, P_u = ukf.inputs()
    y, P_y = ukf.platform_state()
    P_p, R_p = geometry.pose(x_m)
    V_p, omega_p = geometry.velocity(x_m)
    i = [0, 1, 2, 6, 7, 8]
    e = np.concatenate([xm[i] - x_m[i], u - u_m(t), y[0:3] - P_p, y[3:6] - R_to_euler(R_p),
                        y[6:9] - V_p, [y[11] - omega_p[2]]])
    e[[3, 4, 5, 11, 12, 13]] = wrap(e[[3, 4, 5, 11, 12, 13]])
    s = np.sqrt(np.concatenate([np.diag(P_xm)[i], np.diag(P_u), np.diag(P_y)[0:9], [P_y[11, 11]]]))
    return e, s


@pytest.fixture(scope="module")
def tracking(setup, params):
    """(times, errors, stds, filter) over the run."""
    geometry, camera = setup
    rng = np.random.default_rng(11)
    n = ground_normal(math.radians(10.0), math.radians(90.0))
    x_m = MobileRobotModel.state(np.zeros(3), attitude_on_ground(n, 0.0), u_m(0.0))
    s0 = np.concatenate([x_m[0:3], x_m[6:9]]) + GUESS_ERROR
    ukf = PlatformUKF(geometry, camera, params, np.concatenate([s0, [0.0, 0.0]]), t0=0.0)
    drift = np.zeros(3)
    ts, errors, sigmas = [], [], []
    for k in range(1, round(DURATION / DT) + 1):
        t = k * DT
        x_m = MobileRobotModel.step(x_m, u_m(t - DT), DT)
        drift += QUAD_DRIFT * math.sqrt(DT) * rng.standard_normal(3)
        x_q = quad_pose(x_m, geometry, t)
        x_q_est = x_q.copy()
        x_q_est[0:3] += drift
        x_q_est[6:9] += QUAD_ATTITUDE_STD * rng.standard_normal(3)
        P_q = np.zeros((12, 12))
        P_q[0:3, 0:3] = np.eye(3) * QUAD_DRIFT**2 * t
        P_q[6:9, 6:9] = np.diag(QUAD_ATTITUDE_STD**2)
        if LOSS[0] <= t < LOSS[1]:
            ukf.predict(t)
        else:
            assert ukf.update_marker(t, *marker(camera, geometry, x_q, x_m, params, rng), x_q_est, P_q)
        e, s = outputs(ukf, x_m, geometry, t)
        ts.append(t)
        errors.append(e)
        sigmas.append(s)
    return np.array(ts), np.array(errors), np.array(sigmas), ukf


def test_tracks_a_turning_robot_on_a_slope_within_3_sigma(tracking):
    ts, E, S, ukf = tracking
    after = ts >= T_CONVERGED
    inside = np.mean(np.abs(E[after]) <= 3.0 * S[after], axis=0)
    assert np.all(inside >= INSIDE), dict(zip(NAMES, inside.round(3)))
    # v and omega converge to the truth from 0: within 5 cm/s and 0.05 rad/s (rms), 3 sigma
    # bounds below 0.25 m/s and 0.25 rad/s, once the marker is back too
    seen = after & ((ts < LOSS[0]) | (ts >= LOSS[1] + 1.0))
    rms = np.sqrt(np.mean(E[seen] ** 2, axis=0))
    assert rms[6] < 0.05 and rms[7] < 0.05, rms
    assert np.all(3.0 * S[seen][:, 6:8] < 0.25)
    # the robot's roll and pitch (the slope) and yaw to within 1.5 deg
    assert np.all(rms[3:6] < math.radians(1.5)), rms
    assert ukf.dropped == {}


def test_coasts_through_a_one_second_marker_loss_with_growing_covariance(tracking):
    ts, E, S, _ = tracking
    lost = (ts >= LOSS[0]) & (ts < LOSS[1])
    S_lost = S[lost]
    # the filter's own uncertainty (position, yaw, v, omega) grows at every step of the loss
    for j in (0, 1, 5, 6, 7):
        assert np.all(np.diff(S_lost[:, j]) > 0.0), NAMES[j]
    assert np.all(np.abs(E[lost]) <= 3.0 * S_lost)
    # and shrinks back once the marker is seen again
    back = (ts >= LOSS[1] + 1.0) & (ts < LOSS[1] + 1.1)
    assert np.all(S[back][0, [5, 6, 7]] < S_lost[-1, [5, 6, 7]])


def test_outputs_at_a_later_time_are_the_prediction_and_leave_the_filter_alone(tracking):
    ukf = tracking[3]
    t, x, P = ukf.t, ukf.state, ukf.covariance
    later = copy.deepcopy(ukf)
    later.predict(t + 0.1)
    for name in ("robot_state", "platform_state", "inputs"):
        y, Py = getattr(ukf, name)(t + 0.1)
        y_ref, Py_ref = getattr(later, name)()
        np.testing.assert_allclose(y, y_ref, atol=1e-12)
        np.testing.assert_allclose(Py, Py_ref, atol=1e-12)
    assert ukf.t == t
    np.testing.assert_array_equal(ukf.state, x)
    np.testing.assert_array_equal(ukf.covariance, P)
    # inputs() at the filter's time is the filter's own (v, omega) block
    u, P_u = ukf.inputs()
    np.testing.assert_allclose(u, x[6:8], atol=1e-12)
    np.testing.assert_allclose(P_u, P[6:8, 6:8], atol=1e-12)


def test_robot_pose_from_marker_inverts_the_measurement(setup, params):
    geometry, camera = setup
    n = ground_normal(math.radians(13.0), 0.3)
    x_m = MobileRobotModel.state(np.array([0.4, -0.2, 0.1]), attitude_on_ground(n, 0.7), [0.3, 0.1])
    s = np.concatenate([x_m[0:3], x_m[6:9], [0.3, 0.1]])
    x_q = quad_pose(x_m, geometry, 0.3)
    ukf = PlatformUKF(geometry, camera, params, np.zeros(8))
    P_m, euler_m = ukf.robot_pose_from_marker(*ukf.marker_pose(s, x_q), x_q)
    np.testing.assert_allclose(P_m, x_m[0:3], atol=1e-12)
    np.testing.assert_allclose(euler_m, x_m[6:9], atol=1e-12)
    # the marker pose is the platform frame in the optical frame (x right, y down, z ahead): the
    # platform lies ahead, its normal points up (-y) and leans back towards the camera (-z)
    P_pc, R_cp = ukf.marker_pose(s, x_q)
    assert P_pc[2] > 1.0 and R_cp[1, 2] < -0.7 and R_cp[2, 2] < 0.0


def test_nan_and_stale_marker_poses_are_dropped_and_counted(setup, params):
    geometry, camera = setup
    x_m = MobileRobotModel.state(np.zeros(3), np.zeros(3), [0.3, 0.0])
    s = np.concatenate([x_m[0:3], x_m[6:9], [0.3, 0.0]])
    x_q = quad_pose(x_m, geometry, 0.0)
    ukf = PlatformUKF(geometry, camera, params, s)
    P_pc, R_cp = ukf.marker_pose(s, x_q)
    assert ukf.update_marker(0.5, P_pc, R_cp, x_q)
    x, P = ukf.state, ukf.covariance
    assert not ukf.update_marker(0.6, P_pc * np.nan, R_cp, x_q)
    assert not ukf.update_marker(0.6, P_pc, R_cp, x_q, np.full((12, 12), np.inf))
    # older than the replay window (and the tolerance beyond it)
    assert not ukf.update_marker(0.5 - params.replay_window_s - params.late_tolerance_s - 0.01, P_pc, R_cp, x_q)
    assert not ukf.update_marker(math.inf, P_pc, R_cp, x_q)
    np.testing.assert_array_equal(ukf.state, x)
    np.testing.assert_array_equal(ukf.covariance, P)
    assert ukf.dropped == {"marker.nan": 3, "marker.stale": 1} and ukf.accepted["marker"] == 1
    # a detector's own covariance replaces the configured one: a vaguer pose teaches less
    sure, vague = (PlatformUKF(geometry, camera, params, s) for _ in range(2))
    R_cfg = np.diag(np.concatenate([params.marker_position_std_m, [params.marker_rotation_std_rad] * 3]) ** 2)
    assert sure.update_marker(0.5, P_pc, R_cp, x_q) and vague.update_marker(0.5, P_pc, R_cp, x_q, R_marker=4 * R_cfg)
    assert np.trace(vague.covariance[0:6, 0:6]) > np.trace(sure.covariance[0:6, 0:6])


def _over_platform(geometry, x_m, height, along=-0.2):
    """A quadrotor state `height` above the platform plane (along -z), `along` m behind its centre."""
    P_p, R_p = geometry.pose(x_m)
    foot = P_p + R_p @ np.array([along, 0.0, 0.0])
    x_q = np.zeros(12)
    x_q[0:3] = foot + np.array([0.0, 0.0, height])
    return x_q


def test_altimeter_ranges_over_the_platform_correct_the_height_above_it(setup, params, model_params):
    """After a marker loss the estimate sits 7 cm behind the robot on the paper's 31.5 deg ramp:
    a landing surface 2.6 cm too high under the drone. Ranges to the platform fix that height;
    ranges to the ground below it (0.3 m or more further) are refused by the gate."""
    geometry, camera = setup
    ramp = attitude_on_ground(ground_normal(math.radians(13.0), 0.0), 0.0)
    s_true = np.concatenate([[0.0, 0.0, 0.0], ramp, [0.25, 0.0]])
    s_est = s_true.copy()
    s_est[0] -= 0.07 * math.cos(math.radians(13.0))
    s_est[2] -= 0.07 * math.sin(math.radians(13.0))
    P0 = np.diag([0.05, 0.05, 0.05, 0.02, 0.02, 0.02, 0.05, 0.05]) ** 2
    size = model_params.platform.size_m
    ukf = PlatformUKF(geometry, camera, params, s_est, t0=0.0, P0=P0, platform_size=size)
    x_q = _over_platform(geometry, x_m_of(s_true), 0.15)
    truth = ukf.range_below(s_true, x_q[0:3])[0]

    def height_error():
        return ukf.range_below(ukf.state, x_q[0:3])[0] - truth

    assert abs(height_error()) > 0.02
    rng = np.random.default_rng(3)
    # a ground range first: a drone whose estimate has it over the platform, a sonar seeing 0.4 m further
    assert not ukf.update_range(1e-3, truth + 0.4, x_q)
    assert ukf.dropped["range.gated"] == 1
    for k in range(8):  # 0.3 s at 25 Hz; the robot stands still for the test's sake
        ukf.ukf.x[6:8] = 0.0
        assert ukf.update_range(1e-3 * (k + 2), truth + rng.normal(0.0, 0.02), x_q)
    assert abs(height_error()) < 0.01
    # nowhere near the platform: a range there is the ground's, and one that is not (the robot's
    # body, 0.4 m nearer) is gated; without ground ranges neither is fused
    far = x_q.copy()
    far[0] -= 2.0
    ground = _ground_range(x_m_of(ukf.state), far[0:3])
    assert not ukf.update_range(0.1, ground - 0.4, far)
    assert ukf.dropped["range.ground_gated"] == 1
    assert ukf.update_range(0.11, ground + 0.01, far) and ukf.accepted["range_ground"] == 1
    ukf.params = dataclasses.replace(params, altitude_ground_gate_sigma=0.0)
    assert not ukf.update_range(0.12, ground, far)
    assert ukf.dropped["range.off_platform"] == 1


def _ground_range(x_m, P_q):
    """What the sonar reads from P_q over the ground the robot x_m stands on."""
    return float(range_to_plane(P_q, x_m[0:3], euler_to_R(x_m[6:9])))


def _clearance(geometry, s, P_q):
    """The quadrotor's distance from the platform plane along its normal, for robot state s."""
    P_p, R_p = geometry.pose(x_m_of(s))
    return float(R_p[:, 2] @ (P_q - P_p))


@pytest.mark.parametrize("ground_ranges", [True, False])
def test_ranges_to_the_ground_hold_the_platform_to_the_drone_through_the_blind_approach(
        setup, params, model_params, ground_ranges):
    """The marker is out of view and the estimate of the drone's height (UKF 1's) has drifted 2 cm
    up: the platform, estimated relative to it, sits 1.7 cm too far along its normal. The sonar still
    sees the ground the robot drives on: 0.5 s of its ranges (25 Hz, 2 cm noise) take the error below
    7 mm; without them it stays."""
    geometry, camera = setup
    p = params if ground_ranges else dataclasses.replace(params, altitude_ground_gate_sigma=0.0)
    ramp = attitude_on_ground(ground_normal(math.radians(13.0), 0.0), 0.0)
    s_true = np.concatenate([[0.0, 0.0, 0.0], ramp, [0.25, 0.0]])
    s_est = s_true.copy()
    P0 = np.diag([0.02, 0.02, 0.02, 0.01, 0.01, 0.01, 0.02, 0.02]) ** 2
    ukf = PlatformUKF(geometry, camera, p, s_est, t0=0.0, P0=P0, platform_size=model_params.platform.size_m)
    ukf.last_marker_t = -1.0  # the marker left the image a while ago
    rng = np.random.default_rng(8)
    x_m = x_m_of(s_true)
    for k in range(1, 14):
        t = k / 25.0
        x_m = MobileRobotModel.step(x_m, s_true[6:8], 1.0 / 25.0)
        P_p = geometry.pose(x_m)[0]
        P_q = P_p + np.array([-1.0, 0.0, 0.5])  # behind and above the platform, over the ramp
        truth = _ground_range(x_m, P_q)
        x_q = np.concatenate([P_q + [0.0, 0.0, 0.02], np.zeros(9)])  # UKF 1's estimate, 2 cm high
        assert ukf.update_range(t, truth + rng.normal(0.0, 0.02), x_q) == ground_ranges
    s_now = np.concatenate([x_m[0:3], x_m[6:9], s_true[6:8]])
    error = _clearance(geometry, ukf.state, x_q[0:3]) - _clearance(geometry, s_now, P_q)
    if ground_ranges:
        assert abs(error) < 0.007 and ukf.accepted["range_ground"] == 13  # 1.3-5.2 mm over 8 seeds
    else:
        assert abs(error) > 0.015 and ukf.dropped["range.off_platform"] == 13


def test_altimeter_ranges_wait_for_the_marker_to_leave_the_image(setup, params, model_params):
    geometry, camera = setup
    s = np.zeros(8)
    ukf = PlatformUKF(geometry, camera, params, s, t0=0.0, platform_size=model_params.platform.size_m)
    x_q = _over_platform(geometry, x_m_of(s), 0.2)
    P_pc, R_cp = ukf.marker_pose(s, x_q)
    assert ukf.update_marker(0.01, P_pc, R_cp, x_q)
    r = ukf.range_below(s, x_q[0:3])[0]
    assert not ukf.update_range(0.05, r, x_q)
    assert ukf.dropped["range.marker_in_view"] == 1
    assert ukf.update_range(0.12, r, x_q)
    # without the platform's size the filter cannot tell what is below: ranges are not fused
    blind = PlatformUKF(geometry, camera, params, s, t0=0.0)
    assert not blind.update_range(0.2, r, x_q)


def _quad_trajectory(t):
    """A drone at constant velocity and constant Euler rates: x_q(t) in closed form."""
    from uav_landing.geometry import E_inv

    euler = np.array([0.05, -0.3, 3.1]) + np.array([0.2, -0.5, 0.8]) * t
    x = np.zeros(12)
    x[0:3] = np.array([1.0, -0.5, 0.9]) + np.array([2.0, 0.3, -0.4]) * t
    x[3:6] = [2.0, 0.3, -0.4]
    x[6:9] = wrap(euler)
    # body rates that give exactly those Euler rates at t
    x[9:12] = np.linalg.solve(np.asarray(E_inv(x[6:9]), dtype=float), [0.2, -0.5, 0.8])
    return x


def test_quad_state_at_a_stamp_between_or_after_the_published_ones():
    """What platform_estimator pairs a marker pose with: UKF 1 publishes every 20 ms, the camera
    runs at 30 Hz. Between two states the pairing is the state at the image's own stamp (exact for
    constant velocity and Euler rates), also across yaw = pi and whatever the arrival order; after
    the newest one, that state carried forward with its velocity and rates (first order)."""
    from uav_landing.estimation.quad_history import QuadHistory

    h = QuadHistory(maxlen=10)
    stamps = [0.02 * k for k in range(12)]
    for t in stamps[::2] + stamps[1::2]:  # out of order
        h.add(t, _quad_trajectory(t), np.eye(12) * (1.0 + t))
    assert len(h) == 10  # the oldest two went
    assert h.at(0.01, 0.2) is not None and h.at(-0.2, 0.1) is None  # 0.01: carried back from 0.04
    for t in (0.0433, 0.1, 0.1667, 0.2):  # yaw passes pi near t = 0.05
        x, P = h.at(t, 0.05)
        truth = _quad_trajectory(t)
        np.testing.assert_allclose(x[0:6], truth[0:6], atol=1e-12)
        np.testing.assert_allclose(wrap(x[6:9] - truth[6:9]), 0.0, atol=1e-3)  # linear between 20 ms
        # the two states' covariances blended; their motion explains the step between them
        t0 = max(s for s in stamps[2:] if s <= t)
        w = (t - t0) / 0.02
        if w > 1e-9:
            np.testing.assert_allclose(P, np.eye(12) * (1.0 + t0 + 0.02 * w), rtol=1e-9, atol=1e-9)
    # 7 ms past the newest state (the image arrived first): position exact, angles to first order
    x, _ = h.at(0.227, 0.05)
    truth = _quad_trajectory(0.227)
    np.testing.assert_allclose(x[0:3], truth[0:3], atol=1e-12)
    np.testing.assert_allclose(wrap(x[6:9] - truth[6:9]), 0.0, atol=1e-4)
    # the nearest state alone (what the node did before) is 7 ms of motion off: 1.4 cm here
    assert np.linalg.norm(_quad_trajectory(0.22)[0:3] - truth[0:3]) > 0.014
    # a stamp given twice keeps the newer estimate
    h.add(0.22, _quad_trajectory(0.3), np.eye(12))
    np.testing.assert_allclose(h.at(0.22, 0.05)[0][0:3], _quad_trajectory(0.3)[0:3])
    assert h.at(0.5, 0.1) is None
    with pytest.raises(ValueError):
        QuadHistory(0)


def test_quad_state_between_the_filters_start_and_its_first_altitude_is_not_confident():
    """UKF 1 starts at height 0 with a 1 m std and is at the true 1.05 m, 2.5 cm sure, one
    altitude later. A marker pose stamped between them gets an interpolated height that is
    tens of centimetres off: its std must say so, so that platform_estimator
    (max_quad_height_std_m 0.5) does not start UKF 2 from it. Taking the nearer state's
    covariance, as before, gave 2.5 cm for a height 0.32 m off."""
    from uav_landing.estimation.quad_history import QuadHistory

    h = QuadHistory(maxlen=10)
    start, fused = np.zeros(12), np.zeros(12)
    fused[2] = 1.05
    h.add(0.72, start, np.diag([1.0] * 6 + [0.04] * 3 + [0.25] * 3))
    P1 = np.diag([0.02 ** 2, 0.02 ** 2, 0.025 ** 2] + [0.01] * 3 + [1e-4] * 3 + [1e-3] * 3)
    h.add(0.74, fused, P1)
    h.add(0.76, fused, P1)
    for t in (0.725, 0.734, 0.739):
        x, P = h.at(t, 0.05)
        error, std = abs(x[2] - 1.05), np.sqrt(P[2, 2])
        assert error > 0.05 and std > error  # never surer than it is right
        if error > 0.2:
            assert std > 0.5
    # between two consistent estimates (no step their velocities leave unexplained): P1 as is
    np.testing.assert_allclose(h.at(0.75, 0.05)[1], P1)


class _OnePointAtATime:
    """UKF 2's models through the numpy code, one sigma point after the other: the reference for
    the filter's CasADi functions mapped over all of them."""

    def __init__(self, ukf):
        self.ukf = ukf

    def process(self, sigmas, dt):
        def fx(s):
            x1 = MobileRobotModel.step(x_m_of(s), s[6:8], dt)
            return np.concatenate([x1[0:3], x1[6:9], s[6:8]])

        return np.array([fx(s) for s in sigmas])

    def _marker(self, s, x_q, R_ref):
        P, R = self.ukf.marker_pose(s, np.asarray(x_q, dtype=float))
        E = R_ref.T @ R
        return np.concatenate([P, _log(E), [(np.trace(E) - 1.0) / 2.0]])

    def marker(self, sigmas, x_q, R_ref):
        return np.array([self._marker(s, x_q, R_ref) for s in sigmas])

    def marker_over_attitude(self, s, X_q, R_ref):
        return np.array([self._marker(s, x_q, R_ref) for x_q in X_q])

    def range(self, sigmas, P_q):
        return np.array([[self.ukf.range_below(s, P_q)[0]] for s in sigmas])

    def ground_range(self, sigmas, P_q):
        return np.array([[_ground_range(x_m_of(s), P_q)] for s in sigmas])

    def robot(self, sigmas):
        return np.array([x_m_of(s) for s in sigmas])

    def platform(self, sigmas):
        def g(s):
            x_m = x_m_of(s)
            P_p, R_p = self.ukf.geometry.pose(x_m)
            return np.concatenate([P_p, R_to_euler(R_p), *self.ukf.geometry.velocity(x_m)])

        return np.array([g(s) for s in sigmas])


@pytest.mark.parametrize("yaw_std", [0.3, 1.1], ids=["sigma points near the mean", "some near pi from it"])
def test_the_mapped_models_are_the_numpy_models_point_by_point(setup, params, model_params, yaw_std):
    """Marker, range (platform and ground) and output steps of the filter equal a filter evaluating
    each sigma point in numpy; with a yaw std of 1.1 rad (the points lie sqrt(8) sigma out) some are
    turned almost pi from the prediction, where the rotation vector needs scipy's form."""
    geometry, camera = setup
    ramp = attitude_on_ground(ground_normal(math.radians(13.0), 0.4), 0.3)
    s0 = np.concatenate([[0.2, -0.1, 0.05], ramp, [0.25, 0.15]])
    P0 = np.diag([0.1, 0.1, 0.05, 0.05, 0.05, yaw_std, 0.1, 0.1]) ** 2
    size = model_params.platform.size_m
    filters = [PlatformUKF(geometry, camera, params, s0, t0=0.0, P0=P0, platform_size=size) for _ in range(2)]
    mapped, reference = filters
    reference._batch = _OnePointAtATime(reference)
    x_m = x_m_of(s0)
    x_q = quad_pose(x_m, geometry, 0.0)
    P_q = np.diag(np.r_[[0.01] * 6, [0.02, 0.02, 0.03], [0.01] * 3]) ** 2
    P_pc, R_cp = reference.marker_pose(s0, x_q)
    above = _over_platform(geometry, x_m, 0.15)
    h = reference.range_below(s0, above[0:3])[0]
    behind = _over_platform(geometry, x_m, 0.5, along=-1.2)  # off the platform: the ground's range
    g = _ground_range(x_m, behind[0:3])
    for ukf in filters:
        assert ukf.update_marker(0.05, P_pc + 0.01, R_cp @ rot_z(0.02), x_q, P_q)
        assert ukf.update_range(0.2, g - 0.01, behind) and ukf.accepted["range_ground"] == 1
        assert ukf.update_range(0.24, h + 0.01, above) and ukf.accepted["range"] == 1
    for a, b in zip(mapped.ukf.sigmas_f, reference.ukf.sigmas_f):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    np.testing.assert_allclose(mapped.state, reference.state, rtol=0, atol=1e-10)
    np.testing.assert_allclose(mapped.covariance, reference.covariance, rtol=0, atol=1e-10)
    for name in ("robot_state", "platform_state", "inputs"):
        for t in (None, 0.5):
            for got, want in zip(getattr(mapped, name)(t), getattr(reference, name)(t)):
                np.testing.assert_allclose(got, want, rtol=0, atol=1e-10, err_msg=name)
    # and the case the second parameter is there for happened
    sig = mapped.points.sigma_points(s0, P0)
    R_ref = mapped.marker_pose(s0, x_q)[1]
    near_pi = int(np.sum(mapped._batch.marker(sig, x_q, R_ref)[:, 6] < -0.99))
    assert (near_pi > 0) == (yaw_std > 1.0)


def mirrored(P_pc, R_cp):
    """IPPE's other solution for a square seen obliquely: its normal reflected about the line of sight."""
    l = P_pc / np.linalg.norm(P_pc)
    n = R_cp[:, 2]
    n2 = 2.0 * (n @ l) * l - n
    axis = np.cross(n, n2)
    return axis_angle_to_R(axis, math.atan2(np.linalg.norm(axis), n @ n2)) @ R_cp


def _seen_for(ukf, geometry, camera, params, rng, t0, t1, x_m0):
    """Fuse the noisy detector's poses of the robot (x_m0 at t0, driving u_m) over (t0, t1]:
    (x_m, x_q) at t1 and how many poses the filter took."""
    x_m = x_m0.copy()
    accepted = 0
    for k in range(round((t1 - t0) / DT)):
        t = t0 + (k + 1) * DT
        x_m = MobileRobotModel.step(x_m, u_m(t - DT), DT)
        x_q = quad_pose(x_m, geometry, t)
        accepted += ukf.update_marker(t, *marker(camera, geometry, x_q, x_m, params, rng), x_q)
    return x_m, x_q, accepted


def _robot_on_slope():
    n = ground_normal(math.radians(10.0), math.radians(90.0))
    return MobileRobotModel.state(np.zeros(3), attitude_on_ground(n, 0.0), u_m(0.0))


@pytest.mark.parametrize("bad", ["mirrored", "10 cm aside"])
def test_a_mirrored_or_displaced_marker_pose_is_not_fused(setup, params, bad):
    geometry, camera = setup
    rng = np.random.default_rng(5)
    x_m = _robot_on_slope()
    s0 = np.concatenate([x_m[0:3], x_m[6:9], u_m(0.0)])
    ukf = PlatformUKF(geometry, camera, params, s0, t0=0.0)
    x_m, x_q, accepted = _seen_for(ukf, geometry, camera, params, rng, 0.0, 1.0, x_m)
    assert accepted == 30 and ukf.dropped == {}
    t = 1.0 + DT
    x_m = MobileRobotModel.step(x_m, u_m(1.0), DT)
    x_q = quad_pose(x_m, geometry, t)
    P_pc, R_cp = ukf.marker_pose(np.concatenate([x_m[0:3], x_m[6:9], u_m(t)]), x_q)
    if bad == "mirrored":
        R_cp = mirrored(P_pc, R_cp)
        assert np.degrees(np.arccos((np.trace(R_cp.T @ ukf.marker_pose(ukf.state, x_q)[1]) - 1) / 2)) > 20.0
    else:
        P_pc = P_pc + np.array([0.1, 0.0, 0.0])
    ungated = copy.deepcopy(ukf)
    ungated.params = dataclasses.replace(params, marker_gate_chi2=0.0)
    before = ukf.platform_state()[0]
    assert not ukf.update_marker(t, P_pc, R_cp, x_q)
    assert ukf.dropped == {"marker.gated": 1} and ukf.last_marker_d2 > params.marker_gate_chi2
    # without the gate that one pose throws the estimate: the mirrored one tilts the platform by
    # about 12 deg and v by 0.1 m/s, the displaced one moves it by about 3.5 cm
    assert ungated.update_marker(t, P_pc, R_cp, x_q)
    after = ungated.platform_state()[0]
    if bad == "mirrored":
        assert np.max(np.abs(np.degrees(wrap(after[3:6] - before[3:6])))) > 5.0
        assert abs(ungated.state[6] - ukf.state[6]) > 0.05
    else:
        assert np.linalg.norm(after[0:3] - before[0:3]) > 0.02
    # the gated filter goes on with the good poses, as if the bad one had not come
    x_m, x_q, accepted = _seen_for(ukf, geometry, camera, params, rng, t, t + 1.0, x_m)
    assert accepted == 30 and ukf.dropped == {"marker.gated": 1}
    e, s = outputs(ukf, x_m, geometry, t + 1.0)
    assert np.all(np.abs(e) <= 3.0 * s), dict(zip(NAMES, (e / s).round(1)))


def test_a_filter_that_gates_every_pose_for_the_reset_time_starts_again(setup, params):
    geometry, camera = setup
    rng = np.random.default_rng(6)
    x_m = _robot_on_slope()
    # a start 0.4 m off that the filter is sure of: every true pose is gated
    s0 = np.concatenate([x_m[0:3] + [0.4, -0.2, 0.0], x_m[6:9], u_m(0.0)])
    ukf = PlatformUKF(geometry, camera, params, s0, t0=0.0, P0=np.diag([0.01] * 3 + [0.01] * 3 + [0.05, 0.05]) ** 2)
    x_m, x_q, accepted = _seen_for(ukf, geometry, camera, params, rng, 0.0, 2.0, x_m)
    gated = ukf.dropped["marker.gated"]
    # gated for marker_gate_reset_s (15 poses at 30 Hz), then a restart from the next pose
    assert gated == round(params.marker_gate_reset_s / DT) and ukf.dropped["marker.gate_reset"] == 1
    assert accepted == 60 - gated
    e, s = outputs(ukf, x_m, geometry, 2.0)
    assert np.all(np.abs(e[8:11]) < 0.03), e[8:11]  # the platform within 3 cm
    assert np.all(np.abs(e) <= 3.0 * s), dict(zip(NAMES, (e / s).round(1)))


def _seen_then_blind(geometry, camera, params, t_seen=2.0, t_end=3.0):
    """(kind, t, args) in stamp order: marker poses at 30 Hz up to t_seen, altimeter ranges to the
    ground at 25 Hz (between the frames) up to t_end, each with UKF 1's estimate at its stamp; the
    robot on the slope driving u_m, the quadrotor behind it as in :func:`quad_pose`."""
    rng = np.random.default_rng(12)
    stamps = [("marker", k * DT) for k in range(1, round(t_seen / DT) + 1)]
    stamps += [("range", 0.013 + 0.04 * j) for j in range(round((t_end - 0.013) / 0.04) + 1)]
    stamps.sort(key=lambda e: e[1])
    x_m, t_prev = _robot_on_slope(), 0.0
    events = []
    for kind, t in stamps:
        x_m = MobileRobotModel.step(x_m, u_m(t_prev), t - t_prev)
        t_prev = t
        x_q = quad_pose(x_m, geometry, t)
        x_q_est = x_q.copy()
        x_q_est[6:9] += QUAD_ATTITUDE_STD * rng.standard_normal(3)
        if kind == "marker":
            P_q = np.zeros((12, 12))
            P_q[0:3, 0:3] = np.eye(3) * 1e-4
            P_q[6:9, 6:9] = np.diag(QUAD_ATTITUDE_STD ** 2)
            events.append((kind, t, (*marker(camera, geometry, x_q, x_m, params, rng), x_q_est, P_q)))
        else:
            events.append((kind, t, (_ground_range(x_m, x_q[0:3]) + rng.normal(0.0, 0.02), x_q_est)))
    return events


def test_late_marker_poses_are_fused_at_their_stamps(setup, params, model_params):
    """Camera frames reach the filter 120 ms after ranges of the same instant: each marker pose
    comes after ranges up to 0.12 s newer. The filter ends where the same stream in stamp order
    takes it, to 1e-9, and counts as it does: a range fused on arrival that a late marker pose
    then puts within RANGE_AFTER_MARKER_S of the marker moves from ``range_ground`` to
    ``range.marker_in_view``."""
    geometry, camera = setup
    events = _seen_then_blind(geometry, camera, params)
    latency = {"marker": 0.15, "range": 0.03}
    arrival = [t + latency[kind] for kind, t, _ in events]
    delivered = sorted(range(len(events)), key=lambda i: (arrival[i], i))
    late = sum(events[i][1] < max(events[j][1] for j in delivered[:n]) for n, i in enumerate(delivered) if n)
    assert late >= 55  # nearly every marker pose
    s0 = np.concatenate([_robot_on_slope()[[0, 1, 2, 6, 7, 8]], u_m(0.0)])
    size = model_params.platform.size_m
    ref, ukf = (PlatformUKF(geometry, camera, params, s0, t0=0.0, platform_size=size) for _ in range(2))

    def feed(f, kind, t, args):
        return f.update_marker(t, *args) if kind == "marker" else f.update_range(t, *args)

    for kind, t, args in events:
        feed(ref, kind, t, args)
    returned = [feed(ukf, *events[i]) for i in delivered]
    fused_on_arrival = sum(ok for ok, i in zip(returned, delivered) if events[i][0] == "range")
    assert ukf.t == ref.t == events[-1][1]
    np.testing.assert_allclose(ukf.state, ref.state, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ukf.covariance, ref.covariance, rtol=1e-9, atol=1e-12)
    assert ukf.accepted == ref.accepted and ukf.dropped == ref.dropped
    # every pose fused; the blind second's ranges too; each range counted once, under its last verdict
    n_ranges = sum(kind == "range" for kind, _, _ in events)
    assert ukf.accepted["marker"] == 60 and ukf.accepted["range_ground"] >= 20
    assert ukf.accepted["range_ground"] + ukf.dropped["range.marker_in_view"] == n_ranges
    assert fused_on_arrival > ukf.accepted["range_ground"]
    assert ukf.last_marker_t == ref.last_marker_t == 2.0
