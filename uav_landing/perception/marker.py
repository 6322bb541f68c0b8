"""The platform's marker in the front camera's image: detection, pose of C_p, covariance.

Detection is ``cv2.aruco.ArucoDetector`` with ``CORNER_REFINE_SUBPIX`` (docs/design.md section 2:
without it a 0.3 m marker at 2 m showed a 17 mm depth bias). The pose comes from
``cv2.solvePnP``'s ``SOLVEPNP_IPPE_SQUARE``, which needs the object points in OpenCV's marker
frame (x to the marker image's right, y to its top, z out of it) in the order ArUco returns the
corners: top-left, top-right, bottom-right, bottom-left, i.e. (-s/2, s/2), (s/2, s/2),
(s/2, -s/2), (-s/2, -s/2). Both the order and that frame are checked against the renderer by
the tests. IPPE's closed form is then polished by Levenberg-Marquardt on the reprojection error,
so the pose is the least-squares one that the covariance below describes.

The pose returned is that of the platform frame C_p (docs/design.md section 8), not OpenCV's marker
frame: the marker frame is C_p yawed by -90 deg about z, taken here from
:func:`uav_landing.models.mobile_robot.marker_corners`, the same definition the simulator draws with.

Covariance model: each corner coordinate carries independent Gaussian noise of sigma px, so the
pose's covariance is sigma^2 (J^T J)^-1 (Gauss-Newton at the least-squares optimum), with J the
8 x 6 Jacobian of the four projected corners from ``cv2.projectPoints``. sigma^2 is the
residual's unbiased estimate, SSR / (8 - 6), floored at ``DetectorSettings.corner_sigma_min_px``:
four corners leave only two degrees of freedom, so a lucky near-zero residual must not claim a
near-exact pose, and most of the corner error is a bias that the residual cannot see
(cornerSubPix pulls blurred corners 0.1-0.2 px into the square, and a square that looks smaller,
i.e. farther, fits perfectly). The floor's default, 0.15 px, is that bias's size, so the
covariance stands for the whole error, not just its noise. The result is over [position;
rotation], both in the optical frame: the position of C_p's origin, and the small rotation
vector delta with R_true = exp([delta]x) R (ROS PoseWithCovariance's order: x, y, z, rotation
about x, y, z of the header frame); ``MarkerObservation.covariance_local`` gives it with the
rotation in C_p's axes instead.

Measured on rendered markers (test/test_marker.py): without the floor and under heavy noise,
the predicted sigmas match the scatter over noisy frames within a factor 0.5-1.4; with the
default floor at nominal noise, the RMS of the whole error (bias and scatter) is 0.06-2.1
predicted sigmas per component, 1.3-2.1 along the line of sight. Not covered: IPPE's two-fold
ambiguity (the mirror pose about the line of sight; the better of the two is kept, see
``MarkerObservation.ambiguity``).

Cost: a marker being tracked is searched in a window around its last detection; the whole frame
in the image scaled by ``DetectorSettings.search_scale``, the marker then found again at full
resolution (``MarkerDetector._search_whole``), which made a frame of random pixels (no marker,
a great many candidate contours) 4x cheaper. :class:`CpuBudget` decides which frames to work on
so that a stream's CPU stays within a fraction of one core (marker_detector's ``cpu_budget``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from uav_landing.geometry import skew
from uav_landing.params import CameraParams, MarkerParams, spec
from uav_landing.models.mobile_robot import marker_corners

ENCODINGS = {"bgr8": 3, "rgb8": 3, "mono8": 1}
"""sensor_msgs/Image encodings that :func:`image_from_buffer` accepts, with their channels."""


def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """The predefined OpenCV dictionary named as MarkerParams.dictionary (e.g. DICT_4X4_50)."""
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def check_marker_id(marker: MarkerParams) -> cv2.aruco.Dictionary:
    """The marker's dictionary; ValueError if its id is not in it."""
    dictionary = aruco_dictionary(marker.dictionary)
    n_ids = dictionary.bytesList.shape[0]
    if not 0 <= marker.id < n_ids:
        raise ValueError(f"marker id {marker.id} is not in {marker.dictionary} (ids 0..{n_ids - 1})")
    return dictionary


