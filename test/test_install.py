"""The ROS 2 user's path: the package found through the ament index, as ``ros2 run`` and
``ros2 launch`` find it, from the venv of ``make venv`` and from a colcon install.

``ros2 pkg executables`` lists the executable files in ``<prefix>/lib/<package>`` of the first
prefix on ``AMENT_PREFIX_PATH`` whose ament index names the package, and ``ros2 run`` executes one
of them; these tests do the same with ament_index_python, without the ros2 CLI.
"""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from conftest import REPO

from test_layout import console_scripts

EXECUTABLES = console_scripts()
NODES = ["bag_player", "driver_bridge", "flight_recorder", "marker_detector", "nmpc_controller",
         "platform_estimator", "quad_estimator", "sim_plant"]
VENV = Path(sys.prefix)


def _ros_executables(prefix: Path, package: str = "uav_landing") -> list[str]:
    """What ``ros2 pkg executables`` lists: the executable files under <prefix>/lib/<package>."""
    found = []
    for root, _, files in os.walk(prefix / "lib" / package):
        found += [f for f in files if os.access(os.path.join(root, f), os.X_OK)]
    return sorted(found)


def _graph_names(env: dict[str, str], timeout_s: float, want: set[str]) -> set[str]:
    """The node names seen on the DDS domain of ``env`` once ``want`` are all up (or at the timeout)."""
    import rclpy
    from rclpy.node import Node

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
    probe = Node("install_probe", context=ctx)
    try:
        end = time.monotonic() + timeout_s
        names: set[str] = set()
        while time.monotonic() < end and not want <= names:
            names = {n for n, _ in probe.get_node_names_and_namespaces()}
            time.sleep(0.2)
        return names
    finally:
        probe.destroy_node()
        rclpy.shutdown(context=ctx)


def _parameter(env: dict[str, str], node: str, names: list[str]) -> list:
    """Parameter values through the node's standard get_parameters service, as `ros2 param get` does."""
    import rclpy
    from rcl_interfaces.srv import GetParameters
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import parameter_value_to_python

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
    probe = Node("install_param_probe", context=ctx)
    try:
        client = probe.create_client(GetParameters, f"/{node}/get_parameters")
        assert client.wait_for_service(timeout_sec=30.0), f"/{node}/get_parameters never came up"
        future = client.call_async(GetParameters.Request(names=names))
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(probe)
        executor.spin_until_future_complete(future, timeout_sec=10.0)
        assert future.done(), f"/{node}/get_parameters did not answer"
        return [parameter_value_to_python(v) for v in future.result().values]
    finally:
        probe.destroy_node()
        rclpy.shutdown(context=ctx)


def _private_env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(101 + os.getpid() % 50)  # apart from conftest's 1..100
    env.update(extra)
    return env


def _stop(procs: dict[str, subprocess.Popen]) -> dict[str, int]:
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    codes = {}
    for name, p in procs.items():
        try:
            codes[name] = p.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            p.kill()
            codes[name] = p.wait()
    return codes


def test_the_venv_is_in_the_ament_index_with_every_executable():
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    # what `. .venv/bin/activate` sets (make venv appends it), nothing else
    activated = subprocess.run(["bash", "-c", f'unset AMENT_PREFIX_PATH; . "{VENV}/bin/activate"; '
                                'printf %s "$AMENT_PREFIX_PATH"'], capture_output=True, text=True, check=True).stdout
    assert activated.split(os.pathsep)[0] == str(VENV)
    old = os.environ.get("AMENT_PREFIX_PATH")
    os.environ["AMENT_PREFIX_PATH"] = activated
    try:
        assert Path(get_package_prefix("uav_landing")) == VENV
        share = Path(get_package_share_directory("uav_landing"))
    finally:
        if old is None:
            del os.environ["AMENT_PREFIX_PATH"]
        else:
            os.environ["AMENT_PREFIX_PATH"] = old
    assert _ros_executables(VENV) == EXECUTABLES
    assert (share / "config" / "ardrone_pioneer.yaml").is_file()
    assert (share / "config" / "scenarios" / "paper.yaml").is_file()
    # ros2 launch finds launch files by walking share/<package> without following directory links
    found = [f for _, _, files in os.walk(share) for f in files if f.endswith(".launch.py")]
    assert sorted(found) == ["hardware.launch.py", "sim.launch.py"]


