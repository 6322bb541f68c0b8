"""The NMPC lands every shipped scenario in closed loop (perfect state feedback, plant/model mismatch on)."""

import numpy as np
import pytest

from uav_landing.nmpc import NmpcController
from uav_landing.params import load_model_params, load_sim_params
from uav_landing.sim.closed_loop import controller_model, run
from uav_landing.sim.scenario import load_scenario, scenarios_dir

from conftest import CONFIG

SCENARIOS = sorted(p.stem for p in scenarios_dir().glob("*.yaml"))


@pytest.fixture(scope="module")
def flights(mpc_params):
    base = load_model_params(CONFIG / "ardrone_pioneer.yaml")
    sim = load_sim_params([CONFIG / "ardrone_pioneer.yaml", CONFIG / "sim.yaml"])
    results = {}
    for name in SCENARIOS:
        scenario = load_scenario(scenarios_dir() / f"{name}.yaml")
        model = controller_model(scenario, base)
        results[name] = run(scenario, model, sim, NmpcController(model, mpc_params)).metrics()
    return results


def test_all_five_scenarios_are_shipped():
    assert {"paper", "flat_static", "flat_moving", "steep", "turning"} <= set(SCENARIOS)


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENARIOS)
def test_every_shipped_scenario_lands_within_the_bounds(flights, name):
    m = flights[name]
    assert m["outcome"] == "landed", m.get("crash_reason")
    assert m["input_bound_max"] <= 1.0 + 1e-9
    assert m["min_clearance_m"] >= -0.005
    assert m["velocity_error_mps"] <= 0.5
    assert m["attitude_error_deg"] <= 10.0


@pytest.mark.slow
def test_paper_scenario_meets_the_papers_figures(flights, mpc_params):
    """Section IV: a landing within 2.5 s, on target, slow, aligned, the marker kept until the end."""
    m = flights["paper"]
    assert m["landed"]
    assert m["touchdown_time_s"] <= 2.5
    assert m["position_error_m"] <= 0.04
    assert m["velocity_error_mps"] <= 0.2
    assert m["attitude_error_deg"] <= 3.0
    assert m["min_clearance_m"] >= -0.005
    assert m["input_bound_max"] <= 1.0 + 1e-9
    # The paper lost the marker "only in the final steps": here during the flare
    assert m["marker_lost_before_touchdown_s"] <= 0.6
    # K_opt (paper Fig. 9): K_max or one below while far, then down by one per period to touchdown
    K = np.array(m["horizons"])
    K_max = mpc_params.horizon.K_max
    assert np.all(K[:3] >= K_max - 1) and K_max in K[:3]
    drop = len(K) - int(np.argmax(K[::-1] >= K_max - 1))  # after the last period near K_max
    steps = -np.diff(K[drop - 1:])
    assert np.all(steps >= 0) and np.mean(steps == 1) >= 0.75
    assert K[-1] <= 1


@pytest.mark.slow
def test_paper_horizon_yaml_lands_the_paper_scenario_but_loses_the_marker_early(mpc_params):
    """config/paper_horizon.yaml, the paper's K_max = 10: the same figures but the marker's, which
    its plans, too short to see the touchdown from far away, pitch out of the image early."""
    import dataclasses

    from uav_landing.params import load_mpc_params

    mpc = load_mpc_params([CONFIG / "ardrone_pioneer.yaml", CONFIG / "paper_horizon.yaml"])
    mpc = dataclasses.replace(mpc, solver=dataclasses.replace(mpc.solver, jit=False))
    base = load_model_params(CONFIG / "ardrone_pioneer.yaml")
    sim = load_sim_params([CONFIG / "ardrone_pioneer.yaml", CONFIG / "sim.yaml"])
    scenario = load_scenario(scenarios_dir() / "paper.yaml")
    model = controller_model(scenario, base)
    m = run(scenario, model, sim, NmpcController(model, mpc)).metrics()
    assert m["outcome"] == "landed", m.get("crash_reason")
    assert m["touchdown_time_s"] <= 2.5 and m["position_error_m"] <= 0.04
    assert m["input_bound_max"] <= 1.0 + 1e-9 and m["min_clearance_m"] >= -0.005
    assert m["velocity_error_mps"] <= 0.2 and m["attitude_error_deg"] <= 3.0
    assert m["marker_lost_before_touchdown_s"] > 0.9
    assert max(m["horizons"]) == 10


