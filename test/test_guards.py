"""The input guards (uav_landing.estimation.guards) and the filters' bounded predictions, ROS-free.

A safety review fuzzed the nodes: a quaternion of (1e200, 0, 0, 1) whose norm overflowed to inf
(normalised to zeros: scipy's zero-norm error, a traceback), rates of 1e300 that passed the
finiteness check and turned the state non-finite later, and a stamp 1e5 s ahead that UKF 1
predicted to in ten million integration steps. ``hypothesis`` is not in the venv: the
property-style checks draw their cases from a seeded generator instead.
"""

import math
import time

import numpy as np
import pytest

from uav_landing.estimation import PlatformUKF, QuadUKF
from uav_landing.estimation import guards
from uav_landing.estimation.guards import (MAX_PREDICTION_S, accel_reason, covariance_reason, position_reason,
                                           rate_reason, safe_norm, speed_reason, stamp_reason, unit_quaternion)
from uav_landing.models import CameraModel, PlatformGeometry, QuadrotorModel
from uav_landing.params import PlatformEstimatorParams, QuadEstimatorParams, load_group

from conftest import CONFIG

ESTIMATORS = CONFIG / "estimators.yaml"


@pytest.fixture(scope="module")
def quad_params():
    return load_group(QuadEstimatorParams, ESTIMATORS, "ukf", "quad_estimator")


@pytest.fixture(scope="module")
def platform_params():
    return load_group(PlatformEstimatorParams, ESTIMATORS, "ukf", "platform_estimator")


# -- the guards --------------------------------------------------------------------------------


def test_safe_norm_never_overflows_and_is_the_norm_elsewhere(rng):
    assert safe_norm([1e200, 0.0, 0.0, 1.0]) == pytest.approx(1e200)
    assert safe_norm([1e300, 1e300]) == pytest.approx(1e300 * math.sqrt(2.0))
    assert safe_norm([1e-300, 1e-300]) == pytest.approx(1e-300 * math.sqrt(2.0))  # no underflow to 0
    assert safe_norm([]) == 0.0 and safe_norm([0.0, 0.0]) == 0.0
    assert math.isnan(safe_norm([1.0, math.nan])) and safe_norm([1.0, -math.inf]) == math.inf
    with np.errstate(over="raise"):
        for _ in range(500):  # any finite magnitude, any sign
            v = rng.standard_normal(rng.integers(1, 7)) * 10.0 ** rng.uniform(-300, 300)
            n = safe_norm(v)
            assert math.isfinite(n) and n >= np.max(np.abs(v))
            scale = np.max(np.abs(v))
            assert n == pytest.approx(scale * np.linalg.norm(v / scale), rel=1e-12)


def test_a_quaternion_is_a_rotation_or_refused_with_its_reason(rng):
    assert unit_quaternion([1e200, 0.0, 0.0, 1.0]) == "quaternion norm 1e+200 outside [0.5, 2]"
    assert unit_quaternion([0.0, 0.0, 0.0, 0.0]) == "zero-norm quaternion"
    assert unit_quaternion([0.0, 0.0, 0.0, 1e-300]) == "zero-norm quaternion"
    assert unit_quaternion([0.0, math.nan, 0.0, 1.0]) == "non-finite quaternion"
    assert "outside" in unit_quaternion([0.0, 0.0, 0.0, 0.3])
    assert "4 components" in unit_quaternion([0.0, 0.0, 1.0])
    for _ in range(500):
        q = rng.standard_normal(4)
        q *= rng.uniform(0.5, 2.0) / np.linalg.norm(q)
        u = unit_quaternion(q)
        assert not isinstance(u, str) and np.linalg.norm(u) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(u, q / np.linalg.norm(q), atol=1e-15)
    for scale in (1e-200, 1e-3, 0.49, 2.01, 1e3, 1e200):
        q = rng.standard_normal(4)
        assert isinstance(unit_quaternion(q * scale / np.linalg.norm(q)), str), scale


def test_magnitudes_beyond_any_physical_value_are_refused_with_the_bound():
    assert rate_reason([1e300, 0.0, 0.0]) == "angular velocity of 1e+300 rad/s beyond 50 rad/s"
    assert accel_reason([0.0, 0.0, 1e300]).endswith("beyond 200 m/s^2")
    assert speed_reason([30.0, 30.0, 30.0]).startswith("velocity of 52")  # the norm, not a component
    assert position_reason([1e5, 0.0, 0.0]).endswith("beyond 10000 m")
    assert rate_reason([math.inf, 0.0, 0.0]) == "non-finite angular velocity"
    for good in (rate_reason([49.0, 0.0, 0.0]), accel_reason([0.0, 0.0, 9.81]), speed_reason(-3.0),
                 position_reason([-1e3, 2e3, 5.0]), guards.angle_reason([0.3, -0.35]), speed_reason([])):
        assert good is None
    assert guards.angle_reason([7.0]).startswith("angle of 7")
    assert guards.first_reason(None, "b", "c") == "b" and guards.first_reason(None, None) is None


