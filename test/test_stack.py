"""uav-landing-stack: the generated parameter file, a whole run through the node graph, clean stops."""

import dataclasses
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
import yaml
from rclpy.node import Node

from conftest import CONFIG

from uav_landing.stack import DEFAULT_RTF, main
from uav_landing.sim.scenario import load_scenario

PAPER = CONFIG / "scenarios" / "paper.yaml"
STACK = [sys.executable, "-m", "uav_landing.stack"]


def _no_jit(tmp_path: Path) -> Path:
    path = tmp_path / "no_jit.yaml"
    path.write_text("nmpc_controller:\n  ros__parameters:\n    mpc:\n      solver:\n        jit: false\n")
    return path


def _alive(pids) -> list[str]:
    """The given pids that `ps` still lists (zombies included)."""
    if not pids:
        return []
    out = subprocess.run(["ps", "-ww", "-o", "pid=,stat=,args=", "-p", ",".join(str(p) for p in pids)],
                         capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if line.strip()]


def _children(pid: int) -> dict[int, str]:
    out = subprocess.run(["ps", "-ww", "-eo", "pid=,ppid=,args="], capture_output=True, text=True).stdout
    kids = {}
    for line in out.splitlines():
        parts = line.split(None, 2)
        if len(parts) == 3 and int(parts[1]) == pid:
            kids[int(parts[0])] = parts[2]
    return kids