def _marker_frame_in_platform() -> np.ndarray:
    """R_pm: OpenCV's marker frame in C_p, read off marker_corners (x: top-left -> top-right,
    y: bottom-left -> top-left, z = x cross y)."""
    TL, TR, _, BL = marker_corners(np.zeros(3), np.eye(3), 2.0)
    x, y = (TR - TL) / 2.0, (TL - BL) / 2.0
    return np.column_stack([x, y, np.cross(x, y)])


R_PM = _marker_frame_in_platform()
"""Rotation from OpenCV's marker frame to C_p: Rz(-90 deg) by docs/design.md section 8."""


def ippe_square_points(size_m: float) -> np.ndarray:
    """The marker's corners in OpenCV's marker frame, ArUco's order, as IPPE_SQUARE requires."""
    return marker_corners(np.zeros(3), np.eye(3), size_m) @ R_PM  # rows: R_pm^T p


def so3_left_jacobian(r: np.ndarray) -> np.ndarray:
    """J_l(r): exp([r + dr]x) = exp([J_l(r) dr]x) exp([r]x) to first order."""
    theta = float(np.linalg.norm(r))
    S = skew(r)
    if theta < 1e-6:
        return np.eye(3) + 0.5 * S + (S @ S) / 6.0
    return (np.eye(3) + (1.0 - math.cos(theta)) / theta**2 * S
            + (theta - math.sin(theta)) / theta**3 * (S @ S))


@dataclass(frozen=True)
class DetectorSettings:
    """How a detection becomes an observation.

    The refinement window and the grouping rate were chosen on rendered AR.Drone images
    (comments in :class:`MarkerDetector`); the sigma floor is the corner refinement's bias
    measured there (module docstring). The real camera's compressed video may need more.
    """

    corner_sigma_min_px: float = spec("px", 0.0, 10.0, "floor of the corner error sigma in the pose covariance (the corner refinement's unseen bias)", default=0.15)
    border_margin_px: float = spec("px", 0.0, 100.0, "a marker with a corner this close to the image edge is ignored (its refinement window is cut)", default=4.0)
    refine_window_px: int = spec("px", 1, 50, "largest half-size of the corner refinement window (cornerRefinementWinSize)", default=7)
    refine_window_modules: float = spec("-", 0.05, 2.0, "half-size of the refinement window in marker cells, capped by refine_window_px", default=0.5)
    min_marker_distance_rate: float = spec("-", 0.0, 1.0, "ArUco groups candidates whose corners are closer than this times the perimeter (minMarkerDistanceRate)", default=0.05)
    max_reprojection_error_px: float = spec("px", 0.01, 100.0, "a pose whose RMS corner residual exceeds this is dropped (not a flat square: occluded or misdetected)", default=1.5)
    roi_margin: float = spec("-", 0.0, 10.0, "after a detection the next frame is searched only around it, its bounding box grown by this fraction of its size on each side (plus 16 px); 0: every frame whole", default=0.5)
    full_frame_every: int = spec("frames", 1, 1000, "while tracking in that window, every this many frames the whole frame is searched (a second copy of the id outside the window is then seen)", default=10)
    search_scale: float = spec("-", 0.1, 1.0, "the whole frame is searched in the image scaled by this, and a marker found there is then detected in a full-resolution window around it (the corners are the full image's); 1: searched at full resolution", default=0.5)
    full_resolution_every: int = spec("frames", 1, 1000, "when the scaled search finds no marker, the whole frame is searched at full resolution too if the previous frame had the marker, else at the first of such frames and every this many after (a marker too small for the scaled image is acquired that much later)", default=10)


@dataclass(frozen=True)
class MarkerObservation:
    """The platform frame C_p seen by the camera, everything in the optical frame."""

    position: np.ndarray
    """(3,) P_pc: C_p's origin (the platform centre) [m]."""
    rotation: np.ndarray
    """(3, 3) R_cp: C_p's axes as columns (column 2 is the platform normal)."""
    corners_px: np.ndarray
    """(4, 2) the refined corners, ArUco order (top-left, top-right, bottom-right, bottom-left)."""
    reprojection_error_px: float
    """RMS over the four corners of the pixel distance between detected and reprojected corner."""
    covariance: np.ndarray
    """(6, 6) of [position, rotation vector (left perturbation)], m^2 / m rad / rad^2."""
    ambiguity: float = field(default=math.inf)
    """IPPE's second solution's RMS error over the chosen one's (near 1: the mirror pose fits as well)."""

    def covariance_local(self) -> np.ndarray:
        """The covariance with the rotation as a right perturbation, R_true = R exp([delta]x),
        delta in C_p's axes: the convention of a log(R_ref^T R_cp) residual. Position unchanged."""
        T = np.eye(6)
        T[3:, 3:] = self.rotation.T  # delta_p = R_cp^T delta_c
        return T @ self.covariance @ T.T


