"""``docs/parameters.md``, generated: every node's ROS parameters, from the schema and the nodes' code.

    python -m uav_landing.param_docs                              # print it
    python -m uav_landing.param_docs --write docs/parameters.md   # regenerate the file
    python -m uav_landing.param_docs --check docs/parameters.md   # exit 1 (and a diff) when it is stale

Where each column comes from:

- **Which parameters a node has** is read from the node's own source (``uav_landing/nodes/<node>.py``,
  parsed, never imported): every ``declare_from_schema(self, Cls, PREFIX, values, READ_ONLY)``
  call gives the leaves of a schema dataclass (:func:`uav_landing.params.iter_params`) under
  ``PREFIX``, read-only where ``READ_ONLY`` covers them; every ``declare_parameter(name, default,
  ParameterDescriptor(...))`` call gives one parameter outside the schema, with its default,
  description, range and read-only flag as the descriptor states them.
- **Type, unit, range, description** of a schema leaf come from its ``spec(...)``. For a parameter
  outside the schema the unit is the ``[unit]`` its description carries, else :data:`UNITS`.
- **Default**: the value the shipped files set (:data:`SHIPPED`, merged as ``--params-file`` would,
  ``/**`` first, then the node's section), else the schema's default, else the declared one. A
  default the code computes at run time (a path, a time stamp) is shown as :data:`DEFAULTS` says.
- **Run time**: ``read-only`` where the declaration says so, else ``live`` (every node re-reads its
  writable parameters on a change; :data:`LIVE_NOTES` adds what a change does where it is more).

Adding a parameter to the schema or to a node needs nothing here: regenerate the file.
``test/test_param_docs.py`` fails while the committed file differs from this output.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import difflib
import importlib
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, get_args, get_origin, get_type_hints

from uav_landing.params import ModelParams, config_dir, read_ros_yaml

NODES = ("driver_bridge", "marker_detector", "quad_estimator", "platform_estimator", "nmpc_controller",
         "sim_plant", "flight_recorder", "bag_player")
"""The nodes documented, in the order of the document (the graph's, then the tools')."""

SHIPPED = ("ardrone_pioneer.yaml", "estimators.yaml", "sim.yaml")
"""The parameter files whose values are the defaults (each node also reads them itself at start)."""

NODE_DIR = Path(__file__).resolve().parent / "nodes"


def shipped_files() -> list[Path]:
    """:data:`SHIPPED` from the checkout this module lies in (the files the document describes),
    else from the installed package's config."""
    source = Path(__file__).resolve().parent.parent / "config"
    base = source if (source / SHIPPED[0]).is_file() else config_dir()
    return [base / f for f in SHIPPED]

UNITS: dict[tuple[str, str], str] = {
    ("sim_plant", "scenario"): "file",
    ("sim_plant", "start_when_subscribed"): "TOPIC:N",
    ("flight_recorder", "output_dir"): "directory",
    ("bag_player", "bag"): "directory",
}
"""Units of parameters outside the schema whose description carries none."""

DEFAULTS: dict[tuple[str, str], str] = {
    ("sim_plant", "scenario"): "`config/scenarios/paper.yaml` of the package",
    ("sim_plant", "start_when_subscribed"): "unset: start at once",
    ("flight_recorder", "output_dir"): "`runs/<YYYYmmdd-HHMMSS>-flight`",
    ("flight_recorder", "topics"): "every topic of the node graph (`uav_landing/bag/topics.py`)",
    ("bag_player", "topics"): "unset: every topic of the bag",
}
"""How to show defaults that the code computes when the node starts."""

LIVE_NOTES: dict[tuple[str, str], str] = {
    ("platform_estimator", "model."): "live: re-initialises UKF 2 at the next marker pose",
    ("platform_estimator", "ukf."): "live: retunes UKF 2, the estimate goes on",
    ("quad_estimator", "ukf."): "live: retunes UKF 1, the estimate goes on",
    ("marker_detector", "model."): "live: rebuilds the detector",
    ("nmpc_controller", "model."): "live: from the next control period",
    ("nmpc_controller", "mpc."): "live: from the next control period",
}
"""(node, name prefix) -> what ``live`` means there, where it is more than the new value being used."""

