"""ament_python package: `colcon build` lays it out for `ros2 run uav_landing <executable>`."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "uav_landing"

# One console script per executable; ros2 run finds them in lib/uav_landing (setup.cfg).
# Nodes are added by the issue that builds them, never as stubs.
CONSOLE_SCRIPTS: list[str] = [
    "uav-landing-sim = uav_landing.sim.cli:main",
    "uav-landing-bench = uav_landing.bench:main",
    "uav-landing-stack = uav_landing.stack:main",
    "uav-landing-report = uav_landing.report:main",
    "uav-landing-replay = uav_landing.replay:main",
    "uav-landing-params = uav_landing.launching:main",
    "uav-landing-bag-reindex = uav_landing.bag.reindex:main",
    "driver_bridge = uav_landing.nodes.driver_bridge:main",
    "marker_detector = uav_landing.nodes.marker_detector:main",
    "quad_estimator = uav_landing.nodes.quad_estimator:main",
    "platform_estimator = uav_landing.nodes.platform_estimator:main",
    "sim_plant = uav_landing.nodes.sim_plant:main",
    "nmpc_controller = uav_landing.nodes.nmpc_controller:main",
    "flight_recorder = uav_landing.nodes.flight_recorder:main",
    "bag_player = uav_landing.nodes.bag_player:main",
]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml"))),
        (f"share/{PACKAGE}/config/scenarios", sorted(glob("config/scenarios/*.yaml"))),
        (f"share/{PACKAGE}/config/dds", sorted(glob("config/dds/*.xml"))),
        (f"share/{PACKAGE}/launch", sorted(glob("launch/*.launch.py"))),
    ],
    install_requires=["setuptools"],
    extras_require={"test": ["pytest"]},
    zip_safe=True,
    maintainer="uav_landing developers",
    maintainer_email="uav-landing@example.org",
    description="Quadrotor landing on an inclined moving platform: NMPC, UKFs, marker detection",
    license="BSD-3-Clause",
    tests_require=["pytest"],
    entry_points={"console_scripts": CONSOLE_SCRIPTS},
)
