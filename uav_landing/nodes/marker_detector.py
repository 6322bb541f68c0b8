"""marker_detector: front camera image -> pose of the platform frame C_p in the optical frame.

A thin wrapper over :mod:`uav_landing.perception`: the detector, its covariance and the image
conversion live there. Intrinsics come from ``/ardrone/front/camera_info`` once a well-formed one
has arrived (the driver's calibration wins over the YAML), else from ``model.camera``. Every
image is judged on its own: a malformed one is dropped with a throttled warning, never raises.
"""

from __future__ import annotations

import math
import statistics
import time
from collections import deque

import cv2
import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.time import Time
from sensor_msgs.msg import CameraInfo, Image

from uav_landing.nodes.common import (create_publisher, COMMAND_QOS, SENSOR_QOS, declare_from_schema,
                                      quaternion_xyzw, read_params, spin_node, ThrottledWarner)
from uav_landing.params import CameraParams, MarkerParams, config_dir, read_ros_yaml
from uav_landing.perception import MarkerDetector, MarkerObservation, image_from_buffer

NAME = "marker_detector"
MARKER_PREFIX = "model.platform.marker."
CAMERA_PREFIX = "model.camera."
# OpenCV's pinhole model covers these; "equidistant" (fisheye) would need cv2.fisheye.
DISTORTION_MODELS = {"", "plumb_bob", "rational_polynomial"}
# Reasons of image_from_buffer / MarkerDetector.check_image by their opening words: one
# throttling key and one diagnostics counter per kind, not per byte count in the message.
_REJECTION_KEYS = (("unsupported encoding", "encoding"), ("truncated", "truncated"),
                   ("oversized", "oversized"), ("width", "zero_size"), ("height", "zero_size"),
                   ("step", "step"), ("data", "buffer"), ("empty", "zero_size"),
                   ("expected a ", "image_size"), ("OpenCV", "opencv"))


def rejection_key(reason: str) -> str:
    """The kind of a rejection reason, e.g. 'truncated' for 'truncated buffer: 10 bytes, ...'."""
    return next((key for prefix, key in _REJECTION_KEYS if reason.startswith(prefix)), "other")


def camera_info_intrinsics(msg: CameraInfo) -> tuple[np.ndarray, np.ndarray, tuple[int, int]] | str:
    """(K, D, (width, height)) of a CameraInfo, or why it cannot be used."""
    K = np.asarray(msg.k, dtype=float)
    D = np.asarray(msg.d, dtype=float)
    if msg.width <= 0 or msg.height <= 0:
        return f"image size {msg.width} x {msg.height}"
    if msg.distortion_model not in DISTORTION_MODELS:
        return f"unsupported distortion model {msg.distortion_model!r}"
    if K.shape != (9,) or not np.all(np.isfinite(K)) or not np.all(np.isfinite(D)):
        return f"K or D not finite: K={K.tolist()}, D={D.tolist()}"
    # A zero K is what an uncalibrated driver sends; a skewed or projective K is not a camera matrix.
    if K[0] <= 0.0 or K[4] <= 0.0 or K[8] != 1.0 or K[3] != 0.0 or K[6] != 0.0 or K[7] != 0.0:
        return f"K is not a camera matrix: {K.tolist()}"
    if D.size not in (0, 4, 5, 8, 12, 14):
        return f"{D.size} distortion coefficients (OpenCV takes 4, 5, 8, 12 or 14)"
    return K.reshape(3, 3), D, (int(msg.width), int(msg.height))