INTRO = {
    "driver_bridge": "The controller's physical commands to ardrone_autonomy's normalised `/ardrone/cmd_vel`.",
    "marker_detector": "The platform's pose from the front camera. The camera intrinsics are used until a "
                       "valid `camera_info` arrives.",
    "quad_estimator": "UKF 1: the drone's 12 states from its IMU, altimeter, optical-flow velocity and the "
                      "applied command.",
    "platform_estimator": "UKF 2: the robot's pose and inputs (v, omega) from the marker pose, the quad "
                          "state and the altimeter.",
    "nmpc_controller": "The variable-horizon NMPC. What the solvers were built from is read-only.",
    "sim_plant": "The simulated plant. Every parameter is read-only: the node builds its plant once. Its "
                 "model is the package's `config/ardrone_pioneer.yaml` with the scenario's platform, "
                 "whatever its parameter files say, but for `model.latency.*`.",
    "flight_recorder": "A rosbag2 bag of the graph's topics.",
    "bag_player": "A bag's topics, republished on their recorded schedule.",
}


# -- the rows -------------------------------------------------------------------------------------


@dataclass
class Row:
    """One parameter of one node, as the document shows it."""

    name: str
    type: str
    unit: str
    range: str
    default: str
    live: str
    desc: str
    source: str  # "schema" or "node"


@dataclass
class Unresolved:
    """An expression of the node's code that this reader does not evaluate (its source text)."""

    text: str


@dataclass
class SchemaGroup:
    """One ``declare_from_schema`` call: a schema class declared under a prefix."""

    cls: type
    prefix: str
    read_only: tuple[str, ...]


@dataclass
class Declared:
    """One ``declare_parameter`` call, evaluated as far as its literals go."""

    name: str
    default: Any
    descriptor: dict[str, Any]


def _leaves(cls: type, prefix: str = "") -> Iterator[tuple[str, type, type, dict[str, Any], Any]]:
    """(name, field type, element type, spec metadata, schema default) of every leaf of ``cls``."""
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        if dataclasses.is_dataclass(t):
            yield from _leaves(t, prefix + f.name + ".")
        else:
            elem = get_args(t)[0] if get_origin(t) is tuple else t
            yield prefix + f.name, t, elem, dict(f.metadata), f.default


_TYPE_NAMES = {float: "double", int: "integer", str: "string", bool: "bool"}


def _type_name(t: type, elem: type, length: int | None) -> str:
    if get_origin(t) is tuple:
        if dataclasses.is_dataclass(elem):
            return f"list of {elem.__name__}"
        return f"{_TYPE_NAMES.get(elem, elem.__name__)}[{length if length is not None else ''}]"
    return _TYPE_NAMES.get(t, getattr(t, "__name__", str(t)))


def _num(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if v != 0.0 and (abs(v) >= 1e5 or abs(v) < 1e-3):
            return f"{v:g}"
        return repr(v)
    return str(v)


def _value(v: Any) -> str:
    """A parameter value as the YAML files write it."""
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_num(x) for x in v) + "]"
    if isinstance(v, str):
        return f"`{v}`" if v else "`''`"
    return _num(v)


def _range(lo: Any, hi: Any, choices: Any = None) -> str:
    parts = []
    if choices:
        parts.append(", ".join(f"`{c}`" for c in choices))
    if lo is not None or hi is not None:
        parts.append(f"{_num(lo) if lo is not None else '-inf'} .. {_num(hi) if hi is not None else 'inf'}")
    return " ".join(parts) if parts else "-"


def _lookup(values: Any, dotted: str) -> Any:
    for key in dotted.split("."):
        if not isinstance(values, dict) or key not in values:
            return None
        values = values[key]
    return values


def _covered(name: str, read_only: tuple[str, ...]) -> bool:
    return any(name == r.rstrip(".") or name.startswith(r.rstrip(".") + ".") for r in read_only)


def _live(node: str, name: str, read_only: bool) -> str:
    if read_only:
        return "read-only"
    for (n, prefix), note in LIVE_NOTES.items():
        if n == node and name.startswith(prefix):
            return note
    return "live"


# -- reading a node's source ------------------------------------------------------------------------


PACKAGE_DIR = Path(__file__).resolve().parent
_MODULES: dict[Path, "_Module"] = {}


def _module(path: Path) -> "_Module":
    if path not in _MODULES:
        _MODULES[path] = _Module(path)
    return _MODULES[path]


