"""The whole node graph on a scenario: sim speed, CPU per node and image-to-command latency.

    .venv/bin/python benchmarks/bench_graph.py [SCENARIO] [--real-time-factor F] [--runs N] [--record]

Runs uav-landing-stack's graph (``run_stack``, the same processes) N times (default 1) and
prints, per run:

- outcome and touchdown figures (as uav-landing-stack prints them);
- sim speed: sim time over wall time while the drone flies (from the start of the manoeuvre to
  the outcome), against the requested real-time factor;
- CPU seconds of each node and of the runner over the whole run (start-up included), and per
  second of sim time; ``--record`` records the flight as uav-landing-stack does, so the two
  runs' figures give recording's cost;
- image-to-command latency, per marker pose of the flight: from the camera image's stamp to the
  /uav_landing/command that first carries it. The chain: marker_detector -> marker_pose (its
  wall-clock delay, measured at this process), platform_estimator -> the next platform_state,
  then the next controller tick solves with it and its u_q(1) is sent one period later (the
  command of a tick is the previous tick's plan, DESIGN.md section 5). In sim time that is
  what the controller lives with; the wall-clock delays are those of this machine.
"""

from __future__ import annotations

import argparse
import bisect
import tempfile
import time
from pathlib import Path

import numpy as np

import uav_landing.stack as stack
from uav_landing.flight_log import FLYING, FlightLog, summary
from uav_landing.params import config_dir, load_model_params
from uav_landing.sim.scenario import load_scenario


class TimedLog(FlightLog):
    """A FlightLog that also notes the wall time each message of interest arrived."""

    def __init__(self) -> None:
        super().__init__()
        self.wall: dict[str, list[tuple[float, float]]] = {k: [] for k in
                                                           ("truth", "pose", "platform", "command")}
        self._map = {"/sim/quad_state": "truth", "/uav_landing/marker_pose": "pose",
                     "/uav_landing/platform_state": "platform", "/uav_landing/command": "command"}

    def feed(self, topic, msg) -> None:
        w = time.monotonic()
        super().feed(topic, msg)
        key = self._map.get(topic)
        if key is not None:
            s = msg.header.stamp
            self.wall[key].append((w, s.sec + 1e-9 * s.nanosec))


def _pct(v) -> str:
    v = np.asarray(v, dtype=float)
    if not len(v):
        return "-"
    return f"median {np.median(v) * 1e3:6.1f} ms, p95 {np.percentile(v, 95) * 1e3:6.1f} ms, max {np.max(v) * 1e3:6.1f} ms"


def analyse(log: TimedLog, dt: float) -> dict:
    o = log.outcome or {}
    t0 = float(o.get("start_time_s") or 0.0)
    t_end = t0 + float(o["time"]) if o.get("time") is not None else None
    flying = [c for c in log.commands if c[1] in FLYING]
    t_first = flying[0][0] if flying else t0
    truth = log.wall["truth"]
    tw = [(w, s) for w, s in truth if t_first <= s <= (t_end or np.inf)]
    speed = (tw[-1][1] - tw[0][1]) / (tw[-1][0] - tw[0][0]) if len(tw) > 1 else float("nan")
    truth_s = [s for _, s in truth]

    def wall_at(sim_t: float) -> float | None:
        i = bisect.bisect_left(truth_s, sim_t)
        return truth[i][0] if i < len(truth) else None

    plat_w = [w for w, _ in log.wall["platform"]]
    cmds = [(w, s) for w, s in log.wall["command"]]
    cmd_w = [w for w, _ in cmds]
    detect, estimate, total_sim, total_wall = [], [], [], []
    for w_pose, s_img in log.wall["pose"]:
        if not (t_first <= s_img <= (t_end or np.inf)):
            continue
        w_img = wall_at(s_img)
        if w_img is None:
            continue
        detect.append(w_pose - w_img)
        i = bisect.bisect_right(plat_w, w_pose)
        if i >= len(plat_w):
            continue
        estimate.append(plat_w[i] - w_pose)
        k = bisect.bisect_right(cmd_w, plat_w[i])  # the tick that solves with it
        if k + 1 >= len(cmds):
            continue
        w_cmd, s_cmd = cmds[k + 1]  # ... and sends its plan one period later
        total_sim.append(s_cmd - s_img)
        total_wall.append(w_cmd - w_img)
    return {"speed": speed, "detect": detect, "estimate": estimate, "total_sim": total_sim,
            "total_wall": total_wall, "flight_wall_s": (tw[-1][0] - tw[0][0]) if len(tw) > 1 else None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default=str(config_dir() / "scenarios" / "paper.yaml"))
    ap.add_argument("--real-time-factor", type=float, default=stack.DEFAULT_RTF)
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--record", action="store_true", help="record the flight as uav-landing-stack does (the bag is discarded)")
    ap.add_argument("--free-run", action="store_true", help="sim_plant free-running, not on the controller's ticks")
    args = ap.parse_args()
    scenario_path = Path(args.scenario)
    scenario = load_scenario(scenario_path)
    logs: list[TimedLog] = []

    class _Log(TimedLog):
        def __init__(self) -> None:
            super().__init__()
            logs.append(self)

    stack.FlightLog = _Log  # run_stack builds its log by this name
    for run in range(args.runs):
        with tempfile.TemporaryDirectory(prefix="bench_graph_") as tmp:
            work = Path(tmp)
            params_file = work / "params.yaml"
            stack.write_params(stack.build_params(scenario_path, scenario, (), args.real_time_factor,
                                                                  not args.free_run), params_file)
            model_params = load_model_params(params_file)
            bag = work / "bag" if args.record else None
            metrics, info, _ = stack.run_stack(scenario, model_params, params_file, work, 300.0, bag,
                                               stack.recorded_topics())
        a = analyse(logs[-1], model_params.dt)
        print(f"=== run {run + 1}/{args.runs}: {scenario.name}, real-time factor {args.real_time_factor:g}"
              + (", free run" if args.free_run else ", lockstep on the controller's ticks"))
        print(summary(metrics))
        print(f"sim speed     {a['speed']:.2f} x real time while flying (asked {args.real_time_factor:g})")
        cpu = info.get("cpu_s", {})
        total = sum(cpu.values()) + info["runner_cpu_s"]
        print("CPU [s]       " + ", ".join(f"{k} {v:.2f}" for k, v in cpu.items())
              + f", runner {info['runner_cpu_s']:.2f}  (sum {total:.1f} s over {info['wall_s']:.1f} s wall, "
              f"start-up included{'; recording' if args.record else ''})")
        sim_s = (logs[-1].now() or 1.0)
        print(f"CPU per sim s {total / sim_s:.2f} (nodes and runner, {sim_s:.2f} s of sim time)"
              + (f"; bag {info['bag']['messages']} messages" if args.record else ""))
        print(f"image -> marker_pose        (wall) {_pct(a['detect'])}")
        print(f"marker_pose -> platform_state (wall) {_pct(a['estimate'])}")
        print(f"image -> command            (sim)  {_pct(a['total_sim'])}  (n = {len(a['total_sim'])})")
        print(f"image -> command            (wall) {_pct(a['total_wall'])}")


if __name__ == "__main__":
    main()
