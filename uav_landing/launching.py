"""What the launch files start, decided without ``launch``: which nodes, in which namespace, with
which one parameter file.

``launch/sim.launch.py`` and ``launch/hardware.launch.py`` only turn these :class:`NodeSpec`
into ``launch_ros`` ``Node`` actions, so a test can check them on a machine with rclpy alone.

ROS 2 matches a parameter file's ``node_name:`` section to ``/node_name`` only, so in a namespace
the shipped files' sections would silently not apply. The file written here names each section
by the node's fully qualified name (``/drone1/quad_estimator``); ``/**`` stays as it is.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import yaml

from uav_landing.params import ParameterError, check_node_parameters, config_dir, merge_parameter_files

PACKAGE = "uav_landing"
ESTIMATION_AND_CONTROL = ("marker_detector", "quad_estimator", "platform_estimator", "nmpc_controller",
                          "driver_bridge")
"""The nodes that fly the drone, in simulation as on the real setup."""
HARDWARE_PARAMS = ("ardrone_pioneer.yaml", "estimators.yaml")
"""The shipped parameter files the real setup starts from; ``params_file`` merges over them."""


@dataclass(frozen=True)
class NodeSpec:
    """One node to start: ``ros2 run uav_landing <executable> --ros-args -r __ns:=<namespace>
    --params-file <params_file> -p use_sim_time:=<use_sim_time>``."""

    executable: str
    namespace: str
    params_file: Path
    use_sim_time: bool


def normalise_namespace(namespace: str) -> str:
    """``drone1``, ``/drone1/`` -> ``/drone1``; empty -> ``""`` (the root namespace)."""
    parts = [p for p in str(namespace).strip().split("/") if p]
    for part in parts:
        if not (part[0].isalpha() or part[0] == "_") or not all(c.isalnum() or c == "_" for c in part):
            raise ParameterError(f"namespace {namespace!r}: each part must be letters, digits and _, "
                                 "not starting with a digit")
    return "/" + "/".join(parts) if parts else ""


def namespaced(doc: dict[str, Any], namespace: str) -> dict[str, Any]:
    """The parameter document with each node's section keyed by its fully qualified name."""
    ns = normalise_namespace(namespace)
    if not ns:
        return dict(doc)  # the bare names are the root namespace's
    out = {}
    for key, body in doc.items():
        if key.startswith("/"):
            out[key] = body  # /** and names already fully qualified
        else:
            out[f"{ns}/{key}"] = body
    return out


def _write(doc: dict[str, Any], out_dir: Path | None, name: str) -> Path:
    directory = Path(out_dir) if out_dir is not None else Path(tempfile.mkdtemp(prefix="uav_landing_launch_"))
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / name
    path.write_text(f"# written by uav_landing.launching for {name.split('.')[0]}\n"
                    + yaml.safe_dump(doc, sort_keys=False))
    return path


def _checked(doc: dict[str, Any], namespace: str, out_dir: Path | None, name: str) -> Path:
    """``doc`` validated as the nodes will validate it, then written keyed for ``namespace``."""
    plain = _write(doc, out_dir, name)
    check_node_parameters(plain, f"the nodes' parameters (merged into {plain})")
    return _write(namespaced(doc, namespace), plain.parent, name) if namespace else plain


def _extra(params_files: str | Sequence[str | Path]) -> list[Path]:
    if isinstance(params_files, str):  # a launch argument: paths separated by spaces or commas
        params_files = [p for p in params_files.replace(",", " ").split() if p]
    return [Path(p) for p in params_files]


