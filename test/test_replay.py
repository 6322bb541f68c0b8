"""uav-landing-replay's parameters: the flight's own, with --params files merged over them and
checked before any node exists. (The replay itself runs on a real bag in test_stack.py.)"""

import pytest
import yaml

from conftest import CONFIG

from uav_landing.params import merge_parameter_files
from uav_landing.replay import ReplayError, main, replay_params


@pytest.fixture
def flight_yaml() -> str:
    """What a flight's bag holds as params_yaml: the shipped files, merged as the stack does."""
    doc = merge_parameter_files({}, [CONFIG / "ardrone_pioneer.yaml", CONFIG / "estimators.yaml"])
    return yaml.safe_dump(doc, sort_keys=False)


def _write(tmp_path, name: str, doc: dict):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc))
    return path


def test_params_files_merge_over_the_flights_key_by_key_and_the_last_file_wins(tmp_path, flight_yaml):
    first = _write(tmp_path, "a.yaml", {"quad_estimator": {"ros__parameters": {"ukf": {
        "altitude_std_m": 0.05, "altitude_gate_sigma": 6.0}}}})
    second = _write(tmp_path, "b.yaml", {"quad_estimator": {"ros__parameters": {"ukf": {"altitude_std_m": 0.04}}},
                                         "/**": {"ros__parameters": {"model": {"platform": {"tilt_deg": 20.0}}}}})
    merged = yaml.safe_load(replay_params(flight_yaml, [first, second]))
    ukf = merged["quad_estimator"]["ros__parameters"]["ukf"]
    flown = yaml.safe_load(flight_yaml)["quad_estimator"]["ros__parameters"]["ukf"]
    assert ukf["altitude_std_m"] == 0.04 and ukf["altitude_gate_sigma"] == 6.0
    # the keys no file names stay the flight's, down to the leaves of the same group
    assert {k: v for k, v in ukf.items() if k not in ("altitude_std_m", "altitude_gate_sigma")} == \
        {k: v for k, v in flown.items() if k not in ("altitude_std_m", "altitude_gate_sigma")}
    platform = merged["/**"]["ros__parameters"]["model"]["platform"]
    assert platform["tilt_deg"] == 20.0 and platform["size_m"] == [1.0, 0.7]
    assert yaml.safe_load(replay_params(flight_yaml)) == yaml.safe_load(flight_yaml)


def test_a_bad_params_file_is_refused_with_the_file_or_the_value_named(tmp_path, flight_yaml):
    bad = _write(tmp_path, "bad.yaml", {"platform_estimator": {"ros__parameters": {"ukf": {"altitude_std_m": -1.0}}}})
    with pytest.raises(ReplayError, match=r"(?s)--params .*bad\.yaml.*ukf\.altitude_std_m.*-1\.0 is outside"):
        replay_params(flight_yaml, [bad])
    (tmp_path / "broken.yaml").write_text("quad_estimator: [1, 2\n")
    with pytest.raises(ReplayError, match=r"cannot read parameter file .*broken\.yaml"):
        replay_params(flight_yaml, [tmp_path / "broken.yaml"])
    with pytest.raises(ReplayError, match=r"section 'nmpc_controller' has no 'ros__parameters'"):
        replay_params(flight_yaml, [_write(tmp_path, "flat.yaml", {"nmpc_controller": {"mpc": {}}})])
    with pytest.raises(ReplayError, match=r"cannot read parameter file .*missing\.yaml"):
        replay_params(flight_yaml, [tmp_path / "missing.yaml"])


def test_the_command_line_says_why_and_exits_2_on_a_bad_params_file(tmp_path, flight_yaml, capsys):
    import types

    bag = tmp_path / "bag"
    bag.mkdir()
    reader = types.SimpleNamespace(
        bag_info=lambda _b: {"custom_data": {"params_yaml": flight_yaml}, "topics": {}},
        BagError=OSError)
    bad = _write(tmp_path, "bad.yaml", {"nmpc_controller": {"ros__parameters": {"mpc": {"horizon": {"K_max": 0}}}}})
    assert main([str(bag), "--params", str(bad)], reader=reader) == 2
    err = capsys.readouterr().err
    assert err.startswith("uav-landing-replay: error:") and "K_max" in err and err.count("\n") == 1
