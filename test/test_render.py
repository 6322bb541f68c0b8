"""The simulated front camera: geometry against CameraModel, clipping behind the camera, noise and blur."""

import dataclasses
import math

import cv2
import numpy as np
import pytest

from uav_landing.geometry import rot_x, rot_y
from uav_landing.models import CameraModel
from uav_landing.models.mobile_robot import platform_tilt_R
from uav_landing.perception import MarkerDetector
from uav_landing.models.mobile_robot import marker_corners
from uav_landing.sim.render import (
    NEAR_PLANE_M,
    NOMINAL_BLUR_PX,
    NOMINAL_NOISE_STD,
    backdrop,
    clip_to_near_plane,
    motion_blur_kernel,
    plane_homography,
    render_camera_image,
)

# The platform facing the camera squarely: its normal towards the camera (-z_c), its front
# (x_p) up in the image (-y_c), its left (y_p) to the image's left (-x_c).
R_FRONTAL = np.column_stack([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@pytest.fixture(scope="module")
def cam(model_params):
    return CameraModel(model_params.camera)


@pytest.fixture(scope="module")
def detector(model_params):
    return MarkerDetector.from_camera(model_params.platform.marker, model_params.camera)


@pytest.fixture(scope="module")
def platform(model_params):
    return model_params.platform


def hover(P=(0.0, 0.0, 1.0), euler=(0.0, 0.0, 0.0)):
    x = np.zeros(12)
    x[0:3], x[6:9] = P, euler
    return x


def place(cam, x_q, P_pc, R_cp):
    """(P_p, R_p) in the world for a platform at P_pc with axes R_cp in the optical frame."""
    P_c, R_c = cam.pose(x_q)
    return P_c + R_c @ np.asarray(P_pc), R_c @ R_cp


def paper_pose(range_m=2.0):
    """The paper's platform (13 deg ramp + 18.5 deg tilt, front edge up) seen by a level drone from
    behind, 0.3 m above it and range_m from the camera."""
    behind = 0.21 + math.sqrt(range_m**2 - 0.3**2)  # camera 0.21 m ahead of the body origin
    P_p = np.array([0.0, 0.0, 0.45])
    return hover(P_p + [-behind, 0.0, 0.3]), P_p, platform_tilt_R(31.5, "pitch")


def truth_px(cam, x_q, P_p, R_p, size_m):
    """The marker's corners projected by CameraModel (OpenCV order)."""
    return np.array([cam.project(cam.point_in_camera(x_q, P)) for P in marker_corners(P_p, R_p, size_m)])


def scenes(cam):
    x_q = hover()
    yield "straight", (x_q, *place(cam, x_q, [0.0, 0.3, 1.977], R_FRONTAL))
    oblique = 2.0 * np.array([0.3, 0.45, 1.9]) / np.linalg.norm([0.3, 0.45, 1.9])  # 2 m away
    # tilted about two axes: the line of sight is 52 deg off the platform normal
    yield "oblique", (x_q, *place(cam, x_q, oblique, R_FRONTAL @ rot_x(0.5) @ rot_y(-0.4)))
    yield "paper", paper_pose()
    rolled = hover((0.0, 0.0, 1.2), (0.1, 0.3, 0.2))  # rolled, nose down, yawed; 0.9 m away
    yield "close_pitched", (rolled, *place(cam, rolled, [-0.1, 0.1, 0.9], R_FRONTAL @ rot_x(0.4)))


def detect_corners(detector, image):
    """The marker's refined corners as the product's detector finds them (ArUco order)."""
    obs = detector.detect(image)
    assert obs is not None, detector.last_miss
    return obs.corners_px


def test_image_format(cam, platform):
    img = render_camera_image(*paper_pose(), platform, cam)
    assert img.dtype == np.uint8 and img.shape == (360, 640, 3) and img.flags.c_contiguous
    img[:] = 0  # a fresh array, not a view of a cached texture
    assert render_camera_image(*paper_pose(), platform, cam).any()


def test_plane_homography_is_camera_project(cam, rng):
    """H (c, r, 1) ~ CameraModel.project(point_in_camera(origin + c a_u + r a_v)) for any plane."""
    for _ in range(20):
        x_q = hover(rng.uniform(-1, 1, 3), rng.uniform(-0.4, 0.4, 3))
        P_c, R_c = cam.pose(x_q)
        origin = P_c + R_c @ np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(1, 4)])
        a_u, a_v = rng.normal(size=3) * 0.01, rng.normal(size=3) * 0.01
        H = plane_homography(cam, x_q, origin, a_u, a_v)
        for c, r in rng.uniform(-50, 50, (5, 2)):
            P = origin + c * a_u + r * a_v
            h = H @ [c, r, 1.0]
            np.testing.assert_allclose(h[:2] / h[2], cam.project(cam.point_in_camera(x_q, P)), atol=1e-8)


