"""Time per frame of the simulated camera and of marker detection + PnP at 640 x 360 (median, p95, max).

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
"""

from __future__ import annotations

import sys
import time

import cv2
import numpy as np

from uav_landing.geometry import rot_z, rotation_angle
from uav_landing.models import CameraModel, MobileRobotModel, PlatformGeometry
from uav_landing.models.mobile_robot import attitude_on_ground
from uav_landing.params import config_dir, load_model_params
from uav_landing.perception import MarkerDetector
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


def main(n: int = 200) -> None:
    cfg = config_dir()
    scenario = load_scenario(cfg / "scenarios" / "paper.yaml")
    model = scenario.model_params(load_model_params(cfg / "ardrone_pioneer.yaml"))
    camera = CameraModel(model.camera)
    geometry = PlatformGeometry.from_params(model.platform)
    detector = MarkerDetector.from_camera(model.platform.marker, model.camera)
    n_ground = scenario.ground_normal()
    u_m = scenario.robot_input(0.0)
    x_m = MobileRobotModel.state(np.zeros(3), attitude_on_ground(n_ground, 0.0), u_m)
    start = np.asarray(scenario.quad.start_relative_m)
    rng = np.random.default_rng(0)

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

    # The first frame builds and caches the textures (~0.25 s): not part of the per-frame cost.
    render_camera_image(*frames[0], model.platform, camera, ground_normal=n_ground)
    t_clean, t_noisy, t_detect, pos_err, rot_err, misses = [], [], [], [], [], {}
    for x_q, P_p, R_p in frames:
        t0 = time.perf_counter()
        render_camera_image(x_q, P_p, R_p, model.platform, camera, ground_normal=n_ground)
        t1 = time.perf_counter()
        img = render_camera_image(x_q, P_p, R_p, model.platform, camera, rng=rng, noise_std=NOMINAL_NOISE_STD,
                                  blur_px=NOMINAL_BLUR_PX, ground_normal=n_ground)
        t2 = time.perf_counter()
        obs = detector.detect(img)
        t3 = time.perf_counter()
        t_clean.append(t1 - t0)
        t_noisy.append(t2 - t1)
        t_detect.append(t3 - t2)
        if obs is None:
            misses[detector.last_miss] = misses.get(detector.last_miss, 0) + 1
            continue
        P_c, R_c = camera.pose(x_q)
        pos_err.append(np.linalg.norm(obs.position - R_c.T @ (P_p - P_c)))
        rot_err.append(np.degrees(rotation_angle(obs.rotation.T @ R_c.T @ R_p)))

    rows = {
        "render, clean": t_clean,
        f"render, noise {NOMINAL_NOISE_STD:g} + blur {NOMINAL_BLUR_PX:g} px": t_noisy,
        "detect + PnP + covariance (noisy frame)": t_detect,
    }
    width = max(len(name) for name in rows)
    print(f"{'':{width}}  median     p95     max  [ms], {n} frames at 640 x 360, cv2 threads = {cv2.getNumThreads()}")
    for name, seconds in rows.items():
        ms = np.asarray(seconds) * 1e3
        print(f"{name:{width}}  {np.median(ms):6.2f}  {np.percentile(ms, 95):6.2f}  {ms.max():6.2f}")
    if pos_err:
        print(f"marker found in {len(pos_err)} of {n} frames; position error median {np.median(pos_err) * 1e3:.1f} mm, "
              f"max {np.max(pos_err) * 1e3:.1f} mm; rotation error median {np.median(rot_err):.2f} deg, "
              f"max {np.max(rot_err):.2f} deg")
    else:
        print(f"marker found in 0 of {n} frames")
    for reason, count in misses.items():
        print(f"  {count} frames: {reason}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 200)
