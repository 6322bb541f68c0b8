"""Where the package's own files are: its share directory (config, launch) and its executables.

``ros2 run`` and ``ros2 launch`` find a package through the ament index: the first prefix on
``AMENT_PREFIX_PATH`` whose ``share/ament_index/resource_index/packages`` names it. This module
looks there first too, so that a colcon install, the venv of ``make venv`` (which registers
itself in the index) and a full ROS 2 install each read their own config. Without the index
(``AMENT_PREFIX_PATH`` unset, as under ``make test``), the package finds its files from where
its modules lie: beside them in a source checkout, or in the install prefix they were installed
into.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE = "uav_landing"

_MODULE_DIR = Path(__file__).resolve().parent


def ament_prefix() -> Path | None:
    """The prefix the ament index gives for this package, or None when it is not indexed."""
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix and (Path(prefix) / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE).is_file():
            return Path(prefix)
    return None


def _install_prefix() -> Path | None:
    """The prefix this package was installed into (``<prefix>/lib/pythonX.Y/site-packages/uav_landing``,
    or ``local/lib/...`` as Debian's pip lays it out), when its share directory is there."""
    for parent in _MODULE_DIR.parents:
        if parent.name == "lib" and (parent.parent / "share" / PACKAGE / "package.xml").is_file():
            return parent.parent
    return None


def _source_tree() -> Path | None:
    """The checkout this package is imported from in place (an editable install, or the tests)."""
    root = _MODULE_DIR.parent
    return root if (root / "package.xml").is_file() and (root / "config").is_dir() else None


def share_dir() -> Path:
    """The package's share directory: ``config/``, ``launch/`` and ``package.xml`` lie in it."""
    prefix = ament_prefix()
    if prefix is not None and (prefix / "share" / PACKAGE / "config").is_dir():
        return prefix / "share" / PACKAGE
    source = _source_tree()
    if source is not None:
        return source
    prefix = _install_prefix()
    if prefix is not None:
        return prefix / "share" / PACKAGE
    raise FileNotFoundError(
        f"cannot find the {PACKAGE} package's share directory: it is not on AMENT_PREFIX_PATH, "
        f"and {_MODULE_DIR} is neither in a source checkout nor in an install prefix with share/{PACKAGE}")


def config_dir() -> Path:
    """The package's config directory (parameter files, scenarios, the DDS profile)."""
    return share_dir() / "config"


def executable_dir() -> Path:
    """Where the package's executables are, as ``ros2 run`` finds them: ``<prefix>/lib/uav_landing``."""
    candidates = []
    for prefix in (ament_prefix(), _install_prefix()):
        if prefix is not None:
            candidates.append(prefix / "lib" / PACKAGE)
    # An editable install (make venv) puts them into its interpreter's environment: the tool
    # running now is one of them, else the interpreter's own environment holds them.
    if sys.argv and sys.argv[0]:
        candidates.append(Path(sys.argv[0]).resolve().parent)
    candidates.append(Path(sys.executable).parent.parent / "lib" / PACKAGE)
    for directory in candidates:
        if (directory / "sim_plant").is_file():
            return directory
    raise FileNotFoundError(
        f"cannot find the {PACKAGE} executables (looked in {', '.join(map(str, candidates))}): "
        "install the package (make venv, pip install ., or colcon build)")