def test_a_covariance_is_finite_non_negative_not_huge_and_consistent(rng):
    A = rng.standard_normal((6, 6))
    assert covariance_reason(A @ A.T) is None and covariance_reason(np.zeros((6, 6))) is None
    bad = np.eye(3)
    bad[1, 1] = -0.1
    assert "negative variance" in covariance_reason(bad)
    assert "beyond 1e+06" in covariance_reason(np.eye(3) * 1e7)
    assert "correlation beyond 1" in covariance_reason(np.array([[1.0, 2.0], [2.0, 1.0]]))
    assert covariance_reason(np.full((2, 2), math.nan)) == "non-finite covariance"
    assert covariance_reason(np.ones(3)) == "covariance is not square"


def test_stamps_are_judged_against_the_clock():
    assert stamp_reason(100.0, 100.0, 1.0, 0.8) is None
    assert stamp_reason(100.9, 100.0, 1.0) is None and stamp_reason(99.3, 100.0, 1.0, 0.8) is None
    assert "ahead of the clock" in stamp_reason(100.0 + 1e5, 100.0, 1.0)
    assert "ahead of the clock" in stamp_reason(time.time(), 100.0, 1.0)  # wall-clock stamps on sim time
    assert "behind the clock" in stamp_reason(100.0, time.time(), 1.0, 0.8)  # and the reverse
    assert "not positive" in stamp_reason(0.0, 100.0, 1.0) and "not positive" in stamp_reason(math.nan, 1.0, 1.0)


# -- the filters' bounded predictions -----------------------------------------------------------


@pytest.fixture
def quad(model_params, quad_params):
    model = QuadrotorModel.from_params(model_params)
    ukf = QuadUKF(model, quad_params, model.hover_state((0.0, 0.0, 1.0)), t0=100.0)
    ukf.update_imu(100.01, np.eye(3), np.zeros(3), [0.0, 0.0, 9.81])
    return ukf


def test_a_prediction_longer_than_the_bound_is_refused_at_once_and_leaves_the_filter_alone(quad):
    x, P, t = quad.state, quad.covariance, quad.t
    for call in (lambda: quad.update_imu(100.0 + 1e5, np.eye(3), np.zeros(3)),
                 lambda: quad.update_velocity(100.0 + 1e5, np.zeros(3)),
                 lambda: quad.update_altitude(100.0 + 1e5, 1.0),
                 lambda: quad.set_command(100.0 + 1e5, np.zeros(4)),
                 lambda: quad.predict(100.01 + MAX_PREDICTION_S + 0.01),
                 lambda: quad.transform(lambda s: s, t=100.0 + 1e5)):
        start = time.monotonic()
        with pytest.raises(ValueError, match=r"after the filter's time .* longer than 5 s are refused"):
            call()
        assert time.monotonic() - start < 0.1  # refused, not looped over
    np.testing.assert_array_equal(quad.state, x)
    np.testing.assert_array_equal(quad.covariance, P)
    assert quad.t == t and len(quad._events) == 1  # nothing entered the history
    with pytest.raises(ValueError, match="a prediction over 100000 s is refused"):
        quad._fx_batch(np.zeros((25, 12)), 1e5)  # the loop itself is bounded too
    # at the bound it predicts (500 steps of 10 ms), and the filter goes on
    assert quad.update_imu(t + MAX_PREDICTION_S, np.eye(3), np.zeros(3))
    assert quad.t == t + MAX_PREDICTION_S and quad.healthy


def test_the_platform_filter_bounds_its_predictions_too(model_params, platform_params):
    geometry, camera = PlatformGeometry.from_params(model_params.platform), CameraModel(model_params.camera)
    ukf = PlatformUKF(geometry, camera, platform_params, np.zeros(8), t0=10.0)
    with pytest.raises(ValueError, match="longer than 5 s are refused"):
        ukf.update_marker(10.0 + 1e5, np.array([0.0, 0.0, 1.5]), np.eye(3), np.zeros(12))
    with pytest.raises(ValueError, match="longer than 5 s are refused"):
        ukf.robot_state(10.0 + 1e5)
    assert ukf.t == 10.0 and ukf.healthy
    ukf.robot_state(10.0 + MAX_PREDICTION_S)  # at the bound: a prediction like any other


def test_a_filter_knows_when_it_is_lost(quad):
    assert quad.finite and quad.healthy
    quad.ukf.P[3, 3] = -1.0
    assert quad.finite and not quad.healthy
    quad.ukf.x[0] = math.nan
    assert not quad.finite and not quad.healthy
