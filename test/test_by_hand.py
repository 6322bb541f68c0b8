"""The flight a user starts by hand, with no stack: the README's `ros2 run` commands, one
parameter file from ``uav-landing-stack --write-params``, and the ``~/start`` service call."""

import json
import signal
import subprocess
import time

import pytest

from conftest import CONFIG
from test_install import VENV, _private_env

PAPER = CONFIG / "scenarios" / "paper.yaml"
NODES = ("marker_detector", "quad_estimator", "platform_estimator", "nmpc_controller", "driver_bridge")


def _fly_by_hand(tmp_path) -> dict:
    """One flight as the README's commands fly it: its /sim/outcome."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    env = _private_env(AMENT_PREFIX_PATH=str(VENV))
    exe = VENV / "lib" / "uav_landing"
    tmp_path.mkdir(parents=True)
    no_jit = tmp_path / "no_jit.yaml"  # tests never wait for the compiler
    no_jit.write_text("nmpc_controller:\n  ros__parameters:\n    mpc:\n      solver:\n        jit: false\n")
    flight = tmp_path / "flight.yaml"
    subprocess.run([str(exe / "uav-landing-stack"), "--scenario", str(PAPER), "--params", str(no_jit),
                    "--write-params", str(flight)], env=env, check=True, capture_output=True)

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
    probe = Node("by_hand_probe", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(probe)
    outcome: list[dict] = []
    probe.create_subscription(String, "/sim/outcome", lambda m: outcome.append(json.loads(m.data)),
                              QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    procs = {}
    logs = {}
    try:
        # the README's commands, in its order: the nodes, then the plant
        for name in NODES:
            logs[name] = open(tmp_path / f"{name}.log", "wb")
            procs[name] = subprocess.Popen([str(exe / name), "--ros-args", "--params-file", str(flight),
                                            "-p", "use_sim_time:=true"], env=env, stdout=logs[name],
                                           stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        logs["sim_plant"] = open(tmp_path / "sim_plant.log", "wb")
        procs["sim_plant"] = subprocess.Popen([str(exe / "sim_plant"), "--ros-args", "--params-file", str(flight)],
                                              env=env, stdout=logs["sim_plant"], stderr=subprocess.STDOUT,
                                              stdin=subprocess.DEVNULL)
        client = probe.create_client(Trigger, "/nmpc_controller/start")
        deadline = time.monotonic() + 240.0
        answers = []
        # `ros2 service call /nmpc_controller/start std_srvs/srv/Trigger`, again while it answers
        # that the estimates are not ready yet
        while time.monotonic() < deadline:
            dead = {n: p.returncode for n, p in procs.items() if p.poll() is not None}
            assert not dead, f"exited: {dead}"
            if not client.service_is_ready():
                executor.spin_once(timeout_sec=0.1)
                continue
            future = client.call_async(Trigger.Request())
            executor.spin_until_future_complete(future, timeout_sec=10.0)
            answers.append(future.result().message if future.done() else "no answer")
            if future.done() and future.result().success:
                break
            time.sleep(0.5)
        assert answers and "started" in answers[-1], answers[-5:]
        while not outcome and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        for f in logs.values():
            f.close()
        executor.shutdown()
        probe.destroy_node()
        rclpy.shutdown(context=ctx)
    tail = (tmp_path / "sim_plant.log").read_text(errors="replace")[-2000:]
    assert outcome, f"no /sim/outcome; sim_plant said:\n{tail}"
    return outcome[0]


@pytest.mark.slow
def test_the_readme_commands_fly_paper_to_a_landing(tmp_path):
    # Started by hand the graph landed paper.yaml in 15 of 20 flights (docs/known_limitations.md,
    # 16): one landing in up to three flights. Without the scenario's ground slope in the file
    # every flight crashes.
    outcomes = []
    for attempt in range(3):
        outcomes.append(_fly_by_hand(tmp_path / f"flight{attempt}"))
        if outcomes[-1]["kind"] == "landed":
            break
    assert outcomes[-1]["kind"] == "landed", outcomes
    # on the platform, never through it (the touchdown's speed and attitude are judged from the
    # bag in test_stack)
    assert outcomes[-1]["min_clearance_m"] >= -0.005