def _reason_not_image(image: Any, size: tuple[int, int] | None) -> str | None:
    if not isinstance(image, np.ndarray):
        return f"expected a numpy array, got {type(image).__name__}"
    if image.dtype != np.uint8:
        return f"expected uint8 pixels (bgr8), got {image.dtype}"
    if image.ndim != 3 or image.shape[2] != 3:
        return f"expected an H x W x 3 bgr8 image, got shape {image.shape}"
    if image.size == 0:
        return f"empty image, shape {image.shape}"
    if size is not None and (image.shape[1], image.shape[0]) != size:
        return (f"expected a {size[0]} x {size[1]} image (the camera's calibration), "
                f"got {image.shape[1]} x {image.shape[0]}")
    return None


class MarkerDetector:
    """Finds the configured marker and returns the pose of C_p in the optical frame.

    ``K`` is the 3 x 3 camera matrix and ``dist`` OpenCV's distortion coefficients (zeros by
    default, as the simulated camera); ``image_size`` (width, height), if given, is what every
    image must measure. Not thread-safe: ``last_rejection`` and ``last_miss`` describe the
    latest call.
    """

    def __init__(self, marker: MarkerParams, K: np.ndarray, dist: np.ndarray | None = None,
                 image_size: tuple[int, int] | None = None,
                 settings: DetectorSettings | None = None):
        self.marker = marker
        self.K = np.array(K, dtype=float).reshape(3, 3)
        self.dist = np.zeros(5) if dist is None else np.array(dist, dtype=float).ravel()
        self.image_size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
        self.settings = settings or DetectorSettings()
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        # A wider window than OpenCV's (5 px, 0.3 cell) sees more of the straight edges and less
        # of the blurred, rounded corner, which pulls cornerSubPix into the black square: on
        # rendered markers at 2 m with nominal noise and blur, median error 7.7 -> 5.4 mm.
        params.cornerRefinementWinSize = self.settings.refine_window_px
        params.relativeCornerRefinmentWinSize = self.settings.refine_window_modules
        # OpenCV's default (0.125) groups the marker with the edge of its white quiet zone when
        # that is 2 cells wide or less, and under noise and blur the group's pick is sometimes
        # the white square, which decodes to nothing: a frontal marker at 2 m was found in 16 of
        # 30 noisy frames, 30 of 30 at 0.05 (OpenCV's default before 4.7).
        params.minMarkerDistanceRate = self.settings.min_marker_distance_rate
        dictionary = check_marker_id(marker)
        self._aruco = cv2.aruco.ArucoDetector(dictionary, params)
        self._coarse = cv2.aruco.ArucoDetector(dictionary, _scaled_search_parameters(self.settings))
        self.object_points = ippe_square_points(marker.size_m)
        self.last_rejection: str | None = None
        """Why the latest image was refused as malformed (None if it was a valid image)."""
        self.last_miss: str | None = None
        """Why a valid latest image gave no observation (None if it gave one)."""
        # The marker moves a few pixels between frames: searched in a window around the last
        # detection, ArUco took 0.36 ms instead of 3.6 on a 640x360 paper.yaml frame, with the
        # same corners to 1e-4 px (benchmarks/bench_perception.py).
        self._last_corners: np.ndarray | None = None
        self._frames_in_window = 0
        self._scaled_misses = 0
        self.windowed = 0
        """Frames searched in the window around the previous detection (the rest: whole)."""
        self.scaled = 0
        """Whole-frame searches in the image scaled by ``settings.search_scale``."""
        self.full_resolution = 0
        """Whole-frame searches at full resolution (search_scale 1, or the scaled search's fallback)."""

    @classmethod
    def from_camera(cls, marker: MarkerParams, camera: CameraParams,
                    settings: DetectorSettings | None = None) -> "MarkerDetector":
        """From the camera parameters: their K, no distortion, their image size."""
        K = np.array([[camera.fx, 0.0, camera.cx], [0.0, camera.fy, camera.cy], [0.0, 0.0, 1.0]])
        return cls(marker, K, None, (camera.width, camera.height), settings)

    def check_image(self, image: Any) -> str | None:
        """Why ``image`` cannot be used (not H x W x 3 uint8, empty, other size), or None if it can."""
        return _reason_not_image(image, self.image_size)

    def detect(self, image: Any) -> MarkerObservation | None:
        """The observation of the configured marker in a bgr8 image, or None (see last_rejection / last_miss)."""
        self.last_rejection = self.check_image(image)
        self.last_miss = None
        if self.last_rejection is not None:
            return None
        last, self._last_corners = self._last_corners, None
        try:
            grey = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2GRAY)
            corners, ids, found = None, None, []
            window = self._window(last, grey.shape)
            if window is not None:
                x0, y0, x1, y1 = window
                corners, ids, _ = self._aruco.detectMarkers(np.ascontiguousarray(grey[y0:y1, x0:x1]))
                corners = [c + np.array([x0, y0], dtype=np.float32) for c in corners]
                found = [] if ids is None else [i for i, v in enumerate(ids.ravel()) if v == self.marker.id]
                self._frames_in_window += 1
                self.windowed += 1
            if not found:  # no window, or the marker left it: the whole frame
                self._frames_in_window = 0
                corners, ids = self._search_whole(grey, seen_last=last is not None)
        except cv2.error as exc:  # check_image should have caught it; never let an image raise
            self.last_rejection = f"OpenCV refused the image: {exc}"
            return None
        found = [] if ids is None else [i for i, v in enumerate(ids.ravel()) if v == self.marker.id]
        if not found:
            seen = [] if ids is None else sorted(int(v) for v in ids.ravel())
            self.last_miss = f"marker {self.marker.id} not found" + (f" (saw ids {seen})" if seen else "")
            return None
        if len(found) > 1:
            # Two copies of the platform's id (a reflection, a second print): either could be
            # wrong, and the estimator cannot tell which.
            self.last_miss = f"marker {self.marker.id} seen {len(found)} times"
            return None
        c = corners[found[0]].reshape(4, 2).astype(float)
        h, w = grey.shape
        m = self.settings.border_margin_px
        if (c.min() < m or c[:, 0].max() > w - 1 - m or c[:, 1].max() > h - 1 - m):
            self.last_miss = f"marker {self.marker.id} touches the image border"
            return None
        obs = self._pose(c)
        if obs is not None:
            self._last_corners = c
            self._scaled_misses = 0
        return obs

    def _window(self, corners: np.ndarray | None, shape: tuple[int, ...]) -> tuple[int, int, int, int] | None:
        """(x0, y0, x1, y1) to search around the last detection's corners, or None: the whole frame."""
        st = self.settings
        if corners is None or st.roi_margin <= 0.0 or self._frames_in_window + 1 >= st.full_frame_every:
            return None
        return _window_around(corners, st.roi_margin, shape)

    def _in_window(self, grey: np.ndarray, window: tuple[int, int, int, int]) -> tuple[list, np.ndarray | None]:
        """ArUco's (corners, ids) in a window of the full-resolution image, in the image's pixels."""
        x0, y0, x1, y1 = window
        corners, ids, _ = self._aruco.detectMarkers(np.ascontiguousarray(grey[y0:y1, x0:x1]))
        return [c + np.array([x0, y0], dtype=np.float32) for c in corners], ids

    def _search_whole(self, grey: np.ndarray, seen_last: bool) -> tuple[list, np.ndarray | None]:
        """ArUco's (corners, ids) over the whole frame, the configured marker's corners at full resolution.

        On noise or clutter most of a whole-frame search is ArUco's contours of candidates (a
        640x360 frame of random pixels: 22 ms, three adaptive-threshold passes of about 7 ms).
        The search therefore runs in the image scaled by ``search_scale`` (a quarter of the
        pixels at 0.5, with the cheaper parameters of :func:`_scaled_search_parameters`: 2.9 ms
        on that frame), and each copy of the marker it finds is detected again in a
        full-resolution window around it (the tracking window's search, whose corners are the
        whole frame's to 1e-4 px): the observation is never made from the scaled image. When the
        scaled image has no copy of the marker, the full-resolution search follows if the
        previous frame had the marker, else on the first such frame since the last detection and
        every ``full_resolution_every``-th after: a marker too small for the scaled image (beyond
        about 3.5 m at the paper's 50 deg obliquity, 5 m frontal, at 0.5; the paper flies within
        2 m) is still acquired, at worst that many frames late. On random pixels: 5.3 ms a
        frame on average instead of 22.7 (benchmarks/bench_perception.py).
        """
        st = self.settings
        if st.search_scale < 1.0:
            self.scaled += 1
            s = st.search_scale
            small = cv2.resize(grey, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
            corners, ids, _ = self._coarse.detectMarkers(small)
            mine = [] if ids is None else [i for i, v in enumerate(ids.ravel()) if v == self.marker.id]
            if mine:
                self._scaled_misses = 0
                # scaled pixel centres back to the full image's: u = (u_s + 0.5) / s - 0.5
                found = [(corners[i].reshape(4, 2).astype(float) + 0.5) / s - 0.5 for i in mine]
                if len(found) > 1:  # two copies: a miss whatever the full resolution says
                    return [f.reshape(1, 4, 2).astype(np.float32) for f in found], ids[mine]
                window = _window_around(found[0], _REFINE_MARGIN, grey.shape)
                if window is not None:
                    full_corners, full_ids = self._in_window(grey, window)
                    if full_ids is not None and self.marker.id in full_ids.ravel():
                        return full_corners, full_ids
                # not confirmed at full resolution: the whole frame at full resolution decides
            else:
                self._scaled_misses += 1
                # the first miss of a run, then every full_resolution_every-th
                if not seen_last and (self._scaled_misses - 1) % st.full_resolution_every != 0:
                    return corners, ids  # other ids, for the miss's reason
        self.full_resolution += 1
        corners, ids, _ = self._aruco.detectMarkers(grey)
        return corners, ids

    def _pose(self, c: np.ndarray) -> MarkerObservation | None:
        obj = self.object_points
        ok, rvecs, tvecs, errors = cv2.solvePnPGeneric(obj, c, self.K, self.dist,
                                                       flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not ok or len(rvecs) == 0:
            self.last_miss = "IPPE found no pose"
            return None
        errors = np.asarray(errors, dtype=float).ravel()
        best = int(np.argmin(errors))
        ambiguity = (float(errors[1 - best] / max(errors[best], 1e-12)) if len(errors) == 2 else math.inf)
        rvec, tvec = cv2.solvePnPRefineLM(obj, c, self.K, self.dist, rvecs[best].copy(), tvecs[best].copy())
        projected, jac = cv2.projectPoints(obj, rvec, tvec, self.K, self.dist)
        residual = c - projected.reshape(4, 2)
        ssr = float(np.sum(residual**2))
        rms = math.sqrt(ssr / 4.0)
        if not math.isfinite(rms) or rms > self.settings.max_reprojection_error_px:
            self.last_miss = (f"marker {self.marker.id}: reprojection error {rms:.2f} px exceeds "
                              f"{self.settings.max_reprojection_error_px} px")
            return None
        r = rvec.ravel()
        t = tvec.ravel()
        R_cm, _ = cv2.Rodrigues(r)
        # Columns of J over [rotation vector delta, translation]: d(rvec) = J_l^-1 d(delta).
        J = np.hstack([jac[:, 0:3] @ np.linalg.inv(so3_left_jacobian(r)), jac[:, 3:6]])
        sigma2 = max(self.settings.corner_sigma_min_px**2, ssr / (2 * 4 - 6))
        try:
            cov_rt = sigma2 * np.linalg.inv(J.T @ J)
        except np.linalg.LinAlgError:
            self.last_miss = f"marker {self.marker.id}: degenerate pose Jacobian"
            return None
        order = [3, 4, 5, 0, 1, 2]  # -> [position, rotation]
        cov = cov_rt[np.ix_(order, order)]
        return MarkerObservation(
            position=t,  # C_p's origin is the marker's centre
            rotation=R_cm @ R_PM.T,  # the left perturbation is unchanged by the constant R_PM
            corners_px=c,
            reprojection_error_px=rms,
            covariance=0.5 * (cov + cov.T),
            ambiguity=ambiguity,
        )


_REFINE_MARGIN = 0.5
"""A marker found in the scaled image is detected again in a full-resolution window grown by
this fraction of its size on each side (plus 16 px): the tracking window's default, which gave
the whole frame's corners to 1e-4 px."""


def _window_around(corners: np.ndarray, margin: float, shape: tuple[int, ...]) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1): the corners' bounding box grown by ``margin`` of its size and 16 px on
    each side, cut to the image; None if that leaves less than 16 x 16 px."""
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    grow = margin * (hi - lo) + 16.0
    h, w = shape[:2]
    x0, y0 = (int(max(v, 0.0)) for v in lo - grow)
    x1, y1 = int(min(hi[0] + grow[0], w)), int(min(hi[1] + grow[1], h))
    return (x0, y0, x1, y1) if x1 - x0 >= 16 and y1 - y0 >= 16 else None


def _scaled_search_parameters(settings: DetectorSettings) -> cv2.aruco.DetectorParameters:
    """ArUco's parameters for the whole-frame search in the scaled image: only where the marker is.

    Measured on 640x360 frames of random pixels scaled by 0.5 (one OpenCV thread): OpenCV's
    defaults took 5.2 ms (22 ms unscaled). Two adaptive-threshold windows, 3 and 13 px (6 and
    26 px of the full image, the span of OpenCV's 3, 13, 23), instead of three: 3.5 ms; and
    candidates whose perimeter is under a tenth of the scaled image's width dropped before they
    are fitted and read (8 px a side there: a 0.3 m marker at 10 m): 2.9 ms. No corner
    refinement (the corners are found again at full resolution), and candidates up to 1 px from
    the border kept (OpenCV's 3 px would be 6 px of the full image, past border_margin_px).
    With these, over 10 renders with nominal noise and blur per scene (benchmarks/bench_perception.py),
    the scaled image had the marker wherever the full resolution did out to 3.5 m in the paper's
    pose (50 deg oblique) and 5 m frontal or 52 deg oblique, and the detector found the marker
    in the same 177 of the bench approach's 200 frames either way (in the others it outgrows
    the image).
    """
    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
    p.adaptiveThreshWinSizeMin = 3
    p.adaptiveThreshWinSizeMax = 13
    p.adaptiveThreshWinSizeStep = 10
    p.minMarkerPerimeterRate = 0.1
    p.minDistanceToBorder = 1
    p.minMarkerDistanceRate = settings.min_marker_distance_rate
    return p


class CpuBudget:
    """Whether to work on a frame, so that the CPU it costs stays within a fraction of one core.

    A token bucket over CPU seconds. The bucket fills at ``fraction`` CPU seconds per wall
    second, up to ``fraction * burst_s`` (it starts full); the CPU spent is taken out of it
    (:meth:`charge`: a frame's cost, after it; or :meth:`update`: what was spent since the
    previous call, netted against that interval's filling); a frame is worked on only while the
    bucket is not in debt (:meth:`admit`: level >= 0), and skipped otherwise. The CPU charged over any wall interval T is then at most
    ``fraction * (T + burst_s)`` plus one frame's cost (the last one admitted may overdraw), so
    its running average tends to ``fraction``; the burst lets an occasional expensive frame (a
    whole-frame search among cheap windowed ones) through without a skip. A stream whose every
    frame costs less than ``fraction`` times the frame period never skips one (the bucket stays
    full); one whose frames cost c > fraction * period is worked on at fraction * period / c of
    its frames, the others skipped evenly, the newest always next in line.

    ``fraction`` is a fraction of one core (0.4: 40 %); times are seconds, the wall clock's
    (``now``: any monotonic clock, e.g. time.monotonic) and CPU (e.g. time.thread_time deltas).
    """

    def __init__(self, fraction: float, burst_s: float = 0.5, now: float | None = None):
        self._check(fraction, burst_s)
        self.fraction, self.burst_s = float(fraction), float(burst_s)
        self.level = self.capacity
        """CPU seconds the bucket holds (negative: in debt, frames are skipped)."""
        self._last: float | None = None if now is None else float(now)
        self.admitted = 0
        self.skipped = 0
        self.charged_s = 0.0
        """CPU seconds charged since the start."""

    @staticmethod
    def _check(fraction: float, burst_s: float) -> None:
        if not (math.isfinite(fraction) and fraction > 0.0):
            raise ValueError(f"the CPU budget must be a positive fraction of a core, got {fraction!r}")
        if not (math.isfinite(burst_s) and burst_s > 0.0):
            raise ValueError(f"the CPU budget's burst must be positive seconds, got {burst_s!r}")

    @property
    def capacity(self) -> float:
        """The most CPU seconds the bucket holds: ``fraction * burst_s``."""
        return self.fraction * self.burst_s

    def set_fraction(self, fraction: float) -> None:
        """A new budget from now on (the level is kept, cut to the new capacity)."""
        self._check(fraction, self.burst_s)
        self.fraction = float(fraction)
        self.level = min(self.level, self.capacity)

    def update(self, now: float, spent_s: float = 0.0) -> None:
        """Fill the bucket for the wall time since the previous call, less ``spent_s``, the CPU
        spent over that time: the two as one flow, so that a long wait whose CPU stayed within
        the budget (an idle node's executor) leaves the bucket full, not in debt."""
        dt = 0.0 if self._last is None else max(0.0, now - self._last)
        self._last = now if self._last is None else max(self._last, now)
        spent_s = max(0.0, spent_s)
        self.level = min(self.capacity, self.level + self.fraction * dt - spent_s)
        self.charged_s += spent_s

    def charge(self, cpu_s: float) -> None:
        """Take the CPU seconds a frame cost out of the bucket."""
        if cpu_s > 0.0:
            self.level -= cpu_s
            self.charged_s += cpu_s

    def admit(self, now: float) -> bool:
        """Whether to work on a frame that arrived at ``now`` (counted in ``admitted`` or ``skipped``)."""
        self.update(now)
        ok = self.level >= 0.0
        if ok:
            self.admitted += 1
        else:
            self.skipped += 1
        return ok


def image_from_buffer(data: Any, width: int, height: int, encoding: str,
                      step: int) -> tuple[np.ndarray | None, str | None]:
    """A sensor_msgs/Image's fields as an (H x W x 3 bgr8 image, None), or (None, reason).

    ``data`` is any byte buffer (bytes, bytearray, memoryview, array.array('B'), uint8 numpy);
    rows are ``step`` bytes apart and the buffer must hold exactly ``step * height`` bytes.
    rgb8 is reordered and mono8 replicated to bgr8. The image is a copy: the message's buffer
    may be reused.
    """
    if not isinstance(encoding, str) or encoding not in ENCODINGS:
        return None, f"unsupported encoding {encoding!r} (supported: {', '.join(ENCODINGS)})"
    for name, v in (("width", width), ("height", height), ("step", step)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
            return None, f"{name} must be a positive integer, got {v!r}"
    channels = ENCODINGS[encoding]
    if step < width * channels:
        return None, f"step {step} is shorter than a row of {width} x {channels} bytes ({encoding})"
    try:
        view = memoryview(data)
    except TypeError:
        return None, f"data must be a byte buffer, got {type(data).__name__}"
    if view.itemsize != 1:
        return None, f"data must hold bytes, got items of {view.itemsize} bytes ({view.format})"
    if view.nbytes != step * height:
        kind = "truncated" if view.nbytes < step * height else "oversized"
        return None, f"{kind} buffer: {view.nbytes} bytes, expected step x height = {step * height}"
    try:
        flat = np.frombuffer(view, np.uint8)
    except (BufferError, TypeError, ValueError) as exc:  # e.g. a non-contiguous view
        return None, f"data is not a contiguous byte buffer: {exc}"
    rows = flat.reshape(height, step)
    pixels = rows[:, :width * channels].reshape(height, width, channels)
    if encoding == "bgr8":
        return pixels.copy(), None
    if encoding == "rgb8":
        return np.ascontiguousarray(pixels[:, :, ::-1]), None
    return np.repeat(pixels, 3, axis=2), None


__all__ = [
    "CpuBudget", "DetectorSettings", "ENCODINGS", "MarkerDetector", "MarkerObservation", "R_PM", "aruco_dictionary",
    "check_marker_id", "image_from_buffer", "ippe_square_points", "so3_left_jacobian",
]
