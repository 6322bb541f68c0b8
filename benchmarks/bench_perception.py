"""Time and CPU per frame of the simulated camera and of marker detection + PnP at 640 x 360, and detection rates.

    .venv/bin/python benchmarks/bench_perception.py [N]

N frames (200 by default) of a paper-like approach (config/scenarios/paper.yaml: 13 deg ramp,
platform tilted 18.5 deg, the robot driving at 0.25 m/s): the drone closes in from the
scenario's start, 1.5 m behind and 0.3 m above the platform centre, to 0.5 m behind and
0.15 m above, pitched nose-down so that the platform centre stays near the image centre (what
the field-of-view cost J_V asks for; a level drone sees the marker only from close to its
height, docs/design.md section 8). Each frame is rendered clean and with the nominal noise and blur,
and the noisy one is detected; in the last ~10 % of the frames the marker outgrows the image
and is not found, as in the paper's final steps. docs/design.md section 2 measured about 1 ms for
detection + PnP on its renders; this scene's clutter (floor tiles, posters) costs ArUco's
three adaptive-threshold passes more.

Printed for the detector as configured (``DetectorSettings()``: the whole frame searched in the
image scaled by 0.5, the marker then found again in a full-resolution window) and as it was
before that (``search_scale=1``: the whole frame at full resolution), each with the tracking
window:

- wall time per frame (median, p95, max) and CPU per frame (``time.thread_time``, one OpenCV
  thread), with the mean CPU as a fraction of one core at the camera's 30 Hz;
- the same on N frames of random uint8 pixels (no marker: every frame a whole-frame search
  among a great many candidate contours, the CPU budget's worst case);
- the approach's detections and pose errors, and the detection rate over 10 noisy renders at
  each of 1.5 to 5 m, the paper's pose (the platform's 31.5 deg seen from behind, 50 deg
  oblique), frontal and 52 deg oblique (test/test_render.py's scenes, farther).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from uav_landing.geometry import rot_x, rot_y, rot_z, rotation_angle
from uav_landing.models import CameraModel, MobileRobotModel, PlatformGeometry
from uav_landing.models.mobile_robot import attitude_on_ground, platform_tilt_R
from uav_landing.params import config_dir, load_model_params
from uav_landing.perception import DetectorSettings, MarkerDetector
from uav_landing.sim.render import NOMINAL_BLUR_PX, NOMINAL_NOISE_STD, render_camera_image
from uav_landing.sim.scenario import load_scenario

# One thread, as the node will run: with 2 cores OpenCV's thread pool made detection slower
# than single-threaded (docs/design.md section 2), and the node shares the machine with the UKFs
# and the NMPC anyway.
cv2.setNumThreads(1)

FRAME_RATE_HZ = 30.0
END_RELATIVE_M = np.array([-0.5, 0.0, 0.15])


def pitch_towards(camera: CameraModel, x_q: np.ndarray, P: np.ndarray) -> float:
    """The pitch [rad, nose down] that puts world point P on the image's centre row (a few
    fixed-point steps: the camera sits ahead of the body origin)."""
    p = camera.params
    below_axis = np.arctan2(p.height / 2.0 - p.cy, p.fy)  # the centre row lies below the optical axis
    x = x_q.copy()
    for _ in range(3):
        P_pc = camera.point_in_camera(x, P)
        x[7] += np.arctan2(P_pc[1], P_pc[2]) - below_axis
    return float(np.clip(x[7], -0.35, 0.35))


@dataclass
class Approach:
    """The paper-like approach: the model, the camera, the ground's normal and the frames."""

    model: Any
    camera: CameraModel
    ground_normal: np.ndarray
    frames: list  # (x_q, P_p, R_p) per frame


