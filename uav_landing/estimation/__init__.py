"""The two UKFs of the paper (Section IV-A), ROS-free: the quadrotor's state, and the mobile robot's from the marker."""

from uav_landing.estimation.platform_ukf import PlatformUKF
from uav_landing.estimation.quad_ukf import QuadUKF

__all__ = ["PlatformUKF", "QuadUKF"]
