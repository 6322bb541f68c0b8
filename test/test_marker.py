"""Marker detection and the pose of C_p, checked on rendered images against the ground truth."""

import array
import dataclasses
import math

import cv2
import numpy as np
import pytest

from test_render import R_FRONTAL, hover, paper_pose, place, scenes, truth_px
from uav_landing.geometry import axis_angle_to_R, rot_x, rot_y, rot_z, rotation_angle
from uav_landing.models import CameraModel
from uav_landing.perception import DetectorSettings, MarkerDetector, image_from_buffer
from uav_landing.perception.marker import R_PM, CpuBudget, ippe_square_points, so3_left_jacobian
from uav_landing.sim.render import NOMINAL_BLUR_PX, NOMINAL_NOISE_STD, render_camera_image

NOMINAL = {"noise_std": NOMINAL_NOISE_STD, "blur_px": NOMINAL_BLUR_PX}


@pytest.fixture(scope="module")
def cam(model_params):
    return CameraModel(model_params.camera)


@pytest.fixture(scope="module")
def platform(model_params):
    return model_params.platform


@pytest.fixture(scope="module")
def detector(model_params):
    return MarkerDetector.from_camera(model_params.platform.marker, model_params.camera)


def truth_in_camera(cam, x_q, P_p, R_p):
    """(P_pc, R_cp): the platform frame in the optical frame, from the simulator's ground truth."""
    P_c, R_c = cam.pose(x_q)
    return R_c.T @ (P_p - P_c), R_c.T @ R_p


def test_ippe_square_object_points_follow_opencv():
    """OpenCV's documented order for SOLVEPNP_IPPE_SQUARE, and docs/design.md section 8's -90 deg yaw."""
    s = 0.3
    np.testing.assert_allclose(ippe_square_points(s), [[-s / 2, s / 2, 0], [s / 2, s / 2, 0],
                                                      [s / 2, -s / 2, 0], [-s / 2, -s / 2, 0]], atol=1e-15)
    np.testing.assert_allclose(R_PM, rot_z(-math.pi / 2), atol=1e-15)


