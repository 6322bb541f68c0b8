"""launch/sim.launch.py and launch/hardware.launch.py, checked without the launch package.

The launch files are executed against small stand-ins for ``launch`` and ``launch_ros`` that
record what they are given; the nodes they would start are then held against setup.py's
executables and the parameter files against what the nodes read. (They were also run with the
real jazzy ``ros2 launch``: docs/user_guide.md.)
"""

import importlib.util
import os
import signal
import subprocess
import sys
import types
from pathlib import Path

import pytest
import yaml

from conftest import REPO
from test_install import VENV, _parameter, _private_env
from test_layout import console_scripts

LAUNCH = REPO / "launch"


class _Recorded:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration:
    def __init__(self, name):
        self.name = name

    def perform(self, context):
        return context[self.name]


def _stand_ins(monkeypatch):
    """Modules named as launch and launch_ros are, holding recorders of what they are given."""
    launch = types.ModuleType("launch")
    launch.LaunchDescription = _Recorded
    actions = types.ModuleType("launch.actions")
    actions.DeclareLaunchArgument = actions.OpaqueFunction = None

    class DeclareLaunchArgument(_Recorded):
        pass

    class OpaqueFunction(_Recorded):
        pass

    actions.DeclareLaunchArgument, actions.OpaqueFunction = DeclareLaunchArgument, OpaqueFunction
    substitutions = types.ModuleType("launch.substitutions")
    substitutions.LaunchConfiguration = _LaunchConfiguration
    launch_ros = types.ModuleType("launch_ros")
    ros_actions = types.ModuleType("launch_ros.actions")

    class Node(_Recorded):
        pass

    ros_actions.Node = Node
    for name, module in (("launch", launch), ("launch.actions", actions), ("launch.substitutions", substitutions),
                         ("launch_ros", launch_ros), ("launch_ros.actions", ros_actions)):
        monkeypatch.setitem(sys.modules, name, module)
    # the package as `ros2 launch` finds it: through the ament index of the venv
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(VENV))
    return DeclareLaunchArgument, OpaqueFunction, Node


def _launch(monkeypatch, name: str, **arguments: str):
    """The launch file's declared arguments and the Node actions it makes for ``arguments``."""
    declare, opaque, node = _stand_ins(monkeypatch)
    spec = importlib.util.spec_from_file_location(name.replace(".", "_"), LAUNCH / name)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    entities = description.args[0]
    declared = {e.args[0] if e.args else e.kwargs["name"]: e.kwargs["default_value"]
                for e in entities if isinstance(e, declare)}
    unknown = set(arguments) - set(declared)
    assert not unknown, f"{name} declares no {unknown}"
    context = {**declared, **arguments}
    nodes = []
    for e in entities:
        if isinstance(e, opaque):
            nodes += e.kwargs["function"](context)
    assert all(isinstance(n, node) for n in nodes)
    return declared, [n.kwargs for n in nodes]


def _section(doc: dict, namespace: str, node: str) -> dict:
    """What ROS 2 applies to ``node`` in ``namespace`` from a parameter document: /** and the
    section named by the node's fully qualified name (a bare name matches the root namespace only)."""
    fq = f"{namespace}/{node}"
    out: dict = {}
    for key, body in doc.items():
        name = key if key.startswith("/") else f"/{key}"
        if name in ("/**", fq):
            out = {**out, **(body.get("ros__parameters") or {})}
    return out


def test_sim_launch_starts_the_graph_with_the_scenarios_parameters(monkeypatch):
    from uav_landing.sim.scenario import load_scenario

    paper = load_scenario(REPO / "config" / "scenarios" / "paper.yaml")
    declared, nodes = _launch(monkeypatch, "sim.launch.py")
    assert set(declared) >= {"scenario", "params_file", "namespace", "free_run", "real_time_factor", "record"}
    assert declared["scenario"] == "paper" and declared["namespace"] == ""
    executables = {n["executable"] for n in nodes}
    assert executables == {"marker_detector", "quad_estimator", "platform_estimator", "nmpc_controller",
                           "driver_bridge", "sim_plant"}
    assert executables <= set(console_scripts())
    assert {n["package"] for n in nodes} == {"uav_landing"}
    for n in nodes:
        params_file, overrides = n["parameters"]
        assert overrides == {"use_sim_time": n["executable"] != "sim_plant"}
        assert n["namespace"] == ""
        doc = yaml.safe_load(Path(params_file).read_text())
        section = _section(doc, "", n["executable"])
        assert section["model"]["platform"]["tilt_deg"] == pytest.approx(paper.platform.tilt_deg)
        if n["executable"] == "quad_estimator":
            assert section["altitude"]["ground_slope_deg"] == pytest.approx(paper.ground.slope_deg)
        if n["executable"] == "sim_plant":
            assert section["scenario"] == str((REPO / "config" / "scenarios" / "paper.yaml").resolve())
            assert section["lockstep"] is True and section["real_time_factor"] == pytest.approx(0.5)


