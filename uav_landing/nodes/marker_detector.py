"""marker_detector: front camera image -> pose of the platform frame C_p in the optical frame.

A thin wrapper over :mod:`uav_landing.perception`: the detector, its covariance and the image
conversion live there. Intrinsics come from ``/ardrone/front/camera_info`` once a well-formed one
has arrived (the driver's calibration wins over the YAML), else from ``model.camera``. Every
image is judged on its own: a malformed one is dropped with a throttled warning, never raises.

Bounded perception: the node works on the newest frame only, and within a CPU budget.

- The image subscription keeps one frame (best effort, depth 1): frames that arrive while one
  is being worked on replace each other in the queue, and the next callback takes the newest.
- A frame stamped older than the newest seen (another publisher, a replay) is skipped as
  ``skipped_stale``; :data:`STALE_RESTART_FRAMES` such frames in a row mean the stamps went
  back for good (a restarted simulation, a looped bag) and are followed. Unstamped frames
  (stamp 0) and frames with the newest's stamp are never stale.
- ``cpu_budget`` (a fraction of one core) is a token bucket (:class:`CpuBudget`): it fills at
  the budget's rate up to half a second's worth, every CPU second spent is taken out, and a
  frame that arrives while the bucket is in debt is skipped (``skipped_budget``) before it is
  converted. Run as its own process (``main``, the graph's way) the node charges the
  process's whole CPU since the previous frame (``time.process_time``: its detections and
  also Fast DDS's threads and rclpy's message conversion, what /proc shows), so the process's
  average stays within the budget. What skipping cannot save (receiving the stream: 4-5 %
  of a core for 30 Hz 640x360 bgr8 here) is charged too and leaves the frames the rest; a
  budget below it would skip every frame, hence the range's floor of 0.1. Built in another
  process (tests, a composition), the node charges each image callback's own thread time
  (``time.thread_time``: conversion, detection, publishing). OpenCV runs one thread in
  ``main``, so that the detection's CPU is the callback's.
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
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from sensor_msgs.msg import CameraInfo, Image

from uav_landing.nodes.common import (create_publisher, COMMAND_QOS, SENSOR_QOS, declare_from_schema, float_range,
                                      quaternion_xyzw, read_params, spin_node, ThrottledWarner)
from uav_landing.params import CameraParams, MarkerParams, config_dir, read_ros_yaml
from uav_landing.perception import MarkerDetector, MarkerObservation, image_from_buffer
from uav_landing.perception.marker import CpuBudget

NAME = "marker_detector"
MARKER_PREFIX = "model.platform.marker."
CAMERA_PREFIX = "model.camera."
# The camera's frames: best effort (matches any publisher), and one deep, so that what arrives
# while a frame is being worked on replaces what waits: the next callback takes the newest.
IMAGE_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE,
                       history=HistoryPolicy.KEEP_LAST, depth=1)
STALE_RESTART_FRAMES = 3
"""Frames in a row stamped older than the newest seen that mean the stamps went back for good."""
CPU_BURST_S = 0.5
"""The CPU budget's bucket holds this many wall seconds of the budget (0.2 CPU s at 0.4)."""
CPU_SCOPES = ("callback", "process")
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