def test_aruco_corner_order_and_marker_frame_on_a_plain_image():
    """Without the renderer: a generated marker pasted upright into an image is found top-left
    first, clockwise, and IPPE with those object points puts the marker's x to the image's right,
    its y up and its z towards the camera."""
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    img = np.full((300, 400), 255, np.uint8)
    img[50:170, 100:220] = cv2.aruco.generateImageMarker(dictionary, 0, 120)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    corners, ids, _ = cv2.aruco.ArucoDetector(dictionary, params).detectMarkers(img)
    c = corners[0].reshape(4, 2)
    np.testing.assert_allclose(c, [[99.5, 49.5], [219.5, 49.5], [219.5, 169.5], [99.5, 169.5]], atol=0.1)
    K = np.array([[500.0, 0, 200], [0, 500, 150], [0, 0, 1]])
    ok, rvec, tvec = cv2.solvePnP(ippe_square_points(0.3), c, K, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    R_cm, _ = cv2.Rodrigues(rvec)
    np.testing.assert_allclose(R_cm, np.diag([1.0, -1.0, -1.0]), atol=1e-3)


def rotvec(R):
    """log(R) as a rotation vector, for the small rotations of these tests (|angle| < 90 deg)."""
    w = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = np.linalg.norm(w)
    return w if s < 1e-12 else w * math.asin(min(s, 1.0)) / s


def test_so3_left_jacobian(rng):
    for _ in range(10):
        r, dr = rng.normal(size=3), 1e-6 * rng.normal(size=3)
        R0, R1 = cv2.Rodrigues(r)[0], cv2.Rodrigues(r + dr)[0]
        np.testing.assert_allclose(rotvec(R1 @ R0.T), so3_left_jacobian(r) @ dr, atol=1e-11)
    for r in (np.zeros(3), np.array([1e-8, 0.0, 0.0])):
        np.testing.assert_allclose(so3_left_jacobian(r), np.eye(3), atol=1e-8)


POSES = ["straight", "oblique", "paper", "close_pitched"]


@pytest.mark.parametrize("noise", ["clean", "nominal"])
@pytest.mark.parametrize("name", POSES)
def test_pose_of_a_rendered_marker_within_1_cm_and_1_deg(cam, platform, detector, name, noise):
    """At 2 m (0.9 m for close_pitched): frontal, 52 deg oblique, the paper's 31.5 deg platform
    from behind (50 deg oblique), with and without nominal noise and blur.

    Measured over 30-60 noise seeds: at most 4.6 (frontal), 5.2 (oblique), 7.7 (paper) and
    1.2 mm (close), 0.2 deg. The error is a bias in range, the marker seen 0.2-0.4 % too far:
    cornerSubPix pulls blurred corners 0.1-0.2 px into the square. It grows with obliquity
    (8-9 mm at 59 deg, about 1 cm at 67 deg, 1.5 cm at 74 deg, at 2 m)."""
    x_q, P_p, R_p = dict(scenes(cam))[name]
    P_pc, R_cp = truth_in_camera(cam, x_q, P_p, R_p)
    if name != "close_pitched":
        assert np.linalg.norm(P_pc) == pytest.approx(2.0, abs=0.01)
    if name == "oblique":  # the angle between the line of sight and the platform normal
        assert math.degrees(math.acos(-R_cp[:, 2] @ P_pc / np.linalg.norm(P_pc))) > 50.0
    kw = NOMINAL if noise == "nominal" else {}
    img = render_camera_image(x_q, P_p, R_p, platform, cam, rng=np.random.default_rng(7), **kw)
    obs = detector.detect(img)
    assert obs is not None, detector.last_miss
    assert detector.last_rejection is None and detector.last_miss is None
    assert np.linalg.norm(obs.position - P_pc) < 0.01
    assert math.degrees(rotation_angle(obs.rotation.T @ R_cp)) < 1.0
    np.testing.assert_allclose(obs.rotation.T @ obs.rotation, np.eye(3), atol=1e-9)
    assert np.linalg.det(obs.rotation) == pytest.approx(1.0)
    assert obs.corners_px.shape == (4, 2) and obs.covariance.shape == (6, 6)
    np.testing.assert_allclose(obs.corners_px, truth_px(cam, x_q, P_p, R_p, platform.marker.size_m), atol=0.3)
    assert 0.0 <= obs.reprojection_error_px < 0.2
    assert obs.ambiguity > 1.0


def test_returned_frame_is_the_platform_frame(cam, platform, detector):
    """C_p, not OpenCV's marker frame: x to the platform's front, z its normal, towards the camera."""
    x_q, P_p, R_p = paper_pose()
    obs = detector.detect(render_camera_image(x_q, P_p, R_p, platform, cam))
    _, R_cp = truth_in_camera(cam, x_q, P_p, R_p)
    # the raw marker frame from the same corners is C_p yawed by -90 deg (docs/design.md section 8)
    ok, rvec, _ = cv2.solvePnP(ippe_square_points(platform.marker.size_m), obs.corners_px, detector.K,
                               None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    R_cm = cv2.Rodrigues(rvec)[0]
    assert math.degrees(rotation_angle(R_cm.T @ obs.rotation @ rot_z(-math.pi / 2))) < 0.2
    assert math.degrees(rotation_angle(R_cm.T @ R_cp)) > 89.0  # the marker frame is not C_p
    # from behind, C_p's x (the robot's heading) points away from the camera and up the image,
    # its y (left) to the image's left, and its normal z towards the camera
    x_p, y_p, z_p = obs.rotation.T
    assert x_p[2] > 0.5 and x_p[1] < 0.0
    assert y_p[0] < -0.99
    assert z_p @ -obs.position > 0.0
    # the tilt: the normal leans 31.5 deg back towards the drone, i.e. 31.5 deg from world up
    _, R_c = cam.pose(x_q)
    assert math.degrees(math.acos((R_c @ z_p)[2])) == pytest.approx(31.5, abs=0.5)


def test_covariance_is_the_gauss_newton_one(cam, platform, detector):
    """Independent check of J (finite differences of the projected corners under left
    perturbations, with CameraModel-free pinhole maths) and of sigma^2 = max(floor^2, SSR / 2)."""
    x_q, P_p, R_p = dict(scenes(cam))["oblique"]
    obs = detector.detect(render_camera_image(x_q, P_p, R_p, platform, cam, rng=np.random.default_rng(3),
                                              **NOMINAL))
    K = detector.K
    corners_p = np.array([[0.15, 0.15, 0], [0.15, -0.15, 0], [-0.15, -0.15, 0], [-0.15, 0.15, 0]])  # C_p

    def project(x):
        R = axis_angle_to_R(x[3:], np.linalg.norm(x[3:])) @ obs.rotation if np.any(x[3:]) else obs.rotation
        P = corners_p @ R.T + obs.position + x[:3]
        h = P @ K.T
        return (h[:, :2] / h[:, 2:]).ravel()

    eps = 1e-7
    J = np.column_stack([(project(eps * e) - project(-eps * e)) / (2 * eps) for e in np.eye(6)])
    ssr = 4.0 * obs.reprojection_error_px**2
    sigma2 = max(detector.settings.corner_sigma_min_px**2, ssr / 2.0)
    np.testing.assert_allclose(obs.covariance, sigma2 * np.linalg.inv(J.T @ J), rtol=1e-4,
                               atol=1e-6 * np.abs(obs.covariance).max())
    assert np.all(np.linalg.eigvalsh(obs.covariance) > 0.0)
    # the same, with the rotation perturbed on the right, in C_p's axes
    def project_local(x):
        return project(np.concatenate([x[:3], obs.rotation @ x[3:]]))  # exp([R d]x) R = R exp([d]x)

    J_local = np.column_stack([(project_local(eps * e) - project_local(-eps * e)) / (2 * eps) for e in np.eye(6)])
    np.testing.assert_allclose(obs.covariance_local(), sigma2 * np.linalg.inv(J_local.T @ J_local), rtol=1e-4,
                               atol=1e-6 * np.abs(obs.covariance).max())


def noisy_observations(detector, cam, platform, scene, n, rng, **render):
    """(position errors, rotation errors, covariances) over n fresh-noise renders of one scene."""
    x_q, P_p, R_p = scene
    P_pc, R_cp = truth_in_camera(cam, x_q, P_p, R_p)
    dp, dr, cov = [], [], []
    for _ in range(n):
        obs = detector.detect(render_camera_image(x_q, P_p, R_p, platform, cam, rng=rng, **render))
        assert obs is not None, detector.last_miss
        dp.append(obs.position - P_pc)
        dr.append(rotvec(obs.rotation @ R_cp.T))  # left perturbation, optical frame
        cov.append(obs.covariance)
    return np.array(dp), np.array(dr), np.array(cov)


@pytest.mark.parametrize("name", ["straight", "oblique"])
def test_covariance_matches_the_scatter_over_noisy_renders(model_params, cam, platform, name):
    """The statistical model alone (floor off), where noise dominates the corner error (8 grey
    levels, nominal blur): over 40 renders of one pose, the standard deviation of each position
    and rotation component is within a factor 3 of the predicted sigma (the root of the mean
    predicted variance). Measured: 0.5-1.4. (At nominal noise the residual is mostly the
    corner refinement's systematic misfit, 0.02-0.05 px, and the prediction is 1-8x wider than
    the scatter; at the paper's pose that holds at 8 grey levels too.)"""
    det = MarkerDetector.from_camera(platform.marker, model_params.camera, DetectorSettings(corner_sigma_min_px=0.0))
    dp, dr, cov = noisy_observations(det, cam, platform, dict(scenes(cam))[name], 40, np.random.default_rng(11),
                                     noise_std=8.0, blur_px=NOMINAL_BLUR_PX)
    ratio = np.concatenate([dp.std(axis=0), dr.std(axis=0)]) / np.sqrt(np.diag(cov.mean(axis=0)))
    assert np.all((ratio > 1 / 3) & (ratio < 3)), ratio


@pytest.mark.parametrize("name", POSES)
def test_default_covariance_covers_the_whole_error(cam, platform, detector, name):
    """With the default floor, at nominal noise and blur: the RMS of the whole error (bias and
    scatter, 20 renders) is below 3 predicted sigmas in every component, and in range, where
    the bias lies, above a third of one (not a uselessly wide covariance). Measured: 0.06-2.1 per
    component, 1.3-2.1 in range."""
    x_q, P_p, R_p = dict(scenes(cam))[name]
    P_pc, _ = truth_in_camera(cam, x_q, P_p, R_p)
    dp, dr, cov = noisy_observations(detector, cam, platform, (x_q, P_p, R_p), 20, np.random.default_rng(5),
                                     **NOMINAL)
    sigma = np.sqrt(np.diag(cov.mean(axis=0)))
    rms = np.sqrt(np.concatenate([np.mean(dp**2, axis=0), np.mean(dr**2, axis=0)]))
    assert np.all(rms < 3 * sigma), rms / sigma
    los = P_pc / np.linalg.norm(P_pc)  # the error along the line of sight, against its sigma
    range_rms = np.sqrt(np.mean((dp @ los) ** 2))
    range_sigma = np.sqrt(np.mean([los @ c[:3, :3] @ los for c in cov]))
    assert range_rms > range_sigma / 3, range_rms / range_sigma


def test_the_wrong_id_no_marker_and_a_cut_marker_give_none(model_params, cam, platform, detector):
    x_q, P_p, R_p = paper_pose()
    img = render_camera_image(x_q, P_p, R_p, platform, cam)
    other = MarkerDetector.from_camera(dataclasses.replace(platform.marker, id=1), model_params.camera)
    assert other.detect(img) is None
    assert other.last_rejection is None and "saw ids [0]" in other.last_miss

    assert detector.detect(render_camera_image(x_q, P_p + [-30.0, 0.0, 0.0], R_p, platform, cam)) is None
    assert detector.last_rejection is None and "not found" in detector.last_miss

    # slide the marker sideways until it is cut by the image's right edge (10 % to 60 % outside)
    x_s = hover((0.0, 0.0, 1.0))
    for fraction in (0.1, 0.3, 0.6):
        z = 1.5
        half = platform.marker.size_m / 2
        u_edge = cam.params.width - 1 + fraction * 2 * half * cam.params.fx / z
        x_c = (u_edge - cam.params.cx) * z / cam.params.fx - half
        P_s, R_s = place(cam, x_s, [x_c, 0.1, z], R_FRONTAL)
        uv = truth_px(cam, x_s, P_s, R_s, platform.marker.size_m)
        assert uv[:, 0].min() < cam.params.width - 1 < uv[:, 0].max()
        assert detector.detect(render_camera_image(x_s, P_s, R_s, platform, cam)) is None, fraction
        assert detector.last_rejection is None and detector.last_miss is not None


def test_the_tracking_window_finds_what_the_whole_frame_finds(model_params, cam, platform):
    """Searched around its last detection, the marker gives the whole frame's corners; one that
    jumped out of the window, or came back after a miss, is found in the whole frame."""
    tracking = MarkerDetector.from_camera(platform.marker, model_params.camera)
    whole = MarkerDetector.from_camera(platform.marker, model_params.camera, settings=DetectorSettings(roi_margin=0.0))
    x_q, P_p, R_p = paper_pose(2.0)
    rng = np.random.default_rng(3)
    frames = [P_p + [0.02 * k, 0.01 * k, 0.0] for k in range(12)]  # 2 cm a frame: a fast approach
    frames += [P_p + [0.0, 0.6, 0.0], P_p + [-30.0, 0.0, 0.0], P_p]  # a jump, gone, back
    for P in frames:
        img = render_camera_image(x_q, P, R_p, platform, cam, noise_std=NOMINAL_NOISE_STD, rng=rng)
        a, b = tracking.detect(img), whole.detect(img)
        assert (a is None) == (b is None), P
        if a is not None:
            assert np.max(np.abs(a.corners_px - b.corners_px)) < 0.01
            assert np.allclose(a.position, b.position, atol=1e-5)
    assert tracking.windowed >= 8  # the window was used between the full-frame checks


def test_a_marker_just_inside_the_border_margin_is_refused(cam, platform, detector):
    """Corners within border_margin_px of the edge have a cut refinement window: not trusted."""
    x_s = hover((0.0, 0.0, 1.0))
    z, half = 1.5, platform.marker.size_m / 2
    margin = detector.settings.border_margin_px
    # (OpenCV itself drops candidates within 3 px of the edge: 0.7 px inside our margin is past that)
    for inside_px, found in ((margin - 0.7, False), (margin + 3.0, True)):
        u_right = cam.params.width - 1 - inside_px
        x_c = (u_right - cam.params.cx) * z / cam.params.fx - half
        P_s, R_s = place(cam, x_s, [x_c, 0.1, z], R_FRONTAL)
        obs = detector.detect(render_camera_image(x_s, P_s, R_s, platform, cam))
        assert (obs is not None) == found, (inside_px, detector.last_miss)
        if not found:
            assert "border" in detector.last_miss


MALFORMED = {
    "float32": np.zeros((360, 640, 3), np.float32),
    "float64": np.zeros((360, 640, 3)),
    "int16": np.zeros((360, 640, 3), np.int16),
    "bool": np.zeros((360, 640, 3), bool),
    "2-D mono": np.zeros((360, 640), np.uint8),
    "4 channels": np.zeros((360, 640, 4), np.uint8),
    "1 channel 3-D": np.zeros((360, 640, 1), np.uint8),
    "4-D": np.zeros((1, 360, 640, 3), np.uint8),
    "empty": np.zeros((0, 0, 3), np.uint8),
    "empty rows": np.zeros((0, 640, 3), np.uint8),
    "wrong size": np.zeros((240, 320, 3), np.uint8),
    "transposed": np.zeros((640, 360, 3), np.uint8),
    "none": None,
    "bytes": b"\x00" * (640 * 360 * 3),
    "list": [[0, 0, 0]] * 10,
    "string": "image.png",
    "scalar": np.uint8(3),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_images_give_none_with_a_reason(detector, case):
    image = MALFORMED[case]
    reason = detector.check_image(image)
    assert isinstance(reason, str) and reason
    assert detector.detect(image) is None
    assert detector.last_rejection == reason and detector.last_miss is None


def test_valid_but_unusual_arrays_are_accepted(cam, platform, detector):
    x_q, P_p, R_p = paper_pose()
    img = render_camera_image(x_q, P_p, R_p, platform, cam)
    reference = detector.detect(img)
    bgra = np.dstack([img, np.full(img.shape[:2], 255, np.uint8)])
    for variant in (bgra[:, :, :3], np.asfortranarray(img), img.copy()):  # non-contiguous views
        assert detector.check_image(variant) is None
        obs = detector.detect(variant)
        assert obs is not None and detector.last_rejection is None
        # (the reference frame may have been searched whole, these in the window around it)
        np.testing.assert_allclose(obs.position, reference.position, rtol=1e-7, atol=1e-7)
    assert detector.detect(np.zeros_like(img)) is None and detector.last_rejection is None  # black frame


def test_image_from_buffer_layouts(cam, platform, detector):
    x_q, P_p, R_p = paper_pose()
    img = render_camera_image(x_q, P_p, R_p, platform, cam)
    h, w = img.shape[:2]
    reference = detector.detect(img)

    out, reason = image_from_buffer(img.tobytes(), w, h, "bgr8", w * 3)
    assert reason is None and np.array_equal(out, img) and out.flags.writeable

    out, _ = image_from_buffer(bytearray(img[:, :, ::-1].tobytes()), w, h, "rgb8", w * 3)
    assert np.array_equal(out, img) and out.flags.c_contiguous

    padded = np.zeros((h, w * 3 + 64), np.uint8)  # rows padded to a larger step
    padded[:, :w * 3] = img.reshape(h, -1)
    out, _ = image_from_buffer(array.array("B", padded.tobytes()), w, h, "bgr8", w * 3 + 64)
    assert np.array_equal(out, img)

    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    out, _ = image_from_buffer(memoryview(grey.tobytes()), w, h, "mono8", w)
    assert out.shape == (h, w, 3) and np.array_equal(out[:, :, 0], grey) and np.array_equal(out[:, :, 2], grey)

    # what a node gets from a sensor_msgs/Image (data is array('B') or bytes) ends in the same pose
    out, _ = image_from_buffer(img[:, :, ::-1].tobytes(), w, h, "rgb8", w * 3)
    obs = detector.detect(out)
    np.testing.assert_allclose(obs.position, reference.position, rtol=1e-7, atol=1e-7)  # window or whole
    obs = detector.detect(image_from_buffer(grey, w, h, "mono8", w)[0])
    assert obs is not None and np.linalg.norm(obs.position - reference.position) < 1e-3


GOOD = (640, 360, "bgr8", 640 * 3)
BAD_BUFFERS = {
    "truncated": (b"\x00" * (640 * 3 * 360 - 1), *GOOD),
    "oversized": (b"\x00" * (640 * 3 * 360 + 7), *GOOD),
    "empty": (b"", *GOOD),
    "unsupported encoding": (b"\x00" * (640 * 2 * 360), 640, 360, "yuv422", 640 * 2),
    "bgra8": (b"\x00" * (640 * 4 * 360), 640, 360, "bgra8", 640 * 4),
    "16-bit": (b"\x00" * (640 * 2 * 360), 640, 360, "mono16", 640 * 2),
    "step too small": (b"\x00" * (639 * 3 * 360), 640, 360, "bgr8", 639 * 3),
    "zero width": (b"", 0, 360, "bgr8", 0),
    "negative height": (b"", 640, -360, "bgr8", 640 * 3),
    "float width": (b"\x00" * (640 * 3 * 360), 640.0, 360, "bgr8", 640 * 3),
    "bool height": (b"\x00" * (640 * 3), 640, True, "bgr8", 640 * 3),
    "None data": (None, *GOOD),
    "str data": ("\x00" * (640 * 3 * 360), *GOOD),
    "list data": ([0] * (640 * 3 * 360), *GOOD),
    "16-bit items": (array.array("H", [0] * (640 * 3 * 180)), *GOOD),
    "encoding not a string": (b"\x00" * (640 * 3 * 360), 640, 360, None, 640 * 3),
    "non-contiguous": (np.zeros((360, 640 * 6), np.uint8)[:, ::2], *GOOD),
}


@pytest.mark.parametrize("case", list(BAD_BUFFERS))
def test_image_from_buffer_refuses_with_a_reason(case):
    image, reason = image_from_buffer(*BAD_BUFFERS[case])
    assert image is None and isinstance(reason, str) and reason


# -- bounded perception: the CPU budget and the scaled whole-frame search ---------------------------


def fake_stream(budget, costs, rate_hz=30.0, t0=100.0):
    """Frames at rate_hz, each costing costs[k] CPU seconds when worked on: which were admitted."""
    admitted = []
    for k, cost in enumerate(costs):
        ok = budget.admit(t0 + k / rate_hz)
        admitted.append(ok)
        if ok:
            budget.charge(cost)
    return np.array(admitted)


def test_cpu_budget_never_skips_a_frame_that_costs_less_than_it_allows():
    """0.4 of a core at 30 Hz allows 13.3 ms a frame: 13 ms frames, or an expensive frame now
    and then among cheap ones (a whole-frame search every 10th), all go through."""
    assert fake_stream(CpuBudget(0.4, now=100.0), [0.013] * 900).all()  # 30 s
    costs = [0.100 if k % 10 == 0 else 0.002 for k in range(900)]  # mean 11.8 ms
    budget = CpuBudget(0.4, now=100.0)
    assert fake_stream(budget, costs).all()
    assert budget.skipped == 0 and budget.admitted == 900
    assert budget.charged_s == pytest.approx(sum(costs))


@pytest.mark.parametrize("cost_s", [0.02, 0.05, 0.2])
def test_cpu_budget_skips_frames_that_cost_more_than_it_allows(cost_s):
    """Frames of 20, 50 or 200 ms at 30 Hz against 0.4 of a core: the share worked on is
    0.4 / (30 cost), the CPU charged over any stretch within the budget plus its burst and one
    frame, and the skips spread out (no long gap once the burst is spent)."""
    budget = CpuBudget(0.4, burst_s=0.5, now=100.0)
    n, rate = 1800, 30.0  # 60 s
    admitted = fake_stream(budget, [cost_s] * n, rate)
    assert budget.skipped == int((~admitted).sum()) > 0
    assert admitted.mean() == pytest.approx(0.4 / (rate * cost_s), rel=0.05)
    charged = np.cumsum(admitted * cost_s)
    for w in (30, 300, 900):  # every window of 1, 10 and 30 s
        window_s = w / rate
        worst = np.max(charged[w:] - charged[:-w])
        assert worst <= 0.4 * (window_s + budget.burst_s) + cost_s + 1e-9, (w, worst)
    gaps = np.diff(np.flatnonzero(admitted[90:]))  # after the first 3 s
    assert gaps.max() <= math.ceil(rate * cost_s / 0.4) + 1


def test_cpu_budget_update_charges_what_was_spent_since_the_previous_call():
    """The process scope: all the CPU spent since the previous frame is charged with the refill
    over the same interval, here 0.1 of a core that skipping cannot save (the stream's
    reception) and 30 ms for each frame worked on. The whole stays within the budget and the
    frames get what the overhead leaves; a long wait whose CPU stayed within the budget leaves
    the bucket full (not in debt), and never fuller than its burst."""
    budget = CpuBudget(0.4, burst_s=0.5, now=0.0)
    budget.update(10.0, 0.5)  # a long wait at 5 % of a core: the bucket stays full, no debt
    assert budget.level == pytest.approx(0.2) and budget.admit(10.0)
    budget.update(10.1, 0.1)  # a tenth of a second at a whole core: 0.06 s net out of the bucket
    assert budget.level == pytest.approx(0.2 + 0.04 - 0.1)
    budget.update(10.1, 0.3)  # spent at once (a long frame's cost): debt, the next frame is skipped
    assert budget.level == pytest.approx(-0.16) and not budget.admit(10.1)
    budget.update(11.0)
    assert budget.level == pytest.approx(0.2)
    budget.admitted = budget.skipped = 0
    spent, pending = 0.0, 0.0
    for k in range(1, 901):  # 30 s at 30 Hz
        t = 11.0 + k / 30.0
        pending += 0.1 / 30.0
        budget.update(t, pending)
        spent, pending = spent + pending, 0.0
        if budget.admit(t):
            pending += 0.03
    assert spent <= 0.4 * (30.0 + 0.5) + 0.03
    assert budget.charged_s == pytest.approx(spent + 0.9)
    assert budget.admitted / 900 == pytest.approx((0.4 - 0.1) / (30 * 0.03), rel=0.05)
    budget.set_fraction(0.1)  # a lower budget cuts the bucket to its new burst at once
    assert budget.level <= 0.05 and budget.capacity == pytest.approx(0.05)
    for bad in (0.0, -0.4, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            budget.set_fraction(bad)
    with pytest.raises(ValueError):
        CpuBudget(0.4, burst_s=0.0)


def paper_range_scenes(cam, range_m):
    """The paper's pose, frontal and 52 deg oblique, range_m from the camera (test_render's scenes, farther)."""
    x_q = hover()
    oblique = range_m * np.array([0.3, 0.45, 1.9]) / np.linalg.norm([0.3, 0.45, 1.9])
    return {"paper": paper_pose(range_m),
            "frontal": (x_q, *place(cam, x_q, [0.0, 0.3, range_m], R_FRONTAL)),
            "oblique": (x_q, *place(cam, x_q, oblique, R_FRONTAL @ rot_x(0.5) @ rot_y(-0.4)))}


@pytest.mark.parametrize("range_m", [1.5, 2.0, 3.0])
def test_scaled_search_detects_the_marker_at_the_papers_distances(model_params, cam, platform, range_m):
    """The whole frame searched in the half-size image, then the marker found again at full
    resolution: every noisy render at 1.5-3 m (the paper flies within 2 m) is detected from the
    scaled image alone, with the corners of a full-resolution whole-frame search."""
    for name, scene in paper_range_scenes(cam, range_m).items():
        rng = np.random.default_rng(4)
        for _ in range(3):
            img = render_camera_image(*scene, platform, cam, rng=rng, **NOMINAL)
            scaled = MarkerDetector.from_camera(platform.marker, model_params.camera)  # no window: whole frames
            full = MarkerDetector.from_camera(platform.marker, model_params.camera, DetectorSettings(search_scale=1.0))
            a, b = scaled.detect(img), full.detect(img)
            assert a is not None and b is not None, (name, range_m, scaled.last_miss, full.last_miss)
            assert (scaled.scaled, scaled.full_resolution) == (1, 0)
            assert np.max(np.abs(a.corners_px - b.corners_px)) < 0.01
            np.testing.assert_allclose(a.position, b.position, atol=1e-5)
            np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-3, atol=1e-4 * np.abs(b.covariance).max())


def test_a_marker_too_small_for_the_scaled_image_is_still_acquired_and_tracked(model_params, cam, platform):
    """At 4 m in the paper's pose the half-size image loses the marker: the first miss of the
    scaled search is searched at full resolution too, and then the window tracks it (its
    whole-frame checks fall back to full resolution after a frame with the marker)."""
    scene = paper_pose(4.0)
    det = MarkerDetector.from_camera(platform.marker, model_params.camera)
    rng = np.random.default_rng(2)
    found = [det.detect(render_camera_image(*scene, platform, cam, rng=rng, **NOMINAL)) is not None
             for _ in range(12)]
    assert all(found), det.last_miss
    assert det.windowed >= 9 and det.full_resolution >= 1


def test_noise_is_searched_at_full_resolution_once_in_ten_frames(model_params):
    """Random pixels (no marker, many candidates): the scaled search every frame, full resolution
    on the first miss and every full_resolution_every-th after; the wrong id is still named."""
    det = MarkerDetector.from_camera(model_params.platform.marker, model_params.camera)
    rng = np.random.default_rng(0)
    for _ in range(30):
        assert det.detect(rng.integers(0, 256, (360, 640, 3), dtype=np.uint8)) is None
        assert det.last_rejection is None and "not found" in det.last_miss
    assert (det.scaled, det.full_resolution) == (30, 3)
    every = MarkerDetector.from_camera(model_params.platform.marker, model_params.camera,
                                       DetectorSettings(full_resolution_every=1))
    for _ in range(3):
        every.detect(rng.integers(0, 256, (360, 640, 3), dtype=np.uint8))
    assert (every.scaled, every.full_resolution) == (3, 3)
