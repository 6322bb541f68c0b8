"""``uav-landing-sim``: fly the NMPC through a scenario without ROS, print and save the figures.

    uav-landing-sim --scenario config/scenarios/paper.yaml [--params FILE ...]
                    [--sim-params FILE] [--latency-error S] [--json OUT.json] [--plot OUT.png]

The controller knows the state and the command latency perfectly: it compensates the
scenario's ``disturbances.latency_s``, the latency its plant flies, and not the parameter files'
``model.latency.command_s`` (the hardware's, which sim_plant flies). ``--latency-error S`` has it
compensate ``disturbances.latency_s + S`` instead.

Exit code 0 when the drone landed, 1 when it crashed or timed out, 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from uav_landing.params import ParameterError, config_dir, load_model_params, load_sim_params
from uav_landing.sim.closed_loop import FlightResult, controller_model, run
from uav_landing.sim.scenario import ScenarioError, load_scenario

PROG = "uav-landing-sim"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, no usage block
        print(f"{PROG}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Closed-loop landing simulation without ROS (perfect state feedback, "
                                       "and the scenario's command latency known to the controller).")
    p.add_argument("--scenario", required=True, type=Path, metavar="FILE",
                   help="scenario YAML (see config/scenarios/)")
    p.add_argument("--params", nargs="+", action="extend", type=Path, metavar="FILE",
                   help="ROS 2 parameter files for the model and the controller "
                        "(default: config/ardrone_pioneer.yaml)")
    p.add_argument("--sim-params", type=Path, metavar="FILE",
                   help="the plant's parameters (default: config/sim.yaml)")
    p.add_argument("--latency-error", type=float, default=0.0, metavar="S",
                   help="the controller compensates a command latency of the scenario's "
                        "disturbances.latency_s + S seconds (default 0: exactly the plant's; the "
                        "parameter files' model.latency.command_s is not used here); the sum must "
                        "be >= 0 and shorter than model.dt")
    p.add_argument("--json", type=Path, metavar="OUT", help="write the metrics as JSON")
    p.add_argument("--plot", type=Path, metavar="OUT.png", help="write a PNG of the flight")
    return p


def _fmt(value: Any, fmt: str, unit: str = "") -> str:
    return "-" if value is None else f"{value:{fmt}}{unit}"


def _run_lengths(values: Sequence[int]) -> str:
    """10 10 10 9 8 8 -> '10x3 9 8x2'."""
    parts: list[str] = []
    i = 0
    while i < len(values):
        j = i
        while j < len(values) and values[j] == values[i]:
            j += 1
        parts.append(f"{values[i]}x{j - i}" if j - i > 1 else f"{values[i]}")
        i = j
    return " ".join(parts) or "-"


def format_summary(metrics: dict[str, Any]) -> str:
    """A readable summary of :meth:`FlightResult.metrics`."""
    m = metrics
    outcome = f"{m['outcome'].upper()} at {m['flight_time_s']:.2f} s"
    if m.get("crash_reason"):
        outcome += f" ({m['crash_reason']})"
    s = m["solve_ms"]
    mm = None if m["min_clearance_m"] is None else 1e3 * m["min_clearance_m"]
    lines = [
        f"scenario      {m['scenario']}",
        f"outcome       {outcome}",
        f"motors off    {_fmt(m['motors_off_time_s'], '.2f', ' s')}",
        f"errors        position {_fmt(m['position_error_m'], '.3f', ' m')}, velocity "
        f"{_fmt(m['velocity_error_mps'], '.2f', ' m/s')}, attitude {_fmt(m['attitude_error_deg'], '.1f', ' deg')}, "
        f"tilt {_fmt(m['tilt_error_deg'], '.1f', ' deg')}",
        f"clearance     min {_fmt(mm, '.2f', ' mm')} (-lambda_qp over the platform)",
        f"inputs        max |u|/u_B {_fmt(m['input_bound_max'], '.2f')}",
        f"marker        in view {m['marker_in_view_fraction']:.0%} of {m['periods']} periods"
        + ("" if m["marker_lost_before_touchdown_s"] is None else
           f", lost {m['marker_lost_before_touchdown_s']:.2f} s before touchdown"),
        "contact       " + ("-" if m.get("contact_after_plan_s") is None else
                            f"{m['contact_after_plan_s']:+.3f} s later than the last plan's (-: earlier)"),
        "solve time    " + ("-" if s is None else
                            f"median {s['median']:.1f} ms, p95 {s['p95']:.1f} ms, max {s['max']:.1f} ms"),
        f"K_opt         {_run_lengths(m['horizons'])}",
    ]
    if m.get("ignored_disturbances"):
        lines.append("note          perfect state feedback: not simulated here: "
                     + ", ".join(m["ignored_disturbances"]))
    return "\n".join(lines)


def plot_flight(result: FlightResult, path: str | Path) -> None:
    """A PNG like the paper's figures: positions, attitudes, the inputs with their bounds, K_opt."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    st, pe = result.steps, result.periods
    bounds = result.model_params.input_bounds.u_B
    fig, axes = plt.subplots(4, 3, figsize=(13, 11), sharex=True)
    for i, name in enumerate("xyz"):
        ax = axes[0, i]
        ax.plot(st.t, st.x_q[:, i], label="quadrotor")
        ax.plot(st.t, st.P_p[:, i], "--", label="platform")
        ax.set_ylabel(f"{name} [m]")
    axes[0, 0].legend(loc="best", fontsize="small")
    for i, name in enumerate(("roll", "pitch", "yaw")):
        ax = axes[1, i]
        ax.plot(st.t, np.degrees(np.unwrap(st.x_q[:, 6 + i])), label="quadrotor")
        ax.plot(st.t, np.degrees(np.unwrap(st.euler_p[:, i])), "--", label="platform")
        ax.set_ylabel(f"{name} [deg]")
    inputs = [("zdot_des [m/s]", 1.0), ("phi_des [deg]", 180 / np.pi), ("theta_des [deg]", 180 / np.pi),
              ("r_des [deg/s]", 180 / np.pi)]
    for i, (label, scale) in enumerate(inputs):
        ax = axes[2 + i // 3, i % 3]
        ax.plot(st.t, st.u_applied[:, i] * scale, drawstyle="steps-pre")
        for sign in (-1, 1):
            ax.axhline(sign * bounds[i] * scale, color="k", linestyle="--", linewidth=0.8)
        ax.set_ylabel(label)
    ax = axes[3, 1]
    ax.step(pe.t, pe.K_opt, where="post")
    ax.set_ylabel("K_opt")
    ax = axes[3, 2]
    ax.plot(st.t, np.where(st.over_platform, -st.lambda_p, np.nan))
    ax.axhline(0.0, color="k", linestyle="--", linewidth=0.8)
    ax.set_ylabel("clearance over the platform [m]")
    for ax in axes[3]:
        ax.set_xlabel("t [s]")
    o = result.outcome
    fig.suptitle(f"{result.scenario.name}: {o.kind} at {o.time_s:.2f} s" + (f" ({o.reason})" if o.reason else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _error(message: str) -> int:
    print(f"{PROG}: error: " + " ".join(message.split()), file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # --help, or a usage error already reported
        return int(exc.code or 0)
    param_paths = args.params or [config_dir() / "ardrone_pioneer.yaml"]
    sim_path = args.sim_params or config_dir() / "sim.yaml"
    for out in (args.json, args.plot):
        if out is not None and not out.resolve().parent.is_dir():
            return _error(f"cannot write {out}: no such directory")
    try:
        scenario = load_scenario(args.scenario)
        base = load_model_params(param_paths)
        sim_params = load_sim_params([*param_paths, sim_path])
        model_params = controller_model(scenario, base, args.latency_error)

        from uav_landing.nmpc import NmpcController  # the heavy part, once the input is known good

        controller = NmpcController.from_files(param_paths, model_params)
        result = run(scenario, model_params, sim_params, controller)
    except (ScenarioError, ParameterError) as exc:
        return _error(str(exc))
    metrics = result.metrics()
    print(format_summary(metrics))
    if args.json:
        args.json.write_text(json.dumps(metrics, indent=2) + "\n")
    if args.plot:
        plot_flight(result, args.plot)
    return 0 if metrics["landed"] else 1


if __name__ == "__main__":
    sys.exit(main())
