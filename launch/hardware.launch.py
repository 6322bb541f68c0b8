"""The nodes that fly the real AR.Drone 2.0 over the Pioneer: no simulated plant, on the wall clock.

    ros2 launch uav_landing hardware.launch.py [params_file:=lab.yaml] [namespace:=drone1] [record:=true]

The drone's driver (ardrone_autonomy's topics, ardrone/*) and the Pioneer's (its odometry on
pioneer/odom) run beside it, in the same namespace. Start the landing with

    ros2 service call /nmpc_controller/start std_srvs/srv/Trigger

The nodes and their one parameter file come from ``uav-landing-params hardware``
(uav_landing.launching): this file imports nothing of the package, so any interpreter with
``launch`` runs it.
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
    "params_file": ("", "parameter files merged over config/ardrone_pioneer.yaml and config/estimators.yaml "
                        "(space- or comma-separated): the lab's platform, latencies, limits"),
    "namespace": ("", "namespace of the whole graph: every node and topic moves under it"),
    "record": ("true", "true: flight_recorder records the flight into a rosbag2 bag"),
}


def _true(text):
    return text.strip().lower() in ("true", "1", "yes", "on")


def _nodes(context, *args, **kwargs):
    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    cmd = [os.path.join(get_package_prefix("uav_landing"), "lib", "uav_landing", "uav-landing-params"), "hardware",
           "--namespace", arg["namespace"], "--params", *arg["params_file"].replace(",", " ").split()]
    if not _true(arg["record"]):
        cmd.append("--no-record")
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
