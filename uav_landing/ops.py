"""One set of maths for two backends: numpy for simulation and filters, CasADi for the MPC.

Every model function in this package is written once against the small namespace returned by
:func:`ops_for`; it picks numpy for plain arrays and CasADi for symbolic (SX/MX) or DM
arguments, so the NMPC's prediction, the UKFs' process models and the simulated plant evaluate
literally the same expressions.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

_CASADI_TYPES = (ca.SX, ca.MX, ca.DM)


def is_symbolic(*args: Any) -> bool:
    """True if any argument is a CasADi matrix (SX, MX or DM)."""
    # a loop, not any() over a generator: every model call asks (ops_for 1.35 us against 1.9)
    for a in args:
        if isinstance(a, _CASADI_TYPES):
            return True
    return False


def _np_vec(*xs: Any) -> np.ndarray:
    return np.array([float(x) if np.ndim(x) == 0 else x for x in xs], dtype=float).reshape(-1)


def _np_concat(*parts: Any) -> np.ndarray:
    return np.concatenate([np.atleast_1d(np.asarray(p, dtype=float)).reshape(-1) for p in parts])


def _ca_matrix(rows: Any) -> Any:
    return ca.vertcat(*[ca.horzcat(*row) for row in rows])


def _np_smooth_abs_pow(x: Any, p: float, eps: float) -> Any:
    return (np.asarray(x, dtype=float) ** 2 + eps**2) ** (p / 2.0)


def _ca_smooth_abs_pow(x: Any, p: float, eps: float) -> Any:
    return (x**2 + eps**2) ** (p / 2.0)


NUMPY = SimpleNamespace(
    name="numpy",
    sin=np.sin, cos=np.cos, tan=np.tan, sqrt=np.sqrt, fabs=np.abs, atan2=np.arctan2,
    asin=np.arcsin, acos=np.arccos, fmax=np.maximum, fmin=np.fmin, exp=np.exp,
    vec=_np_vec, concat=_np_concat, matrix=lambda rows: np.array(rows, dtype=float),
    cross=np.cross, dot=lambda a, b: float(np.dot(a, b)), transpose=lambda m: np.asarray(m).T,
    smooth_abs_pow=_np_smooth_abs_pow,
    if_else=lambda c, a, b: a if c else b,
)

CASADI = SimpleNamespace(
    name="casadi",
    sin=ca.sin, cos=ca.cos, tan=ca.tan, sqrt=ca.sqrt, fabs=ca.fabs, atan2=ca.atan2,
    asin=ca.asin, acos=ca.acos, fmax=ca.fmax, fmin=ca.fmin, exp=ca.exp,
    vec=ca.vertcat, concat=ca.vertcat, matrix=_ca_matrix,
    cross=ca.cross, dot=ca.dot, transpose=ca.transpose,
    smooth_abs_pow=_ca_smooth_abs_pow,
    if_else=ca.if_else,
)


def ops_for(*args: Any) -> SimpleNamespace:
    """The backend namespace for these arguments: CASADI if any is a CasADi type, else NUMPY."""
    return CASADI if is_symbolic(*args) else NUMPY
