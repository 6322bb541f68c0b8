"""marker_detector in-process: a rendered frame in, the platform's pose out; bad frames dropped quietly."""

import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rcl_interfaces.msg import Log
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, ReliabilityPolicy
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import CameraInfo, Image

from test_render import scenes
from uav_landing.geometry import rot_x, rot_y, rot_z, rotation_angle
from uav_landing.models import CameraModel
from uav_landing.nodes.common import COMMAND_QOS, SENSOR_QOS
import uav_landing.nodes.marker_detector as marker_detector
from uav_landing.nodes.marker_detector import (STALE_RESTART_FRAMES, MarkerDetectorNode, camera_info_intrinsics,
                                               quaternion_xyzw, rejection_key)
from uav_landing.sim.render import render_camera_image

FRAME = "ardrone_base_frontcam"

from conftest import ProbeRig


@pytest.fixture(scope="module")
def cam(model_params):
    return CameraModel(model_params.camera)


@pytest.fixture(scope="module")
def scene(cam, model_params):
    """The 'straight' scene of test_render: (image, P_pc, R_cp) with the truth in the optical frame."""
    x_q, P_p, R_p = dict(scenes(cam))["straight"]
    P_c, R_c = cam.pose(x_q)
    return render_camera_image(x_q, P_p, R_p, model_params.platform, cam), R_c.T @ (P_p - P_c), R_c.T @ R_p


def image_msg(img, stamp_s=12.5, encoding="bgr8", data=None, width=None, height=None, step=None):
    h, w = img.shape[:2]
    msg = Image(height=h if height is None else height, width=w if width is None else width,
                encoding=encoding, step=3 * w if step is None else step)
    msg.header.frame_id = FRAME
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(stamp_s), int(round(stamp_s % 1 * 1e9))
    msg.data = img.tobytes() if data is None else data
    return msg


def camera_info_msg(camera, k=None):
    msg = CameraInfo(width=camera.width, height=camera.height, distortion_model="plumb_bob", d=[0.0] * 5)
    msg.header.frame_id = FRAME
    msg.k = k if k is not None else [camera.fx, 0.0, camera.cx, 0.0, camera.fy, camera.cy, 0.0, 0.0, 1.0]
    return msg


class Rig(ProbeRig):
    """The detector and a probe node that plays the camera driver and the estimator."""

    def __init__(self, context, overrides=(), **node_kwargs):
        self.node = MarkerDetectorNode(context=context, parameter_overrides=list(overrides), **node_kwargs)
        self.probe = Node("marker_probe", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.probe)
        self.poses, self.covs, self.debug, self.diagnostics, self.logs = [], [], [], [], []
        p = self.probe
        p.create_subscription(PoseStamped, "/uav_landing/marker_pose", self.poses.append, SENSOR_QOS)
        p.create_subscription(PoseWithCovarianceStamped, "/uav_landing/marker_pose_cov", self.covs.append, SENSOR_QOS)
        p.create_subscription(Image, "/uav_landing/marker_debug", self.debug.append, SENSOR_QOS)
        p.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, COMMAND_QOS)
        p.create_subscription(Log, "/rosout", self.logs.append, 100)
        self.image_pub = p.create_publisher(Image, "/ardrone/front/image_raw", SENSOR_QOS)
        self.info_pub = p.create_publisher(CameraInfo, "/ardrone/front/camera_info", SENSOR_QOS)

    def ready(self):
        n = self.node
        return self.spin_until(lambda: self.image_pub.get_subscription_count() > 0
                               and self.info_pub.get_subscription_count() > 0
                               and n.pose_pub.get_subscription_count() > 0
                               and n.cov_pub.get_subscription_count() > 0)

    def send(self, msg):
        """Publish one image and spin until the node has taken it."""
        before = self.node.frames
        self.image_pub.publish(msg)
        assert self.spin_until(lambda: self.node.frames > before)
        self.spin_until(lambda: False, 0.05)  # let anything it published arrive

    def diagnostics_after(self, frames):
        """The values of the first /diagnostics published once the node had taken ``frames`` frames."""
        self.diagnostics.clear()
        assert self.spin_until(lambda: any(
            int({kv.key: kv.value for kv in d.status[0].values}["frames_received"]) >= frames
            for d in self.diagnostics), 2.5)
        d = next(d for d in self.diagnostics
                 if int({kv.key: kv.value for kv in d.status[0].values}["frames_received"]) >= frames)
        return d.status[0], {kv.key: kv.value for kv in d.status[0].values}