def test_write_params_is_a_ros_parameter_file_with_the_scenario_platform(tmp_path):
    out = tmp_path / "stack.yaml"
    free = tmp_path / "free.yaml"
    assert main(["--scenario", str(PAPER), "--free-run", "--write-params", str(free)]) == 0
    doc = yaml.safe_load(free.read_text())
    plant = doc["sim_plant"]["ros__parameters"]
    # as hardware runs: the plant never waits for the nodes, and flies the drone's latencies
    assert plant["lockstep"] is False and plant["lockstep_tick_topic"] == "" and plant["real_time_factor"] == 1.0
    assert doc["/**"]["ros__parameters"]["model"]["latency"]["command_s"] > 0.0
    assert "solve_in_background" not in doc.get("nmpc_controller", {}).get("ros__parameters", {})
    assert main(["--scenario", str(PAPER), "--write-params", str(out)]) == 0
    # lockstep: each tick's command flies from the tick on (no latency), and the tick waits for its solve
    doc = yaml.safe_load(out.read_text())
    assert doc["/**"]["ros__parameters"]["model"]["latency"]["command_s"] == 0.0
    assert doc["nmpc_controller"]["ros__parameters"]["solve_in_background"] is False
    platform = load_scenario(PAPER).platform
    context = rclpy.Context()
    rclpy.init(args=["--ros-args", "--params-file", str(out)], context=context)
    try:
        node = Node("nmpc_controller", context=context, automatically_declare_parameters_from_overrides=True)
        assert node.get_parameter("model.platform.tilt_deg").value == pytest.approx(platform.tilt_deg)
        assert node.get_parameter("model.platform.tilt_axis").value == platform.tilt_axis
        assert tuple(node.get_parameter("model.platform.offset_m").value) == pytest.approx(platform.offset_m)
        assert tuple(node.get_parameter("model.platform.size_m").value) == pytest.approx(platform.size_m)
        assert node.get_parameter("model.platform.marker.id").value == platform.marker.id
        assert node.get_parameter("mpc.horizon.K_max").value == 16
        node.destroy_node()
        plant = Node("sim_plant", context=context, automatically_declare_parameters_from_overrides=True)
        assert Path(plant.get_parameter("scenario").value) == PAPER.resolve()
        assert plant.get_parameter("lockstep").value is True  # on the controller's ticks
        assert plant.get_parameter("lockstep_tick_topic").value == "uav_landing/bridge_tick"
        assert plant.get_parameter("real_time_factor").value == DEFAULT_RTF
        assert Node("quad_estimator", context=context, automatically_declare_parameters_from_overrides=True
                    ).get_parameter("altitude.ground_slope_deg").value == pytest.approx(13.0)  # the paper's ramp
        assert plant.get_parameter("sensors.imu_rate_hz").value == 100.0  # estimators.yaml merged
        plant.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_bad_input_exits_2(tmp_path, capsys):
    assert main(["--scenario", str(tmp_path / "missing.yaml")]) == 2
    # an estimator's value out of its range: refused before any node starts, naming node and key
    ukf = tmp_path / "ukf.yaml"
    ukf.write_text("platform_estimator:\n  ros__parameters:\n    ukf:\n      altitude_std_m: -1.0\n")
    capsys.readouterr()
    assert main(["--scenario", str(PAPER), "--params", str(ukf), "--no-record", "--out", str(tmp_path / "u")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("uav-landing-stack: error: platform_estimator:") and "'ukf.altitude_std_m': -1.0" in err
    assert str(ukf) in err and not (tmp_path / "u").exists()
    bad = tmp_path / "bad.yaml"
    bad.write_text("nmpc_controller:\n  ros__parameters:\n    mpc:\n      horizon:\n        K_max: -3\n")
    assert main(["--scenario", str(PAPER), "--params", str(bad), "--write-params", str(tmp_path / "x.yaml")]) == 2
    assert main(["--scenario", str(PAPER), "--record-topics", "/no/such/topic", "--out", str(tmp_path / "r")]) == 2
    assert main(["--scenario", str(PAPER), "--seed", "-1", "--out", str(tmp_path / "s")]) == 2
    assert main(["--scenario", str(PAPER), "--seed", "3", "--write-params", str(tmp_path / "y.yaml")]) == 2
    assert not (tmp_path / "y.yaml").exists()


@pytest.mark.slow
def test_paper_run_through_the_graph_lands_and_leaves_no_process(tmp_path):
    # the JSON goes into the --out directory that the run creates, as in make demo on a fresh clone
    out = tmp_path / "flight" / "run.json"
    proc = subprocess.run([*STACK, "--scenario", str(PAPER), "--params", str(_no_jit(tmp_path)),
                           "--json", str(out), "--timeout", "90", "--out", str(tmp_path / "flight")],
                          capture_output=True, text=True, timeout=150)
    assert proc.returncode in (0, 1), proc.stderr
    m = json.loads(out.read_text())
    # Landed, on target, never through the platform, within the bounds (issue 4's figures). The
    # touchdown speed and attitude are not asserted: paper.yaml's own noise seed met them in 14
    # of 14 flights, other seeds in about 2 of 3, at margins of a few cm/s and tenths of a degree
    # (docs/user_guide.md, known limitations), too close to bet a test on.
    assert m["outcome"] == "landed", (m.get("failure"), m.get("crash_reason"), proc.stdout, proc.stderr)
    assert proc.returncode == 0
    assert m["position_error_m"] <= 0.08 and m["min_clearance_m"] >= -0.005 and m["input_bound_max"] <= 1.0
    assert m["touchdown_time_s"] is not None and m["horizons"] and m["input_bound_max"] is not None
    assert m["estimator"]["quad_position_rms_m"] is not None
    pids = list(m["run"]["pids"].values())
    assert len(pids) == 6
    assert _alive(pids) == []
    assert "outcome" in proc.stdout
    # the flight is on disk: a bag, and a report whose summary is the printed one
    live = {k: v for k, v in m.items() if k != "run"}
    assert json.loads((tmp_path / "flight" / "report" / "summary.json").read_text()) == live
    assert (tmp_path / "flight" / "report" / "inputs.png").stat().st_size > 10_000
    # the bag holds the flight from the plant's first message (its start waits for the recorder)
    from uav_landing.bag import reader

    _, msgtype, _, raw = next(iter(reader.read_messages(tmp_path / "flight" / "bag", ["/clock"])))
    first = reader.deserialize(msgtype, raw).clock
    assert (first.sec, first.nanosec) == (0, 0)
    from uav_landing.report import main as report_main

    assert report_main([str(tmp_path / "flight" / "bag"), "-o", str(tmp_path / "again")]) == 0
    assert json.loads((tmp_path / "again" / "summary.json").read_text()) == live
    # replaying the bag through the estimators gives back what they estimated in flight
    from uav_landing.replay import main as replay_main

    assert replay_main([str(tmp_path / "flight" / "bag"), "--json", str(tmp_path / "replay.json")]) == 0
    r = json.loads((tmp_path / "replay.json").read_text())
    assert r["replay"]["lost_in_handover"] == 0 and r["replay"]["controller_started"]
    # the replayed controller flew the manoeuvre: a command for all but at most the last tick
    assert r["commands"]["compared"] >= r["commands"]["recorded"] - 1 >= 10
    assert r["quad"]["replayed_vs_recorded_position_rms_m"] < 0.02  # the same filter on the same inputs, within the altimeter noise
    assert r["quad"]["replayed_vs_truth_position_rms_m"] < 0.05
    assert r["platform"]["replayed_vs_truth_position_rms_m"] < 0.1
    assert r["commands"]["compared"] >= 0.6 * r["commands"]["recorded"] > 0
    # the clearance the touchdown hinges on: a tick every 0.08 s of the last 0.6 s, and the
    # replayed filters' figure within the spread of replays of recorded flights (0.25 cm)
    c = r["clearance"]
    assert c["recorded"]["ticks"] >= 6 and c["replayed"]["ticks"] >= 6
    assert c["recorded"]["rms_m"] < 0.03 and abs(c["replayed"]["rms_m"] - c["recorded"]["rms_m"]) < 0.005
    # --params reaches the replayed nodes: the estimators told the platform sits 10 cm higher on
    # the robot put the robot lower, where the marker poses place the platform as before
    moved = tmp_path / "platform_up.yaml"
    offset = load_scenario(CONFIG / "scenarios" / "paper.yaml").platform.offset_m
    moved.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"model": {"platform": {
        "offset_m": [float(offset[0]), float(offset[1]), float(offset[2]) + 0.1]}}}}}))
    assert replay_main([str(tmp_path / "flight" / "bag"), "--no-controller", "--params", str(moved),
                        "--json", str(tmp_path / "moved.json")]) == 0
    moved_r = json.loads((tmp_path / "moved.json").read_text())
    assert moved_r["replay"]["params_files"] == [str(moved)]
    assert moved_r["platform"]["replayed_vs_recorded_position_rms_m"] > 0.05
    assert moved_r["quad"]["replayed_vs_recorded_position_rms_m"] < 0.02


