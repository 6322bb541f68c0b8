"""Compiled NLP solvers, cached on disk and keyed by exactly what they were built from.

CasADi can compile a solver's functions to C (``jit``) and embed the binary when the solver
is serialised (``jit_serialize: embed``). The first build of a formulation pays the compiler
(seconds per horizon); every later start loads it in milliseconds. The key hashes the CasADi
version, the solver plugin and options, the compiler flags and the CPU, and the NLP's own
expression graph, so any change of model, horizon or formulation gets a build of its own and a
stale binary is never used.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import casadi as ca


# Measured on the K = 10 solver: -O3 -march=native halves the Hessian's evaluation time against
# -O1 (0.46 vs 0.78 ms per solve), -O2 and -O3 alone gain nothing; compiling takes ~2x longer.
# The binary then fits this CPU only, so the CPU is part of the cache key.
JIT_FLAGS = ("-O3", "-march=native")


def _cpu_id() -> str:
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        lines = []
    wanted = [ln for ln in lines if ln.startswith(("model name", "flags"))][:2]
    return platform.machine() + "|" + "|".join(wanted)


def cache_dir() -> Path:
    """``$UAV_LANDING_CACHE``, else ``$XDG_CACHE_HOME/uav_landing``, else ``~/.cache/uav_landing``."""
    if os.environ.get("UAV_LANDING_CACHE"):
        return Path(os.environ["UAV_LANDING_CACHE"])
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "uav_landing"


def solver_key(plugin: str, nlp: dict[str, Any], opts: dict[str, Any]) -> str:
    """A hash of everything the compiled solver depends on."""
    graph = ca.Function("nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]]).serialize()
    h = hashlib.sha256()
    h.update(ca.__version__.encode())
    h.update(plugin.encode())
    h.update(json.dumps([opts, JIT_FLAGS, _cpu_id()], sort_keys=True, default=str).encode())
    h.update(graph.encode())
    return h.hexdigest()[:20]


def cache_path(name: str, plugin: str, nlp: dict[str, Any], opts: dict[str, Any],
               directory: Path | None = None) -> Path:
    """Where the compiled solver for this NLP and these options lives (or will)."""
    return (directory or cache_dir()) / f"{name}-{plugin}-{solver_key(plugin, nlp, opts)}.casadi"


def cached_nlpsol(name: str, plugin: str, nlp: dict[str, Any], opts: dict[str, Any],
                  directory: Path | None = None) -> tuple[ca.Function, bool]:
    """(solver, built_now): a compiled nlpsol, loaded from the cache or built and stored there."""
    path = cache_path(name, plugin, nlp, opts, directory)
    directory = path.parent
    if path.is_file():
        _remove_stale(directory / "lib")
        try:
            return ca.Function.load(str(path)), False
        except RuntimeError:
            path.unlink(missing_ok=True)  # truncated or foreign: rebuild it
    directory.mkdir(parents=True, exist_ok=True)
    # CasADi unpacks an embedded binary into the compiler's directory each time a solver is
    # loaded (and removes it when the solver is destroyed): keep those files in lib/ here, not
    # in the user's working directory, and clear out what crashed processes left behind.
    lib = directory / "lib"
    lib.mkdir(exist_ok=True)
    _remove_stale(lib)
    # The generated C is written to the working directory: compile in a scratch directory.
    with tempfile.TemporaryDirectory(dir=directory) as build_dir, contextlib.chdir(build_dir):
        jit_opts = dict(opts, jit=True, compiler="shell", jit_serialize="embed",
                        jit_options={"flags": list(JIT_FLAGS), "verbose": False, "directory": str(lib)})
        solver = ca.nlpsol(name, plugin, nlp, jit_opts)
        tmp = Path(build_dir) / "solver.casadi"
        solver.save(str(tmp))
        del solver
        os.replace(tmp, path)  # atomic: a concurrent reader never sees half a file
    # what runs is exactly what later starts will load
    return ca.Function.load(str(path)), True


def _remove_stale(lib: Path, age_s: float = 3600.0) -> None:
    """Unpacked binaries older than an hour: left by processes that did not exit cleanly.

    A running process keeps its mapping of an unlinked shared library, so this is safe.
    """
    now = time.time()
    for f in lib.glob("tmp_casadi_compiler_shell*"):
        try:
            if now - f.stat().st_mtime > age_s:
                f.unlink()
        except OSError:
            pass
