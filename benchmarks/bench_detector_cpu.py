"""marker_detector's CPU as a process of its own, fed a 30 Hz 640x360 bgr8 image stream.

    .venv/bin/python benchmarks/bench_detector_cpu.py [--scene noise|rendered|both] [--runs 3]
                                                      [--seconds 20] [--rate 30] [-p NAME:=VALUE ...]

Starts the real node (the package's ``marker_detector`` executable, as uav-landing-stack starts it,
with the stack's Fast DDS profile, on a domain of its own, localhost only) and publishes images
to its ``/ardrone/front/image_raw`` from this process at ``--rate`` Hz, stamped with the wall clock:

- ``noise``: random uint8 frames (a pool of 90, cycled: the node keeps nothing between frames but
  its tracking window, which noise never opens), so every frame is a whole-frame search in which
  the noise gives many candidate contours: the safety review's case (110 % of a core);
- ``rendered``: the paper approach of benchmarks/bench_perception.py (config/scenarios/paper.yaml,
  nominal noise and blur, 1.5 m behind the platform closing in to 0.5 m; the last ~10 % of
  the frames have the marker outgrowing the image), played forth and back at the rate.

After a 3 s warm-up, the node's CPU over ``--seconds`` of wall time is read from
``/proc/<pid>/stat`` (utime + stime, every thread of the process, Fast DDS's included) and
printed as a fraction of one core, with what the node's /diagnostics said over the same window
(frames received, skipped by the CPU budget and as stale, detections) and the marker poses this
process received. Several runs: the machine is shared, so the spread (min / median / max) is
printed too. ``-p cpu_budget:=1.0`` etc. passes parameters to the node. Figures, not
assertions.

Measured here (two cores shared with other test runs, load average 1.3-2.7), 3-4 runs each:
noise 21.4-26.5 % of a core (78.2 and 78.9 % before the scaled whole-frame search and the
budget), no frame skipped by the budget; rendered 10.4-17.1 % with 25.5-26.5 detections a
second (the other frames: the marker outgrowing the image at the approach's end, as at full
resolution), none skipped. The budget binding: noise at ``--rate 90``, 39.3-40.0 % (23-460 of
1800 frames skipped; the others lost to the one-deep queue while the node was busy); at 30 Hz
with ``-p cpu_budget:=0.15``, 15.0 % in all three runs.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SCENES = ("noise", "rendered")
WARMUP_S = 3.0
WIDTH, HEIGHT = 640, 360


def noise_frames(n: int = 90, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8) for _ in range(n)]


def rendered_frames(n: int = 150) -> list[np.ndarray]:
    """The paper approach of bench_perception.py, noisy, forth and back (no jump at the wrap)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_perception import approach, render_noisy

    setup = approach(n)
    rng = np.random.default_rng(0)
    frames = [render_noisy(setup, frame, rng) for frame in setup.frames]
    return frames + frames[-2:0:-1]


def _proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime, stime


def _diag_values(array) -> dict[str, str]:
    for status in array.status:
        if status.name.startswith("marker_detector"):
            return {kv.key: kv.value for kv in status.values}
    return {}


def _int(values: dict[str, str], key: str) -> int | None:
    try:
        return int(values[key])
    except (KeyError, ValueError):
        return None


