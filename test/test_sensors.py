"""The simulated sensors: closed-form readings without noise, the nominal noise, the rates, the parameter file."""

import math

import numpy as np
import pytest
import rclpy
from rclpy.node import Node

from uav_landing.geometry import euler_to_R
from uav_landing.models import MobileRobotModel, PlatformGeometry
from uav_landing.models.mobile_robot import attitude_on_ground, ground_normal, platform_tilt_R
from uav_landing.params import (PlatformEstimatorParams, QuadEstimatorParams, SensorParams, iter_params,
                                load_group)
from uav_landing.sim.sensors import (SimulatedSensors, body_velocity, specific_force, vertical_range)

from conftest import CONFIG

G = 9.81
ESTIMATORS = CONFIG / "estimators.yaml"
TILT = math.radians(18.5)
HALF = np.array([0.5, 0.35])
GEOMETRY = PlatformGeometry(np.array([0.0, 0.0, 0.45]), platform_tilt_R(18.5, "pitch"))
FLAT = np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def sensor_params():
    return load_group(SensorParams, ESTIMATORS, "sensors", "sim_plant")


def quad_at(P, euler=(0.0, 0.0, 0.0), V=(0.0, 0.0, 0.0), omega=(0.0, 0.0, 0.0)):
    return np.concatenate([P, V, euler, omega]).astype(float)


def robot_at(P=(0.0, 0.0, 0.0), n=FLAT, heading=0.0, u=(0.0, 0.0)):
    return MobileRobotModel.state(np.asarray(P, float), attitude_on_ground(n, heading), u)


def test_specific_force_of_a_level_hover_is_plus_g_on_body_z():
    np.testing.assert_allclose(specific_force(quad_at([0, 0, 1]), np.zeros(3), G), [0.0, 0.0, G], atol=1e-12)


def test_specific_force_of_a_tilted_steady_flight_and_of_free_fall():
    phi, theta = 0.2, -0.3
    x = quad_at([0, 0, 1], euler=(phi, theta, 1.0))
    f = specific_force(x, np.zeros(3), G)  # no acceleration: the rotors carry g along body z
    np.testing.assert_allclose(f, G * np.array([-math.sin(theta), math.cos(theta) * math.sin(phi),
                                                math.cos(theta) * math.cos(phi)]), atol=1e-12)
    np.testing.assert_allclose(specific_force(x, [0.0, 0.0, -G], G), np.zeros(3), atol=1e-12)


def test_body_velocity_is_the_velocity_over_ground_in_the_body_frame():
    x = quad_at([0, 0, 1], euler=(0.0, 0.0, math.pi / 2), V=(1.0, 0.0, 0.2))
    np.testing.assert_allclose(body_velocity(x), [0.0, -1.0, 0.2], atol=1e-12)


def test_altitude_over_the_tilted_platform_is_the_distance_along_world_z_to_its_plane():
    x_m = robot_at()
    P_p = GEOMETRY.pose(x_m)[0]
    # Above the centre: the height, whatever the tilt.
    assert vertical_range(P_p + [0, 0, 0.8], x_m, GEOMETRY, HALF, FLAT) == pytest.approx(0.8, abs=1e-12)
    # 0.4 m ahead: the front edge is raised, the plane is 0.4 tan(18.5 deg) higher there.
    r = vertical_range(P_p + [0.4, 0.1, 0.8], x_m, GEOMETRY, HALF, FLAT)
    assert r == pytest.approx(0.8 - 0.4 * math.tan(TILT), abs=1e-12)
    # 0.48 m ahead the vertical meets the plane 0.48 / cos(18.5 deg) = 0.506 m along it: off the
    # platform, so the sensor sees the ground.
    assert vertical_range(P_p + [0.48, 0.0, 0.8], x_m, GEOMETRY, HALF, FLAT) == pytest.approx(P_p[2] + 0.8)
    # Beside it, and below its plane inside its footprint: the ground.
    assert vertical_range(P_p + [0.0, 0.4, 0.8], x_m, GEOMETRY, HALF, FLAT) == pytest.approx(P_p[2] + 0.8)
    assert vertical_range(P_p + [0.0, 0.0, -0.1], x_m, GEOMETRY, HALF, FLAT) == pytest.approx(P_p[2] - 0.1)


def test_altitude_on_sloped_ground_and_over_a_turned_robot_on_it():
    n = ground_normal(math.radians(13.0), math.radians(30.0))
    P = np.array([2.0, -1.0, 1.5])
    z_ground = -(n[0] * P[0] + n[1] * P[1]) / n[2]
    assert vertical_range(P, robot_at([10, 0, 0], n), GEOMETRY, HALF, n) == pytest.approx(P[2] - z_ground, abs=1e-12)
    x_m = robot_at([0, 0, 0], n, heading=1.0)
    P_p, R_p = GEOMETRY.pose(x_m)
    r = vertical_range(P_p + [0.05, 0.05, 0.7], x_m, GEOMETRY, HALF, n)
    # the point r below lies in the platform plane
    assert R_p[:, 2] @ (P_p + [0.05, 0.05, 0.7 - r] - P_p) == pytest.approx(0.0, abs=1e-12)
    assert 0.5 < r < 0.8  # the platform, not the ground about 0.46 m below it


def readings(sensors, x_q, n=1):
    out = []
    for k in range(n):
        out.extend(sensors.read(k * 0.01, x_q, np.zeros(3), robot_at()))
    return out