@pytest.mark.parametrize("name", ["straight", "oblique", "paper", "close_pitched"])
def test_detected_corners_land_where_the_camera_projects_them(cam, platform, detector, name):
    """Order and position: ArUco's corner i is marker_corners' corner i, projected, to 0.25 px.

    0.25 px is what cornerSubPix allows on a blurred L-corner (it pulls towards the inside of
    the square by 0.1-0.2 px, measured; 0.27 px with OpenCV's default window); the rendered
    edges themselves are checked much tighter below.
    """
    x_q, P_p, R_p = dict(scenes(cam))[name]
    img = render_camera_image(x_q, P_p, R_p, platform, cam)
    found = detect_corners(detector, img)
    expected = truth_px(cam, x_q, P_p, R_p, platform.marker.size_m)
    assert np.abs(found - expected).max() < 0.25


@pytest.mark.parametrize("name", ["straight", "oblique", "paper", "close_pitched"])
def test_rendered_marker_edges_are_sub_pixel_exact(cam, platform, name):
    """Along image rows, the marker's left and right outer edges lie on the lines through the
    projected corners: each edge is located by the area under the row's profile (unbiased for
    any symmetric blur) and must be within 0.1 px, on average within 0.04 px. Measured: at most
    0.03 px frontal, 0.07 px at 52 deg, where the warp's 1/32-texel fixed-point sampling and
    the bilinear interpolation of a sharp step show. The detector's own bias is 2-5x larger."""
    x_q, P_p, R_p = dict(scenes(cam))[name]
    grey = cv2.cvtColor(render_camera_image(x_q, P_p, R_p, platform, cam), cv2.COLOR_BGR2GRAY).astype(float)
    TL, TR, BR, BL = truth_px(cam, x_q, P_p, R_p, platform.marker.size_m)
    errors = []
    for a, b, white_left in ((TL, BL, True), (TR, BR, False)):  # white quiet zone outside
        for s in np.linspace(0.3, 0.7, 9):
            v = int(round(a[1] + s * (b[1] - a[1])))
            u_edge = a[0] + (v - a[1]) / (b[1] - a[1]) * (b[0] - a[0])
            lo, hi = int(round(u_edge)) - 4, int(round(u_edge)) + 4
            row = grey[v, lo:hi + 1]
            white, black = (row[0], row[-1]) if white_left else (row[-1], row[0])
            whiteness = np.sum((row - black) / (white - black))  # pixels' worth of white
            edge = lo - 0.5 + whiteness if white_left else hi + 0.5 - whiteness
            errors.append(edge - u_edge)
    assert np.abs(errors).max() < 0.1 and abs(np.mean(errors)) < 0.04, errors


def test_marker_reads_upright_from_behind(cam, platform, detector):
    """docs/design.md section 8: from behind, the marker's printed top edge is its far (front) edge."""
    x_q, P_p, R_p = paper_pose()
    found = detect_corners(detector, render_camera_image(x_q, P_p, R_p, platform, cam))
    top, bottom = found[[0, 1]].mean(axis=0), found[[2, 3]].mean(axis=0)
    assert top[1] < bottom[1] - 10  # the top edge is higher in the image
    assert found[0, 0] < found[1, 0]  # top-left is left of top-right: not mirrored


def test_clip_to_near_plane():
    square = np.array([[-1.0, 0.5, -1.0], [1.0, 0.5, -1.0], [1.0, 0.5, 1.0], [-1.0, 0.5, 1.0]])
    clipped = clip_to_near_plane(square)
    assert len(clipped) == 4 and clipped[:, 2].min() == pytest.approx(NEAR_PLANE_M)
    np.testing.assert_allclose(sorted(map(tuple, clipped)), sorted([
        (-1.0, 0.5, NEAR_PLANE_M), (1.0, 0.5, NEAR_PLANE_M), (1.0, 0.5, 1.0), (-1.0, 0.5, 1.0)]))
    assert len(clip_to_near_plane(square - [0, 0, 2])) == 0  # wholly behind
    np.testing.assert_array_equal(clip_to_near_plane(square + [0, 0, 2]), square + [0, 0, 2])
    tri = clip_to_near_plane(np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]]))
    assert len(tri) == 4 and (tri[:, 2] >= NEAR_PLANE_M - 1e-12).all()