def approach(n: int = 200) -> Approach:
    """n frames of the approach described in the module docstring, at FRAME_RATE_HZ."""
    cfg = config_dir()
    scenario = load_scenario(cfg / "scenarios" / "paper.yaml")
    model = scenario.model_params(load_model_params(cfg / "ardrone_pioneer.yaml"))
    camera = CameraModel(model.camera)
    geometry = PlatformGeometry.from_params(model.platform)
    n_ground = scenario.ground_normal()
    u_m = scenario.robot_input(0.0)
    x_m = MobileRobotModel.state(np.zeros(3), attitude_on_ground(n_ground, 0.0), u_m)
    start = np.asarray(scenario.quad.start_relative_m)
    frames = []  # (x_q, P_p, R_p) along the approach
    for k in range(n):
        s = k / max(n - 1, 1)
        P_p, R_p = geometry.pose(x_m)
        psi = float(x_m[8])
        x_q = np.zeros(12)
        x_q[0:3] = P_p + rot_z(psi) @ ((1 - s) * start + s * END_RELATIVE_M)
        x_q[6:9] = [0.0, 0.0, psi]
        x_q[7] = pitch_towards(camera, x_q, P_p)
        frames.append((x_q, P_p, R_p))
        x_m = MobileRobotModel.step(x_m, u_m, 1.0 / FRAME_RATE_HZ)
    return Approach(model, camera, n_ground, frames)


def render_noisy(setup: Approach, frame: tuple, rng: np.random.Generator) -> np.ndarray:
    """One frame of the approach with the nominal noise and blur."""
    return render_camera_image(*frame, setup.model.platform, setup.camera, rng=rng, noise_std=NOMINAL_NOISE_STD,
                               blur_px=NOMINAL_BLUR_PX, ground_normal=setup.ground_normal)


VARIANTS = {"configured (search_scale 0.5)": DetectorSettings(),
            "before (search_scale 1)": DetectorSettings(search_scale=1.0)}
"""The detector as configured, and with the whole-frame search at full resolution as before."""

