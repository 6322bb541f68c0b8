"""The simulated front camera: a BGR image of the ground, the platform and its marker.

Every textured plane is drawn by a perspective warp (``cv2.warpPerspective``) with the plane's
homography H = K [R_c^T a_u, R_c^T a_v, R_c^T (O - P_c)] (texel axes a_u, a_v and origin O in
the world: CameraModel.project in homogeneous form), composited back to front:

1. a backdrop, a fixed image-space texture: walls and posters "at infinity", wherever no
   ground is seen (above the horizon, beyond the ground square). A texture at infinity moves
   only with the camera's rotation; keeping it fixed in the image instead costs one copy a frame
   and the detector does not care, it only needs clutter: edges, corners, dark quads.
2. the ground, a plane through the world origin (docs/design.md section 8) tiled with a periodic
   texture fixed in the world, so it moves in the image as it should when the drone moves,
   and puts the platform in front of realistic clutter (tile seams make many candidate quads).
3. the platform: a plain colour with a dark border (filled polygons: the warp of a constant
   texture, done exactly and for any platform size at no memory cost), then the ArUco marker
   in its white quiet zone, a warped texture whose corners are placed by
   :func:`uav_landing.models.mobile_robot.marker_corners` (docs/design.md section 8: top edge to the front).

Only what lies in front of the camera is drawn: each object's polygon is clipped, in the
optical frame, to the near plane z >= NEAR_PLANE_M, then to the image, and the warp is copied
through the mask of that polygon. A homography alone would also paint the part of a plane
behind the camera, mirrored through the principal point. The platform is seen from its front
side only (the marker is printed on the top surface).

Texels: OpenCV puts pixel centres at integer coordinates, a texture of N texels spans
[-0.5, N - 0.5], and image pixels likewise, so a corner rendered at (u, v) is found there by
the detector. The marker texture has a pyramid (cv2.pyrDown, texel c of level L sits at base
coordinate 2^L c); each frame warps the level whose texels are about one image pixel, so a far
marker is filtered rather than aliased, as a real lens and sensor would do.
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

from uav_landing.models import CameraModel
from uav_landing.params import MarkerParams, PlatformParams
from uav_landing.perception.marker import check_marker_id
from uav_landing.models.mobile_robot import marker_corners

NEAR_PLANE_M = 0.01
"""Objects are clipped to z >= this in the optical frame before projection."""

NOMINAL_NOISE_STD = 3.0
"""Nominal pixel noise [grey levels, 0-255]: a small CMOS sensor in indoor light."""

NOMINAL_BLUR_PX = 2.0
"""Nominal motion blur [px]: 0.5 rad/s of pitch rate over a ~7 ms exposure at fy = 568."""

MARKER_CELL_TEXELS = 64
"""Texels per marker cell at the base level: cell edges fall on texel edges."""

PLATFORM_BORDER_M = 0.03
QUIET_ZONE_CELLS = 2.0
"""White margin around the marker's black square, in marker cells (at least 1 must fit)."""

PLATFORM_BGR = (165, 110, 40)
BORDER_BGR = (45, 45, 45)

GROUND_TEXELS = 512
GROUND_TEXEL_M = 0.02
GROUND_TILE_TEXELS = 32
GROUND_HALF_SIZE_M = 20.0
"""The ground is drawn as a square of this half-size around the camera; farther is backdrop."""


# --------------------------------------------------------------------------------------
# Clipping


