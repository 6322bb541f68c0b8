"""What a number must be before it enters a filter or the controller: the physical bounds, in one place.

ROS-free. The nodes judge every numeric input with these helpers at the door (their messages'
fields), so a finite but absurd value (a quaternion of (1e200, 0, 0, 1), a rate of 1e300) is
refused with its reason instead of overflowing inside a filter, where the state went non-finite
outside the update's error handling and the node died with a traceback.

Each check returns ``None`` for a good value, else the reason (a short phrase for the node's
throttled warning). The bounds are far beyond anything the AR.Drone or the Pioneer can do; a
value past them is a broken driver, a corrupted message or a unit error, never a measurement.

The time bound of the filters' prediction (:data:`MAX_PREDICTION_S`) is here too: no prediction
loop may run unbounded on a stamp far ahead of the filter's time.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

MAX_RATE_RADPS = 50.0
"""Angular velocity [rad/s] (the AR.Drone's gyros saturate near 35 rad/s)."""
MAX_ACCEL_MPS2 = 200.0
"""Specific force [m/s^2] (about 20 g)."""
MAX_SPEED_MPS = 50.0
"""Linear velocity [m/s]: the drone, the robot, a climb rate."""
MAX_POSITION_M = 1e4
"""Any position or range [m]."""
MAX_ANGLE_RAD = 2.0 * math.pi
"""An angle commanded or measured [rad] (Euler angles are wrapped to [-pi, pi) inside)."""
MAX_VARIANCE = 1e6
"""A diagonal entry of a covariance [unit^2]: a std of 1 km (or 1000 rad) says nothing."""
QUATERNION_NORM = (0.5, 2.0)
"""A quaternion whose norm lies outside is not a rotation that lost some precision: refused."""
MAX_PREDICTION_S = 5.0
"""The longest single prediction a filter takes [s]; a longer one is refused (ValueError)."""


def safe_norm(v: Any) -> float:
    """The Euclidean norm without overflow or underflow (scaled by the largest magnitude first):
    finite for every finite input, 1e200 * sqrt(2) for (1e200, 1e200). NaN if any entry is NaN,
    inf if any is infinite."""
    a = np.abs(np.asarray(v, dtype=float)).ravel()
    if a.size == 0:
        return 0.0
    if not np.all(np.isfinite(a)):
        return math.nan if np.any(np.isnan(a)) else math.inf
    m = float(a.max())
    if m == 0.0:
        return 0.0
    return m * math.sqrt(float(np.sum((a / m) ** 2)))


def unit_quaternion(q: Any) -> np.ndarray | str:
    """(x, y, z, w) normalised, or why it is unusable: non-finite, zero norm, or a norm outside
    :data:`QUATERNION_NORM` (a quaternion that is no rotation)."""
    v = np.asarray(q, dtype=float).reshape(-1)
    if v.shape != (4,):
        return f"a quaternion needs 4 components, got {v.size}"
    if not np.all(np.isfinite(v)):
        return "non-finite quaternion"
    n = safe_norm(v)
    if n < 1e-6:
        return "zero-norm quaternion"
    lo, hi = QUATERNION_NORM
    if not lo <= n <= hi:
        return f"quaternion norm {n:.3g} outside [{lo:g}, {hi:g}]"
    return v / n


def vector_reason(name: str, v: Any, limit: float, unit: str) -> str | None:
    """Why the vector (or scalar) ``v`` is unusable: non-finite, or a magnitude beyond ``limit``."""
    a = np.asarray(v, dtype=float)
    if not np.all(np.isfinite(a)):
        return f"non-finite {name}"
    n = safe_norm(a)
    if n > limit:
        return f"{name} of {n:.3g} {unit} beyond {limit:g} {unit}"
    return None


def rate_reason(omega: Any, name: str = "angular velocity") -> str | None:
    return vector_reason(name, omega, MAX_RATE_RADPS, "rad/s")


def accel_reason(f: Any, name: str = "acceleration") -> str | None:
    return vector_reason(name, f, MAX_ACCEL_MPS2, "m/s^2")


def speed_reason(v: Any, name: str = "velocity") -> str | None:
    return vector_reason(name, v, MAX_SPEED_MPS, "m/s")


def position_reason(p: Any, name: str = "position") -> str | None:
    return vector_reason(name, p, MAX_POSITION_M, "m")


def angle_reason(a: Any, name: str = "angle") -> str | None:
    """Each entry within +-MAX_ANGLE_RAD (not the norm: three angles are no vector)."""
    x = np.asarray(a, dtype=float)
    if not np.all(np.isfinite(x)):
        return f"non-finite {name}"
    m = float(np.max(np.abs(x))) if x.size else 0.0
    if m > MAX_ANGLE_RAD:
        return f"{name} of {m:.3g} rad beyond {MAX_ANGLE_RAD:.3g} rad"
    return None


def covariance_reason(C: Any, name: str = "covariance", limit: float = MAX_VARIANCE) -> str | None:
    """Why a square covariance is unusable: non-finite, a negative or huge diagonal entry, or an
    off-diagonal entry beyond what its diagonal allows (|C_ij| > sqrt(C_ii C_jj), with a margin
    for rounding). All zero passes (a field left unset: the caller decides what that means)."""
    a = np.asarray(C, dtype=float)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        return f"{name} is not square"
    if not np.all(np.isfinite(a)):
        return f"non-finite {name}"
    d = np.diag(a)
    if np.any(d < 0.0):
        return f"{name} has a negative variance ({float(d.min()):.3g})"
    if np.any(d > limit):
        return f"{name} has a variance of {float(d.max()):.3g}, beyond {limit:g}"
    bound = np.sqrt(np.outer(d, d)) * (1.0 + 1e-6) + 1e-12
    if np.any(np.abs(a) > bound):
        return f"{name} has a correlation beyond 1"
    return None


def stamp_reason(t: float, now: float, max_future_s: float, max_behind_s: float = math.inf) -> str | None:
    """Why a stamp t [s] cannot be used against the clock's ``now`` [s]: not positive or not
    finite, more than ``max_future_s`` ahead of it (another clock: wall-clock stamps on sim time),
    or more than ``max_behind_s`` behind it (older than any filter goes back; the reverse mismatch)."""
    if not math.isfinite(t) or t <= 0.0:
        return f"stamp {t} is not positive"
    if t > now + max_future_s:
        return f"stamp {t:.3f} is {t - now:.6g} s ahead of the clock (max {max_future_s:g} s)"
    if t < now - max_behind_s:
        return f"stamp {t:.3f} is {now - t:.6g} s behind the clock (max {max_behind_s:g} s)"
    return None


def first_reason(*reasons: str | None) -> str | None:
    """The first of the reasons that is not None."""
    return next((r for r in reasons if r is not None), None)