def test_sim_launch_free_running_with_a_recorder_and_extra_parameters(monkeypatch, tmp_path):
    from uav_landing.sim.scenario import load_scenario

    extra = tmp_path / "mine.yaml"
    extra.write_text("quad_estimator:\n  ros__parameters:\n    publish_rate_hz: 40.0\n")
    _, nodes = _launch(monkeypatch, "sim.launch.py", scenario="steep", free_run="true",
                       record="true", params_file=str(extra))
    by_name = {n["executable"]: n for n in nodes}
    assert "flight_recorder" in by_name
    doc = yaml.safe_load(Path(by_name["sim_plant"]["parameters"][0]).read_text())
    plant = _section(doc, "", "sim_plant")
    assert plant["lockstep"] is False and plant["real_time_factor"] == pytest.approx(1.0)
    assert plant["scenario"].endswith("steep.yaml")
    quad = _section(doc, "", "quad_estimator")
    assert quad["publish_rate_hz"] == pytest.approx(40.0)
    # steep's ground and platform, not the paper's (the shipped files' values)
    steep = load_scenario(REPO / "config" / "scenarios" / "steep.yaml")
    assert quad["altitude"]["ground_slope_deg"] == pytest.approx(steep.ground.slope_deg)
    assert quad["model"]["platform"]["tilt_deg"] == pytest.approx(steep.platform.tilt_deg) != 18.5


def test_sim_launch_refuses_an_unknown_scenario_with_the_reason(monkeypatch):
    with pytest.raises(RuntimeError, match="no_such_scenario.*shipped: .*paper"):
        _launch(monkeypatch, "sim.launch.py", scenario="no_such_scenario")


def test_hardware_launch_has_no_plant_runs_on_the_wall_clock_and_records(monkeypatch):
    declared, nodes = _launch(monkeypatch, "hardware.launch.py")
    assert set(declared) >= {"params_file", "namespace", "record"}
    executables = {n["executable"] for n in nodes}
    assert executables == {"marker_detector", "quad_estimator", "platform_estimator", "nmpc_controller",
                           "driver_bridge", "flight_recorder"}
    assert executables <= set(console_scripts())
    for n in nodes:
        params_file, overrides = n["parameters"]
        assert overrides == {"use_sim_time": False}
        section = _section(yaml.safe_load(Path(params_file).read_text()), "", n["executable"])
        shipped = yaml.safe_load((REPO / "config" / "ardrone_pioneer.yaml").read_text())["/**"]["ros__parameters"]
        assert section["model"] == shipped["model"]
    _, nodes = _launch(monkeypatch, "hardware.launch.py", record="false")
    assert "flight_recorder" not in {n["executable"] for n in nodes}


@pytest.mark.slow
def test_a_namespace_moves_every_node_and_their_parameters_still_apply(monkeypatch, tmp_path):
    _, nodes = _launch(monkeypatch, "sim.launch.py", namespace="drone1")
    assert {n["namespace"] for n in nodes} == {"/drone1"}
    quad = next(n for n in nodes if n["executable"] == "quad_estimator")
    doc = yaml.safe_load(Path(quad["parameters"][0]).read_text())
    # a section keyed by the bare node name would not reach /drone1/quad_estimator
    assert "/drone1/quad_estimator" in doc and "quad_estimator" not in doc
    # started as launch_ros starts it: the node in the namespace gets the scenario's ground slope
    env = _private_env(AMENT_PREFIX_PATH=str(VENV))
    proc = subprocess.Popen([str(VENV / "lib" / "uav_landing" / "quad_estimator"), "--ros-args", "-r",
                             "__ns:=/drone1", "--params-file", quad["parameters"][0], "-p", "use_sim_time:=false"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    try:
        slope = _parameter(env, "drone1/quad_estimator", ["altitude.ground_slope_deg"])
        expected = yaml.safe_load((REPO / "config" / "scenarios" / "paper.yaml").read_text())["ground"]["slope_deg"]
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
    assert slope == [pytest.approx(expected)] and expected != 0.0, proc.stdout.read().decode(errors="replace")[-2000:]