def sim_graph(scenario: str | Path = "paper", params_files: str | Sequence[str | Path] = (), namespace: str = "",
              free_run: bool = False, real_time_factor: float | None = None, record: bool = False,
              out_dir: Path | None = None) -> list[NodeSpec]:
    """The whole graph against sim_plant, with the parameters uav-landing-stack derives from
    ``scenario`` (a path, or a name in the shipped config/scenarios)."""
    from uav_landing.sim.scenario import load_scenario
    from uav_landing.stack import DEFAULT_RTF, PLANT, build_params

    path = Path(scenario)
    if not path.suffix and not path.exists():
        path = config_dir() / "scenarios" / f"{scenario}.yaml"
    if not path.is_file():
        raise ParameterError(f"scenario {scenario}: no such file (shipped: "
                             + ", ".join(p.stem for p in sorted((config_dir() / "scenarios").glob("*.yaml"))) + ")")
    rtf = float(real_time_factor) if real_time_factor is not None else (1.0 if free_run else DEFAULT_RTF)
    doc = build_params(path, load_scenario(path), _extra(params_files), real_time_factor=rtf,
                       lockstep=not free_run)
    ns = normalise_namespace(namespace)
    params_file = _checked(doc, ns, out_dir, "sim_graph.yaml")
    names = ESTIMATION_AND_CONTROL + (("flight_recorder",) if record else ()) + (PLANT,)
    # the plant owns /clock, so it alone runs on the wall clock
    return [NodeSpec(name, ns, params_file, name != PLANT) for name in names]


def hardware_graph(params_files: str | Sequence[str | Path] = (), namespace: str = "", record: bool = True,
                   out_dir: Path | None = None) -> list[NodeSpec]:
    """The nodes that fly the real drone (no sim_plant), on the wall clock, from the shipped files
    and ``params_files`` over them."""
    doc = merge_parameter_files({}, [config_dir() / n for n in HARDWARE_PARAMS] + _extra(params_files))
    ns = normalise_namespace(namespace)
    params_file = _checked(doc, ns, out_dir, "hardware_graph.yaml")
    names = ESTIMATION_AND_CONTROL + (("flight_recorder",) if record else ())
    return [NodeSpec(name, ns, params_file, False) for name in names]


def main(argv: Sequence[str] | None = None) -> int:
    """``uav-landing-params``: write the one parameter file a graph starts from, and print its nodes.

    The launch files run this (found through the ament index) rather than import the package, so
    that they work from any interpreter that has ``launch``, also when the package lives in a venv.
    """
    import argparse
    import json
    import sys

    parser = argparse.ArgumentParser(prog="uav-landing-params", description=(
        "Write the parameter file of the whole graph (sim) or of the real setup's nodes "
        "(hardware) into --out, keyed for --namespace, and print the nodes to start as JSON."))
    sub = parser.add_subparsers(dest="graph", required=True)
    for name in ("sim", "hardware"):
        p = sub.add_parser(name)
        p.add_argument("--params", nargs="*", default=[], metavar="FILE", help="parameter files merged over the shipped ones")
        p.add_argument("--namespace", default="", help="namespace of every node and topic")
        p.add_argument("--out", type=Path, metavar="DIR", help="where the file goes (default: a new temporary directory)")
        if name == "sim":
            p.add_argument("--scenario", default="paper", help="a scenario file or a shipped scenario's name")
            p.add_argument("--free-run", action="store_true", help="run as hardware does, with the drone's latencies")
            p.add_argument("--real-time-factor", type=float, help="sim speed (0.5 lockstep, 1.0 free-running)")
            p.add_argument("--record", action="store_true", help="add flight_recorder")
        else:
            p.add_argument("--no-record", action="store_true", help="leave flight_recorder out")
    args = parser.parse_args(argv)
    try:
        if args.graph == "sim":
            specs = sim_graph(args.scenario, args.params, args.namespace, args.free_run, args.real_time_factor,
                              args.record, args.out)
        else:
            specs = hardware_graph(args.params, args.namespace, not args.no_record, args.out)
    except (ParameterError, OSError) as exc:
        print(f"uav-landing-params: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    print(json.dumps([{"executable": s.executable, "namespace": s.namespace, "params_file": str(s.params_file),
                       "use_sim_time": s.use_sim_time} for s in specs]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
