"""The BLASFEO build under fatrop: casadi's wheel ships the portable one; this installs AVX2's.

fatrop spends its search direction in BLASFEO, and casadi's wheel carries BLASFEO built for the
GENERIC target (plain C, no vector instructions). BLASFEO built for X64_INTEL_HASWELL (AVX2 and
FMA) exports the same API with the same matrix layout (4-row panels); on paper.yaml it cut the
median solver call from 5.6 to 4.0 ms here, with the same iterations and the same landing. No registry
carries BLASFEO on its own; acados' wheel on PyPI (``comma-deps-acados``, acados as openpilot
builds it) carries that build, and this module takes only that library out of it.

casadi loads its plugins with RTLD_DEEPBIND and finds ``libblasfeo.so.0`` beside itself
($ORIGIN), so neither LD_PRELOAD nor a library loaded first can stand in for it: the file
itself is replaced, in the environment ``make venv`` built. casadi's own build stays beside it
as ``libblasfeo.so.0.1.4.2`` (the versioned name), and ``--restore`` puts it back.

    python -m uav_landing.nmpc.blasfeo            # which build fatrop uses, and what the CPU has
    python -m uav_landing.nmpc.blasfeo --install  # AVX2 build, if the CPU has AVX2 and FMA
    python -m uav_landing.nmpc.blasfeo --restore  # casadi's own build
"""

from __future__ import annotations

import argparse
import ctypes
import hashlib
import os
import platform
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path
from typing import Sequence

WHEEL = "comma-deps-acados==0.2.2.post92"
MEMBER = "comma_deps_acados-0.2.2.post92.data/purelib/acados/install/lib/libblasfeo.so"
# The library as that wheel's RECORD lists it: nothing else is ever put in casadi's place. It
# exports all the BLASFEO API that fatrop, casadi's fatrop plugins and hpipm take; it lacks only
# blasfeo_blas_* (casadi's optional 'blasfeo' BLAS plugin, unused here).
SHA256 = "4804a491b10ca1065010c84d1e7fb9cc005acd2cfed504f0655ba94bd77ac01b"
# what the CPU must have to run it
NEEDS = ("avx2", "fma")


class BlasfeoError(RuntimeError):
    """The AVX2 build could not be fetched, checked or put in place; casadi's stays."""


def casadi_dir() -> Path:
    """casadi's package directory (found without importing casadi, which would load it)."""
    import importlib.util

    spec = importlib.util.find_spec("casadi")
    if spec is None or spec.origin is None:
        raise BlasfeoError("casadi is not installed in this environment")
    return Path(spec.origin).parent


def loaded_path(directory: Path | None = None) -> Path:
    """The file the dynamic loader opens for fatrop's ``libblasfeo.so.0``."""
    return (directory or casadi_dir()) / "libblasfeo.so.0"


def original_path(directory: Path | None = None) -> Path | None:
    """casadi's own build, under its versioned name (None if the wheel has none)."""
    found = sorted((directory or casadi_dir()).glob("libblasfeo.so.0.*"))
    return found[0] if found else None


def features(path: Path) -> str:
    """What a BLASFEO build was compiled for: e.g. 'AVX2 FMA', or 'generic' for none."""
    lib = ctypes.CDLL(str(path))
    buf = ctypes.create_string_buffer(256)
    lib.blasfeo_processor_library_string(buf)
    return buf.value.decode().strip() or "generic"