@pytest.mark.slow
def test_flat_moving_through_the_graph_lands_within_issue_4s_figures(tmp_path):
    out = tmp_path / "run.json"
    scenario = CONFIG / "scenarios" / "flat_moving.yaml"
    proc = subprocess.run([*STACK, "--scenario", str(scenario), "--params", str(_no_jit(tmp_path)), "--seed", "7",
                           "--json", str(out), "--timeout", "90", "--no-record", "--out", str(tmp_path / "flight")],
                          capture_output=True, text=True, timeout=150)
    # --seed: the scenario flown, with that seed and nothing else changed, is kept beside the report
    flown = load_scenario(tmp_path / "flight" / "flat_moving.yaml")
    assert flown.seed == 7 and flown == dataclasses.replace(load_scenario(scenario), seed=7)
    m = json.loads(out.read_text())
    assert m["run"]["seed"] == 7
    assert m["outcome"] == "landed" and proc.returncode == 0, (m.get("failure"), proc.stdout, proc.stderr)
    assert m["position_error_m"] <= 0.08 and m["velocity_error_mps"] <= 0.3 and m["attitude_error_deg"] <= 4.0
    assert m["min_clearance_m"] >= -0.005 and m["input_bound_max"] <= 1.0


@pytest.mark.slow
def test_the_graph_flies_on_the_wall_clock_without_clock(tmp_path):
    """Hardware time: sim_plant stamps the wall clock and publishes no /clock, the nodes run with
    use_sim_time false, free-running with the drone's latencies, and nothing waits for anything:
    the estimates flow with wall-clock stamps, the controller accepts ~/start and flies, and no
    node dies. Whether it lands at real time on two cores is the benchmark's to say
    (docs/benchmarks.md): a plant that falls behind the wall clock stamps its sensors late, the
    controller then hovers on stale estimates and the held drone never reaches an outcome."""
    out = tmp_path / "run.json"
    t0 = time.time()
    proc = subprocess.run([*STACK, "--scenario", str(PAPER), "--params", str(_no_jit(tmp_path)), "--wall-clock",
                           "--json", str(out), "--timeout", "60", "--no-record", "--out", str(tmp_path / "flight")],
                          capture_output=True, text=True, timeout=150)
    assert proc.returncode in (0, 1, 3), proc.stderr  # 3: the held drone aborted and landed safely
    m = json.loads(out.read_text())
    # no node died on the way ("node died: ..."); how each exits on the stop is the SIGINT test's
    assert m["failure"] in (None, "timed out waiting for /sim/outcome"), (m.get("failure"), proc.stderr)
    run = m["run"]
    # the stamps are the wall clock's: the manoeuvre started within this test, on them
    assert t0 < run["started_at_sim_s"] < time.time()
    received = run["received"]
    assert received["quad_state"] > 50 and received["platform_state"] > 10 and received["command"] > 10


@pytest.mark.slow
def test_sigint_stops_every_node(tmp_path):
    proc = subprocess.Popen([*STACK, "--scenario", str(PAPER), "--params", str(_no_jit(tmp_path)),
                             "--timeout", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen: dict[int, str] = {}
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not any("sim_plant" in a for a in seen.values()):
            seen.update(_children(proc.pid))
            time.sleep(0.2)
        assert any("nmpc_controller" in a for a in seen.values()), seen
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode in (0, 1)
    assert _alive(seen) == []
