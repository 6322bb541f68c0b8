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


class BufferedCall:
    """A CasADi Function evaluated in place on numpy arrays bound to it once.

    A keyword or positional call converts each numpy argument to a DM and each result back,
    element by element through SWIG: measured, 0.74 ms of a 6.3 ms solve, 0.3 ms of the 0.56 ms
    the guess's roll-out took, and 0.1 of the 0.12 ms of the plant's RK4 step. Through CasADi's
    FunctionBuffer the Function reads :attr:`inputs` and writes :attr:`outputs` (dense,
    column-major) directly, with the same results to the last bit, and, like a keyword call,
    lets go of Python's lock while it runs. One instance serves one caller at a time.
    """

    def __init__(self, function: ca.Function):
        self.function = function
        self._buffer, self._evaluate = function.buffer()
        n_in, n_out = function.n_in(), function.n_out()
        self.inputs = {function.name_in(i): np.zeros(function.nnz_in(i)) for i in range(n_in)}
        self.outputs = {function.name_out(i): np.zeros(function.nnz_out(i)) for i in range(n_out)}
        for i in range(n_in):
            self._buffer.set_arg(i, memoryview(self.inputs[function.name_in(i)]))
        for i in range(n_out):
            self._buffer.set_res(i, memoryview(self.outputs[function.name_out(i)]))

    def __call__(self) -> None:
        self._evaluate()

    def evaluate(self, *args: Any) -> np.ndarray:
        """Fill the inputs in order from ``args``, evaluate, and return a copy of the first output."""
        for buffer, value in zip(self.inputs.values(), args):
            buffer[:] = value
        self._evaluate()
        return next(iter(self.outputs.values())).copy()

    def stats(self) -> dict[str, Any]:
        """The last evaluation's statistics (a solver's return status, iterations, ...)."""
        return self._buffer.stats()

    def __reduce__(self) -> tuple[Any, ...]:
        # the FunctionBuffer cannot be pickled: a copy binds arrays of its own, with the same values
        return (_rebound, (self.function, self.inputs, self.outputs))


def _rebound(function: ca.Function, inputs: dict[str, np.ndarray], outputs: dict[str, np.ndarray]) -> BufferedCall:
    call = BufferedCall(function)
    for mine, theirs in ((call.inputs, inputs), (call.outputs, outputs)):
        for name, values in theirs.items():
            mine[name][:] = values
    return call