@pytest.mark.slow
def test_a_command_latency_is_flown_out_when_the_controller_knows_it(mpc_params):
    """40 ms from a period's start to its command acting (a drone over WiFi): unaccounted for, the
    flare comes late and the paper scenario lands far harder than the paper's figures (measured:
    0.43 m/s at 10 ms, a crash at 30 ms); with model.latency.command_s set to it (controller_model's
    default: the scenario's own), each plan starts where the drone will be when its first command
    acts, and it lands as gently."""
    import yaml

    from uav_landing.sim.scenario import parse_scenario

    doc = yaml.safe_load((scenarios_dir() / "paper.yaml").read_text())
    doc["disturbances"]["latency_s"] = 0.04
    scenario = parse_scenario(doc, "paper, 40 ms command latency")
    base = load_model_params(CONFIG / "ardrone_pioneer.yaml")
    sim = load_sim_params([CONFIG / "ardrone_pioneer.yaml", CONFIG / "sim.yaml"])

    def fly(latency_error_s):
        model = controller_model(scenario, base, latency_error_s)
        return run(scenario, model, sim, NmpcController(model, mpc_params)).metrics()

    blind = fly(-0.04)  # compensating nothing
    assert not blind["landed"] or blind["velocity_error_mps"] > 0.4
    m = fly(0.0)
    assert m["landed"], m.get("crash_reason")
    assert m["touchdown_time_s"] <= 2.5 and m["position_error_m"] <= 0.04
    # measured 0.23 m/s: the touchdown approaches at mpc.weights.touchdown_speed_mps, 0.19 m/s
    # here without the latency; issue 4's 0.3 m/s is the figure for a drone over WiFi
    assert m["velocity_error_mps"] <= 0.3 and m["attitude_error_deg"] <= 3.0
    assert m["input_bound_max"] <= 1.0 + 1e-9 and m["min_clearance_m"] >= -0.005


@pytest.mark.slow
def test_the_touchdown_survives_a_centimetre_of_clearance_error_the_papers_does_not(mpc_params):
    """Through the node graph the clearance estimate is 0.2-0.9 cm off at the last ticks (docs/user_guide.md,
    "Known limitations"). The paper's J_L brakes the normal speed to zero at the planned contact
    and cuts the motors at K_opt = 0: believed 1 cm closer than it is, the drone falls that
    centimetre (sqrt(2 g cos 31.5 deg 0.01) = 0.41 m/s, measured 0.45). The default touchdown
    approaches at 0.1 m/s with the last command flown on (mpc.horizon.touchdown_hold_s), so the
    same error, and 5 mm the other way, land within issue 4's 0.3 m/s."""
    import dataclasses

    from uav_landing.models import PlatformGeometry
    from uav_landing.sim.feedback import BiasedFeedback

    base = load_model_params(CONFIG / "ardrone_pioneer.yaml")
    sim = load_sim_params([CONFIG / "ardrone_pioneer.yaml", CONFIG / "sim.yaml"])
    scenario = load_scenario(scenarios_dir() / "paper.yaml")
    model = controller_model(scenario, base)
    geometry = PlatformGeometry.from_params(model.platform)
    papers = dataclasses.replace(
        mpc_params, horizon=dataclasses.replace(mpc_params.horizon, touchdown_hold_s=0.0),
        weights=dataclasses.replace(mpc_params.weights, touchdown_speed_mps=0.0, Q_L_normal_acceleration=0.0))

    def fly(mpc, bias_m):
        controller = NmpcController(model, mpc)
        try:
            return run(scenario, model, sim, BiasedFeedback(controller, geometry, bias_m)).metrics()
        finally:
            controller.close()

    for bias_m in (-0.01, 0.005):
        m = fly(mpc_params, bias_m)
        assert m["landed"], (bias_m, m.get("crash_reason"))
        assert m["velocity_error_mps"] <= 0.3, bias_m
        assert m["attitude_error_deg"] <= 4.0 and m["position_error_m"] <= 0.08, bias_m
    m = fly(papers, -0.01)
    assert m["motors_off_time_s"] is not None and m["motors_off_time_s"] < m["touchdown_time_s"]
    assert m["velocity_error_mps"] > 0.38
