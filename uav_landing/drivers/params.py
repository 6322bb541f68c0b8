"""Schema of the driver bridge (same :func:`uav_landing.params.spec` machinery as the shared schema).

Unlike the model's physical values these have defaults: they are the AR.Drone SDK's own settings
(docs/design.md section 7), and a bridge that talks to a stock drone should not need a file.
"""

from __future__ import annotations

from dataclasses import dataclass

from uav_landing.params import spec


@dataclass(frozen=True)
class DriverLimits:
    """The drone's normalisation of cmd_vel: a field of 1.0 means this much.

    SDK defaults, indoor / outdoor: euler_angle_max 0.21 / 0.35 rad, control_vz_max 0.7 / 1.0 m/s,
    control_yaw 1.75 / 3.49 rad/s. The defaults are the outdoor ones, which match the paper's
    bounds (phi_B = theta_B = 0.35 rad, zdot_B = 1 m/s). The ranges are those the SDK accepts (euler_angle_max kept above 0, it divides).
    They must equal what the drone is configured with, or every command is scaled wrongly.
    """

    euler_angle_max: float = spec("rad", 0.01, 0.52, "largest roll/pitch; cmd_vel linear.x/y = 1 commands this tilt",
                                  default=0.35)
    control_vz_max: float = spec("m/s", 0.2, 2.0, "largest vertical speed; cmd_vel linear.z = 1 commands this",
                                 default=1.0)
    control_yaw: float = spec("rad/s", 0.7, 6.11, "largest yaw rate; cmd_vel angular.z = 1 commands this",
                              default=3.49)


@dataclass(frozen=True)
class BridgeParams:
    """The driver bridge: limits, watchdog, its supervisor (:mod:`uav_landing.drivers.supervisor`:
    hover, then climb and land when the controller is lost) and what "motors off" means."""

    limits: DriverLimits = spec("-", desc="the drone's cmd_vel normalisation")
    command_timeout_s: float = spec("s", 0.02, 5.0, "no fresh command for this long: hover", default=0.3)
    lost_timeout_s: float = spec("s", 0.1, 10.0, "a hover while the controller flies (APPROACH, LANDING) lasting "
                                 "this long (its commands missing, its status silent, or its own hover): the "
                                 "controller is lost, climb then land, latched", default=1.0)
    climb_speed_mps: float = spec("m/s", 0.0, 1.0, "the climb before a lost or aborted flight's /ardrone/land: "
                                  "vertical speed up, level, clear of a platform driving under the hover",
                                  default=0.3)
    climb_s: float = spec("s", 0.0, 5.0, "how long that climb lasts before /ardrone/land (0: land at once)",
                          default=1.0)
    motors_off: str = spec("-", desc="COMPLETE cuts the motors with reset (emergency toggle, immediate) "
                           "or land (the drone's own landing routine)", choices=("reset", "land"), default="reset")
    rate_hz: float = spec("Hz", 20.0, 200.0, "cmd_vel publication rate; the drone wants a command every 50 ms or less",
                          default=50.0)