def raycast_platform_mask(cam, x_q, P_p, R_p, size_m):
    """Independent check: pixels whose ray hits the platform rectangle in front of the camera."""
    p = cam.params
    P_c, R_c = cam.pose(x_q)
    u, v = np.meshgrid(np.arange(p.width), np.arange(p.height))
    rays = np.stack([(u - p.cx) / p.fx, (v - p.cy) / p.fy, np.ones_like(u, dtype=float)], axis=-1) @ R_c.T
    n = R_p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.dot(P_p - P_c, n) / (rays @ n)
    local = (P_c + t[..., None] * rays - P_p) @ R_p
    return (t > 0) & (np.abs(local[..., 0]) < size_m[0] / 2) & (np.abs(local[..., 1]) < size_m[1] / 2)


@pytest.mark.parametrize("pitch", [0.0, 0.5])
def test_platform_partly_behind_the_camera_is_clipped(cam, platform, pitch):
    """A 4 m x 3 m platform under a drone that hovers 0.4 m above it, level and pitched: half of
    it is behind the camera. A homography alone would paint that half mirrored, above the
    platform's horizon; the render must match an independent ray cast to within a pixel."""
    big = dataclasses.replace(platform, size_m=(4.0, 3.0))
    x_q = hover((0.0, 0.0, 0.85), (0.0, pitch, 0.0))
    P_p, R_p = np.array([0.0, 0.0, 0.45]), np.eye(3)
    with_platform = render_camera_image(x_q, P_p, R_p, big, cam)
    without = render_camera_image(x_q, P_p + [-50.0, 0.0, 0.0], R_p, big, cam)  # far behind: not drawn
    changed = np.any(with_platform != without, axis=2)
    expected = raycast_platform_mask(cam, x_q, P_p, R_p, big.size_m).astype(np.uint8)
    kernel = np.ones((3, 3), np.uint8)
    outside = cv2.dilate(expected, kernel) == 0
    inside = cv2.erode(expected, kernel) == 1
    assert inside.sum() > 10000  # the platform fills much of the image
    assert not changed[outside].any()  # nothing painted where no platform is: no mirrored ghost
    assert changed[inside].mean() > 0.995  # (a border pixel may equal the floor's grey)


def test_what_cannot_be_seen_is_not_drawn(cam, platform):
    x_q = hover((0.0, 0.0, 1.0))
    background = render_camera_image(x_q, np.array([-3.0, 0.0, 0.45]), np.eye(3), platform, cam)
    # behind the camera, facing up: nothing of it is drawn
    assert np.array_equal(background, render_camera_image(x_q, np.array([-1.0, 0.0, 0.45]), np.eye(3), platform, cam))
    # in front, but seen from below (the camera under its plane) and edge-on
    ahead = np.array([2.0, 0.0, 1.3])
    assert np.array_equal(background, render_camera_image(x_q, ahead, np.eye(3), platform, cam))
    P_c, _ = cam.pose(x_q)
    assert np.array_equal(background, render_camera_image(x_q, np.array([2.0, 0.0, P_c[2]]), np.eye(3),
                                                          platform, cam))
    # while the same platform facing the camera is
    assert not np.array_equal(background, render_camera_image(x_q, ahead, rot_y(-math.pi / 2), platform, cam))


def test_ground_ends_at_its_horizon(cam, platform):
    """Above the ground's horizon the backdrop shows: the plane behind the camera is not drawn."""
    x_q = hover((0.0, 0.0, 1.0))
    img = render_camera_image(x_q, np.array([-3.0, 0.0, 0.45]), np.eye(3), platform, cam)
    p = cam.params
    horizon_v = p.cy  # a level camera: the horizon row is cy; the 20 m ground square ends below it
    sky = backdrop(0, p.width, p.height)
    assert np.array_equal(img[:int(horizon_v)], sky[:int(horizon_v)])
    assert np.mean(np.any(img[int(horizon_v) + 40:] != sky[int(horizon_v) + 40:], axis=2)) > 0.99
    # a sloped ground (13 deg uphill along +x) rises in the image
    n = rot_y(-math.radians(13.0)) @ [0.0, 0.0, 1.0]
    sloped = render_camera_image(x_q, np.array([-3.0, 0.0, 0.45]), np.eye(3), platform, cam, ground_normal=n)
    assert not np.array_equal(sloped[:int(horizon_v)], sky[:int(horizon_v)])