class MarkerDetectorNode(Node):
    """Publishes /uav_landing/marker_pose(_cov) for every image in which the marker is found."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NAME, **kwargs)
        model = read_ros_yaml(config_dir() / "ardrone_pioneer.yaml", NAME).get("model", {})
        declare_from_schema(self, MarkerParams, MARKER_PREFIX, model.get("platform", {}).get("marker", {}))
        declare_from_schema(self, CameraParams, CAMERA_PREFIX, model.get("camera", {}))
        self.declare_parameter("debug_image", False, ParameterDescriptor(
            description="publish /uav_landing/marker_debug: the input with the detected corners drawn"))
        self.warner = ThrottledWarner(self.get_logger().warning)
        self._camera_info: tuple[np.ndarray, np.ndarray, tuple[int, int]] | None = None
        self.detector = self._build_detector()
        self.frames = 0
        self.detections = 0
        self.misses = 0
        self.rejections: dict[str, int] = {}
        self._last_detection: Time | None = None
        self._detect_s: deque[float] = deque(maxlen=100)  # wall time per frame: a CPU cost, not sim time

        self.pose_pub = create_publisher(self, PoseStamped, "uav_landing/marker_pose", SENSOR_QOS)
        self.cov_pub = create_publisher(self, PoseWithCovarianceStamped, "uav_landing/marker_pose_cov", SENSOR_QOS)
        self.debug_pub = create_publisher(self, Image, "uav_landing/marker_debug", SENSOR_QOS)
        self.diag_pub = create_publisher(self, DiagnosticArray, "/diagnostics", COMMAND_QOS)
        self.create_subscription(Image, "ardrone/front/image_raw", self._on_image, SENSOR_QOS)
        self.create_subscription(CameraInfo, "ardrone/front/camera_info", self._on_camera_info, SENSOR_QOS)
        self.create_timer(1.0, self._diagnose)
        # Validated already by the schema's on-set callback; the detector is cheap to rebuild.
        self.add_post_set_parameters_callback(lambda _params: setattr(self, "detector", self._build_detector()))

    def _build_detector(self) -> MarkerDetector:
        marker: MarkerParams = read_params(self, MarkerParams, MARKER_PREFIX)
        if self._camera_info is None:
            return MarkerDetector.from_camera(marker, read_params(self, CameraParams, CAMERA_PREFIX))
        K, D, size = self._camera_info
        return MarkerDetector(marker, K, D, size)

    def _on_camera_info(self, msg: CameraInfo) -> None:
        intrinsics = camera_info_intrinsics(msg)
        if isinstance(intrinsics, str):
            self.warner.warn("camera_info", f"ignored a malformed camera_info ({intrinsics}); "
                             f"keeping the {'previous one' if self._camera_info else 'model.camera parameters'}")
            return
        old = self._camera_info
        # camera_info comes with every frame: rebuild only when the calibration changes.
        if (old is None or old[2] != intrinsics[2] or not np.array_equal(old[0], intrinsics[0])
                or not np.array_equal(old[1], intrinsics[1])):
            self._camera_info = intrinsics
            self.detector = self._build_detector()

    def _reject(self, reason: str) -> None:
        key = rejection_key(reason)
        self.rejections[key] = self.rejections.get(key, 0) + 1
        self.warner.warn(key, f"dropped an image: {reason}")

    def _on_image(self, msg: Image) -> None:
        self.frames += 1
        start = time.perf_counter()
        image, reason = image_from_buffer(msg.data, msg.width, msg.height, msg.encoding, msg.step)
        if image is None:
            self._reject(reason)
            return
        obs = self.detector.detect(image)
        self._detect_s.append(time.perf_counter() - start)
        if self.detector.last_rejection is not None:
            self._reject(self.detector.last_rejection)
            return
        if obs is None:
            self.misses += 1
        else:
            self.detections += 1
            self._last_detection = self.get_clock().now()
            self._publish(msg, obs)
        if self.get_parameter("debug_image").value:
            self._publish_debug(msg, image, obs)

    def _publish(self, msg: Image, obs: MarkerObservation) -> None:
        pose = PoseStamped(header=msg.header)
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (float(v) for v in obs.position)
        o = pose.pose.orientation
        o.x, o.y, o.z, o.w = quaternion_xyzw(obs.rotation)
        cov = PoseWithCovarianceStamped(header=msg.header)
        cov.pose.pose = pose.pose
        cov.pose.covariance = [float(v) for v in obs.covariance.ravel()]  # [x y z rx ry rz], row-major
        self.pose_pub.publish(pose)
        self.cov_pub.publish(cov)

    def _publish_debug(self, msg: Image, image: np.ndarray, obs: MarkerObservation | None) -> None:
        if obs is not None:
            corners = obs.corners_px.reshape(1, 4, 2).astype(np.float32)
            cv2.aruco.drawDetectedMarkers(image, [corners], np.array([[self.detector.marker.id]]))
        h, w = image.shape[:2]
        self.debug_pub.publish(Image(header=msg.header, height=h, width=w, encoding="bgr8",
                                     step=3 * w, data=image.tobytes()))

    def _diagnose(self) -> None:
        age = (math.nan if self._last_detection is None
               else (self.get_clock().now() - self._last_detection).nanoseconds * 1e-9)
        median_ms = statistics.median(self._detect_s) * 1e3 if self._detect_s else math.nan
        status = DiagnosticStatus(name=f"{NAME}: marker", hardware_id="ardrone_front_camera")
        status.level = DiagnosticStatus.OK if self.detections and age < 1.0 else DiagnosticStatus.WARN
        status.message = "ok" if status.level == DiagnosticStatus.OK else "no recent detection"
        rejected = ", ".join(f"{k}: {n}" for k, n in sorted(self.rejections.items()))
        status.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ("frames_received", self.frames), ("detections", self.detections), ("misses", self.misses),
            ("rejections", rejected), ("last_detection_age_s", f"{age:.3f}"),
            ("detection_time_median_ms", f"{median_ms:.2f}"),
            ("last_miss", self.detector.last_miss or ""),
            ("intrinsics", "camera_info" if self._camera_info else "model.camera"))]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(array)


def main(args: list[str] | None = None) -> int:
    return spin_node(MarkerDetectorNode, args)
