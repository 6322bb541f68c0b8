"""How much estimate error the landing survives: ROS-free flights with biased state feedback.

    .venv/bin/python benchmarks/bench_sensitivity.py [--scenario FILE ...] [--params FILE ...]
        [--clearance-cm B ...] [--velocity-mps B ...] [--no-jit]

Each row is one closed-loop flight of uav-landing-sim's plant (model mismatch on) whose controller
sees the true state but for one constant error along the platform's normal
(:class:`uav_landing.sim.feedback.BiasedFeedback`): a clearance bias (+: the drone believed
further from the plane than it is) or a normal-velocity bias (+: believed approaching slower).
Through the node graph the UKFs' clearance is off by 0.5-2 cm in the last periods (docs/user_guide.md, "Known
limitations"); this puts a number on what each centimetre costs. 'gap at cut' is the
true distance of the hull from the plane when the motors stopped ('contact' if the hull had met
the plane first); 'graph ok' checks the graph's acceptance figures (landed, position <= 8 cm,
velocity <= 0.3 m/s, attitude <= 4 deg, clearance >= -5 mm, inputs within their bounds:
``uav_landing.flight_log.meets_graph_acceptance``).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

from uav_landing.flight_log import meets_graph_acceptance
from uav_landing.models import PlatformGeometry
from uav_landing.nmpc import NmpcController
from uav_landing.params import config_dir, load_model_params, load_mpc_params, load_sim_params
from uav_landing.sim.closed_loop import FlightResult, controller_model, run
from uav_landing.sim.feedback import BiasedFeedback
from uav_landing.sim.scenario import ScenarioError, load_scenario, scenarios_dir



def gap_at_cut_mm(result: FlightResult) -> float | None:
    """True clearance (mm) when the motors stopped; None if the hull touched first or they never did."""
    t_off, o = result.motors_off_time_s, result.outcome
    if t_off is None or (o.kind != "timeout" and o.time_s <= t_off):
        return None
    i = int(np.searchsorted(result.steps.t, t_off - 1e-9))
    return float(-result.steps.lambda_p[min(i, len(result.steps.t) - 1)] * 1e3)


def main(argv: list[str] | None = None) -> int:
    cfg = config_dir()
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", type=Path, nargs="+", default=[scenarios_dir() / "paper.yaml"],
                        help="scenario files, or the names of shipped ones (paper, steep, ...)")
    parser.add_argument("--params", type=Path, nargs="+", default=[cfg / "ardrone_pioneer.yaml"])
    parser.add_argument("--sim-params", type=Path, default=cfg / "sim.yaml")
    parser.add_argument("--clearance-cm", type=float, nargs="*", default=[-1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5])
    parser.add_argument("--velocity-mps", type=float, nargs="*", default=[-0.1, -0.05, 0.05, 0.1])
    parser.add_argument("--no-jit", action="store_true", help="interpreted solvers (no compiler)")
    args = parser.parse_args(argv)
    biases = [(c / 100.0, 0.0) for c in args.clearance_cm] + [(0.0, v) for v in args.velocity_mps]
    if not biases:
        parser.error("nothing to fly: give --clearance-cm or --velocity-mps values")
    if not all(np.isfinite(b).all() for b in biases):
        parser.error("biases must be finite")

    scenarios = []
    for path in args.scenario:
        if not path.exists() and path.suffix == "" and (scenarios_dir() / f"{path}.yaml").exists():
            path = scenarios_dir() / f"{path}.yaml"
        try:
            scenarios.append(load_scenario(path))
        except ScenarioError as exc:
            parser.error(str(exc))
    mpc = load_mpc_params(args.params)
    if args.no_jit:
        mpc = dataclasses.replace(mpc, solver=dataclasses.replace(mpc.solver, jit=False))
    sim = load_sim_params([*args.params, args.sim_params])
    header = (f"{'scenario':12s} {'clearance':>9s} {'velocity':>9s}  {'outcome':8s} {'t':>5s} {'pos':>6s} "
              f"{'v':>5s} {'att':>5s}  {'gap at cut':>10s}  graph ok")
    print(header)
    print("-" * len(header))
    for scenario in scenarios:
        # the controller knows the scenario's command latency exactly, as uav-landing-sim's does
        model = controller_model(scenario, load_model_params(args.params, "nmpc_controller"))
        controller = NmpcController(model, mpc)
        geometry = PlatformGeometry.from_params(model.platform)
        try:
            for b_c, b_v in biases:
                result = run(scenario, model, sim, BiasedFeedback(controller, geometry, b_c, b_v))
                m = result.metrics()
                gap = gap_at_cut_mm(result)
                if m["touchdown_time_s"] is None:
                    figures, ok = f"{'-':>5s} {'-':>6s} {'-':>5s} {'-':>5s}", False
                else:
                    figures = (f"{m['touchdown_time_s']:5.2f} {m['position_error_m'] * 100:4.1f}cm "
                               f"{m['velocity_error_mps']:5.2f} {m['attitude_error_deg']:4.1f}°")
                    ok = meets_graph_acceptance(m)
                print(f"{scenario.name:12s} {b_c * 100:+7.1f}cm {b_v:+6.2f}m/s  {m['outcome']:8s} {figures}  "
                      f"{'contact' if gap is None else f'{gap:5.1f} mm':>10s}  {'yes' if ok else 'no'}", flush=True)
        finally:
            controller.close()
    print("clearance +: the controller believes the drone further from the plane than it is; velocity +: "
          "believes it approaching slower. v is the speed relative to the platform at first contact.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
