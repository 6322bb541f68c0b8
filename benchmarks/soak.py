"""Soak: the real node processes under >= N fuzzed messages per subscribed topic, one node killed mid-run.

Each node runs as its own process (the console scripts in lib/uav_landing, as test_clean_stop's
Graph starts them) in a namespace of its own (/soak_<node>), so it hears only this benchmark:
uav_landing/fuzz.py's seeded generators, every ``--valid-every``-th message a valid one, on every
topic it subscribes to. A watcher counts each node's outputs that are not finite, every cmd_vel
component beyond +-1, the longest gap in which a node published nothing and said nothing on
/diagnostics (a gap > --hang-s is a hang), and every process exit; half-way, one node
(``--kill``) is SIGKILLed and restarted. Prints the table and PASS or FAIL (exit code 0 / 1).

    .venv/bin/python benchmarks/soak.py --per-topic 10000
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 80))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="uav_landing_soak_roslog_"))

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseWithCovarianceStamped, Twist, TwistStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from uav_landing import fuzz  # noqa: E402
from uav_landing.nodes.common import COMMAND_QOS, SENSOR_QOS  # noqa: E402
from uav_landing.stack import executable_dir  # noqa: E402

NODES = ("marker_detector", "quad_estimator", "platform_estimator", "nmpc_controller", "driver_bridge", "sim_plant")
ARGS = {"nmpc_controller": ["-p", "mpc.solver.jit:=false"]}
OUTPUTS = {  # what each node publishes (relative names) that the watcher checks
    "marker_detector": [(PoseWithCovarianceStamped, "uav_landing/marker_pose_cov", SENSOR_QOS)],
    "quad_estimator": [(Odometry, "uav_landing/quad_state", SENSOR_QOS)],
    "platform_estimator": [(Odometry, "uav_landing/platform_state", COMMAND_QOS),
                           (TwistStamped, "uav_landing/platform_input", COMMAND_QOS)],
    "nmpc_controller": [(TwistStamped, "uav_landing/command", COMMAND_QOS), (String, "uav_landing/status", COMMAND_QOS)],
    "driver_bridge": [(Twist, "ardrone/cmd_vel", COMMAND_QOS), (TwistStamped, "uav_landing/command_applied", COMMAND_QOS)],
    "sim_plant": [(Imu, "ardrone/imu", SENSOR_QOS)],
}
QOS = {"ardrone/front/image_raw": SENSOR_QOS, "ardrone/front/camera_info": SENSOR_QOS, "ardrone/imu": SENSOR_QOS,
       "ardrone/altitude": SENSOR_QOS, "ardrone/velocity": SENSOR_QOS, "uav_landing/marker_pose_cov": SENSOR_QOS,
       "uav_landing/quad_state": SENSOR_QOS}


class Watcher:
    def __init__(self, node: Node, hang_s: float) -> None:
        self.hang_s = hang_s
        self.paused: set[str] = set()
        self.lock = threading.Lock()
        self.heard: dict[str, float] = {}
        self.gap: Counter[str] = Counter()  # longest silence [s], by node
        self.hangs: Counter[str] = Counter()
        self.outputs: Counter[str] = Counter()
        self.nonfinite: Counter[str] = Counter()
        self.beyond: Counter[str] = Counter()
        self.diags: Counter[str] = Counter()
        self.examples: list[str] = []
        for name, outs in OUTPUTS.items():
            for kind, topic, qos in outs:
                node.create_subscription(kind, f"/soak_{name}/{topic}",
                                         lambda m, n=name, t=topic: self._output(n, t, m), qos)
        node.create_subscription(DiagnosticArray, "/diagnostics", self._diag, COMMAND_QOS)
        # sim_plant stops advancing at an outcome (a fuzzed reset is a crash) and says so, once, here
        self.finished: list[str] = []
        node.create_subscription(String, "/soak_sim_plant/sim/outcome", self._outcome, COMMAND_QOS)

    def _outcome(self, msg: String) -> None:
        with self.lock:
            self.paused.add("sim_plant")
            self.finished.append(msg.data[:200])

    def _alive(self, name: str) -> None:
        now = time.monotonic()
        with self.lock:
            if name in self.heard:
                self.gap[name] = max(self.gap[name], now - self.heard[name])
                if now - self.heard[name] > self.hang_s and name not in self.paused:
                    self.hangs[name] += 1
            self.heard[name] = now

    def _output(self, name: str, topic: str, msg) -> None:
        self._alive(name)
        self.outputs[name] += 1
        bad = list(fuzz.nonfinite_fields(msg))
        if bad:
            self.nonfinite[name] += 1
            if len(self.examples) < 10:
                self.examples.append(f"{name} {topic}: non-finite {bad[:4]}")
        if topic == "ardrone/cmd_vel" and fuzz.cmd_vel_beyond(msg):
            self.beyond[name] += 1
            if len(self.examples) < 10:
                self.examples.append(f"{name} cmd_vel beyond +-1: {fuzz.cmd_vel_beyond(msg)}")

    def _diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            name = status.name.split(":")[0]
            if name in OUTPUTS:
                self._alive(name)
                self.diags[name] += 1

    def sweep(self, hang_s: float, paused: set[str]) -> None:
        now = time.monotonic()
        with self.lock:
            for name in OUTPUTS:
                if name in paused or name not in self.heard:
                    continue
                silence = now - self.heard[name]
                if silence > self.gap[name]:
                    self.gap[name] = silence
                if silence > hang_s:
                    self.hangs[name] += 1
                    self.heard[name] = now  # one hang per silence of hang_s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-topic", type=int, default=10000, help="fuzzed messages per subscribed topic")
    ap.add_argument("--valid-every", type=int, default=5, help="every k-th message is a valid one")
    ap.add_argument("--rate", type=float, default=4000.0, help="messages per second, all topics together")
    ap.add_argument("--kill", default="quad_estimator", help="node to SIGKILL and restart half-way ('' none)")
    ap.add_argument("--hang-s", type=float, default=1.25,
                    help="silence (no output, no /diagnostics) that is a hang: the nodes' diagnostics run at "
                         "1 Hz, so 1 s plus scheduling jitter; the table's max gap is the measured worst")
    ap.add_argument("--seed", type=int, default=20261214)
    a = ap.parse_args()

    logdir = Path(tempfile.mkdtemp(prefix="uav_landing_soak_"))
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(REPO / "config" / "dds" / "fastdds_large_shm.xml"))
    procs: dict[str, subprocess.Popen] = {}
    exits: Counter[str] = Counter()

    def start(name: str) -> None:
        log = open(logdir / f"{name}.log", "ab")
        procs[name] = subprocess.Popen([str(executable_dir() / name), "--ros-args", "-r", f"__ns:=/soak_{name}",
                                        *ARGS.get(name, [])], env=env, stdout=log, stderr=subprocess.STDOUT,
                                       stdin=subprocess.DEVNULL, start_new_session=True)
        log.close()

    rclpy.init()
    node = Node("soak_probe")
    watcher = Watcher(node, a.hang_s)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinning = threading.Event()
    spinning.set()
    spinner = threading.Thread(target=lambda: [executor.spin_once(timeout_sec=0.05) for _ in iter(spinning.is_set, False)],
                               daemon=True)
    spinner.start()
    kinds = {t: type(fuzz.valid(t, 1.0)) for t in fuzz.GENERATORS}
    pubs = [(name, topic, node.create_publisher(kinds[topic], f"/soak_{name}/{topic}", QOS.get(topic, COMMAND_QOS)))
            for name in NODES for topic in fuzz.SUBSCRIBED[name]]
    for name in NODES:
        start(name)
    t_start = time.monotonic()
    # every node up: heard from once (an output or /diagnostics), every fuzz topic subscribed
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline and not (all(p.get_subscription_count() > 0 for *_, p in pubs)
                                              and all(n in watcher.heard for n in NODES)):
        time.sleep(0.2)
    unsubscribed = [f"{n}:{t}" for n, t, p in pubs if p.get_subscription_count() == 0]
    if unsubscribed:  # e.g. sim_plant's bridge_tick, subscribed in lockstep mode only
        print(f"not subscribed (sent anyway): {', '.join(unsubscribed)}", flush=True)
    print(f"graph up in {time.monotonic() - t_start:.1f} s; logs in {logdir}", flush=True)

    src = fuzz.RandomSource(a.seed)
    order = random.Random(a.seed + 1)
    sent: Counter[str] = Counter()
    valid: Counter[str] = Counter()
    total = a.per_topic * len(pubs)
    paused = watcher.paused
    killed_at = None
    t0 = time.monotonic()
    period = 1.0 / a.rate
    next_sweep = t0
    i = 0
    while i < total:
        name, topic, pub = pubs[order.randrange(len(pubs))]
        key = f"{name}:{topic}"
        if sent[key] >= a.per_topic:
            left = [p for p in pubs if sent[f"{p[0]}:{p[1]}"] < a.per_topic]
            name, topic, pub = left[order.randrange(len(left))]
            key = f"{name}:{topic}"
        now = time.time()
        if order.randrange(a.valid_every) == 0:
            pub.publish(fuzz.valid(topic, now))
            valid[key] += 1
        else:
            pub.publish(fuzz.fuzzed(topic, src, now))
            sent[key] += 1
            i += 1
        if a.kill and killed_at is None and i >= total // 2:
            procs[a.kill].send_signal(signal.SIGKILL)
            procs[a.kill].wait()
            paused.add(a.kill)
            killed_at = time.monotonic()
            start(a.kill)
            print(f"killed and restarted {a.kill} at message {i}", flush=True)
        if killed_at is not None and a.kill in paused:
            with watcher.lock:
                back = watcher.heard.get(a.kill, 0.0) > killed_at
            if back:
                paused.discard(a.kill)
                print(f"{a.kill} back after {time.monotonic() - killed_at:.1f} s", flush=True)
        for n, p in procs.items():
            if p.poll() is not None and not (n == a.kill and killed_at is not None and n in paused and p.returncode < 0):
                exits[n] += 1
                print(f"{n} exited with {p.returncode}; restarting it", flush=True)
                start(n)
        if time.monotonic() >= next_sweep:
            watcher.sweep(a.hang_s, paused)
            next_sweep += 0.1
        ahead = t0 + (i + sum(valid.values())) * period - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)
    elapsed = time.monotonic() - t0
    end = time.monotonic() + 2.0  # the nodes' last outputs, and a last look for hangs
    while time.monotonic() < end:
        watcher.sweep(a.hang_s, paused)
        time.sleep(0.1)
    for n, p in procs.items():
        if p.poll() is not None:
            exits[n] += 1

    print(f"\n{total} fuzzed + {sum(valid.values())} valid messages in {elapsed:.1f} s "
          f"({total / elapsed:.0f} fuzzed/s); kill: {a.kill or 'none'}; seed {a.seed}\n")
    print(f"{'node':20s} {'topic':28s} {'fuzzed':>7s} {'valid':>6s}")
    for name, topic, _ in pubs:
        print(f"{name:20s} {topic:28s} {sent[f'{name}:{topic}']:7d} {valid[f'{name}:{topic}']:6d}")
    print(f"\n{'node':20s} {'exits':>5s} {'hangs':>5s} {'max gap s':>9s} {'outputs':>8s} {'diags':>6s} "
          f"{'nonfinite':>9s} {'beyond':>6s}")
    for name in NODES:
        print(f"{name:20s} {exits[name]:5d} {watcher.hangs[name]:5d} {watcher.gap[name]:9.2f} "
              f"{watcher.outputs[name]:8d} {watcher.diags[name]:6d} {watcher.nonfinite[name]:9d} {watcher.beyond[name]:6d}")
    for line in watcher.finished:
        print("  sim_plant outcome (it stops there by design; no hang counted after it): " + line)
    for line in watcher.examples:
        print("  " + line)
    ok = (not sum(exits.values()) and not sum(watcher.hangs.values()) and not sum(watcher.nonfinite.values())
          and not sum(watcher.beyond.values()) and all(sent[f"{n}:{t}"] >= a.per_topic for n, t, _ in pubs))
    print("\nPASS" if ok else "\nFAIL")

    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs.values():
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()
    spinning.clear()
    spinner.join(timeout=2)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