def _module_path(name: str) -> Path | None:
    """The source file of a module of this package (``uav_landing.bag`` -> ``bag/__init__.py``)."""
    parts = name.split(".")
    if parts[0] != PACKAGE_DIR.name:
        return None
    base = PACKAGE_DIR.joinpath(*parts[1:])
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


class _Module:
    """A module's syntax tree, with what is needed to evaluate its declarations' literals."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.source = path.read_text()
        self.tree = ast.parse(self.source, str(path))
        self.constants: dict[str, ast.expr] = {}
        self.functions: dict[str, ast.FunctionDef] = {}
        self.imports: dict[str, str] = {}
        for stmt in self.tree.body:
            if isinstance(stmt, ast.Assign):
                for target in stmt.targets:
                    if isinstance(target, ast.Name):
                        self.constants[target.id] = stmt.value
            elif isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name) and stmt.value is not None:
                self.constants[stmt.target.id] = stmt.value
            elif isinstance(stmt, ast.FunctionDef):
                self.functions[stmt.name] = stmt
            elif isinstance(stmt, ast.ImportFrom) and stmt.module:
                for alias in stmt.names:
                    self.imports[alias.asname or alias.name] = stmt.module

    def text(self, node: ast.AST) -> str:
        return " ".join((ast.get_source_segment(self.source, node) or "?").split())

    def resolve_class(self, name: str) -> type:
        module = self.imports.get(name)
        if module is None:
            raise LookupError(f"{self.path.name}: cannot tell where {name!r} comes from")
        return getattr(importlib.import_module(module), name)

    def constant(self, name: str) -> Any:
        """A module-level name's literal value, followed through ``from ... import`` within the package."""
        if name in self.constants:
            return self.eval(self.constants[name], {})
        source = _module_path(self.imports.get(name, ""))
        if source is not None:
            return _module(source).constant(name)
        return Unresolved(name)

    def eval(self, node: ast.expr, env: dict[str, Any]) -> Any:
        """The value of a literal-ish expression: constants, names bound in ``env`` or at module level,
        lists, dicts, ``float_range(lo, hi)``, ``ParameterDescriptor(...)`` and helpers returning one;
        anything else comes back as :class:`Unresolved`."""
        if isinstance(node, ast.Constant):
            return node.value
        if isinstance(node, ast.Name):
            if node.id in env:
                return env[node.id]
            return self.constant(node.id)
        if isinstance(node, (ast.List, ast.Tuple, ast.Set)):
            items = [self.eval(e, env) for e in node.elts]
            return Unresolved(self.text(node)) if any(isinstance(i, Unresolved) for i in items) else items
        if isinstance(node, ast.Dict):  # keys must be literals; values may stay unresolved
            keys = [self.eval(k, env) if k is not None else None for k in node.keys]
            if any(isinstance(k, Unresolved) or k is None for k in keys):
                return Unresolved(self.text(node))
            return {k: self.eval(v, env) for k, v in zip(keys, node.values)}
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            v = self.eval(node.operand, env)
            return -v if isinstance(v, (int, float)) else Unresolved(self.text(node))
        if isinstance(node, ast.Attribute) and node.attr.isupper() and "Type" in self.text(node):
            return Unresolved(self.text(node))  # Parameter.Type.STRING_ARRAY: declared by type alone
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
            a, b = self.eval(node.left, env), self.eval(node.right, env)
            return a + b if isinstance(a, str) and isinstance(b, str) else Unresolved(self.text(node))
        if isinstance(node, ast.Call):
            func = node.func.id if isinstance(node.func, ast.Name) else getattr(node.func, "attr", "")
            if (func == "join" and isinstance(node.func, ast.Attribute) and isinstance(node.func.value, ast.Constant)
                    and len(node.args) == 1):
                items = self.eval(node.args[0], env)
                items = list(items) if isinstance(items, dict) else items
                if isinstance(items, (list, tuple)) and all(isinstance(i, str) for i in items):
                    return node.func.value.value.join(items)
            if func == "float_range" and len(node.args) == 2:
                return ("range", self.eval(node.args[0], env), self.eval(node.args[1], env))
            if func in ("ParameterDescriptor", "dict"):
                out: dict[str, Any] = {}
                for kw in node.keywords:
                    if kw.arg is None:  # **ro
                        extra = self.eval(kw.value, env)
                        if isinstance(extra, dict):
                            out.update(extra)
                    else:
                        out[kw.arg] = self.eval(kw.value, env)
                return out
            if func in self.functions:  # a helper of the module returning a descriptor
                fdef = self.functions[func]
                bound = {a.arg: self.eval(v, env) for a, v in zip(fdef.args.args, node.args)}
                for stmt in fdef.body:
                    if isinstance(stmt, ast.Return) and stmt.value is not None:
                        value = self.eval(stmt.value, bound)
                        if isinstance(value, dict):
                            return value
        return Unresolved(self.text(node))

    def declarations(self) -> list[SchemaGroup | Declared]:
        """The node's ``declare_from_schema`` and ``declare_parameter`` calls, in source order."""
        out: list[tuple[int, int, SchemaGroup | Declared]] = []
        for fdef in ast.walk(self.tree):
            if not isinstance(fdef, ast.FunctionDef):
                continue
            env: dict[str, Any] = {}
            aliases = {"declare_parameter"}
            for stmt in ast.walk(fdef):
                if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1 and isinstance(stmt.targets[0], ast.Name):
                    target = stmt.targets[0].id
                    if isinstance(stmt.value, ast.Attribute) and stmt.value.attr == "declare_parameter":
                        aliases.add(target)
                    elif isinstance(stmt.value, ast.Call):
                        value = self.eval(stmt.value, env)
                        if isinstance(value, dict):
                            env[target] = value
            for call in ast.walk(fdef):
                if not isinstance(call, ast.Call):
                    continue
                func = call.func.id if isinstance(call.func, ast.Name) else getattr(call.func, "attr", "")
                where = (call.lineno, call.col_offset)
                if func == "declare_from_schema" and isinstance(call.func, ast.Name):
                    args = list(call.args)
                    kwargs = {kw.arg: kw.value for kw in call.keywords}
                    cls = self.resolve_class(args[1].id)
                    prefix = self.eval(args[2] if len(args) > 2 else kwargs["prefix"], env)
                    ro_node = args[4] if len(args) > 4 else kwargs.get("read_only")
                    ro = self.eval(ro_node, env) if ro_node is not None else []
                    if isinstance(prefix, Unresolved) or isinstance(ro, Unresolved):
                        raise LookupError(f"{self.path.name}:{call.lineno}: cannot read the prefix or the "
                                          f"read-only names of declare_from_schema({args[1].id}, ...)")
                    out.append((*where, SchemaGroup(cls, prefix, tuple(sorted(ro)))))
                elif func in aliases and call.args and isinstance(call.args[0], ast.Constant):
                    is_method = isinstance(call.func, ast.Attribute)
                    if is_method and func != "declare_parameter":
                        continue
                    default = self.eval(call.args[1], env) if len(call.args) > 1 else None
                    descriptor = self.eval(call.args[2], env) if len(call.args) > 2 else {}
                    out.append((*where, Declared(call.args[0].value, default,
                                                 descriptor if isinstance(descriptor, dict) else {})))
        return [d for _, _, d in sorted(out, key=lambda item: (item[0], item[1]))]