def test_without_noise_the_readings_are_the_closed_form_values(sensor_params):
    x_q = quad_at([-2.0, 0.0, 1.2], euler=(0.1, -0.05, 0.7), V=(0.3, 0.1, -0.2), omega=(0.1, -0.2, 0.3))
    sensors = SimulatedSensors(sensor_params, "none", GEOMETRY, [1.0, 0.7], FLAT, G)
    imu, alt, vel = readings(sensors, x_q)
    np.testing.assert_array_equal(imu.R, euler_to_R(x_q[6:9]))
    np.testing.assert_array_equal(imu.omega, x_q[9:12])
    np.testing.assert_array_equal(imu.specific_force, specific_force(x_q, np.zeros(3), G))
    assert alt.range_m == 1.2
    np.testing.assert_array_equal(vel.v_body, body_velocity(x_q))
    # the quaternion a sensor_msgs/Imu carries (x, y, z, w) of a pure yaw
    yaw_only = readings(SimulatedSensors(sensor_params, "none", GEOMETRY, [1.0, 0.7], FLAT, G),
                        quad_at([0, 0, 1], euler=(0, 0, 0.7)))[0]
    np.testing.assert_allclose(yaw_only.quaternion_xyzw, [0, 0, math.sin(0.35), math.cos(0.35)], atol=1e-12)


def test_nominal_noise_has_the_configured_spread_and_is_reproducible_by_seed(sensor_params):
    p = sensor_params
    x_q = quad_at([-2.0, 0.0, 1.2], euler=(0.1, -0.05, 0.7), V=(0.3, 0.1, -0.2))
    make = lambda seed: SimulatedSensors(p, "nominal", GEOMETRY, [1.0, 0.7], FLAT, G, seed=seed)  # noqa: E731
    sensors = make(7)
    t, imu, alt, vel = 0.0, [], [], []
    for _ in range(4000):  # 40 s at 100 Hz
        for r in sensors.read(t, x_q, np.zeros(3), robot_at()):
            {"ImuReading": imu, "AltitudeReading": alt, "VelocityReading": vel}[type(r).__name__].append(r)
        t += 0.01
    # Three standard errors of a sample std, 1 / sqrt(2 N): 3.4 % for 4000 IMU samples, 6.7 % for
    # 1000 altitudes, 8.7 % for 600 velocities; the gyro and the accelerometer add their bias
    # walks (the gyro's, 0.0001 sqrt(40) = 0.6 mrad/s after 40 s, is not small against 2 mrad/s).
    gyro = np.array([r.omega for r in imu])
    assert np.std(gyro, axis=0) == pytest.approx([p.gyro_std_radps] * 3, rel=0.15)
    accel = np.array([r.specific_force for r in imu]) - specific_force(x_q, np.zeros(3), G)
    assert np.std(accel, axis=0) == pytest.approx([p.accel_std_mps2] * 3, rel=0.06)
    assert np.std([r.range_m for r in alt]) == pytest.approx(p.altitude_std_m, rel=0.07)
    v = np.array([r.v_body for r in vel]) - body_velocity(x_q)
    assert np.std(v, axis=0) == pytest.approx(p.velocity_std_mps, rel=0.09)
    np.testing.assert_allclose(np.mean(v, axis=0), 0.0, atol=0.015)
    # same seed, same stream; another seed, another
    again = [make(7).read(0.0, x_q, np.zeros(3), robot_at())[0].omega for _ in range(2)]
    np.testing.assert_array_equal(again[0], again[1])
    assert not np.array_equal(again[0], make(8).read(0.0, x_q, np.zeros(3), robot_at())[0].omega)


def test_each_stream_keeps_its_rate_when_polled_at_the_physics_rate(sensor_params):
    sensors = SimulatedSensors(sensor_params, "none", GEOMETRY, [1.0, 0.7], FLAT, G)
    counts = {"imu": 0, "altitude": 0, "velocity": 0}
    for k in range(1000):  # 2 s at 500 Hz
        for name in sensors.due(k / 500.0):
            counts[name] += 1
    p = sensor_params
    assert counts == {"imu": round(2 * p.imu_rate_hz), "altitude": round(2 * p.altitude_rate_hz),
                      "velocity": round(2 * p.velocity_rate_hz)}
    with pytest.raises(ValueError, match="none, nominal"):
        SimulatedSensors(sensor_params, "loud", GEOMETRY, [1.0, 0.7], FLAT, G)


@pytest.mark.parametrize("cls, group, node", [(SensorParams, "sensors", "sim_plant"),
                                              (QuadEstimatorParams, "ukf", "quad_estimator"),
                                              (PlatformEstimatorParams, "ukf", "platform_estimator")])
def test_estimators_yaml_loads_and_rclpy_reads_the_same_values(cls, group, node):
    params = load_group(cls, ESTIMATORS, group, node)
    context = rclpy.Context()
    rclpy.init(args=["--ros-args", "--params-file", str(ESTIMATORS)], context=context)
    try:
        ros = Node(node, context=context, automatically_declare_parameters_from_overrides=True)
        for info in iter_params(cls, group + "."):
            assert info.unit and info.desc, info.name
            value = params
            for part in info.name.split(".")[1:]:
                value = getattr(value, part)
            got = ros.get_parameter(info.name).value
            assert (tuple(got) if info.type is tuple else got) == value, info.name
        ros.destroy_node()
    finally:
        rclpy.shutdown(context=context)