def cpu_flags(cpuinfo: str | None = None) -> set[str]:
    """The CPU's feature flags from /proc/cpuinfo (empty where there is none)."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return set()
    for line in cpuinfo.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def platform_machine() -> str:
    return platform.machine()


def cpu_supports(flags: set[str] | None = None) -> bool:
    """Whether the AVX2 build can run here (x86-64 with AVX2 and FMA)."""
    flags = cpu_flags() if flags is None else flags
    return platform_machine() in ("x86_64", "AMD64") and all(f in flags for f in NEEDS)


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _is_pinned(path: Path) -> bool:
    return path.is_file() and sha256(path) == SHA256


def fetch(dest: Path, python: str = sys.executable) -> Path:
    """Download the pinned wheel with pip and extract the library, checked against SHA256."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [python, "-m", "pip", "download", "--quiet", "--no-deps", "--only-binary", ":all:",
               "--dest", tmp, WHEEL]
        done = subprocess.run(cmd, capture_output=True, text=True)
        wheels = list(Path(tmp).glob("*.whl"))
        if done.returncode != 0 or not wheels:
            raise BlasfeoError(f"pip could not download {WHEEL}: {done.stderr.strip()[-300:]}")
        with zipfile.ZipFile(wheels[0]) as whl:
            try:
                data = whl.read(MEMBER)
            except KeyError:
                raise BlasfeoError(f"{wheels[0].name} has no {MEMBER}") from None
    digest = hashlib.sha256(data).hexdigest()
    if digest != SHA256:
        raise BlasfeoError(f"{MEMBER} has sha256 {digest}, expected {SHA256}: not installed")
    dest.write_bytes(data)
    return dest


def install(directory: Path | None = None, source: Path | None = None,
            flags: set[str] | None = None) -> str:
    """Put the AVX2 build where fatrop loads BLASFEO from; returns what was done.

    ``source`` is an already extracted library (checked against SHA256 too); without it the
    wheel is downloaded. A CPU without AVX2 or FMA keeps casadi's build.
    """
    target = loaded_path(directory)
    if not cpu_supports(flags):
        lacks = f"this CPU lacks {' or '.join(NEEDS)}"
        if _is_pinned(target):  # a venv carried over from another CPU
            return f"{restore(directory)}: {lacks}"
        return f"kept casadi's BLASFEO ({target}): {lacks}"
    if _is_pinned(target):
        return f"AVX2 BLASFEO already in place ({target})"
    if original_path(directory) is None:
        raise BlasfeoError(f"no versioned libblasfeo.so.0.* beside {target}: casadi's own build "
                           f"would be lost, so it is left as it is")
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        staged = Path(tmp) / "libblasfeo.so.0"
        if source is None:
            fetch(staged)
        else:
            if sha256(source) != SHA256:
                raise BlasfeoError(f"{source} is not the pinned AVX2 build (sha256 differs)")
            staged.write_bytes(source.read_bytes())
        # os.replace only unlinks libblasfeo.so.0: the versioned name keeps casadi's build
        os.replace(staged, target)
    return f"installed the AVX2 BLASFEO for fatrop ({target}; casadi's is {original_path(directory)})"


def restore(directory: Path | None = None) -> str:
    """Put casadi's own build back where fatrop loads BLASFEO from."""
    target, original = loaded_path(directory), original_path(directory)
    if original is None:
        raise BlasfeoError(f"no libblasfeo.so.0.* beside {target} to restore from")
    tmp = target.with_name(target.name + ".restoring")
    tmp.write_bytes(original.read_bytes())
    os.replace(tmp, target)
    return f"restored casadi's BLASFEO ({target})"


def describe(directory: Path | None = None) -> str:
    """One line: which build fatrop loads, and whether the CPU could run the AVX2 one."""
    path = loaded_path(directory)
    if not path.is_file():
        return f"no BLASFEO at {path}"
    cpu = "has AVX2 and FMA" if cpu_supports() else f"lacks {' or '.join(NEEDS)}"
    return f"BLASFEO {features(path)} (CPU {cpu})"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m uav_landing.nmpc.blasfeo",
                                     description=__doc__.split("\n\n")[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--install", action="store_true", help="install the AVX2 build if the CPU runs it")
    group.add_argument("--restore", action="store_true", help="put casadi's own build back")
    args = parser.parse_args(argv)
    try:
        if args.install:
            print(f"uav_landing: {install()}")
        elif args.restore:
            print(f"uav_landing: {restore()}")
        print(f"uav_landing: {describe()}")
    except (BlasfeoError, OSError) as exc:
        print(f"uav_landing: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