def clip_polygon(points: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Sutherland-Hodgman: the part of a convex polygon (N, d) where normal . p + offset >= 0."""
    points = np.asarray(points, dtype=float)
    if len(points) == 0:
        return points
    s = points @ np.asarray(normal, dtype=float) + offset
    out = []
    n = len(points)
    for i in range(n):
        j = (i + 1) % n
        if s[i] >= 0.0:
            out.append(points[i])
        if (s[i] >= 0.0) != (s[j] >= 0.0):
            t = s[i] / (s[i] - s[j])
            out.append(points[i] + t * (points[j] - points[i]))
    return np.array(out).reshape(-1, points.shape[1])


def clip_to_near_plane(P_pc: np.ndarray, z_near: float = NEAR_PLANE_M) -> np.ndarray:
    """The part of a convex polygon in the optical frame (N, 3) with z >= z_near."""
    return clip_polygon(P_pc, np.array([0.0, 0.0, 1.0]), -z_near)


def visible_polygon(camera: CameraModel, x_q: np.ndarray, P_world: np.ndarray) -> np.ndarray:
    """Pixel polygon (M, 2) of a convex planar polygon of world points (N, 3), clipped to the
    near plane and to the image (one pixel beyond its edge); empty (0, 2) if nothing is seen."""
    P_c, R_c = camera.pose(x_q)
    P_pc = (np.asarray(P_world, dtype=float) - P_c) @ R_c  # CameraModel.point_in_camera, row-wise
    front = clip_to_near_plane(P_pc)
    if len(front) < 3:
        return np.zeros((0, 2))
    uv = camera.project(front)
    w, h = camera.params.width, camera.params.height
    for normal, offset in (((1.0, 0.0), 1.0), ((-1.0, 0.0), float(w)),
                           ((0.0, 1.0), 1.0), ((0.0, -1.0), float(h))):
        uv = clip_polygon(uv, np.array(normal), offset)
        if len(uv) < 3:
            return np.zeros((0, 2))
    return uv


def plane_homography(camera: CameraModel, x_q: np.ndarray, origin: np.ndarray, a_u: np.ndarray,
                     a_v: np.ndarray) -> np.ndarray:
    """H mapping texel (c, r, 1) of the plane point origin + c a_u + r a_v (world) to the image."""
    _, R_c = camera.pose(x_q)
    M = np.column_stack([R_c.T @ a_u, R_c.T @ a_v, camera.point_in_camera(x_q, origin)])
    return camera.K @ M


# --------------------------------------------------------------------------------------
# Textures (built once per configuration, cached)


def marker_image(marker: MarkerParams, cell_px: int) -> np.ndarray:
    """The marker's black square, grey uint8, (bits + 2) * cell_px on a side, top row = top edge."""
    dictionary = check_marker_id(marker)
    return cv2.aruco.generateImageMarker(dictionary, marker.id, (dictionary.markerSize + 2) * cell_px)


@lru_cache(maxsize=8)
def quiet_zone_m(platform: PlatformParams) -> float:
    """The white margin around the marker: QUIET_ZONE_CELLS cells, less if the platform is small.

    ValueError if not even one cell fits inside the platform's border.
    """
    marker = platform.marker
    cell = marker.size_m / (aruco_bits(marker) + 2)
    length, width = platform.size_m
    room = min(length, width) / 2.0 - PLATFORM_BORDER_M - marker.size_m / 2.0
    if room < cell:
        raise ValueError(f"marker of {marker.size_m} m with a one-cell quiet zone does not fit "
                         f"a {length} x {width} m platform with a {PLATFORM_BORDER_M} m border")
    return min(QUIET_ZONE_CELLS * cell, room)


def aruco_bits(marker: MarkerParams) -> int:
    """Bits per side of the marker's dictionary (4 for DICT_4X4_*)."""
    return check_marker_id(marker).markerSize


@lru_cache(maxsize=8)
def marker_texture(marker: MarkerParams, quiet_m: float) -> tuple[tuple[np.ndarray, ...], float]:
    """(pyramid levels, base texel size [m]) of the marker's black square in its white quiet zone.

    Grey uint8, square, the marker upright (row 0 along its top edge); the quiet zone is rounded
    to whole texels, the marker's cells are whole texels.
    """
    img = marker_image(marker, MARKER_CELL_TEXELS)
    M = img.shape[0]
    texel = marker.size_m / M
    q = int(round(quiet_m / texel))
    tex = np.full((M + 2 * q, M + 2 * q), 255, np.uint8)
    tex[q:q + M, q:q + M] = img
    levels = [tex]
    while min(levels[-1].shape) >= 16:
        levels.append(cv2.pyrDown(levels[-1]))
    for level in levels:
        level.setflags(write=False)
    return tuple(levels), texel


def _periodic_noise(rng: np.random.Generator, n: int, corner_texels: float) -> np.ndarray:
    """Zero-mean, unit-std noise on an n x n torus, low-passed at about ``corner_texels``."""
    white = rng.standard_normal((n, n))
    f = np.fft.fftfreq(n)
    rho = np.hypot(f[:, None], f[None, :]) * corner_texels
    noise = np.real(np.fft.ifft2(np.fft.fft2(white) / (1.0 + rho**2)))
    return (noise - noise.mean()) / noise.std()


@lru_cache(maxsize=4)
def ground_texture(seed: int) -> np.ndarray:
    """A periodic floor, grey uint8: tiles of random shade, dark seams, mottling and speckle."""
    rng = np.random.default_rng([seed, 2])
    n, t = GROUND_TEXELS, GROUND_TILE_TEXELS
    shades = rng.uniform(80.0, 180.0, (n // t, n // t))
    tex = np.kron(shades, np.ones((t, t)))
    tex += 18.0 * _periodic_noise(rng, n, 24.0) + 6.0 * rng.standard_normal((n, n))
    seam = (np.arange(n) % t) < 2
    tex[seam, :] *= 0.45
    tex[:, seam] *= 0.45
    out = np.clip(tex, 0, 255).astype(np.uint8)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=4)
def backdrop(seed: int, width: int, height: int) -> np.ndarray:
    """The image-space background, BGR uint8: mottled walls with posters and window frames."""
    rng = np.random.default_rng([seed, 1])
    n = 1 << (max(width, height) - 1).bit_length()  # an FFT-friendly square that covers the image
    wall = 150.0 + 25.0 * _periodic_noise(rng, n, 40.0)[:height, :width]
    img = np.repeat(wall[:, :, None], 3, axis=2) * np.array([1.0, 0.97, 0.92])
    for _ in range(30):
        w, h = rng.integers(12, max(13, width // 5)), rng.integers(12, max(13, height // 4))
        x, y = rng.integers(-w // 2, width), rng.integers(-h // 2, height)
        colour = rng.uniform(20.0, 235.0, 3)
        cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), colour.tolist(), -1)
        if rng.random() < 0.5:  # a frame: a dark quad with a lighter inside, like a marker's border
            inset = int(max(2, min(w, h) // 5))
            cv2.rectangle(img, (int(x + inset), int(y + inset)), (int(x + w - inset), int(y + h - inset)),
                          rng.uniform(20.0, 235.0, 3).tolist(), -1)
    out = np.clip(img, 0, 255).astype(np.uint8)
    out.setflags(write=False)
    return out


# --------------------------------------------------------------------------------------
# Compositing


def _composite(frame: np.ndarray, texture: np.ndarray, H: np.ndarray, polygon: np.ndarray,
               border: int) -> None:
    """Warp ``texture`` by H into ``frame`` inside the pixel polygon, over its bounding box only."""
    h, w = frame.shape[:2]
    x0 = max(0, int(math.floor(polygon[:, 0].min())))
    y0 = max(0, int(math.floor(polygon[:, 1].min())))
    x1 = min(w, int(math.ceil(polygon[:, 0].max())) + 1)
    y1 = min(h, int(math.ceil(polygon[:, 1].max())) + 1)
    if x1 <= x0 or y1 <= y0:
        return
    shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
    warped = cv2.warpPerspective(texture, shift @ H, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR,
                                 borderMode=border)
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    _fill(mask, polygon - [x0, y0], (255, 255, 255))
    if warped.ndim == 2:
        warped = cv2.cvtColor(warped, cv2.COLOR_GRAY2BGR)
    cv2.copyTo(warped, mask, frame[y0:y1, x0:x1])


def _ground_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane of normal n: world x projected onto it, then n x e1."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = ref - np.dot(ref, n) * n
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def _draw_ground(frame: np.ndarray, x_q: np.ndarray, camera: CameraModel, n: np.ndarray,
                 seed: int) -> None:
    P_c, _ = camera.pose(x_q)
    height = float(np.dot(n, P_c))
    if height <= 0.0:  # under the ground: nothing of it faces the camera
        return
    e1, e2 = _ground_basis(n)
    foot = P_c - height * n
    R = GROUND_HALF_SIZE_M
    square = np.array([foot + sx * R * e1 + sy * R * e2 for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))])
    polygon = visible_polygon(camera, x_q, square)
    if len(polygon) < 3:
        return
    H = plane_homography(camera, x_q, np.zeros(3), GROUND_TEXEL_M * e1, GROUND_TEXEL_M * e2)
    _composite(frame, ground_texture(seed), H, polygon, cv2.BORDER_WRAP)


def _fill(frame: np.ndarray, polygon: np.ndarray, colour: tuple[int, int, int]) -> None:
    SUB = 4  # fractional bits: the edge follows the polygon to 1/16 px
    cv2.fillConvexPoly(frame, np.round(polygon * (1 << SUB)).astype(np.int32), colour, cv2.LINE_8, SUB)


def _draw_platform(frame: np.ndarray, x_q: np.ndarray, P_p: np.ndarray, R_p: np.ndarray,
                   platform: PlatformParams, camera: CameraModel) -> None:
    """The plain parts as filled polygons (a warp of a constant texture, done exactly and
    cheaply), then the marker with its quiet zone as a warped texture on top."""
    P_c, _ = camera.pose(x_q)
    if np.dot(R_p[:, 2], P_c - P_p) <= 0.0:  # seen from below or edge-on: no marker to see
        return
    length, width = platform.size_m
    b = PLATFORM_BORDER_M
    for half_l, half_w, colour in ((length / 2, width / 2, BORDER_BGR),
                                   (length / 2 - b, width / 2 - b, PLATFORM_BGR)):
        rect = P_p + np.array([[half_l, half_w, 0.0], [half_l, -half_w, 0.0],
                               [-half_l, -half_w, 0.0], [-half_l, half_w, 0.0]]) @ R_p.T
        polygon = visible_polygon(camera, x_q, rect)
        if len(polygon) >= 3:
            _fill(frame, polygon, colour)
    marker = platform.marker
    levels, texel = marker_texture(marker, quiet_zone_m(platform))
    n = levels[0].shape[0]
    polygon = visible_polygon(camera, x_q, marker_corners(P_p, R_p, n * texel))
    if len(polygon) < 3:
        return
    # The texture's axes from the marker's own corners (top-left, top-right, ..., bottom-left):
    # columns along top-left -> top-right, rows along top-left -> bottom-left.
    TL, TR, _, BL = marker_corners(P_p, R_p, marker.size_m)
    e_col = (TR - TL) / marker.size_m
    e_row = (BL - TL) / marker.size_m
    origin = P_p - ((n - 1) / 2.0) * texel * (e_col + e_row)  # centre of texel (0, 0)
    H0 = plane_homography(camera, x_q, origin, texel * e_col, texel * e_row)
    level = _pyramid_level(H0, polygon.mean(axis=0), len(levels))
    scale = np.diag([2.0**level, 2.0**level, 1.0])
    _composite(frame, levels[level], H0 @ scale, polygon, cv2.BORDER_REPLICATE)


def _pyramid_level(H: np.ndarray, uv: np.ndarray, n_levels: int) -> int:
    """The level whose texels cover about one image pixel at pixel uv (area-wise)."""
    c, r, w = np.linalg.solve(H, np.array([uv[0], uv[1], 1.0]))
    x = np.array([c / w, r / w, 1.0])
    d = H @ x
    u, v = d[0] / d[2], d[1] / d[2]
    J = np.array([[H[0, 0] - u * H[2, 0], H[0, 1] - u * H[2, 1]],
                  [H[1, 0] - v * H[2, 0], H[1, 1] - v * H[2, 1]]]) / d[2]
    pixels_per_texel = math.sqrt(abs(np.linalg.det(J)))
    if pixels_per_texel <= 0.0:
        return n_levels - 1
    return int(np.clip(round(-math.log2(pixels_per_texel)), 0, n_levels - 1))


@lru_cache(maxsize=16)
def motion_blur_kernel(length_px: float, angle: float) -> np.ndarray:
    """A normalised line kernel of ``length_px`` along ``angle`` [rad] (image x towards y), centred.

    Symmetric about its centre, so blur moves no edge on average.
    """
    half = int(math.ceil(length_px / 2.0)) + 1
    k = np.zeros((2 * half + 1, 2 * half + 1), np.float32)
    n = max(2, int(math.ceil(length_px * 8)))
    for s in (np.arange(n) + 0.5) / n * length_px - length_px / 2.0:  # midpoints: exactly L long
        x, y = half + s * math.cos(angle), half + s * math.sin(angle)
        x0, y0 = int(math.floor(x)), int(math.floor(y))
        fx, fy = x - x0, y - y0
        k[y0, x0] += (1 - fx) * (1 - fy)
        k[y0, x0 + 1] += fx * (1 - fy)
        k[y0 + 1, x0] += (1 - fx) * fy
        k[y0 + 1, x0 + 1] += fx * fy
    k /= k.sum()
    k.setflags(write=False)
    return k


@lru_cache(maxsize=1)
def _gaussian_quantiles() -> np.ndarray:
    """The standard normal's quantiles at (i + 0.5) / 256: a byte through it is a Gaussian sample."""
    from statistics import NormalDist

    q = np.array([NormalDist().inv_cdf((i + 0.5) / 256.0) for i in range(256)])
    return (q / q.std()).astype(np.float32)  # unit variance after the truncation at +-2.9 sigma


def add_pixel_noise(image: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    """Independent Gaussian noise of ``std`` grey levels on every pixel and channel, saturated.

    Each sample is a random byte mapped through 256 Gaussian quantiles (truncated at 2.9 sigma):
    about 5x faster than rng.standard_normal over 640 x 360 x 3 values, and still seeded by rng.
    """
    b = np.frombuffer(rng.bytes(image.size), np.uint8).reshape(image.shape)
    noise = cv2.LUT(b, _gaussian_quantiles() * np.float32(std))
    return cv2.add(image, noise, dtype=cv2.CV_8U)


def render_camera_image(x_q: np.ndarray, P_p: np.ndarray, R_p: np.ndarray, platform: PlatformParams,
                        camera: CameraModel, *, rng: np.random.Generator | None = None,
                        noise_std: float = 0.0, blur_px: float = 0.0, background_seed: int = 0,
                        blur_angle: float = math.pi / 2.0,
                        ground_normal: np.ndarray | None = None) -> np.ndarray:
    """The front camera's image (H x W x 3 BGR uint8) of the quadrotor at x_q, platform at (P_p, R_p).

    ``noise_std`` [grey levels] adds Gaussian pixel noise drawn from ``rng`` (a fresh unseeded
    generator if None); ``blur_px`` is the length of a linear motion blur along ``blur_angle``
    [rad from image x towards image y; the default, vertical, is what pitching does].
    ``ground_normal`` is the ground plane's normal (through the world origin; default world z).
    ``background_seed`` picks the backdrop and floor textures.
    """
    if noise_std < 0.0 or blur_px < 0.0:
        raise ValueError(f"noise_std and blur_px must be >= 0, got {noise_std}, {blur_px}")
    x_q = np.asarray(x_q, dtype=float)
    P_p = np.asarray(P_p, dtype=float)
    R_p = np.asarray(R_p, dtype=float)
    p = camera.params
    frame = backdrop(background_seed, p.width, p.height).copy()
    n = np.array([0.0, 0.0, 1.0]) if ground_normal is None else np.asarray(ground_normal, dtype=float)
    _draw_ground(frame, x_q, camera, n / np.linalg.norm(n), background_seed)
    _draw_platform(frame, x_q, P_p, R_p, platform, camera)
    if blur_px > 0.0:
        frame = cv2.filter2D(frame, -1, motion_blur_kernel(float(blur_px), float(blur_angle)),
                             borderType=cv2.BORDER_REFLECT)
    if noise_std > 0.0:
        frame = add_pixel_noise(frame, noise_std, rng if rng is not None else np.random.default_rng())
    return frame


__all__ = [
    "NEAR_PLANE_M", "NOMINAL_BLUR_PX", "NOMINAL_NOISE_STD", "add_pixel_noise",
    "aruco_bits", "backdrop", "clip_polygon", "clip_to_near_plane", "ground_texture", "marker_image",
    "marker_texture", "motion_blur_kernel", "plane_homography", "quiet_zone_m", "render_camera_image",
    "visible_polygon",
]
