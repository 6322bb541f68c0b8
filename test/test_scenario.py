"""Scenario files: the shipped ones parse and say what they claim; bad ones are refused by key path."""

import copy
import dataclasses

import numpy as np
import pytest
import yaml

from uav_landing.models import CameraModel
from uav_landing.params import load_sim_params
from uav_landing.models.mobile_robot import marker_corners
from uav_landing.sim.plant import Plant
from uav_landing.sim.scenario import ScenarioError, load_scenario, parse_scenario, scenarios_dir

from conftest import CONFIG

SCENARIOS = CONFIG / "scenarios"
SHIPPED = sorted(SCENARIOS.glob("*.yaml"))
PAPER = yaml.safe_load((SCENARIOS / "paper.yaml").read_text())


@pytest.fixture(scope="module")
def sim_params():
    return load_sim_params([CONFIG / "ardrone_pioneer.yaml", CONFIG / "sim.yaml"])


def test_the_five_scenarios_ship_and_are_found_from_the_package():
    assert scenarios_dir() == SCENARIOS
    assert [p.stem for p in SHIPPED] == ["flat_moving", "flat_static", "paper", "steep", "turning"]


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_scenario_parses_and_starts_with_the_marker_in_view(path, model_params, sim_params):
    s = load_scenario(path)
    assert s.name == path.stem
    # the paper's premise: the whole marker is in view at the start (docs/design.md section 8)
    plant = Plant(s, model_params, sim_params)
    cam = CameraModel(model_params.camera)
    P_p, R_p = plant.platform_pose()
    P_c, R_c = cam.pose(plant.x_q)
    assert cam.in_image((marker_corners(P_p, R_p, s.platform.marker.size_m) - P_c) @ R_c).all()
    # modest: the start's trim and the robot stay well inside what the controller can follow
    u_B = np.array(model_params.input_bounds.u_B)
    assert np.all(np.abs(plant.initial.u_trim) < 0.2 * u_B)
    assert all(abs(seg.v_mps) <= 0.3 for seg in s.robot.trajectory)


def test_paper_scenario_is_section_iv(model_params, sim_params):
    s = load_scenario(SCENARIOS / "paper.yaml")
    assert (s.platform.tilt_deg, s.platform.tilt_axis, s.ground.slope_deg, s.ground.slope_heading_deg) == \
        (18.5, "pitch", 13.0, 0.0)
    assert s.duration_s == 8.0
    assert 0.2 <= s.robot.trajectory[0].v_mps <= 0.3 and s.robot.trajectory[0].omega_radps == 0.0
    assert s.quad.start_relative_m == (-1.5, 0.0, 0.3)
    # the platform leans back 13 + 18.5 deg, towards the drone behind it
    plant = Plant(s, model_params, sim_params)
    n_p = plant.platform_pose()[1][:, 2]
    assert np.degrees(np.arccos(n_p[2])) == pytest.approx(31.5, abs=1e-9) and n_p[0] < 0
    # start velocity about the robot's, whose forward speed is v cos(13 deg)
    V_m = plant.x_m[3:6]
    assert np.linalg.norm(plant.x_q[3:6] - V_m) < 0.07


def test_defaults_of_the_disturbances():
    doc = copy.deepcopy(PAPER)
    doc["disturbances"] = {"wind_mps": [1.0, 0.0, 0.0]}
    d = parse_scenario(doc).disturbances
    assert (d.wind_mps, d.gust_std_mps, d.sensor_noise, d.marker_dropout_prob, d.latency_s) == \
        ((1.0, 0.0, 0.0), 0.0, "none", 0.0, 0.0)