@pytest.fixture
def rig(context):
    r = Rig(context)
    assert r.ready()
    yield r
    r.close()


def test_quaternion_xyzw():
    assert quaternion_xyzw(np.eye(3)) == pytest.approx((0.0, 0.0, 0.0, 1.0))
    s = math.sqrt(0.5)
    assert quaternion_xyzw(rot_z(math.pi / 2)) == pytest.approx((0.0, 0.0, s, s))
    assert quaternion_xyzw(rot_x(-math.pi / 2)) == pytest.approx((-s, 0.0, 0.0, s))
    R = rot_z(0.3) @ rot_y(-2.9) @ rot_x(1.1)  # past 180 deg: w kept >= 0, same rotation
    q = quaternion_xyzw(R)
    assert q[3] >= 0.0 and abs(np.linalg.norm(q) - 1.0) < 1e-12
    np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), R, atol=1e-12)


def test_camera_info_checks(model_params):
    K, D, size = camera_info_intrinsics(camera_info_msg(model_params.camera))
    assert size == (640, 360) and K[0, 0] == model_params.camera.fx and D.shape == (5,)
    assert "camera matrix" in camera_info_intrinsics(camera_info_msg(model_params.camera, k=[0.0] * 9))
    bad = camera_info_msg(model_params.camera)
    bad.distortion_model = "equidistant"
    assert "distortion model" in camera_info_intrinsics(bad)
    assert rejection_key("truncated buffer: 3 bytes, expected step x height = 9") == "truncated"
    assert rejection_key("unsupported encoding '16UC1' (supported: bgr8)") == "encoding"


def test_rendered_frame_gives_the_true_pose_and_its_covariance(rig, scene, model_params):
    img, P_true, R_true = scene
    rig.info_pub.publish(camera_info_msg(model_params.camera))
    assert rig.spin_until(lambda: rig.node._camera_info is not None)
    rig.send(image_msg(img, stamp_s=12.5))
    assert rig.spin_until(lambda: rig.poses and rig.covs)
    pose, cov = rig.poses[-1], rig.covs[-1]
    # Header passes through: the estimator needs the exposure's stamp and the optical frame.
    assert pose.header.frame_id == FRAME and cov.header.frame_id == FRAME
    assert (pose.header.stamp.sec, pose.header.stamp.nanosec) == (12, 500_000_000)
    assert cov.header.stamp == pose.header.stamp
    p, o = pose.pose.position, pose.pose.orientation
    assert np.linalg.norm([p.x - P_true[0], p.y - P_true[1], p.z - P_true[2]]) < 0.01
    R = Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix()
    assert math.degrees(rotation_angle(R.T @ R_true)) < 1.0
    assert cov.pose.pose == pose.pose
    C = np.array(cov.pose.covariance).reshape(6, 6)
    np.testing.assert_allclose(C, C.T, rtol=0, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(C) > 0.0)
    assert np.all(np.sqrt(np.diag(C)[:3]) < 0.05)  # metres: a sane scale, not a placeholder
    assert not rig.debug  # debug image off by default
    assert rig.spin_until(lambda: rig.diagnostics, 1.5)
    values = {kv.key: kv.value for kv in rig.diagnostics[-1].status[0].values}
    assert values["frames_received"] == "1" and values["detections"] == "1"
    assert values["intrinsics"] == "camera_info"
    assert float(values["last_detection_age_s"]) < 1.5 and float(values["detection_time_median_ms"]) > 0.0


def test_malformed_camera_info_is_refused_with_a_warning(rig, model_params):
    for _ in range(3):
        rig.info_pub.publish(camera_info_msg(model_params.camera, k=[0.0] * 9))
    assert rig.spin_until(lambda: rig.warnings("camera_info"))
    rig.spin_until(lambda: False, 0.05)
    assert rig.node._camera_info is None and len(rig.warnings("camera_info")) == 1


def test_malformed_images_give_no_pose_and_a_throttled_warning(rig, scene):
    img = scene[0]
    bad = [image_msg(img, encoding="16UC1"), image_msg(img, encoding="16UC1"),  # twice: throttled
           image_msg(img, data=img.tobytes()[:-7]),                              # truncated
           image_msg(img[:0, :0], data=b""),                                     # zero size
           image_msg(img[:100, :200])]                                           # not the calibrated size
    for msg in bad:
        rig.send(msg)
    assert not rig.poses and not rig.covs
    assert rig.node.rejections == {"encoding": 2, "truncated": 1, "zero_size": 1, "image_size": 1}
    assert rig.spin_until(lambda: rig.warnings("encoding") and rig.warnings("truncated")
                          and rig.warnings("must be a positive") and rig.warnings("calibration"))
    assert len(rig.warnings("unsupported encoding")) == 1
    rig.send(image_msg(img))  # and the node still works
    assert rig.spin_until(lambda: rig.poses)


