"""The ardrone_autonomy cmd_vel convention, checked against our quadrotor model, and the watchdog."""

import math

import numpy as np
import pytest

from uav_landing.drivers.ardrone import (HOVER, Watchdog, clamped_components, cmd_vel_to_command,
                                         command_to_cmd_vel)
from uav_landing.drivers.params import BridgeParams, DriverLimits
from uav_landing.models import QuadrotorModel
from uav_landing.params import ParameterError, build

LIMITS = DriverLimits()


def fly(model_params, linear, angular, seconds=0.6):
    """Hover, then hold the u_q that this cmd_vel really commands; return the final state."""
    model = QuadrotorModel.from_params(model_params)
    u = np.array(cmd_vel_to_command(linear, angular, LIMITS))
    x = model.hover_state()
    for _ in range(int(seconds / 0.01)):
        x = model.step(x, u, dt=0.01, integrator="rk4")
    return x


def test_positive_linear_x_flies_forward(model_params):
    x = fly(model_params, (0.5, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert x[3] > 0.3 and abs(x[4]) < 1e-6  # world x is the nose's direction at yaw 0
    assert x[7] > 0.0  # positive pitch = nose down in our convention


def test_positive_linear_y_flies_left(model_params):
    x = fly(model_params, (0.0, 0.5, 0.0), (0.0, 0.0, 0.0))
    assert x[4] > 0.3 and abs(x[3]) < 1e-6  # +y is left (FLU / ENU)
    assert x[6] < 0.0  # rolling left is a negative roll


def test_positive_linear_z_climbs_and_angular_z_yaws_counter_clockwise(model_params):
    x = fly(model_params, (0.0, 0.0, 0.5), (0.0, 0.0, 0.5))
    assert x[5] > 0.3
    assert x[8] > 0.0 and x[11] > 0.0


def test_physical_units_are_scaled_by_the_limits():
    lin, ang = command_to_cmd_vel([0.5, 0.1, 0.2, 1.0], LIMITS)
    assert lin == pytest.approx((0.2 / 0.35, -0.1 / 0.35, 0.5 / 1.0))
    assert ang == pytest.approx((0.0, 0.0, 1.0 / 3.49))
    assert cmd_vel_to_command(lin, ang, LIMITS) == pytest.approx((0.5, 0.1, 0.2, 1.0))


def test_indoor_limits_scale_the_same_command_harder():
    indoor = DriverLimits(euler_angle_max=0.21, control_vz_max=0.7, control_yaw=1.75)
    lin, ang = command_to_cmd_vel([0.35, 0.0, 0.105, 0.0], indoor)
    assert lin == pytest.approx((0.5, 0.0, 0.5))


def test_each_field_is_clamped_to_one():
    u = [3.0, -1.0, 0.7, -10.0]
    lin, ang = command_to_cmd_vel(u, LIMITS)
    assert lin == (1.0, 1.0, 1.0) and ang == (0.0, 0.0, -1.0)
    assert clamped_components(u, LIMITS) == ("zdot_des", "phi_des", "theta_des", "r_des")
    assert clamped_components([0.5, 0.1, 0.35, 0.0], LIMITS) == ()  # the limit itself is not a clamp
    assert cmd_vel_to_command((2.0, -2.0, 5.0), (0.0, 0.0, 9.0), LIMITS) == pytest.approx((1.0, 0.35, 0.35, 3.49))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_commands_give_hover(bad):
    assert command_to_cmd_vel([0.1, bad, 0.0, 0.0], LIMITS) == HOVER
    assert command_to_cmd_vel([0.1, 0.2], LIMITS) == HOVER
    assert cmd_vel_to_command((bad, 0.0, 0.0), (0.0, 0.0, 0.0), LIMITS) == (0.0, 0.0, 0.0, 0.0)
    assert clamped_components([bad, 9.0, 0.0, 0.0], LIMITS) == ()


def test_watchdog_hovers_without_a_fresh_command():
    now = [10.0]
    dog = Watchdog(0.25, clock=lambda: now[0])  # binary-exact times, so the edge is the edge
    assert dog.expired() and dog.age() == math.inf  # no command yet: hover
    dog.feed()
    now[0] = 10.25
    assert not dog.expired() and dog.age() == 0.25
    now[0] = 10.26
    assert dog.expired()
    dog.feed()
    assert not dog.expired()
    now[0] = 5.0  # the clock ran backwards (a restarted simulation)
    assert dog.expired()


def test_bridge_defaults_are_the_sdk_outdoor_limits():
    p = build(BridgeParams, {})
    assert p.limits == DriverLimits(0.35, 1.0, 3.49)
    assert (p.command_timeout_s, p.motors_off, p.rate_hz) == (0.3, "reset", 50.0)
    assert (p.lost_timeout_s, p.climb_speed_mps, p.climb_s) == (1.0, 0.3, 1.0)  # the supervisor's
    with pytest.raises(ParameterError, match="motors_off"):
        build(BridgeParams, {"motors_off": "cut"})
    with pytest.raises(ParameterError, match="lost_timeout_s"):
        build(BridgeParams, {"lost_timeout_s": 0.0})
    with pytest.raises(ParameterError, match="climb_speed_mps"):
        build(BridgeParams, {"climb_speed_mps": -0.3})  # a climb, never a descent
