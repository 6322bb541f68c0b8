"""The whole node graph on a scenario: sim speed, CPU per node, the latency of every hop, a pass line.

    .venv/bin/python benchmarks/bench_graph.py [SCENARIO] [--runs N] [--real-time-factor F]
                                               [--lockstep] [--record] [--params FILE ...] [--seed N]

Runs uav-landing-stack's graph (``run_stack``, the same processes, free-running at 1.0x by
default, as hardware runs) N times and prints, per run and pooled over the runs:

- outcome and touchdown figures (as uav-landing-stack prints them);
- sim speed: sim time over wall time while the drone flies (from the start of the manoeuvre to
  the outcome), against the requested real-time factor;
- CPU per flight second of each process (CPU seconds over the manoeuvre's wall time, start-up
  and hold left out), the hover before it (every stream flowing, nothing solved), and the sum
  of the nodes a real flight runs (everything but sim_plant; the runner stands for the flight
  recorder, and it also deserialises what the summary reads, so the figure is an upper bound);
- the wall-clock latency of each hop, measured where this process receives the messages:
  image -> marker_pose (camera_info carries the image's stamp and arrives with it),
  marker_pose -> the next platform_state, estimate -> the next command (the controller's
  tick), command -> the next /ardrone/cmd_vel (the bridge);
- image -> command in sim time, per marker pose of the flight: from the image's capture stamp
  to the /uav_landing/command that first carries it (the tick after the one that solved with
  the platform_state it updated: a tick sends the previous tick's plan);
- solver time and iterations per period (from /diagnostics).

The pass line holds the figures against the real-time issue's targets: at least 1.0x real time,
image -> command p95 within 1.5 control periods plus the modelled camera latency (its mean and
the jitter's upper half), the real flight's nodes within 0.6 of one core, and the flight within the
node-graph figures (flight_log.meets_graph_acceptance).
"""

from __future__ import annotations

import argparse
import bisect
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

import uav_landing.stack as stack
from uav_landing.flight_log import FLYING, TOPICS, FlightLog, meets_graph_acceptance, summary
from uav_landing.nodes.common import stamp_s
from uav_landing.params import config_dir, load_model_params
from uav_landing.sim.scenario import load_scenario

CORE_BUDGET = 0.6
"""CPU of the nodes a real flight runs, in cores (the issue's target)."""
EXTRA_TOPICS = {"/ardrone/cmd_vel": "geometry_msgs/msg/Twist",
                "/ardrone/front/camera_info": "sensor_msgs/msg/CameraInfo"}


def _stamp(msg) -> float | None:
    h = getattr(msg, "header", None)  # /ardrone/cmd_vel is a bare Twist
    return None if h is None else stamp_s(h.stamp)


class TimedLog(FlightLog):
    """A FlightLog that also notes the wall time (and stamp) each message of interest arrived."""

    topics = {**TOPICS, **EXTRA_TOPICS}
    _KEYS = {"/sim/quad_state": "truth", "/uav_landing/marker_pose": "pose",
             "/uav_landing/platform_state": "platform", "/uav_landing/quad_state": "quad",
             "/uav_landing/command": "command", "/ardrone/cmd_vel": "cmd_vel",
             "/ardrone/front/camera_info": "image"}

    def __init__(self) -> None:
        super().__init__()
        self.wall: dict[str, list[tuple[float, float | None]]] = {k: [] for k in self._KEYS.values()}

    def feed(self, topic, msg) -> None:
        w = time.monotonic()
        super().feed(topic, msg)
        key = self._KEYS.get(topic)
        if key is not None:
            self.wall[key].append((w, _stamp(msg)))


def _pct(v) -> str:
    v = np.asarray(v, dtype=float)
    if not len(v):
        return "-"
    return (f"median {np.median(v) * 1e3:6.1f} ms, p95 {np.percentile(v, 95) * 1e3:6.1f} ms, "
            f"max {np.max(v) * 1e3:6.1f} ms  (n = {len(v)})")


