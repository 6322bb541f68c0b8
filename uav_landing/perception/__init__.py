"""Perception without ROS: the platform's ArUco marker found in the front camera's image, and its pose.

:class:`MarkerDetector` turns a BGR image into a :class:`MarkerObservation`: the pose of the
platform frame C_p in the camera's optical frame with a covariance. :func:`image_from_buffer`
turns a sensor_msgs/Image's fields into such an image (the node stays a thin wrapper).
"""

from uav_landing.perception.marker import (
    DetectorSettings,
    MarkerDetector,
    MarkerObservation,
    image_from_buffer,
)

__all__ = ["DetectorSettings", "MarkerDetector", "MarkerObservation", "image_from_buffer"]
