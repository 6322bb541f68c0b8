"""ROS 2 nodes: thin shells that turn messages into arrays, call the ROS-free core and back."""

import os
import signal
import sys
import threading

from uav_landing.paths import config_dir

# A 640x360 bgr8 image (691 KB) does not fit Fast DDS's default 512 KiB shared-memory segment:
# between processes 27-44 % of the camera's frames were lost, and with them landings (nodes
# started by hand without the profile crashed in about half their flights). Fast DDS reads the
# variable when rclpy's library loads, so it is set here, before any node module imports rclpy,
# unless a profile is set already.
if not (os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE") or os.environ.get("FASTDDS_DEFAULT_PROFILES_FILE")):
    os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(config_dir() / "dds" / "fastdds_large_shm.xml")

NODE_EXECUTABLES = ("driver_bridge", "marker_detector", "quad_estimator", "platform_estimator", "sim_plant",
                    "nmpc_controller", "flight_recorder", "bag_player")
"""The console scripts (setup.py) that each run one node through :func:`uav_landing.nodes.common.spin_node`."""


def _exit_while_importing(_signum: int, _frame: object) -> None:
    # Nothing exists yet (no context, no node, no bag), so there is nothing to close.
    os._exit(0)


# A node's executable imports for a second or more (numpy, scipy, OpenCV, CasADi, rclpy), several
# on a loaded machine, before its main() takes the signals over (spin_node): a SIGINT then was a
# KeyboardInterrupt traceback and a SIGTERM killed it with exit code -15. Only in those
# executables: whatever else imports the nodes (the tests, uav-landing-stack) keeps its handlers.
if (os.path.basename((getattr(sys, "argv", None) or [""])[0]) in NODE_EXECUTABLES
        and threading.current_thread() is threading.main_thread()):
    for _signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(_signum, _exit_while_importing)