def refused(doc, tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    assert str(path) in str(exc.value)
    return str(exc.value)


@pytest.mark.parametrize("edit, key", [
    (lambda d: d["platform"].update(tilt_deg=60.0), "platform.tilt_deg"),
    (lambda d: d["platform"].update(tilt_axis="yaw"), "platform.tilt_axis"),
    (lambda d: d["platform"].update(colour="red"), "platform.colour"),
    (lambda d: d["platform"]["marker"].update(size_m="big"), "platform.marker.size_m"),
    (lambda d: d.pop("seed"), "seed"),
    (lambda d: d.update(seed=1.5), "seed"),
    (lambda d: d["quad"].update(start_relative_m=[0.0, 1.0]), "quad.start_relative_m"),
    (lambda d: d["disturbances"].update(sensor_noise="loud"), "disturbances.sensor_noise"),
    (lambda d: d["disturbances"].update(marker_dropout_prob=1.5), "disturbances.marker_dropout_prob"),
    (lambda d: d["robot"]["trajectory"].append({"v_mps": 9.0, "omega_radps": 0.0, "duration_s": 1.0}),
     "robot.trajectory[1].v_mps"),
    (lambda d: d["robot"]["trajectory"].append({"v_mps": 0.1, "omega": 0.0, "duration_s": 1.0}),
     "robot.trajectory[1].omega"),
    (lambda d: d["robot"].update(trajectory=[]), "robot.trajectory"),
    (lambda d: d["robot"].update(trajectory={"v_mps": 0.1}), "robot.trajectory"),
    (lambda d: d.update(wind=[0, 0, 0]), "wind"),
])
def test_bad_values_are_refused_naming_the_key_and_the_file(tmp_path, edit, key):
    doc = copy.deepcopy(PAPER)
    edit(doc)
    assert f"'{key}'" in refused(doc, tmp_path)


def test_every_error_is_reported_at_once(tmp_path):
    doc = copy.deepcopy(PAPER)
    doc["duration_s"] = -1.0
    doc["ground"]["slope_deg"] = "steep"
    doc["robot"]["trajectory"][0]["duration_s"] = 0.0
    message = refused(doc, tmp_path)
    for key in ("duration_s", "ground.slope_deg", "robot.trajectory[0].duration_s"):
        assert f"'{key}'" in message


def test_unreadable_files_are_scenario_errors(tmp_path):
    with pytest.raises(ScenarioError, match="missing.yaml"):
        load_scenario(tmp_path / "missing.yaml")
    (tmp_path / "broken.yaml").write_text("name: [unclosed\n")
    with pytest.raises(ScenarioError, match="broken.yaml"):
        load_scenario(tmp_path / "broken.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(ScenarioError, match="expected a mapping"):
        load_scenario(tmp_path / "list.yaml")
    assert issubclass(ScenarioError, ValueError)


def test_the_scenario_platform_replaces_the_models(model_params):
    doc = copy.deepcopy(PAPER)
    doc["platform"]["tilt_deg"] = 25.0
    s = parse_scenario(doc)
    p = s.model_params(model_params)
    assert p.platform == s.platform and p.platform.tilt_deg == 25.0
    assert dataclasses.replace(p, platform=model_params.platform) == model_params


def test_robot_input_is_piecewise_constant_and_the_last_segment_holds():
    doc = copy.deepcopy(PAPER)
    doc["robot"]["trajectory"] = [{"v_mps": 0.1, "omega_radps": 0.0, "duration_s": 1.0},
                                  {"v_mps": 0.2, "omega_radps": 0.3, "duration_s": 0.5}]
    s = parse_scenario(doc)
    assert s.robot_input(0.0).tolist() == [0.1, 0.0]
    assert s.robot_input(0.999).tolist() == [0.1, 0.0]
    assert s.robot_input(1.0).tolist() == [0.2, 0.3]  # a segment starts at its start time
    assert s.robot_input(100.0).tolist() == [0.2, 0.3]
    pieces = s.robot_pieces(0.9, 1.6)
    assert [(u.tolist(), pytest.approx(d)) for u, d in pieces] == \
        [([0.1, 0.0], 0.1), ([0.2, 0.3], 0.5), ([0.2, 0.3], 0.1)]