# -- the document -----------------------------------------------------------------------------------

_UNIT_AT_START = re.compile(r"^\[([^\]]{1,20})\]\s*")
_UNIT_INSIDE = re.compile(r"\s*\[([^\]]{1,15})\]")


def _split_unit(desc: str) -> tuple[str | None, str]:
    """The ``[unit]`` a description carries (leading, else the last short one) and the rest."""
    m = _UNIT_AT_START.match(desc)
    if m:
        return m.group(1), desc[m.end():]
    found = list(_UNIT_INSIDE.finditer(desc))
    if found:
        m = found[-1]
        return m.group(1), (desc[:m.start()] + desc[m.end():]).strip()
    return None, desc


def _declared_type(default: Any, descriptor: dict[str, Any]) -> str:
    hint = descriptor.get("type")
    text = hint.text if isinstance(hint, Unresolved) else (default.text if isinstance(default, Unresolved) else "")
    if "STRING_ARRAY" in text:
        return "string[]"
    if "DOUBLE_ARRAY" in text:
        return "double[]"
    if isinstance(default, bool):
        return "bool"
    if isinstance(default, int):
        return "integer"
    if isinstance(default, float):
        return "double"
    if isinstance(default, str):
        return "string"
    if isinstance(default, list):
        if all(isinstance(v, str) for v in default):
            return "string[]"
        return "double[]" if any(isinstance(v, float) for v in default) else "integer[]"
    if "str(" in text or "default_output_dir" in text:
        return "string"
    if "list(" in text:
        return "string[]"
    return "?"


