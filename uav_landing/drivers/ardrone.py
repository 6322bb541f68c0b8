"""The ardrone_autonomy cmd_vel convention (docs/design.md section 7), in one place, and the watchdog.

u_q = [zdot_des, phi_des, theta_des, r_des] in our FLU/ENU convention (positive pitch = nose
down, positive roll = right side down). The driver hands the SDK theta = -linear.x,
phi = -linear.y, gaz = linear.z, yaw = -angular.z, each a fraction of the drone's limits, and the
SDK's own signs are nose-up pitch and left-side-down roll positive; so:

    linear.x = theta_des / euler_angle_max     (+: nose down, fly forward)
    linear.y = -phi_des / euler_angle_max      (+: roll left, fly left)
    linear.z = zdot_des / control_vz_max       (+: climb)
    angular.z = r_des / control_yaw            (+: yaw counter-clockwise)

each clamped to [-1, 1]. All zero is the drone's own auto-hover.
"""

from __future__ import annotations

import math
import time
from typing import Callable, Sequence

from uav_landing.drivers.params import DriverLimits

Vec3 = tuple[float, float, float]
HOVER: tuple[Vec3, Vec3] = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
COMPONENTS = ("zdot_des", "phi_des", "theta_des", "r_des")


def _clamp(v: float) -> float:
    return max(-1.0, min(1.0, v))


def _fractions(u_q: Sequence[float], limits: DriverLimits) -> tuple[float, float, float, float] | None:
    """Unclamped cmd_vel fields (x, y, z, yaw) of u_q; None when u_q is not 4 finite numbers."""
    if len(u_q) != 4 or not all(math.isfinite(v) for v in u_q):
        return None
    zdot, phi, theta, r = (float(v) for v in u_q)
    return (theta / limits.euler_angle_max, -phi / limits.euler_angle_max,
            zdot / limits.control_vz_max, r / limits.control_yaw)


def command_to_cmd_vel(u_q: Sequence[float], limits: DriverLimits) -> tuple[Vec3, Vec3]:
    """(linear, angular) of the cmd_vel Twist for u_q; anything non-finite gives hover (all zero)."""
    f = _fractions(u_q, limits)
    if f is None:
        return HOVER
    x, y, z, yaw = (_clamp(v) for v in f)
    return (x, y, z), (0.0, 0.0, yaw)


def cmd_vel_to_command(linear: Sequence[float], angular: Sequence[float], limits: DriverLimits) -> tuple[float, float, float, float]:
    """The inverse: u_q = [zdot_des, phi_des, theta_des, r_des] that a cmd_vel really commands.

    Fields are clamped to [-1, 1] first, as the drone does; non-finite fields give hover.
    """
    fields = (linear[0], linear[1], linear[2], angular[2])
    if not all(math.isfinite(v) for v in fields):
        return (0.0, 0.0, 0.0, 0.0)
    x, y, z, yaw = (_clamp(float(v)) for v in fields)
    return (z * limits.control_vz_max, -y * limits.euler_angle_max, x * limits.euler_angle_max,
            yaw * limits.control_yaw)


def clamped_components(u_q: Sequence[float], limits: DriverLimits) -> tuple[str, ...]:
    """Names of the u_q components beyond the drone's limits (cut to them by command_to_cmd_vel)."""
    f = _fractions(u_q, limits)
    if f is None:
        return ()
    x, y, z, yaw = f
    beyond = {"zdot_des": z, "phi_des": y, "theta_des": x, "r_des": yaw}
    return tuple(name for name in COMPONENTS if abs(beyond[name]) > 1.0)


class Watchdog:
    """Hover unless a fresh command arrived within ``timeout_s`` (on an injectable clock, in s).

    The bare check. The bridge flies :class:`uav_landing.drivers.supervisor.Supervisor`, which
    holds the same timeout (expired from the edge on, so that a timer armed for the deadline
    finds it reached) and what follows the hover: climb and land, motors off.
    """

    def __init__(self, timeout_s: float = 0.3, clock: Callable[[], float] = time.monotonic) -> None:
        self.timeout_s = timeout_s
        self._clock = clock
        self._last: float | None = None

    def feed(self) -> None:
        """A fresh, valid command arrived now."""
        self._last = self._clock()

    def age(self) -> float:
        """Seconds since the last fresh command (inf before the first)."""
        return math.inf if self._last is None else self._clock() - self._last

    def expired(self) -> bool:
        """True when the drone must hover: no command yet, too old, or the clock ran backwards
        (a restarted simulation or bag: the last command's time cannot be trusted)."""
        age = self.age()
        return not 0.0 <= age <= self.timeout_s
