"""How often a setting lands within issue 4's figures through the node graph, over noise seeds.

    .venv/bin/python benchmarks/bench_seeds.py [--scenario FILE] [--params FILE ...]
        [--seeds 1 11-18] [--repeat N] [--out DIR] [--free-run]

Flies ``uav-landing-stack --scenario FILE --seed N`` (the same processes, lockstep as the stack's
default; ``--free-run`` free-running at 1.0x with the drone's latencies) for each seed,
``--repeat`` times each (default 1), and prints a row per flight and a summary: how many flights
met every figure of the graph's acceptance (landed, position <= 8 cm, speed relative to the
platform <= 0.3 m/s, attitude <= 4 deg, ``min_clearance_m`` >= -5 mm, input bound <= 1), how many
were judged ``crashed``, the spread of speed and attitude, the marker's loss before touchdown and
the estimates' clearance error over the last 0.6 s (what decides the touchdown, docs/user_guide.md "Known
limitations") and how much later than the last plan's the contact came (``contact_after_plan_s``:
that error over the approach speed; each 10 ms costs about 3 cm/s along paper.yaml's slope). A
seed is a fixed noise draw: since sim_plant starts only once every node listens, flights of one
seed are nearly the same flight, and a setting is judged over many seeds. Each
flight takes about 15 s of wall time once the solvers are compiled (the first flight of a new
formulation compiles them: 90 s to 5.5 min). ``--out DIR`` keeps each flight's bag and report
under DIR/sN-K; without it nothing is recorded.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from uav_landing.flight_log import meets_graph_acceptance as within
from uav_landing.params import config_dir

STACK = Path(sys.executable).with_name("uav-landing-stack")


def seed_list(items: list[str]) -> list[int]:
    """``["1", "11-18"]`` -> [1, 11, 12, ..., 18]; ValueError naming a bad item."""
    out: list[int] = []
    for item in items:
        lo, sep, hi = item.partition("-")
        try:
            a, b = int(lo), int(hi) if sep else int(lo)
        except ValueError:
            raise ValueError(f"--seeds: {item!r} is neither a seed nor a range A-B") from None
        if a < 0 or b < a:
            raise ValueError(f"--seeds: {item!r} is not a range of seeds >= 0")
        out += range(a, b + 1)
    return out


def _f(v: Any, fmt: str, scale: float = 1.0) -> str:
    return "-" if v is None else format(v * scale, fmt)


def row(seed: int, m: dict[str, Any]) -> str:
    e = m.get("estimator") or {}
    return (f"{seed:>5}  {m.get('outcome', '?'):8} {_f(m.get('position_error_m'), '5.1f', 100)} cm "
            f"{_f(m.get('velocity_error_mps'), '5.2f')} m/s {_f(m.get('attitude_error_deg'), '4.1f')} deg  "
            f"marker lost {_f(m.get('marker_lost_before_touchdown_s'), '4.2f')} s  "
            f"clearance error RMS {_f(e.get('clearance_rms_m'), '4.2f', 100)} cm  "
            f"contact {_f(m.get('contact_after_plan_s'), '+4.0f', 1000)} ms"
            f"{'  within' if within(m) else ''}"
            + (f"  ({' '.join(str(m['failure']).split())[:120]})" if m.get("failure") else ""))


def summary(flights: list[tuple[int, dict[str, Any]]]) -> str:
    ms = [m for _, m in flights]
    speeds = [m["velocity_error_mps"] for m in ms if m.get("velocity_error_mps") is not None]
    att = [m["attitude_error_deg"] for m in ms if m.get("attitude_error_deg") is not None]
    lost = [m["marker_lost_before_touchdown_s"] for m in ms if m.get("marker_lost_before_touchdown_s") is not None]
    clr = [m["estimator"]["clearance_rms_m"] for m in ms if (m.get("estimator") or {}).get("clearance_rms_m") is not None]
    late = [m["contact_after_plan_s"] for m in ms if m.get("contact_after_plan_s") is not None]
    span = lambda v, fmt, s=1.0: "-" if not v else f"{min(v) * s:{fmt}}-{max(v) * s:{fmt}}"  # noqa: E731
    return (f"{sum(within(m) for m in ms)} of {len(ms)} within every figure, "
            f"{sum(m.get('outcome') == 'crashed' for m in ms)} crashed, "
            f"{sum(m.get('outcome') not in ('landed', 'crashed') for m in ms)} neither; speed median "
            f"{_f(statistics.median(speeds) if speeds else None, '.2f')} ({span(speeds, '.2f')}) m/s, attitude "
            f"{span(att, '.1f')} deg, marker lost {span(lost, '.2f')} s, clearance error RMS {span(clr, '.2f', 100)} cm, "
            "contact after the plan's "
            + ("-" if not late else f"{1000 * statistics.mean(late):+.0f} ms mean"
               + (f", {1000 * statistics.stdev(late):.0f} std" if len(late) > 1 else "")))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", type=Path, default=config_dir() / "scenarios" / "paper.yaml")
    ap.add_argument("--params", type=Path, nargs="+", default=[], help="extra parameter files (as uav-landing-stack's)")
    ap.add_argument("--seeds", nargs="+", default=["1", "11-18"], help="seeds and ranges A-B (default 1 11-18)")
    ap.add_argument("--repeat", type=int, default=1, help="flights per seed")
    ap.add_argument("--out", type=Path, help="keep each flight's bag and report under DIR/sN-K")
    ap.add_argument("--free-run", action="store_true", help="free-running at 1.0x, with the drone's latencies")
    args = ap.parse_args(argv)
    try:
        seeds = seed_list(args.seeds)
    except ValueError as exc:
        ap.error(str(exc))
    if args.repeat < 1:
        ap.error("--repeat must be at least 1")
    print(f"{args.scenario.name}, {len(seeds)} seed(s) x {args.repeat}, "
          + ("free-running at 1.0x" if args.free_run else "lockstep")
          + (f", --params {' '.join(map(str, args.params))}" if args.params else ""), flush=True)
    flights: list[tuple[int, dict[str, Any]]] = []
    with tempfile.TemporaryDirectory(prefix="uav_landing_seeds_") as tmp:
        for seed in seeds:
            for k in range(args.repeat):
                out = (args.out or Path(tmp)) / f"s{seed}-{k}"
                cmd = [str(STACK), "--scenario", str(args.scenario), "--seed", str(seed), "--out", str(out),
                       "--json", str(out / "run.json")]
                cmd += ["--params", *map(str, args.params)] if args.params else []
                cmd += [] if args.out else ["--no-record"]
                cmd += ["--free-run"] if args.free_run else []
                proc = subprocess.run(cmd, capture_output=True, text=True)
                if proc.returncode == 2 or not (out / "run.json").is_file():  # bad input: every flight would fail alike
                    print(proc.stderr.strip() or proc.stdout.strip(), file=sys.stderr)
                    return 2
                m = json.loads((out / "run.json").read_text())
                flights.append((seed, m))
                print(row(seed, m), flush=True)
    print(summary(flights))
    return 0


if __name__ == "__main__":
    sys.exit(main())
