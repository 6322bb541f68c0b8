"""The whole graph against the simulated plant, as uav-landing-stack flies it but without its runner.

    ros2 launch uav_landing sim.launch.py [scenario:=paper] [params_file:='a.yaml b.yaml']
        [namespace:=drone1] [free_run:=false] [real_time_factor:=0.5] [record:=false]

The drone holds on station until the landing starts:

    ros2 service call /nmpc_controller/start std_srvs/srv/Trigger    (namespaced: /drone1/nmpc_controller/start)

The nodes and their one parameter file come from ``uav-landing-params sim`` (uav_landing.launching):
this file imports nothing of the package, so any interpreter with ``launch`` runs it.
"""

import json
import os
import subprocess

from ament_index_python.packages import get_package_prefix
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

ARGUMENTS = {
    "scenario": ("paper", "a scenario file, or the name of a shipped one (config/scenarios)"),
    "params_file": ("", "parameter files merged over the shipped ones (space- or comma-separated)"),
    "namespace": ("", "namespace of the whole graph: every node and topic moves under it"),
    "free_run": ("false", "true: run as hardware does, at real time with the drone's latencies; "
                          "false: the plant waits each control period for the controller"),
    "real_time_factor": ("", "sim speed (default 0.5 in lockstep, 1.0 free-running)"),
    "record": ("false", "true: flight_recorder records the graph into a rosbag2 bag"),
}


def _true(text):
    return text.strip().lower() in ("true", "1", "yes", "on")


def _nodes(context, *args, **kwargs):
    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    cmd = [os.path.join(get_package_prefix("uav_landing"), "lib", "uav_landing", "uav-landing-params"), "sim",
           "--scenario", arg["scenario"], "--namespace", arg["namespace"],
           "--params", *arg["params_file"].replace(",", " ").split()]
    if _true(arg["free_run"]):
        cmd.append("--free-run")
    if arg["real_time_factor"].strip():
        cmd += ["--real-time-factor", arg["real_time_factor"]]
    if _true(arg["record"]):
        cmd.append("--record")
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(done.stderr.strip() or f"{cmd[0]} exited {done.returncode}")
    return [Node(package="uav_landing", executable=n["executable"], namespace=n["namespace"], output="screen",
                 parameters=[n["params_file"], {"use_sim_time": n["use_sim_time"]}])
            for n in json.loads(done.stdout)]


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, (default, text) in ARGUMENTS.items()] + [OpaqueFunction(function=_nodes)])