def test_noise_is_seeded_gaussian_of_the_given_std(cam, platform):
    scene = paper_pose()
    clean = render_camera_image(*scene, platform, cam).astype(float)
    a = render_camera_image(*scene, platform, cam, rng=np.random.default_rng(1), noise_std=NOMINAL_NOISE_STD)
    b = render_camera_image(*scene, platform, cam, rng=np.random.default_rng(1), noise_std=NOMINAL_NOISE_STD)
    c = render_camera_image(*scene, platform, cam, rng=np.random.default_rng(2), noise_std=NOMINAL_NOISE_STD)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    mid = (clean > 30) & (clean < 225)  # away from saturation
    d = (a.astype(float) - clean)[mid]
    # rounding to integers adds 1/12 grey level^2 of variance
    assert math.sqrt(d.var() - 1.0 / 12.0) == pytest.approx(NOMINAL_NOISE_STD, rel=0.03)
    assert abs(d.mean()) < 0.05
    # independent across channels and pixels
    e = a.astype(float) - clean
    ok = mid.all(axis=2)
    assert abs(np.corrcoef(e[..., 0][ok], e[..., 1][ok])[0, 1]) < 0.02
    assert abs(np.corrcoef(e[:, :-1, 0][ok[:, :-1] & ok[:, 1:]], e[:, 1:, 0][ok[:, :-1] & ok[:, 1:]])[0, 1]) < 0.02


def test_motion_blur_is_a_centred_line(cam, platform):
    for length, angle in ((NOMINAL_BLUR_PX, math.pi / 2), (5.0, 0.0), (3.3, 0.7)):
        k = motion_blur_kernel(length, angle).astype(float)
        assert k.sum() == pytest.approx(1.0, abs=1e-6)
        np.testing.assert_allclose(k, k[::-1, ::-1], atol=1e-7)  # no shift of any edge
        y, x = np.indices(k.shape) - k.shape[0] // 2
        along = x * math.cos(angle) + y * math.sin(angle)
        across = -x * math.sin(angle) + y * math.cos(angle)
        # a uniform line of length L has variance L^2 / 12; bilinear splatting adds up to 1/6 px^2
        assert length**2 / 12.0 - 0.01 < np.sum(k * along**2) < length**2 / 12.0 + 0.18
        assert np.sum(k * across**2) < 0.18
    scene = paper_pose()
    sharp = render_camera_image(*scene, platform, cam)
    blurred = render_camera_image(*scene, platform, cam, blur_px=NOMINAL_BLUR_PX)
    def kept(axis):  # the share of the mean gradient along ``axis`` that survives the blur
        grad = lambda im: np.abs(np.diff(im.astype(float), axis=axis)).mean()  # noqa: E731
        return grad(blurred) / grad(sharp)

    # The default blur is vertical (pitching): it smooths vertical gradients most. (Horizontal
    # ones lose a little too, where the floor's noise is averaged along columns.)
    assert kept(0) < 0.75 and kept(0) < kept(1) - 0.15


def test_background_seed_changes_the_clutter(cam, platform):
    scene = paper_pose()
    a = render_camera_image(*scene, platform, cam, background_seed=0)
    b = render_camera_image(*scene, platform, cam, background_seed=1)
    assert np.mean(np.any(a != b, axis=2)) > 0.5


def test_bad_arguments_raise(cam, platform):
    with pytest.raises(ValueError):
        render_camera_image(*paper_pose(), platform, cam, noise_std=-1.0)
    with pytest.raises(ValueError, match="does not fit"):
        render_camera_image(*paper_pose(), dataclasses.replace(platform, size_m=(0.3, 0.3)), cam)
    with pytest.raises(ValueError, match="not in DICT_4X4_50"):
        bad = dataclasses.replace(platform, marker=dataclasses.replace(platform.marker, id=60))
        render_camera_image(*paper_pose(), bad, cam)