R_FRONTAL = np.column_stack([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
"""The platform facing the camera squarely (test/test_render.py's R_FRONTAL)."""


def level_drone(P: np.ndarray) -> np.ndarray:
    x = np.zeros(12)
    x[0:3] = P
    return x


def range_scenes(camera: CameraModel, range_m: float) -> dict[str, tuple]:
    """test/test_render.py's paper, frontal and oblique scenes at ``range_m`` from the camera."""
    behind = 0.21 + np.sqrt(range_m**2 - 0.3**2)  # camera 0.21 m ahead of the body origin
    P_p = np.array([0.0, 0.0, 0.45])
    out = {"paper": (level_drone(P_p + [-behind, 0.0, 0.3]), P_p, platform_tilt_R(31.5, "pitch"))}
    x_q = level_drone(np.array([0.0, 0.0, 1.0]))
    P_c, R_c = camera.pose(x_q)
    oblique = range_m * np.array([0.3, 0.45, 1.9]) / np.linalg.norm([0.3, 0.45, 1.9])
    for name, P_pc, R_cp in (("frontal", [0.0, 0.3, range_m], R_FRONTAL),
                             ("oblique", oblique, R_FRONTAL @ rot_x(0.5) @ rot_y(-0.4))):
        out[name] = (x_q, P_c + R_c @ np.asarray(P_pc), R_c @ R_cp)
    return out


def timed(detector: MarkerDetector, img: np.ndarray) -> tuple[Any, float, float]:
    """(observation, wall s, CPU s) of one detection."""
    w0, c0 = time.perf_counter(), time.thread_time()
    obs = detector.detect(img)
    return obs, time.perf_counter() - w0, time.thread_time() - c0


def print_times(title: str, rows: dict[str, list[float]], cpu: dict[str, list[float]] | None = None) -> None:
    width = max(len(name) for name in rows)
    print(f"{title:{width}}  median     p95     max  [ms]" + ("   CPU mean [ms]  at 30 Hz" if cpu else ""))
    for name, seconds in rows.items():
        ms = np.asarray(seconds) * 1e3
        line = f"{name:{width}}  {np.median(ms):6.2f}  {np.percentile(ms, 95):6.2f}  {ms.max():6.2f}"
        if cpu and name in cpu:
            c = np.mean(cpu[name])
            line += f"   {c * 1e3:13.2f}  {100 * c * FRAME_RATE_HZ:5.1f} % of a core"
        print(line)


def main(n: int = 200) -> None:
    setup = approach(n)
    model, camera, n_ground, frames = setup.model, setup.camera, setup.ground_normal, setup.frames
    detectors = {k: MarkerDetector.from_camera(model.platform.marker, model.camera, v) for k, v in VARIANTS.items()}
    rng = np.random.default_rng(0)

    # The first frame builds and caches the textures (~0.25 s): not part of the per-frame cost.
    render_camera_image(*frames[0], model.platform, camera, ground_normal=n_ground)
    t_clean, t_noisy = [], []
    wall = {k: [] for k in detectors}
    cpu = {k: [] for k in detectors}
    errors = {k: ([], [], {}) for k in detectors}  # position, rotation errors, miss reasons
    for x_q, P_p, R_p in frames:
        t0 = time.perf_counter()
        render_camera_image(x_q, P_p, R_p, model.platform, camera, ground_normal=n_ground)
        t1 = time.perf_counter()
        img = render_noisy(setup, (x_q, P_p, R_p), rng)
        t2 = time.perf_counter()
        t_clean.append(t1 - t0)
        t_noisy.append(t2 - t1)
        for name, detector in detectors.items():
            obs, w, c = timed(detector, img)
            wall[name].append(w)
            cpu[name].append(c)
            pos_err, rot_err, misses = errors[name]
            if obs is None:
                misses[detector.last_miss] = misses.get(detector.last_miss, 0) + 1
                continue
            P_c, R_c = camera.pose(x_q)
            pos_err.append(np.linalg.norm(obs.position - R_c.T @ (P_p - P_c)))
            rot_err.append(np.degrees(rotation_angle(obs.rotation.T @ R_c.T @ R_p)))

    print(f"{n} frames at 640 x 360, cv2 threads = {cv2.getNumThreads()}; CPU is time.thread_time")
    rows = {"render, clean": t_clean, f"render, noise {NOMINAL_NOISE_STD:g} + blur {NOMINAL_BLUR_PX:g} px": t_noisy}
    rows.update({f"detect + PnP + covariance, {k}": v for k, v in wall.items()})
    print_times("approach (noisy frames)", rows, {f"detect + PnP + covariance, {k}": v for k, v in cpu.items()})
    for name, (pos_err, rot_err, misses) in errors.items():
        if pos_err:
            print(f"{name}: marker found in {len(pos_err)} of {n} frames; position error median "
                  f"{np.median(pos_err) * 1e3:.1f} mm, max {np.max(pos_err) * 1e3:.1f} mm; rotation error median "
                  f"{np.median(rot_err):.2f} deg, max {np.max(rot_err):.2f} deg")
        else:
            print(f"{name}: marker found in 0 of {n} frames")
        for reason, count in misses.items():
            print(f"  {count} frames: {reason}")

    # Random pixels: no marker, every frame a whole-frame search among many candidate contours.
    noise = [rng.integers(0, 256, (camera.params.height, camera.params.width, 3), dtype=np.uint8) for _ in range(n)]
    detectors = {k: MarkerDetector.from_camera(model.platform.marker, model.camera, v) for k, v in VARIANTS.items()}
    wall = {k: [] for k in detectors}
    cpu = {k: [] for k in detectors}
    for img in noise:
        for name, detector in detectors.items():
            _, w, c = timed(detector, img)
            wall[name].append(w)
            cpu[name].append(c)
    print()
    print_times("random uint8 pixels, detect", wall, cpu)
    d = detectors["configured (search_scale 0.5)"]
    print(f"  configured: {d.scaled} searches in the scaled image, {d.full_resolution} at full resolution "
          f"(the first miss and every full_resolution_every = {d.settings.full_resolution_every}th)")

    # Detection rates by range: 10 noisy renders per scene and range, a fresh detector per scene.
    print()
    ranges = (1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0)
    print("detection rate over 10 renders (nominal noise and blur), before / configured:")
    print(f"{'range [m]':10s}" + "".join(f"{r:>12g}" for r in ranges))
    rates: dict[str, list[str]] = {}
    for r in ranges:
        for scene, pose in range_scenes(camera, r).items():
            found = {}
            for name, settings in VARIANTS.items():
                detector = MarkerDetector.from_camera(model.platform.marker, model.camera, settings)
                render_rng = np.random.default_rng(1)  # the same frames for both
                found[name] = sum(detector.detect(render_camera_image(*pose, model.platform, camera, rng=render_rng,
                                                                      noise_std=NOMINAL_NOISE_STD,
                                                                      blur_px=NOMINAL_BLUR_PX)) is not None
                                  for _ in range(10))
            before, after = found["before (search_scale 1)"], found["configured (search_scale 0.5)"]
            rates.setdefault(scene, []).append(f"{before:>2d} / {after:<2d}")
    for scene, cells in rates.items():
        print(f"{scene:10s}" + "".join(f"{c:>12s}" for c in cells))


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 200)
