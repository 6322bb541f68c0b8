"""docs/parameters.md is generated (uav_landing.param_docs) and must not go stale."""

import re

import pytest

from conftest import REPO

from uav_landing import param_docs
from uav_landing.drivers.params import BridgeParams, DriverLimits
from uav_landing.params import (ModelParams, MpcParams, PlatformEstimatorParams, QuadEstimatorParams, SensorParams,
                                SimParams, iter_params)

DOC = REPO / "docs" / "parameters.md"
REGENERATE = "python -m uav_landing.param_docs --write docs/parameters.md"


@pytest.fixture(scope="module")
def generated() -> str:
    return param_docs.generate()


def test_the_committed_file_is_the_generators_output(generated):
    assert DOC.read_text() == generated, f"docs/parameters.md is stale: run {REGENERATE}"


@pytest.mark.parametrize("cls, prefix, section", [
    (ModelParams, "model.", "`/**`: the shared model"),
    (MpcParams, "mpc.", "`nmpc_controller`"),
    (QuadEstimatorParams, "ukf.", "`quad_estimator`"),
    (PlatformEstimatorParams, "ukf.", "`platform_estimator`"),
    (BridgeParams, "bridge.", "`driver_bridge`"),
    (SimParams, "sim.", "`sim_plant`"),
    (SensorParams, "sensors.", "`sim_plant`"),
    (DriverLimits, "limits.", "`sim_plant`"),
])
def test_every_leaf_of_the_schema_has_a_row_in_its_nodes_table(generated, cls, prefix, section):
    body = generated.split(f"\n## {section}\n", 1)[1].split("\n## ", 1)[0]
    names = set(re.findall(r"^\| `([^`]+)` \|", body, re.M))
    missing = [p.name for p in iter_params(cls, prefix) if p.name not in names]
    assert not missing, f"{section} lacks {missing}: run {REGENERATE}"


def test_every_parameter_a_node_declares_is_documented(generated):
    """The nodes' own declare_parameter calls (outside the schema) are read from their source."""
    src = {node: (param_docs.NODE_DIR / f"{node}.py").read_text() for node in param_docs.NODES}
    expected = {
        "sim_plant": {"scenario", "lockstep", "real_time_factor", "start_when_subscribed", "model_latency",
                      "stamp_clock"},
        "nmpc_controller": {"stale_timeout_s", "start_max_input_std", "solve_in_background"},
        "quad_estimator": {"altitude.ground_slope_deg", "publish_rate_hz", "imu_fusion_rate_hz"},
        "platform_estimator": {"max_quad_height_std_m", "use_marker_covariance"},
        "marker_detector": {"debug_image"},
        "flight_recorder": {"output_dir", "storage", "topics"},
        "bag_player": {"bag", "rate", "loop", "publish_clock"},
    }
    for node, names in expected.items():
        rows = {r.name: r for r in param_docs.node_rows(node)}
        for name in names:
            assert re.search(rf"""["']{re.escape(name)}["']""", src[node]), (node, name)
            assert name in rows, (node, name)
        # and every string literal given to a declare_parameter-like call has a row
        for name in re.findall(r"""(?:declare_parameter|\bd)\(\s*["']([\w.]+)["']""", src[node]):
            assert name in rows, f"{node} declares {name!r}, which the generator missed"


def test_read_only_and_live_follow_the_code():
    rows = {r.name: r for r in param_docs.node_rows("nmpc_controller")}
    assert rows["mpc.horizon.K_max"].live == "read-only"  # built into the solvers
    assert rows["mpc.weights.Q_lambda"].live.startswith("live")
    assert rows["stale_timeout_s"].live == "live"
    assert rows["solve_in_background"].live == "read-only"
    bridge = {r.name: r for r in param_docs.node_rows("driver_bridge")}
    assert bridge["bridge.limits.euler_angle_max"].live == "read-only"
    assert bridge["bridge.command_timeout_s"].live == "live"
    sim = {r.name: r for r in param_docs.node_rows("sim_plant")}
    assert sim["scenario"].live == sim["lockstep"].live == sim["sim.rate_hz"].live == "read-only"


def test_defaults_come_from_the_shipped_files_else_the_schema():
    from uav_landing.params import read_ros_yaml

    files = param_docs.shipped_files()
    rows = {r.name: r for r in param_docs.node_rows("nmpc_controller")}
    k_max = read_ros_yaml(files, "nmpc_controller")["mpc"]["horizon"]["K_max"]
    assert rows["mpc.horizon.K_max"].default == str(k_max)
    quad = {r.name: r for r in param_docs.node_rows("quad_estimator")}
    noise = read_ros_yaml(files, "quad_estimator")["ukf"]["process_noise_position"]
    assert quad["ukf.process_noise_position"].default == "[" + ", ".join(map(repr, noise)) + "]"
    sim = {r.name: r for r in param_docs.node_rows("sim_plant")}
    schema_default = DriverLimits.__dataclass_fields__["euler_angle_max"].default  # no file sets it
    assert sim["limits.euler_angle_max"].default == repr(schema_default)
    assert sim["stamp_clock"].range == "`sim`, `wall`"


def test_check_exits_1_with_a_hint_on_a_stale_file(tmp_path, capsys):
    stale = tmp_path / "parameters.md"
    stale.write_text(DOC.read_text().replace("| `mpc.horizon.K_max` |", "| `mpc.horizon.K_maxx` |"))
    assert param_docs.main(["--check", str(stale)]) == 1
    err = capsys.readouterr().err
    assert "K_maxx" in err and "--write" in err
    fresh = tmp_path / "fresh.md"
    assert param_docs.main(["--write", str(fresh)]) == 0
    assert param_docs.main(["--check", str(fresh)]) == 0