def run_once(scene: str, images: list[np.ndarray], seconds: float, rate_hz: float,
             params: list[str], work: Path) -> dict:
    """One node process, one measured window; returns the figures."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import Image

    import uav_landing.stack as stack
    from uav_landing.nodes.common import COMMAND_QOS, SENSOR_QOS

    env = dict(os.environ)
    domain = 120 + os.getpid() % 100  # away from the stack's 1 + pid % 100
    env.update({"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                "ROS_LOG_DIR": str(work / "ros_log"), "PYTHONUNBUFFERED": "1"})
    env.pop("ROS_LOCALHOST_ONLY", None)
    if not (env.get("FASTRTPS_DEFAULT_PROFILES_FILE") or env.get("FASTDDS_DEFAULT_PROFILES_FILE")):
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(stack.DDS_PROFILE)
    for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE"):
        if k in env:
            os.environ[k] = env[k]
    os.environ.pop("ROS_LOCALHOST_ONLY", None)

    cmd = [str(stack.executable_dir() / "marker_detector"), "--ros-args"]
    for p in params:
        cmd += ["-p", p]
    log = open(work / f"marker_detector_{scene}.log", "wb")
    proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True)
    context = rclpy.Context()
    rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("bench_detector_cpu", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    diags: list[tuple[float, dict[str, str]]] = []
    poses: list[float] = []
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: diags.append((time.monotonic(), _diag_values(m))), COMMAND_QOS)
    node.create_subscription(PoseStamped, "/uav_landing/marker_pose", lambda m: poses.append(time.monotonic()),
                             SENSOR_QOS)
    pub = node.create_publisher(Image, "/ardrone/front/image_raw", SENSOR_QOS)
    msgs = []
    for img in images:
        m = Image(height=HEIGHT, width=WIDTH, encoding="bgr8", step=3 * WIDTH)
        m.header.frame_id = "ardrone_base_frontcam"
        m.data = img.tobytes()
        msgs.append(m)
    try:
        deadline = time.monotonic() + 30.0
        while pub.get_subscription_count() == 0 or not diags:  # the node is up and reporting
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"marker_detector did not come up (exit {proc.poll()}); see {log.name}")
            executor.spin_once(timeout_sec=0.05)
        period = 1.0 / rate_hz
        t_first = time.monotonic()
        t_start = t_first + WARMUP_S
        t_end = t_start + seconds
        cpu0 = None
        k = 0
        published = 0
        while True:
            now = time.monotonic()
            if cpu0 is None and now >= t_start:
                cpu0, w0 = _proc_cpu_s(proc.pid), now
                published0 = published
            if now >= t_end:
                cpu1, w1 = _proc_cpu_s(proc.pid), now
                break
            next_t = t_first + k * period
            if now >= next_t:
                msg = msgs[k % len(msgs)]
                stamp = time.time()
                msg.header.stamp.sec, msg.header.stamp.nanosec = int(stamp), int(stamp % 1 * 1e9)
                pub.publish(msg)
                published += 1
                k += 1
                continue
            executor.spin_once(timeout_sec=max(0.0, next_t - now))
        # the diagnostics nearest the window's ends (1 Hz): the node's counts over the window
        settle = time.monotonic() + 1.2
        while time.monotonic() < settle:
            executor.spin_once(timeout_sec=0.05)
        before = min(diags, key=lambda d: abs(d[0] - w0))[1]
        after = min(diags, key=lambda d: abs(d[0] - w1))[1]
        counts = {}
        for key in ("frames_received", "skipped_budget", "skipped_stale", "detections", "misses"):
            a, b = _int(before, key), _int(after, key)
            counts[key] = None if a is None or b is None else b - a
        return {"cpu": (cpu1 - cpu0) / (w1 - w0), "wall_s": w1 - w0, "published": published - published0,
                "poses": sum(w0 <= t <= w1 for t in poses), "counts": counts, "last": after}
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(5.0)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        log.close()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def _fmt(v) -> str:
    return "-" if v is None else str(v)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", choices=(*SCENES, "both"), default="both")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rate", type=float, default=30.0, help="image rate [Hz]")
    ap.add_argument("-p", "--param", action="append", default=[], metavar="NAME:=VALUE",
                    help="a parameter of the node (e.g. cpu_budget:=0.4)")
    args = ap.parse_args(argv)
    scenes = SCENES if args.scene == "both" else (args.scene,)
    print(f"marker_detector fed {WIDTH}x{HEIGHT} bgr8 at {args.rate:g} Hz; CPU of its process over "
          f"{args.seconds:g} s (after {WARMUP_S:g} s warm-up) from /proc; params {args.param or 'defaults'}; "
          f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start")
    with tempfile.TemporaryDirectory(prefix="bench_detector_cpu_") as tmp:
        for scene in scenes:
            images = noise_frames() if scene == "noise" else rendered_frames()
            cpus = []
            for r in range(args.runs):
                res = run_once(scene, images, args.seconds, args.rate, args.param, Path(tmp))
                cpus.append(res["cpu"])
                c = res["counts"]
                print(f"  {scene:8s} run {r + 1}: CPU {100 * res['cpu']:5.1f} % of a core; published "
                      f"{res['published']}, received {_fmt(c['frames_received'])}, skipped by budget "
                      f"{_fmt(c['skipped_budget'])}, stale {_fmt(c['skipped_stale'])}, detections "
                      f"{_fmt(c['detections'])} ({res['poses']} poses here, "
                      f"{res['poses'] / res['wall_s']:.1f} Hz); load {os.getloadavg()[0]:.2f}")
            cpu = 100 * np.asarray(cpus)
            print(f"  {scene:8s} CPU over {len(cpu)} runs: min {cpu.min():.1f}, median {np.median(cpu):.1f}, "
                  f"max {cpu.max():.1f} % of a core (spread {cpu.max() - cpu.min():.1f} points)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
