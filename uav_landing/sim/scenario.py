"""Scenario files: the ground, the platform, how the robot drives, where the drone starts, disturbances.

A scenario is plain YAML (not ROS format; see ``config/scenarios/``), validated by the same schema
machinery as the parameter files (:func:`uav_landing.params.build`): every key is required
unless its field has a default, unknown keys and bad values are refused, and the error names
every offending key path (``platform.tilt_deg``, ``robot.trajectory[1].v_mps``) and the file.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from uav_landing.models.mobile_robot import ground_normal
from uav_landing.params import ModelParams, PlatformParams, build, spec


class ScenarioError(ValueError):
    """A scenario file or value was refused; the message names the key paths and the file."""


@dataclass(frozen=True)
class GroundScenario:
    """A plane through the world origin."""

    slope_deg: float = spec("deg", -45.0, 45.0, "inclination of the ground plane")
    slope_heading_deg: float = spec("deg", -360.0, 360.0,
                                    "world direction of steepest ascent, 0 = +x, counter-clockwise")


@dataclass(frozen=True)
class TrajectorySegment:
    """The robot's inputs u_m = [v, omega], held for a while."""

    v_mps: float = spec("m/s", -2.0, 2.0, "forward speed v")
    omega_radps: float = spec("rad/s", -2.0, 2.0, "turn rate omega about the ground normal, counter-clockwise")
    duration_s: float = spec("s", 1e-3, 3600.0, "how long this segment lasts")


@dataclass(frozen=True)
class RobotScenario:
    """The robot starts at the origin heading world +x; after the last segment its values hold."""

    trajectory: tuple[TrajectorySegment, ...] = spec(
        "-", desc="piecewise-constant segments {v_mps, omega_radps, duration_s}, in order")


@dataclass(frozen=True)
class QuadStart:
    """Start of the quadrotor, in a frame with the robot's heading and world z up, about the platform centre."""

    start_relative_m: tuple[float, ...] = spec("m", -20.0, 20.0, "position relative to the platform centre", length=3)
    start_velocity_mps: tuple[float, ...] = spec("m/s", -5.0, 5.0, "velocity of the steady start", length=3)
    start_yaw_deg: float = spec("deg", -180.0, 180.0, "yaw relative to the robot's heading")


@dataclass(frozen=True)
class Disturbances:
    """What the environment does to the drone (and, for a sensor simulation, to its measurements)."""

    wind_mps: tuple[float, ...] = spec("m/s", -20.0, 20.0, "constant wind, world frame", length=3)
    gust_std_mps: float = spec("m/s", 0.0, 10.0, "std of the gusts (Gauss-Markov, 1 s), per axis", default=0.0)
    sensor_noise: str = spec("-", desc="sensor noise level for a sensor simulation",
                             choices=("none", "nominal"), default="none")
    marker_dropout_prob: float = spec("-", 0.0, 1.0, "probability that a camera frame misses the marker",
                                      default=0.0)
    latency_s: float = spec("s", 0.0, 1.0, "delay from issuing a command to its taking effect", default=0.0)


@dataclass(frozen=True)
class Scenario:
    """One flight to simulate."""

    name: str = spec("-", desc="short name, shown in summaries")
    duration_s: float = spec("s", 0.1, 600.0, "timeout of the flight")
    seed: int = spec("-", 0, 2**32 - 1, "seed of the random disturbances")
    ground: GroundScenario = spec("-", desc="the ground plane")
    platform: PlatformParams = spec("-", desc="the platform on the robot; overrides the model parameters'")
    robot: RobotScenario = spec("-", desc="the robot's trajectory")
    quad: QuadStart = spec("-", desc="the quadrotor's start")
    disturbances: Disturbances = spec("-", desc="wind, gusts, sensor effects, command latency")

    def model_params(self, base: ModelParams) -> ModelParams:
        """``base`` with this scenario's platform, so that controller and plant fly the same one."""
        return dataclasses.replace(base, platform=self.platform)

    def ground_normal(self) -> np.ndarray:
        return ground_normal(np.radians(self.ground.slope_deg), np.radians(self.ground.slope_heading_deg))

    def robot_input(self, t: float) -> np.ndarray:
        """u_m = [v, omega] at time t; a segment starts exactly at its start time."""
        end = 0.0
        for seg in self.robot.trajectory:
            end += seg.duration_s
            if t < end:
                break
        return np.array([seg.v_mps, seg.omega_radps])

    def robot_pieces(self, t0: float, t1: float) -> list[tuple[np.ndarray, float]]:
        """[(u_m, duration)] covering [t0, t1), split where a segment changes."""
        ends = np.cumsum([seg.duration_s for seg in self.robot.trajectory])
        cuts = [t0, *(float(e) for e in ends if t0 < e < t1), t1]
        return [(self.robot_input(a), b - a) for a, b in zip(cuts, cuts[1:]) if b - a > 1e-12]

    def ignored_by_perfect_feedback(self) -> list[str]:
        """The disturbances that only a sensor simulation uses (the closed loop feeds true states)."""
        d = self.disturbances
        return ([f"disturbances.sensor_noise={d.sensor_noise}"] if d.sensor_noise != "none" else []) + \
               ([f"disturbances.marker_dropout_prob={d.marker_dropout_prob:g}"] if d.marker_dropout_prob > 0 else [])


def parse_scenario(doc: Any, source: str = "") -> Scenario:
    """Build a :class:`Scenario` from a parsed YAML document; ScenarioError names every bad key."""
    errors: list[str] = []
    scenario = build(Scenario, doc if doc is not None else {}, errors=errors)
    if errors:
        where = f" in {source}" if source else ""
        raise ScenarioError(f"invalid scenario{where}:\n  " + "\n  ".join(errors))
    return scenario


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ScenarioError(f"cannot read scenario file {path}: {exc}") from exc
    return parse_scenario(doc, str(path))


def scenarios_dir() -> Path:
    """The shipped scenario files."""
    from uav_landing.params import config_dir

    return config_dir() / "scenarios"
