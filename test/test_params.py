"""The parameter schema: shipped files load with the paper's values; bad values are refused by name."""

import math
from pathlib import Path

import pytest
import yaml

from uav_landing.params import (ModelParams, ParameterError, iter_params, load_horizon_params,
                                load_model_params, load_sim_params, read_ros_yaml)

from conftest import CONFIG

SHIPPED = CONFIG / "ardrone_pioneer.yaml"


def test_shipped_file_holds_the_papers_values(model_params):
    p = model_params
    h = load_horizon_params(SHIPPED)
    assert (h.K_max, p.dt) == (16, 0.08)
    b = p.input_bounds
    assert (b.zdot_B, b.phi_B, b.theta_B, b.r_B, b.mu) == (1.0, 0.35, 0.35, pytest.approx(math.pi / 2), 8)
    se = p.superellipsoid
    assert (se.nu, se.a, se.b, se.c) == (2, 0.25, 0.25, 0.075)
    assert p.platform.size_m == (1.0, 0.7)
    c = p.camera
    assert (c.width, c.height, c.fx, c.fy, c.cx, c.cy) == (640, 360, 569.9, 568.0, 331.4, 135.9)
    assert c.offset_m[0] == 0.21
    assert 0.38 <= p.quadrotor.mass <= 0.45
    # damping of the attitude loop near 0.4 (docs/design.md section 5)
    g = p.low_level
    assert g.K_q / (2 * math.sqrt(g.K_theta)) == pytest.approx(0.4, abs=0.02)


def test_sim_file_loads_on_top_of_the_model_file():
    s = load_sim_params([SHIPPED, CONFIG / "sim.yaml"])
    assert s.rate_hz >= 500 and s.mismatch.mass_scale != 1.0
    assert s.touchdown.max_speed_mps == 0.75 and s.touchdown.max_tilt_deg == 10.0


def test_every_shipped_file_is_in_ros2_format():
    for path in CONFIG.glob("*.yaml"):
        doc = yaml.safe_load(path.read_text())
        assert doc and all("ros__parameters" in body for body in doc.values()), path


def test_every_parameter_has_a_unit_and_a_description():
    infos = list(iter_params(ModelParams, "model."))
    assert len(infos) > 30
    for info in infos:
        assert info.unit and info.desc, info.name
        assert info.choices or info.lo is not None or info.type is bool, info.name


def edited(tmp_path, edit):
    doc = yaml.safe_load(SHIPPED.read_text())
    edit(doc["/**"]["ros__parameters"]["model"])
    path = tmp_path / "edited.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.parametrize("edit, name, reason", [
    (lambda m: m["quadrotor"].update(mass=-0.4), "model.quadrotor.mass", "outside"),
    (lambda m: m["quadrotor"].update(mass="heavy"), "model.quadrotor.mass", "expected a number"),
    (lambda m: m["quadrotor"].update(mass=float("nan")), "model.quadrotor.mass", "finite"),
    (lambda m: m["low_level"].pop("K_q"), "model.low_level.K_q", "missing"),
    (lambda m: m["camera"].update(offset_m=[0.21, 0.0]), "model.camera.offset_m", "expected 3 values"),
    (lambda m: m["camera"].update(width=640.5), "model.camera.width", "expected an integer"),
    (lambda m: m.update(integrator="rk7"), "model.integrator", "not one of euler, rk2, rk4"),
    (lambda m: m["platform"].update(tilt_axis="yaw"), "model.platform.tilt_axis", "not one of"),
    (lambda m: m["platform"]["marker"].update(dictionary="DICT_9X9"), "model.platform.marker.dictionary", "not one of"),
    (lambda m: m["superellipsoid"].update(radius=1.0), "model.superellipsoid.radius", "unknown"),
    (lambda m: m["input_bounds"].update(theta_B=True), "model.input_bounds.theta_B", "expected a number"),
])
def test_invalid_values_are_refused_naming_the_parameter(tmp_path, edit, name, reason):
    with pytest.raises(ParameterError) as err:
        load_model_params(edited(tmp_path, edit))
    message = str(err.value)
    assert f"'{name}'" in message and reason in message
    assert "edited.yaml" in message


def test_all_errors_are_reported_at_once(tmp_path):
    def edit(m):
        m["quadrotor"]["mass"] = 0
        m["low_level"]["K_theta"] = 1e6
    with pytest.raises(ParameterError) as err:
        load_model_params(edited(tmp_path, edit))
    assert "model.quadrotor.mass" in str(err.value) and "model.low_level.K_theta" in str(err.value)


def test_relations_between_parameters_are_checked(tmp_path):
    doc = yaml.safe_load(SHIPPED.read_text())
    doc["nmpc_controller"]["ros__parameters"]["mpc"]["horizon"]["K_init"] = 20
    path = tmp_path / "h.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ParameterError, match="'mpc.horizon.K_init': 20 exceeds mpc.horizon.K_max = 16"):
        load_horizon_params(path)


def test_node_sections_override_the_wildcard_section(tmp_path):
    path = tmp_path / "two.yaml"
    path.write_text(yaml.safe_dump({
        "/**": {"ros__parameters": {"a": {"b": 1, "c": 2}}},
        "nmpc_controller": {"ros__parameters": {"a": {"c": 3}}},
    }))
    assert read_ros_yaml(path, "nmpc_controller") == {"a": {"b": 1, "c": 3}}
    assert read_ros_yaml(path, "other") == {"a": {"b": 1, "c": 2}}


def test_unreadable_or_malformed_files_get_a_clear_error(tmp_path):
    with pytest.raises(ParameterError, match="cannot read parameter file"):
        load_model_params(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("model:\n  quadrotor: {mass: 0.4}\n")
    with pytest.raises(ParameterError, match="section 'model' has no 'ros__parameters'"):
        load_model_params(bad)


def test_a_flight_recorded_before_the_model_had_latencies_still_loads():
    """A bag's parameter file from before model.latency: the controller's own command latency
    becomes the model's, the sensors' none (what that flight flew), and the model loads."""
    from uav_landing.params import upgrade_recorded_parameters

    doc = yaml.safe_load((CONFIG / "ardrone_pioneer.yaml").read_text())
    del doc["/**"]["ros__parameters"]["model"]["latency"]
    doc["nmpc_controller"]["ros__parameters"]["mpc"]["horizon"]["command_latency_s"] = 0.015
    old = yaml.safe_dump(doc)
    with pytest.raises(ParameterError, match="model.latency.command_s"):
        load_model_params(_written(old))
    new = upgrade_recorded_parameters(old)
    model = load_model_params(_written(new))
    assert model.latency.command_s == 0.015 and model.latency.camera_s == 0.0 and model.latency.imu_s == 0.0
    assert "command_latency_s" not in yaml.safe_load(new)["nmpc_controller"]["ros__parameters"]["mpc"]["horizon"]
    assert upgrade_recorded_parameters(new) == new  # today's layout comes back as it is
    assert upgrade_recorded_parameters("not: [yaml") == "not: [yaml"


def _written(text):
    import tempfile

    path = Path(tempfile.mkdtemp()) / "params.yaml"
    path.write_text(text)
    return path