def stamp_ns(stamp) -> int:
    """A builtin_interfaces/Time in integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class MarkerDetectorNode(Node):
    """Publishes /uav_landing/marker_pose(_cov) for every image in which the marker is found.

    ``cpu_scope`` is what the CPU budget charges (module docstring): ``"callback"`` (default),
    each image callback's thread time; ``"process"``, the whole process's CPU (``main``).
    """

    def __init__(self, *, cpu_scope: str = "callback", **kwargs) -> None:
        if cpu_scope not in CPU_SCOPES:
            raise ValueError(f"cpu_scope must be one of {CPU_SCOPES}, got {cpu_scope!r}")
        super().__init__(NAME, **kwargs)
        model = read_ros_yaml(config_dir() / "ardrone_pioneer.yaml", NAME).get("model", {})
        declare_from_schema(self, MarkerParams, MARKER_PREFIX, model.get("platform", {}).get("marker", {}))
        declare_from_schema(self, CameraParams, CAMERA_PREFIX, model.get("camera", {}))
        self.declare_parameter("debug_image", False, ParameterDescriptor(
            description="publish /uav_landing/marker_debug: the input with the detected corners drawn"))
        self.declare_parameter("cpu_budget", 0.4, ParameterDescriptor(
            description="[core] the node's CPU, as a fraction of one core, averaged over its frames: a "
                        "token bucket filled at this rate (up to 0.5 s of it) is charged the CPU spent, "
                        "and a frame that arrives while it is in debt is skipped (skipped_budget on "
                        "/diagnostics). Run as its own process the node charges all of the process's CPU, "
                        "else each image callback's",
            floating_point_range=[float_range(0.1, 1.0)]))
        self.warner = ThrottledWarner(self.get_logger().warning)
        self._camera_info: tuple[np.ndarray, np.ndarray, tuple[int, int]] | None = None
        self.detector = self._build_detector()
        self.frames = 0
        self.detections = 0
        self.misses = 0
        self.rejections: dict[str, int] = {}
        self._last_detection: Time | None = None
        self._detect_s: deque[float] = deque(maxlen=100)  # wall time per frame: a CPU cost, not sim time
        self._detect_cpu_s: deque[float] = deque(maxlen=100)  # the callback's thread time per frame worked on
        self.skipped_stale = 0
        self.skipped_budget = 0
        self._newest_ns: int | None = None
        self._older_in_a_row = 0
        self._process_scope = cpu_scope == "process"
        self.cpu_scope = cpu_scope
        self.budget = CpuBudget(self.get_parameter("cpu_budget").value, CPU_BURST_S, time.monotonic())
        self._cpu_mark = time.process_time()
        self._period = (time.monotonic(), 0.0, 0, 0)  # (wall, charged CPU, frames, budget skips) at the last diagnostics

        self.pose_pub = create_publisher(self, PoseStamped, "uav_landing/marker_pose", SENSOR_QOS)
        self.cov_pub = create_publisher(self, PoseWithCovarianceStamped, "uav_landing/marker_pose_cov", SENSOR_QOS)
        self.debug_pub = create_publisher(self, Image, "uav_landing/marker_debug", SENSOR_QOS)
        self.diag_pub = create_publisher(self, DiagnosticArray, "/diagnostics", COMMAND_QOS)
        self.create_subscription(Image, "ardrone/front/image_raw", self._on_image, IMAGE_QOS)
        self.create_subscription(CameraInfo, "ardrone/front/camera_info", self._on_camera_info, SENSOR_QOS)
        self.create_timer(1.0, self._diagnose)
        # Validated already by the schema's on-set callback (cpu_budget by its range); the detector
        # is cheap to rebuild.
        self.add_post_set_parameters_callback(self._on_parameters_set)

    def _on_parameters_set(self, params) -> None:
        for p in params:
            if p.name == "cpu_budget":
                self.budget.set_fraction(p.value)
        if any(p.name.startswith((MARKER_PREFIX, CAMERA_PREFIX)) for p in params):
            self.detector = self._build_detector()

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

    def _is_stale(self, stamp: int) -> bool:
        """Whether a frame stamped ``stamp`` [ns] is older than the newest seen (module docstring)."""
        if stamp == 0:
            return False
        if self._newest_ns is None or stamp >= self._newest_ns:
            self._newest_ns, self._older_in_a_row = stamp, 0
            return False
        self._older_in_a_row += 1
        if self._older_in_a_row >= STALE_RESTART_FRAMES:  # the stamps went back for good
            self._newest_ns, self._older_in_a_row = stamp, 0
            return False
        return True

    def _on_image(self, msg: Image) -> None:
        self.frames += 1
        now = time.monotonic()
        if self._process_scope:  # everything the process spent since the previous frame
            cpu = time.process_time()
            self.budget.update(now, cpu - self._cpu_mark)
            self._cpu_mark = cpu
        if self._is_stale(stamp_ns(msg.header.stamp)):
            self.skipped_stale += 1
            return
        if not self.budget.admit(now):
            self.skipped_budget += 1
            return
        cpu0 = time.thread_time()
        try:
            self._work_on(msg)
        finally:
            cost = time.thread_time() - cpu0
            if not self._process_scope:
                self.budget.charge(cost)

    def _work_on(self, msg: Image) -> None:
        start, cpu0 = time.perf_counter(), time.thread_time()
        image, reason = image_from_buffer(msg.data, msg.width, msg.height, msg.encoding, msg.step)
        if image is None:
            self._reject(reason)
            return
        obs = self.detector.detect(image)
        self._detect_s.append(time.perf_counter() - start)
        self._detect_cpu_s.append(time.thread_time() - cpu0)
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
        cpu_ms = statistics.median(self._detect_cpu_s) * 1e3 if self._detect_cpu_s else math.nan
        if self._process_scope:  # what the process spent up to now, so that cpu_used is current
            cpu = time.process_time()
            self.budget.update(time.monotonic(), cpu - self._cpu_mark)
            self._cpu_mark = cpu
        wall = time.monotonic()
        wall0, charged0, frames0, skipped0 = self._period
        cpu_used = (self.budget.charged_s - charged0) / (wall - wall0) if wall > wall0 else math.nan
        period_frames, period_skipped = self.frames - frames0, self.skipped_budget - skipped0
        self._period = (wall, self.budget.charged_s, self.frames, self.skipped_budget)
        status = DiagnosticStatus(name=f"{NAME}: marker", hardware_id="ardrone_front_camera")
        status.level = DiagnosticStatus.OK if self.detections and age < 1.0 else DiagnosticStatus.WARN
        status.message = "ok" if status.level == DiagnosticStatus.OK else "no recent detection"
        if period_skipped:
            status.message += (f"; cpu_budget {self.budget.fraction:g}: skipped {period_skipped} of "
                               f"{period_frames} frames")
        rejected = ", ".join(f"{k}: {n}" for k, n in sorted(self.rejections.items()))
        status.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ("frames_received", self.frames), ("detections", self.detections), ("misses", self.misses),
            ("skipped_budget", self.skipped_budget), ("skipped_stale", self.skipped_stale),
            ("rejections", rejected), ("last_detection_age_s", f"{age:.3f}"),
            ("detection_time_median_ms", f"{median_ms:.2f}"),
            ("detection_cpu_median_ms", f"{cpu_ms:.2f}"),
            ("cpu_budget", f"{self.budget.fraction:g}"), ("cpu_scope", self.cpu_scope),
            ("cpu_used", f"{cpu_used:.3f}"),
            ("last_miss", self.detector.last_miss or ""),
            ("intrinsics", "camera_info" if self._camera_info else "model.camera"))]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(array)


def main(args: list[str] | None = None) -> int:
    # The node owns its process: the budget charges all of it, and OpenCV's detection stays on the
    # callback's thread (with two cores its thread pool was slower than one thread anyway,
    # docs/design.md section 2, and the node shares them with the estimators and the NMPC).
    cv2.setNumThreads(1)
    return spin_node(lambda: MarkerDetectorNode(cpu_scope="process"), args)