def _declared_row(node: str, d: Declared, yaml_values: dict[str, Any]) -> Row:
    desc = d.descriptor.get("description")
    unit, text = _split_unit(desc if isinstance(desc, str) else "")
    unit = unit or UNITS.get((node, d.name), "-")
    rng = d.descriptor.get("floating_point_range") or d.descriptor.get("integer_range")
    rng_text = "-"
    if isinstance(rng, list) and rng and isinstance(rng[0], tuple):
        rng_text = _range(rng[0][1], rng[0][2])
    constraints = d.descriptor.get("additional_constraints")
    if isinstance(constraints, str) and constraints.startswith("one of "):
        rng_text = ", ".join(f"`{c.strip()}`" for c in constraints[len("one of "):].split(","))
    value = _lookup(yaml_values, d.name)
    if value is not None:
        default = _value(value)
    elif (node, d.name) in DEFAULTS:
        default = DEFAULTS[(node, d.name)]
    elif isinstance(d.default, Unresolved):
        default = f"`{d.default.text}`"
    else:
        default = _value(d.default)
    read_only = d.descriptor.get("read_only") is True
    return Row(d.name, _declared_type(d.default, d.descriptor), unit, rng_text, default,
               _live(node, d.name, read_only), text, "node")


def _schema_rows(node: str, group: SchemaGroup, yaml_values: dict[str, Any]) -> list[Row]:
    rows = []
    for name, t, elem, meta, schema_default in _leaves(group.cls, group.prefix):
        value = _lookup(yaml_values, name)
        if value is None and schema_default is not dataclasses.MISSING:
            value = schema_default
        default = _value(value) if value is not None else "(required)"
        desc = meta.get("desc", "")
        rows.append(Row(name, _type_name(t, elem, meta.get("length")), meta.get("unit", "-"),
                        _range(meta.get("lo"), meta.get("hi"), meta.get("choices")), default,
                        _live(node, name, _covered(name, group.read_only)), desc, "schema"))
    return rows


