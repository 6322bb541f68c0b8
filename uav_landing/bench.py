"""``uav-landing-bench``: the paper's scenario in closed loop, once per NLP backend, side by side.

    uav-landing-bench [--scenario FILE] [--backends fatrop ipopt] [--params FILE ...] [--no-jit]
                      [--threads N] [--repeat N]

Every backend solves the same formulation (same weights, constraints, horizons, warm starts)
in the same process. Per backend it prints the control-period time (all candidate horizons
together: median, p95, max), the NLP iterations per period, the cold solve that happens while
hovering before the manoeuvre, the outcome, and the ratio of its median to IPOPT's.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from uav_landing.control import ControlOutput
from uav_landing.nmpc import NmpcController, blasfeo
from uav_landing.params import config_dir, load_model_params, load_mpc_params, load_sim_params
from uav_landing.sim.closed_loop import controller_model, run
from uav_landing.sim.scenario import load_scenario


class _Recorder:
    """Passes a controller through, keeping every output and timing the reset."""

    def __init__(self, controller: NmpcController):
        self.inner = controller
        self.dt = controller.dt
        self.outputs: list[ControlOutput] = []
        self.reset_ms = 0.0

    def reset(self, *args: np.ndarray) -> None:
        t0 = time.perf_counter()
        self.inner.reset(*args)
        self.reset_ms = (time.perf_counter() - t0) * 1e3

    def step(self, *args: np.ndarray) -> ControlOutput:
        out = self.inner.step(*args)
        self.outputs.append(out)
        return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="uav-landing-bench", description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", type=Path, default=config_dir() / "scenarios" / "paper.yaml")
    parser.add_argument("--backends", nargs="+", default=["fatrop", "ipopt"], choices=["fatrop", "ipopt"])
    parser.add_argument("--params", nargs="+", type=Path, default=[config_dir() / "ardrone_pioneer.yaml"])
    parser.add_argument("--sim-params", type=Path, default=config_dir() / "sim.yaml")
    parser.add_argument("--no-jit", action="store_true", help="interpreted solvers (no compiler)")
    parser.add_argument("--repeat", type=int, default=3, metavar="N",
                        help="fly the scenario N times per backend and pool the periods (default 3)")
    parser.add_argument("--threads", type=int, metavar="N",
                        help="solve a period's candidates on N threads (default: mpc.solver.threads)")
    args = parser.parse_args(argv)

    scenario = load_scenario(args.scenario)
    model = controller_model(scenario, load_model_params(args.params, "nmpc_controller"))
    mpc = load_mpc_params(args.params)
    if args.no_jit:
        mpc = dataclasses.replace(mpc, solver=dataclasses.replace(mpc.solver, jit=False))
    if args.repeat < 1:
        parser.error(f"--repeat must be >= 1, got {args.repeat}")
    if args.threads is not None:
        if args.threads < 1:
            parser.error(f"--threads must be >= 1, got {args.threads}")
        mpc = dataclasses.replace(mpc, solver=dataclasses.replace(mpc.solver, threads=args.threads))
    sim = load_sim_params([*args.params, args.sim_params])

    rows = []
    for backend in args.backends:
        t0 = time.perf_counter()
        controller = NmpcController(model, mpc, backend=backend)
        build_s = time.perf_counter() - t0
        rec = _Recorder(controller)
        reset_ms = []
        for _ in range(args.repeat):  # the same flight each time: more periods, steadier figures
            metrics = run(scenario, model, sim, rec).metrics()
            reset_ms.append(rec.reset_ms)
        controller.close()
        # the periods that searched the horizon: not those after K_opt = 0 (the touchdown hold)
        ms = np.array([o.solve_ms for o in rec.outputs if o.K_opt > 0 or o.candidates])
        its = np.array([o.iterations_total for o in rec.outputs])
        rows.append((backend, ms, its, float(np.median(reset_ms)), build_s, metrics))

    ref = next((np.median(r[1]) for r in rows if r[0] == "ipopt"), None)
    try:
        linalg = f", {blasfeo.describe()}"
    except (blasfeo.BlasfeoError, OSError):
        linalg = ""
    jit = "interpreted" if args.no_jit or not mpc.solver.jit else "compiled (cached)"
    print(f"scenario {scenario.name}: {len(rows[0][1])} control periods ({args.repeat} flights), candidates K_mean +- "
          f"{mpc.horizon.search_radius}, K_max {mpc.horizon.K_max}, {jit}, "
          f"{mpc.constraints.input_constraint} input bound, {mpc.solver.threads} solver thread(s){linalg}")
    header = (f"{'backend':8s} {'median':>7s} {'p95':>7s} {'max':>7s}  {'iter/period':>11s}  "
              f"{'cold solve':>10s}  {'build':>6s}  {'outcome':18s} {'vs ipopt':>8s}")
    print(header)
    print("-" * len(header))
    for backend, ms, its, reset_ms, build_s, m in rows:
        ratio = f"{ref / np.median(ms):.1f}x" if ref else "-"
        outcome = f"{m['outcome']} {m['touchdown_time_s'] or 0:.2f} s"
        print(f"{backend:8s} {np.median(ms):5.1f}ms {np.percentile(ms, 95):5.1f}ms {ms.max():5.1f}ms  "
              f"{np.median(its):5.0f} ({its.max():3.0f})  {reset_ms:8.0f}ms  {build_s:5.1f}s  "
              f"{outcome:18s} {ratio:>8s}")
    print("times are wall-clock per control period, all candidate horizons together; 'vs ipopt' is "
          "IPOPT's median over this backend's")
    return 0


if __name__ == "__main__":
    sys.exit(main())