def test_frame_without_the_marker_publishes_nothing(rig, scene):
    blank = np.full_like(scene[0], 128)
    rig.send(image_msg(blank))
    rig.send(image_msg(blank[:, :, 0].copy(), encoding="mono8", step=blank.shape[1]))
    assert not rig.poses and not rig.covs and rig.node.misses == 2 and not rig.node.rejections
    assert not rig.warnings("")


def test_debug_image_has_the_corners_drawn(context, scene):
    rig = Rig(context, [Parameter("debug_image", value=True)])
    try:
        assert rig.ready() and rig.spin_until(lambda: rig.node.debug_pub.get_subscription_count() > 0)
        img = scene[0]
        rig.send(image_msg(img))
        assert rig.spin_until(lambda: rig.debug and rig.poses)
        d = rig.debug[-1]
        assert (d.width, d.height, d.encoding, d.header.frame_id) == (640, 360, "bgr8", FRAME)
        out = np.frombuffer(d.data, np.uint8).reshape(img.shape)
        assert np.any(out != img)  # corners and outline drawn over the input
    finally:
        rig.close()


def test_camera_info_wins_over_the_parameters(rig, scene, model_params):
    """A calibration for another resolution: the 640 x 360 frame no longer fits it and is refused."""
    c = model_params.camera
    info = camera_info_msg(c, k=[c.fx / 2, 0.0, c.cx / 2, 0.0, c.fy / 2, c.cy / 2, 0.0, 0.0, 1.0])
    info.width, info.height = c.width // 2, c.height // 2
    rig.info_pub.publish(info)
    assert rig.spin_until(lambda: rig.node._camera_info is not None)
    rig.send(image_msg(scene[0]))
    assert not rig.poses and rig.node.rejections == {"image_size": 1}


# -- bounded perception -------------------------------------------------------------------------------


def stamp_of(msg):
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def test_the_image_subscription_keeps_one_frame_best_effort(rig):
    (sub,) = [s for s in rig.node.subscriptions if s.topic_name == "/ardrone/front/image_raw"]
    q = sub.qos_profile
    assert (q.depth, q.history, q.reliability) == (1, HistoryPolicy.KEEP_LAST, ReliabilityPolicy.BEST_EFFORT)


def test_frames_that_arrive_while_it_is_busy_leave_only_the_newest(rig, scene):
    """Three frames arrive while the node is not spinning (as while it works on one): it takes
    one, the newest."""
    img = scene[0]
    before = rig.node.frames
    for stamp in (20.0, 20.1, 20.2):
        rig.image_pub.publish(image_msg(img, stamp_s=stamp))
    time.sleep(0.3)  # delivered into the node's one-deep queue while it does not spin
    assert rig.spin_until(lambda: rig.poses)
    rig.spin_until(lambda: False, 0.3)
    assert rig.node.frames == before + 1
    assert len(rig.poses) == 1 and stamp_of(rig.poses[0]) == pytest.approx(20.2)


def test_a_frame_older_than_the_newest_is_skipped(rig, scene):
    img = scene[0]
    rig.send(image_msg(img, stamp_s=13.0))
    rig.send(image_msg(img, stamp_s=12.9))  # older: skipped, no pose
    assert rig.node.skipped_stale == 1 and len(rig.poses) == 1
    rig.send(image_msg(img, stamp_s=13.0))  # the newest's own stamp, and unstamped frames, are not stale
    rig.send(image_msg(img, stamp_s=0.0))
    assert rig.node.skipped_stale == 1 and len(rig.poses) == 3
    # stamps that went back for good (a restarted simulation, a looped bag) are followed
    for k in range(STALE_RESTART_FRAMES):
        rig.send(image_msg(img, stamp_s=1.0 + 0.1 * k))
    assert rig.node.skipped_stale == 1 + STALE_RESTART_FRAMES - 1
    assert stamp_of(rig.poses[-1]) == pytest.approx(1.0 + 0.1 * (STALE_RESTART_FRAMES - 1))
    rig.send(image_msg(img, stamp_s=1.25))
    assert stamp_of(rig.poses[-1]) == pytest.approx(1.25) and rig.node.skipped_budget == 0
    status, values = rig.diagnostics_after(rig.node.frames)
    assert values["skipped_stale"] == str(STALE_RESTART_FRAMES) and values["skipped_budget"] == "0"
    assert values["frames_received"] == str(4 + STALE_RESTART_FRAMES + 1)