def _next_after(walls: list[float], w: float) -> float | None:
    i = bisect.bisect_right(walls, w)
    return walls[i] if i < len(walls) else None


def analyse(log: TimedLog) -> dict:
    """Sim speed and the hops' latencies over the manoeuvre (first flying command to the outcome)."""
    o = log.outcome or {}
    t0 = float(o.get("start_time_s") or 0.0)
    t_end = t0 + float(o["time"]) if o.get("time") is not None else np.inf
    flying = [c for c in log.commands if c[1] in FLYING]
    t_first = flying[0][0] if flying else t0
    during = lambda s: s is not None and t_first <= s <= t_end  # noqa: E731
    truth = [(w, s) for w, s in log.wall["truth"] if during(s)]
    speed = (truth[-1][1] - truth[0][1]) / (truth[-1][0] - truth[0][0]) if len(truth) > 1 else float("nan")
    image_wall = {s: w for w, s in log.wall["image"]}
    walls = {k: [w for w, _ in v] for k, v in log.wall.items()}
    cmds = log.wall["command"]
    hops: dict[str, list[float]] = {k: [] for k in ("detect", "estimate", "control", "bridge", "total_sim")}
    for w_pose, s_img in log.wall["pose"]:
        if not during(s_img):
            continue
        if s_img in image_wall:
            hops["detect"].append(w_pose - image_wall[s_img])
        w_plat = _next_after(walls["platform"], w_pose)
        if w_plat is None:
            continue
        hops["estimate"].append(w_plat - w_pose)
        k = bisect.bisect_right(walls["command"], w_plat)  # the tick that solves with it
        if k + 1 < len(cmds):  # ... sends its plan one period later
            hops["total_sim"].append(cmds[k + 1][1] - s_img)
    for w_est, s in log.wall["quad"]:
        if during(s):
            w_cmd = _next_after(walls["command"], w_est)
            if w_cmd is not None:
                hops["control"].append(w_cmd - w_est)
    for w_cmd, s in cmds:
        if during(s):
            w_vel = _next_after(walls["cmd_vel"], w_cmd)
            if w_vel is not None:
                hops["bridge"].append(w_vel - w_cmd)
    return {"speed": speed, **hops}