@pytest.mark.slow
def test_ros2_run_starts_every_executable_of_the_venv(tmp_path):
    env = _private_env(AMENT_PREFIX_PATH=str(VENV))
    params = tmp_path / "flight.yaml"
    subprocess.run([str(VENV / "lib" / "uav_landing" / "uav-landing-stack"), "--scenario",
                    str(REPO / "config" / "scenarios" / "paper.yaml"), "--write-params", str(params)],
                   check=True, env=env, capture_output=True)
    played = _status_bag(tmp_path / "played")
    procs = {}
    for name in NODES:
        args = ["--ros-args", "--params-file", str(params)]
        if name == "bag_player":
            args += ["-p", f"bag:={played}", "-p", "loop:=true"]
        if name == "flight_recorder":
            args += ["-p", f"output_dir:={tmp_path / 'recorded'}"]
        procs[name] = subprocess.Popen([str(VENV / "lib" / "uav_landing" / name), *args], env=env,
                                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    try:
        up = _graph_names(env, 60.0, set(NODES))
    finally:
        codes = _stop(procs)
    logs = {n: p.stdout.read().decode(errors="replace") for n, p in procs.items()}
    for name in NODES:
        assert name in up, f"{name} never came up:\n{logs[name][-2000:]}"
        assert codes[name] == 0, f"{name} exited {codes[name]}:\n{logs[name][-2000:]}"
    for name in sorted(set(EXECUTABLES) - set(NODES)):
        done = subprocess.run([str(VENV / "lib" / "uav_landing" / name), "--help"], env=env,
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 0 and "usage" in done.stdout.lower(), (name, done.stdout, done.stderr)


def _status_bag(path: Path) -> Path:
    """A one-second bag of /uav_landing/status, for bag_player to loop."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from uav_landing.bag import BagWriter

    with BagWriter(path) as bag:
        bag.add_topic("/uav_landing/status", "std_msgs/msg/String")
        for i in range(11):
            bag.write("/uav_landing/status", 1_000_000_000 + 100_000_000 * i, serialize_message(String(data="IDLE")))
    return path


def _copy_package(dst: Path) -> Path:
    """The files colcon builds from, copied out of this checkout."""
    src = dst / "src" / "uav_landing"
    src.mkdir(parents=True)
    for name in ("setup.py", "setup.cfg", "package.xml"):
        shutil.copy2(REPO / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in ("resource", "config", "launch", "uav_landing"):
        shutil.copytree(REPO / name, src / name, ignore=ignore)
    return src


def _set(path: Path, node: str, dotted: str, value) -> None:
    doc = yaml.safe_load(path.read_text())
    leaf = doc[node]["ros__parameters"]
    *parents, last = dotted.split(".")
    for key in parents:
        leaf = leaf[key]
    leaf[last] = value
    path.write_text(yaml.safe_dump(doc, sort_keys=False))


@pytest.mark.slow
@pytest.mark.parametrize("symlink", [False, True], ids=["copied", "symlinked"])
def test_a_colcon_install_runs_its_nodes_with_its_own_config(tmp_path, symlink):
    src = _copy_package(tmp_path)
    # values that only the workspace's copy of the config holds: a node started with no
    # parameter file reports them only if it read its defaults from the install's share/
    _set(src / "config" / "estimators.yaml", "quad_estimator", "ukf.replay_window_s", 0.27)
    _set(src / "config" / "estimators.yaml", "platform_estimator", "ukf.replay_window_s", 0.23)
    _set(src / "config" / "ardrone_pioneer.yaml", "/**", "model.quadrotor.mass", 0.43)
    build = subprocess.run([sys.executable, "-m", "colcon", "build", "--base-paths", "src"]
                           + (["--symlink-install"] if symlink else []),
                           cwd=tmp_path, capture_output=True, text=True, timeout=300,
                           env={**os.environ, "COLCON_HOME": str(tmp_path / "colcon_home"),
                                "PATH": f"{VENV / 'bin'}{os.pathsep}{os.environ['PATH']}"})
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    install = tmp_path / "install"
    assert (install / "setup.bash").is_file()
    # the user's one line: source the workspace; nothing of this checkout on the paths
    shown = subprocess.run(["bash", "-c", f'unset AMENT_PREFIX_PATH PYTHONPATH; . "{install}/setup.bash"; '
                            'printf "%s\\n%s" "$AMENT_PREFIX_PATH" "$PYTHONPATH"'],
                           capture_output=True, text=True, check=True).stdout.splitlines()
    env = _private_env(AMENT_PREFIX_PATH=shown[0], PYTHONPATH=shown[1])
    assert str(REPO) not in env["AMENT_PREFIX_PATH"] + env["PYTHONPATH"]
    where = subprocess.run([sys.executable, "-c", "import uav_landing, uav_landing.paths as p; "
                            "print(uav_landing.__file__); print(p.config_dir()); print(p.executable_dir())"],
                           env=env, capture_output=True, text=True, check=True, cwd=tmp_path).stdout.splitlines()
    module_root = src if symlink else install
    assert Path(where[0]).resolve().is_relative_to(module_root.resolve()), where
    assert Path(where[1]) == install / "uav_landing" / "share" / "uav_landing" / "config"
    assert Path(where[2]) == install / "uav_landing" / "lib" / "uav_landing"
    exe_dir = install / "uav_landing" / "lib" / "uav_landing"
    assert _ros_executables(install / "uav_landing") == EXECUTABLES
    procs = {name: subprocess.Popen([str(exe_dir / name), "--ros-args", "-p", "use_sim_time:=false"], env=env,
                                    cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL)
             for name in ("quad_estimator", "platform_estimator")}
    try:
        q = _parameter(env, "quad_estimator", ["ukf.replay_window_s", "model.quadrotor.mass"])
        p = _parameter(env, "platform_estimator", ["ukf.replay_window_s"])
    finally:
        codes = _stop(procs)
    logs = {n: pr.stdout.read().decode(errors="replace") for n, pr in procs.items()}
    assert q == [0.27, 0.43], logs["quad_estimator"][-2000:]
    assert p == [0.23], logs["platform_estimator"][-2000:]
    assert codes == {"quad_estimator": 0, "platform_estimator": 0}, logs
