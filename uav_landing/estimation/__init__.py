"""The two UKFs of the paper (Section IV-A), ROS-free: the quadrotor's state, and the mobile robot's from the marker.

The filters are imported on first use (PEP 562): ``uav_landing.estimation.guards``, which every
node's message conversions use, then costs no CasADi or filterpy import (a second of start-up in
the recorder and the flight log).
"""

from typing import Any

__all__ = ["PlatformUKF", "QuadUKF"]


def __getattr__(name: str) -> Any:
    if name == "PlatformUKF":
        from uav_landing.estimation.platform_ukf import PlatformUKF
        return PlatformUKF
    if name == "QuadUKF":
        from uav_landing.estimation.quad_ukf import QuadUKF
        return QuadUKF
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
