"""Time per predict + update of both UKFs with the shipped parameters (median, p95, max over N calls).

    .venv/bin/python benchmarks/bench_estimators.py [N]

docs/design.md section 2 measured about 0.4 ms per predict + update for a filterpy UKF with 12
states and 6 measurements; UKF 1's IMU step is that case.
"""

from __future__ import annotations

import sys
import time
from typing import Callable

import numpy as np

from uav_landing.estimation import PlatformUKF, QuadUKF
from uav_landing.geometry import euler_to_R
from uav_landing.models import CameraModel, MobileRobotModel, PlatformGeometry, QuadrotorModel
from uav_landing.params import (PlatformEstimatorParams, QuadEstimatorParams, config_dir, load_group,
                                load_model_params)


def timed(step: Callable[[int], None], n: int) -> np.ndarray:
    """Milliseconds per call of step(k), k = 1..n."""
    out = np.empty(n)
    for k in range(1, n + 1):
        t0 = time.perf_counter()
        step(k)
        out[k - 1] = (time.perf_counter() - t0) * 1e3
    return out


def main(n: int = 2000) -> None:
    cfg = config_dir()
    model = load_model_params(cfg / "ardrone_pioneer.yaml")
    files = [cfg / "ardrone_pioneer.yaml", cfg / "estimators.yaml"]
    qp = load_group(QuadEstimatorParams, files, "ukf", "quad_estimator")
    pp = load_group(PlatformEstimatorParams, files, "ukf", "platform_estimator")
    rng = np.random.default_rng(0)

    quad_model = QuadrotorModel.from_params(model)
    x_q = quad_model.hover_state((-1.5, 0.0, 0.9))
    quad = QuadUKF(quad_model, qp, x_q)
    dt_imu = 0.01
    rows = {
        "UKF 1  predict 10 ms + IMU update (12 states, 6 meas.)":
            timed(lambda k: quad.update_imu(k * dt_imu, euler_to_R(rng.normal(0, 0.01, 3)),
                                            rng.normal(0, 0.003, 3),
                                            rng.normal([0.0, 0.0, 9.81], 0.1) if qp.use_accelerometer else None), n),
    }
    # after the IMU rows: the velocity and altitude rows predict by the model (no fresh specific force)
    t1 = n * dt_imu
    rows["UKF 1  predict 10 ms + velocity update (3 meas.)"] = timed(
        lambda k: quad.update_velocity(t1 + k * dt_imu, rng.normal(0, 0.05, 3)), n)
    t2 = 2 * n * dt_imu
    rows["UKF 1  predict 10 ms + altitude update (1 meas.)"] = timed(
        lambda k: quad.update_altitude(t2 + k * dt_imu, 0.9 + rng.normal(0, 0.02)), n)

    geometry, camera = PlatformGeometry.from_params(model.platform), CameraModel(model.camera)
    x_m = MobileRobotModel.state(np.zeros(3), np.zeros(3), [0.3, 0.0])
    s = np.concatenate([x_m[0:3], x_m[6:9], [0.3, 0.0]])
    plat = PlatformUKF(geometry, camera, pp, s)
    P_q = np.diag(np.asarray(qp.initial_std) ** 2) * 0.01
    P_pc, R_cp = plat.marker_pose(s, x_q)
    dt_cam = 1.0 / 30.0
    rows["UKF 2  predict 33 ms + marker update (8 states, 6 meas.)"] = timed(
        lambda k: plat.update_marker(k * dt_cam, P_pc + rng.normal(0, 0.01, 3), R_cp, x_q, P_q), n)
    rows["UKF 2  outputs: robot_state + platform_state"] = timed(
        lambda k: (plat.robot_state(), plat.platform_state()), n)

    width = max(len(name) for name in rows)
    print(f"{'':{width}}  median     p95     max  [ms], {n} calls")
    for name, ms in rows.items():
        print(f"{name:{width}}  {np.median(ms):6.3f}  {np.percentile(ms, 95):6.3f}  {ms.max():6.2f}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 2000)
