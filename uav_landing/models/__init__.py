"""The shared models: quadrotor with its low-level controller, mobile robot and platform, camera.

One definition each, evaluated by the MPC (CasADi), the UKFs and the simulated plant (numpy).
"""

from uav_landing.models.camera import CameraModel
from uav_landing.models.mobile_robot import MobileRobotModel, PlatformGeometry
from uav_landing.models.quadrotor import QuadrotorModel

__all__ = ["CameraModel", "MobileRobotModel", "PlatformGeometry", "QuadrotorModel"]
