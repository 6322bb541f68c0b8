"""ROS-free simulation: scenario files, the simulated plant and the closed-loop runner.

``uav-landing-sim`` (:mod:`uav_landing.sim.cli`) flies a controller against the plant from a
scenario file and judges the touchdown (docs/design.md section 8).
"""

from uav_landing.sim.closed_loop import FlightResult, run
from uav_landing.sim.plant import Outcome, Plant
from uav_landing.sim.scenario import Scenario, ScenarioError, load_scenario, parse_scenario

__all__ = ["FlightResult", "Outcome", "Plant", "Scenario", "ScenarioError", "load_scenario",
           "parse_scenario", "run"]