def _targets(model_params) -> tuple[float, str]:
    """The image -> command p95 target [s] and how it is made up."""
    dt = model_params.dt
    latency = getattr(model_params, "latency", None)
    camera = float(getattr(latency, "camera_s", 0.0)) if latency is not None else 0.0
    jitter = 0.0
    try:
        sim = yaml.safe_load((config_dir() / "sim.yaml").read_text())["sim_plant"]["ros__parameters"]["sim"]
        jitter = 0.5 * float(sim["latency"]["camera_jitter_s"])  # centred on the latency: its upper half
    except (KeyError, TypeError, OSError):
        pass  # no jitter modelled
    return 1.5 * dt + camera + jitter, f"1.5 x {dt:g} s + camera {camera:g} s + jitter {jitter:g} s"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default=str(config_dir() / "scenarios" / "paper.yaml"))
    ap.add_argument("--real-time-factor", type=float, default=stack.FREE_RUN_RTF)
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--record", action="store_true", help="record the flight as uav-landing-stack does (the bag is discarded)")
    ap.add_argument("--lockstep", action="store_true", help="sim_plant waits at each period for the controller's tick")
    ap.add_argument("--params", nargs="+", default=[], type=Path, metavar="FILE", help="extra parameter files")
    ap.add_argument("--seed", type=int, help="the scenario's noise seed (default: its own)")
    args = ap.parse_args()
    scenario_path = Path(args.scenario)
    logs: list[TimedLog] = []

    class _Log(TimedLog):
        def __init__(self) -> None:
            super().__init__()
            logs.append(self)

    stack.FlightLog = _Log  # run_stack builds its log by this name
    pooled: dict[str, list[float]] = {}
    passes = 0
    for run in range(args.runs):
        with tempfile.TemporaryDirectory(prefix="bench_graph_") as tmp:
            work = Path(tmp)
            path = scenario_path
            if args.seed is not None:
                path = work / scenario_path.name
                path.write_text(stack._reseeded(scenario_path, args.seed))
            scenario = load_scenario(path)
            params_file = work / "params.yaml"
            stack.write_params(stack.build_params(path, scenario, args.params, args.real_time_factor,
                                                  args.lockstep), params_file)
            model_params = load_model_params(params_file)
            bag = work / "bag" if args.record else None
            metrics, info, _ = stack.run_stack(scenario, model_params, params_file, work, 600.0, bag,
                                               stack.recorded_topics())
        a = analyse(logs[-1])
        target, made_of = _targets(model_params)
        print(f"=== run {run + 1}/{args.runs}: {scenario.name} (seed {scenario.seed}), real-time factor "
              f"{args.real_time_factor:g}, " + ("lockstep on the controller's ticks" if args.lockstep else "free run"))
        print(summary(metrics))
        print(f"sim speed     {a['speed']:.2f} x real time while flying (asked {args.real_time_factor:g})")
        fw = info.get("flight_wall_s") or float("nan")
        fcpu = info.get("flight_cpu_s", {})
        hw = info.get("hold_wall_s") or float("nan")
        hcpu = info.get("hold_cpu_s", {})
        print("CPU / flight s " + ", ".join(f"{k} {v / fw:.2f}" for k, v in fcpu.items())
              + f"  (over {fw:.2f} s of wall time)")
        print("CPU / hover s  " + ", ".join(f"{k} {v / hw:.2f}" for k, v in hcpu.items())
              + f"  (over {hw:.2f} s before the start)")
        nodes = sum(v for k, v in fcpu.items() if k != stack.PLANT) / fw
        runner = info.get("runner_cpu_s", 0.0)
        print(f"real flight's nodes {nodes:.2f} cores while flying (without the runner, which records; "
              f"its {runner:.1f} CPU s cover the whole run)")
        for key, label in (("detect", "image -> marker_pose          (wall)"),
                           ("estimate", "marker_pose -> platform_state (wall)"),
                           ("control", "quad_state -> command         (wall)"),
                           ("bridge", "command -> cmd_vel            (wall)"),
                           ("total_sim", "image -> command              (sim) ")):
            print(f"{label} {_pct(a[key])}")
            pooled.setdefault(key, []).extend(a[key])
        it = np.asarray(logs[-1].iterations, dtype=float)
        if len(it):
            print(f"iterations    per period (chosen candidate) median {np.median(it):.0f}, max {np.max(it):.0f}")
        p95 = float(np.percentile(a["total_sim"], 95)) if a["total_sim"] else float("inf")
        checks = {"landed within the node-graph figures": meets_graph_acceptance(metrics),
                  f"sim at the asked {args.real_time_factor:g}x ({a['speed']:.2f})": a["speed"] >= 0.98 * args.real_time_factor,
                  f"image -> command p95 {p95 * 1e3:.0f} ms <= {target * 1e3:.0f} ms ({made_of})": p95 <= target,
                  f"nodes {nodes:.2f} <= {CORE_BUDGET} core": nodes <= CORE_BUDGET}
        ok = all(checks.values())
        passes += ok
        print(("PASS" if ok else "FAIL") + "  " + "; ".join(("" if v else "NOT ") + k for k, v in checks.items()))
        pooled.setdefault("nodes", []).append(nodes)
        pooled.setdefault("speed", []).append(a["speed"])
    if args.runs > 1:
        print(f"=== {args.runs} runs: {passes} passed")
        print(f"sim speed {min(pooled['speed']):.2f}-{max(pooled['speed']):.2f} x; nodes "
              f"{min(pooled['nodes']):.2f}-{max(pooled['nodes']):.2f} cores")
        for key in ("detect", "estimate", "control", "bridge", "total_sim"):
            print(f"pooled {key:9s} {_pct(pooled[key])}")
    return 0 if passes == args.runs else 1


if __name__ == "__main__":
    raise SystemExit(main())