def node_rows(node: str, files: list[Path] | None = None) -> list[Row]:
    """Every parameter ``node`` declares (but ``use_sim_time``), in declaration order."""
    files = files if files is not None else shipped_files()
    yaml_values = read_ros_yaml(files, node)
    rows: list[Row] = []
    for d in _module(NODE_DIR / f"{node}.py").declarations():
        if isinstance(d, SchemaGroup):
            rows.extend(_schema_rows(node, d, yaml_values))
        else:
            rows.append(_declared_row(node, d, yaml_values))
    return rows


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _table(rows: list[Row], extra_header: str | None = None, extra: dict[str, str] | None = None) -> list[str]:
    head = ["name", "type", "unit", "range", "default", extra_header or "run time", "description"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        runtime = extra[r.name] if extra is not None else r.live
        lines.append("| " + " | ".join(_cell(c) for c in (
            f"`{r.name}`", r.type, r.unit, r.range, r.default, runtime, r.desc)) + " |")
    return lines


def generate(files: list[Path] | None = None) -> str:
    """The whole of docs/parameters.md."""
    files = files if files is not None else shipped_files()
    per_node = {node: node_rows(node, files) for node in NODES}
    model_rows: dict[str, Row] = {}
    declared_by: dict[str, list[str]] = {}
    for node, rows in per_node.items():
        for r in rows:
            if r.name.startswith("model."):
                model_rows.setdefault(r.name, r)
                declared_by.setdefault(r.name, []).append(f"{node} ({r.live.split(':')[0]})")
    common = read_ros_yaml(files)  # the /** section alone
    for name, r in model_rows.items():
        value = _lookup(common, name)
        if value is not None:
            r.default = _value(value)
    shipped = ", ".join(f"`config/{f}`" for f in SHIPPED)
    out = [
        "# Parameters",
        "",
        "<!-- Generated by `python -m uav_landing.param_docs --write docs/parameters.md`; do not edit by hand. -->",
        "",
        "Every ROS parameter of every node. Each node validates its parameters against the typed schema",
        "(`uav_landing/params.py`, `uav_landing/drivers/params.py`) when it starts and on every",
        "`ros2 param set`, and refuses a value that is missing, of the wrong type or out of range.",
        "`ros2 param describe /<node> <name>` shows the same unit, range and description.",
        "",
        "How to read the tables:",
        "",
        f"- **default**: the value the shipped files set ({shipped}),",
        "  else the schema's or the node's own default. The nodes read these files from the package",
        "  when they start, so a `--params-file` only needs what it changes. `config/paper_horizon.yaml` is an overlay",
        "  for the paper's horizon ([tuning.md](tuning.md)). `(required)`: no file and no default",
        "  sets it; the node refuses to start without it.",
        "- **run time**: `read-only` parameters are fixed when the node starts (`ros2 param set`",
        "  refuses them); `live` ones take effect on a running node.",
        "- **type**: `double[3]` is an array of exactly three doubles; `string[]` any number of",
        "  strings.",
        "- **source**: most parameters are leaves of the schema's dataclasses. The others",
        "  (`sim_plant`'s `scenario`, `lockstep`, `real_time_factor`, ...) are declared by the node",
        "  itself with a `ParameterDescriptor`. The generator reads those declarations from the node's",
        "  source, and a small table in `uav_landing/param_docs.py` supplies the units and run-time",
        "  defaults the code does not state.",
        "- Every node also takes ROS's own `use_sim_time` (bool, default false); against `sim_plant`,",
        "  `uav-landing-stack` sets it true.",
        "",
        "Regenerate this file after adding or changing a parameter:",
        "",
        "```console",
        "$ .venv/bin/python -m uav_landing.param_docs --write docs/parameters.md",
        "```",
        "",
        "## Contents",
        "",
        "- [`/**`: the shared model](#-the-shared-model)",
    ]
    out += [f"- [`{node}`](#{node})" for node in NODES]
    out += [
        "",
        "## `/**`: the shared model",
        "",
        "One set of model values for every node (the `/**` section of `config/ardrone_pioneer.yaml`):",
        "the NMPC's prediction, both UKFs and the simulated plant read the same values. A node",
        "declares the groups it uses; the last column says which nodes do, and whether the value",
        "can change while they run.",
        "",
    ]
    order = [name for name, *_ in _leaves(ModelParams, "model.")]
    model_only = sorted(model_rows.values(), key=lambda r: order.index(r.name) if r.name in order else len(order))
    out += _table(model_only, "declared by (run time)", {n: ", ".join(v) for n, v in declared_by.items()})
    for node in NODES:
        rows = [r for r in per_node[node] if not r.name.startswith("model.")]
        groups = sorted({".".join(r.name.split(".")[:2]) + (".*" if r.name.count(".") > 1 else "")
                         for r in per_node[node] if r.name.startswith("model.")})
        out += ["", f"## `{node}`", "", INTRO.get(node, "")]
        if groups:
            out += ["", "Of the shared model it declares " + ", ".join(f"`{g}`" for g in groups)
                    + " (see [`/**`](#-the-shared-model))."]
        out += [""]
        out += _table(rows) if rows else ["No parameters of its own."]
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m uav_landing.param_docs",
                                description="Generate docs/parameters.md from the parameter schema and the nodes.")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--write", type=Path, metavar="FILE", help="write the document to FILE")
    g.add_argument("--check", type=Path, metavar="FILE",
                   help="exit 1, with a diff, when FILE differs from what would be generated")
    args = p.parse_args(argv)
    text = generate()
    if args.write:
        args.write.write_text(text)
        return 0
    if args.check:
        old = args.check.read_text() if args.check.is_file() else ""
        if old == text:
            return 0
        diff = list(difflib.unified_diff(old.splitlines(), text.splitlines(), str(args.check), "generated",
                                         lineterm="", n=1))
        print("\n".join(diff[:60] + (["..."] if len(diff) > 60 else [])), file=sys.stderr)
        print(f"{args.check} is stale: regenerate it with\n"
              f"  python -m uav_landing.param_docs --write {args.check}", file=sys.stderr)
        return 1
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
