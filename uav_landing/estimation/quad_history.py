"""The quadrotor's estimate at any instant, from the stamped estimates UKF 1 publishes.

UKF 2 fuses a marker pose, or an altimeter range, with the quadrotor's pose at that measurement's
stamp. UKF 1 publishes at 50 Hz and the camera runs at 30 Hz, so no estimate carries the image's
stamp, and the newest one has often not arrived when the marker pose does: in recorded graph
flights the nearest estimate was 5-14 ms away from the image in half of the frames. At the
approach's 1-2.5 m/s that is 1-3.5 cm of drone motion, which UKF 2 took for platform motion (its
robot speed came out 0.02-0.045 m/s high, so the platform it predicts through the final second
without the marker was centimetres off). :class:`QuadHistory` interpolates between the estimates
either side of a stamp and, past the newest, carries it forward with its own velocity and rates.
"""

from __future__ import annotations

import bisect
from typing import Any

import numpy as np

from uav_landing.estimation.timed_ukf import wrap
from uav_landing.geometry import euler_rates

EULER = slice(6, 9)


class QuadHistory:
    """The last ``maxlen`` stamped quadrotor estimates x_q (12) with their covariance (12 x 12)."""

    def __init__(self, maxlen: int):
        if maxlen < 1:
            raise ValueError(f"maxlen must be >= 1, got {maxlen}")
        self.maxlen = maxlen
        self._t: list[float] = []
        self._x: list[np.ndarray] = []
        self._P: list[np.ndarray] = []

    def __len__(self) -> int:
        return len(self._t)

    def add(self, t: float, x_q: Any, P_q: Any) -> None:
        """Store an estimate; they may arrive out of order, a repeated stamp replaces the old one."""
        i = bisect.bisect_left(self._t, t)
        x, P = np.array(x_q, dtype=float), np.array(P_q, dtype=float)
        if i < len(self._t) and self._t[i] == t:
            self._x[i], self._P[i] = x, P
            return
        self._t.insert(i, float(t))
        self._x.insert(i, x)
        self._P.insert(i, P)
        if len(self._t) > self.maxlen:
            del self._t[0], self._x[0], self._P[0]

    def at(self, t: float, max_gap_s: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(x_q, P_q) at time t, or None if no estimate lies within ``max_gap_s`` of it.

        Between two estimates at most ``max_gap_s`` apart: linear in time (Euler angles the short
        way round), with the covariance of a blend of the two, (1 - w) P0 + w P1 + w (1 - w) e e^T,
        where e is the step from one to the other that their velocities and rates do not explain
        (a measurement update, a filter's start). With the nearer estimate's covariance instead, a
        stamp just before UKF 1's first altitude got the fused estimate's 2.5 cm height std for a
        height interpolated 70 % of the way from the start's 0 m to the true 1.05 m: a replayed
        paper flight's UKF 2 started 0.36 m off from that pose and then gated every good one as an
        outlier.
        Otherwise from the nearest estimate, carried over the gap with its velocity and body
        rates, with the nearest estimate's covariance.
        """
        if not self._t:
            return None
        i = bisect.bisect_left(self._t, t)
        near = min((j for j in (i - 1, i) if 0 <= j < len(self._t)), key=lambda j: abs(self._t[j] - t))
        if abs(self._t[near] - t) > max_gap_s:
            return None
        if 0 < i < len(self._t) and self._t[i] - self._t[i - 1] <= max_gap_s:
            t0, t1 = self._t[i - 1], self._t[i]
            x0, x1 = self._x[i - 1], self._x[i].copy()
            x1[EULER] = x0[EULER] + wrap(x1[EULER] - x0[EULER])  # the short way round
            w = (t - t0) / (t1 - t0)
            e = np.zeros_like(x0)
            e[0:3] = x1[0:3] - x0[0:3] - 0.5 * (x0[3:6] + x1[3:6]) * (t1 - t0)
            e[EULER] = x1[EULER] - x0[EULER] - 0.5 * (_euler_rates(x0) + _euler_rates(x1)) * (t1 - t0)
            P = (1.0 - w) * self._P[i - 1] + w * self._P[i] + w * (1.0 - w) * np.outer(e, e)
            return (1.0 - w) * x0 + w * x1, P
        x = self._x[near].copy()
        dt = t - self._t[near]
        x[0:3] += x[3:6] * dt
        x[EULER] += _euler_rates(x) * dt
        return x, self._P[near].copy()


def _euler_rates(x_q: np.ndarray) -> np.ndarray:
    return np.asarray(euler_rates(x_q[EULER], x_q[9:12]), dtype=float).reshape(3)
