"""`colcon build` lays the package out so that `ros2 run uav_landing <executable>` finds it."""

import os
import subprocess
import sys
from importlib.metadata import distribution
from pathlib import Path

import pytest

from conftest import CONFIG, REPO


def console_scripts() -> list[str]:
    return sorted(ep.name for ep in distribution("uav_landing").entry_points if ep.group == "console_scripts")


@pytest.mark.slow
def test_colcon_build_installs_the_ros2_run_layout(tmp_path):
    colcon = Path(sys.executable).parent / "colcon"
    env = dict(os.environ, COLCON_HOME=str(tmp_path / "colcon_home"),
               PATH=f"{colcon.parent}{os.pathsep}{os.environ.get('PATH', '')}")
    result = subprocess.run(
        [str(colcon), "--log-base", str(tmp_path / "log"), "build", "--base-paths", str(REPO),
         "--build-base", str(tmp_path / "build"), "--install-base", str(tmp_path / "install")],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    prefix = tmp_path / "install" / "uav_landing"

    # every console script becomes lib/uav_landing/<exe>, and nothing else lands there
    lib = prefix / "lib" / "uav_landing"
    installed = sorted(p.name for p in lib.iterdir()) if lib.is_dir() else []
    assert installed == console_scripts()
    for exe in installed:
        assert os.access(lib / exe, os.X_OK), exe

    # the ament index registers the package, as `ros2 pkg list` reads it
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / "uav_landing").is_file()

    share = prefix / "share" / "uav_landing"
    assert (share / "package.xml").read_text() == (REPO / "package.xml").read_text()
    for sub in ("", "scenarios"):
        shipped = sorted(p.name for p in (CONFIG / sub).glob("*.yaml"))
        assert shipped and sorted(p.name for p in (share / "config" / sub).glob("*.yaml")) == shipped


def test_package_xml_is_format_3_ament_python_with_real_dependencies():
    import xml.etree.ElementTree as ET

    root = ET.parse(REPO / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "uav_landing"
    assert root.find("export").findtext("build_type") == "ament_python"
    deps = {e.text for e in root.iter("exec_depend")}
    for dep in ("rclpy", "std_msgs", "geometry_msgs", "sensor_msgs", "nav_msgs", "visualization_msgs",
                "diagnostic_msgs", "rosgraph_msgs", "python3-numpy", "python3-opencv"):
        assert dep in deps, dep
    # and the ones that come from pip exist in the venv under their PyPI names
    for module in ("casadi", "filterpy", "rosbags"):
        __import__(module)