class FakeCpu:
    """``time`` as marker_detector sees it, with ``extra`` CPU seconds on its thread clock."""

    monotonic = staticmethod(time.monotonic)
    perf_counter = staticmethod(time.perf_counter)
    process_time = staticmethod(time.process_time)

    def __init__(self):
        self.extra = 0.0

    def thread_time(self):
        return time.thread_time() + self.extra


def costly(rig, monkeypatch, cost_s):
    """Every detection of the rig's node costs ``cost_s`` more CPU on the node's clock."""
    fake = FakeCpu()
    monkeypatch.setattr(marker_detector, "time", fake)
    detect = rig.node.detector.detect

    def slow(image):
        fake.extra += cost_s
        return detect(image)

    monkeypatch.setattr(rig.node.detector, "detect", slow)


def test_frames_costlier_than_the_budget_are_skipped_and_counted(context, scene, monkeypatch):
    """0.4 of a core and frames costing 0.6 s each: the first goes through (the bucket holds
    0.2 s), leaving 0.4 s of debt that takes 1 s to refill; frames sent in between are skipped,
    counted on /diagnostics, and the node goes on."""
    rig = Rig(context)
    try:
        assert rig.ready()
        costly(rig, monkeypatch, 0.6)
        img = scene[0]
        t0 = time.monotonic()
        rig.send(image_msg(img, stamp_s=30.0))
        sent = 1
        while time.monotonic() - t0 < 0.3:
            rig.send(image_msg(img, stamp_s=30.0 + 0.01 * sent))
            sent += 1
        assert sent >= 2 and len(rig.poses) == 1
        assert rig.node.skipped_budget == sent - 1 and rig.node.budget.skipped == sent - 1
        status, values = rig.diagnostics_after(sent)
        assert values["skipped_budget"] == str(sent - 1) and values["cpu_budget"] == "0.4"
        assert values["detections"] == "1" and values["skipped_stale"] == "0"
        assert "skipped" in status.message and float(values["cpu_used"]) > 0.0
        time.sleep(max(0.0, t0 + 1.1 - time.monotonic()))  # the debt is paid off: the next frame is worked on
        rig.send(image_msg(img, stamp_s=31.0))
        assert rig.spin_until(lambda: len(rig.poses) == 2)
    finally:
        rig.close()


def test_frames_cheaper_than_the_budget_are_never_skipped(rig, scene, monkeypatch):
    """10 ms more a frame (0.3 of a core at 30 Hz; here about 20 Hz) against the default 0.4."""
    costly(rig, monkeypatch, 0.010)
    img = scene[0]
    for k in range(12):
        rig.send(image_msg(img, stamp_s=40.0 + k / 30.0))
    assert rig.node.skipped_budget == 0 and len(rig.poses) == 12


def test_cpu_budget_is_a_live_parameter_with_a_range(rig):
    assert rig.node.budget.fraction == 0.4
    assert rig.set_parameter(rig.probe, "marker_detector", "cpu_budget", 0.25).successful
    assert rig.node.budget.fraction == 0.25
    for bad in (0.05, 1.5):
        assert not rig.set_parameter(rig.probe, "marker_detector", "cpu_budget", bad).successful
    assert rig.node.budget.fraction == 0.25


def test_the_process_scope_charges_the_whole_process(context, scene):
    """As its own process (main): what the process spent since the previous frame, worked on or not."""
    with pytest.raises(ValueError):
        MarkerDetectorNode(context=context, cpu_scope="thread")
    rig = Rig(context, cpu_scope="process")
    try:
        assert rig.ready()
        charged = rig.node.budget.charged_s
        cpu = time.process_time()
        time.sleep(0.01)
        for k in range(3):
            rig.send(image_msg(scene[0], stamp_s=50.0 + k))
        assert rig.node.budget.charged_s - charged >= 0.5 * (time.process_time() - cpu) > 0.0
        _, values = rig.diagnostics_after(3)
        assert values["cpu_scope"] == "process"
    finally:
        rig.close()
