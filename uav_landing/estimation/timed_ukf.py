"""What both UKFs share: filterpy's UKF with angle-aware means and residuals, and time-stamped measurements.

Time handling, the same for every stream of both filters:

- a measurement stamped after the filter's time first predicts the filter to its stamp;
- one stamped at most ``late_tolerance_s`` before the filter's time (a message overtaken by a
  faster stream, DDS jitter) is fused as if taken now; the error that makes is at most the
  tolerance times the rate of change of the measured quantity;
- an older one, or one with a NaN or infinite field, is dropped and counted in ``dropped`` under
  ``"<stream>.stale"`` or ``"<stream>.nan"``, and one whose update fails numerically (a
  non-finite result, P no longer positive definite) is undone and counted as
  ``"<stream>.rejected"``; nothing raises, and the filter keeps predicting. There is no
  innovation (chi-square) gate: a finite outlier is fused;
- ``predict(t)`` to a time at or before the filter's is a no-op, so no stream ever moves it back.
"""

from __future__ import annotations

from collections import Counter
from typing import Any, Callable, Sequence

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from uav_landing.params import SigmaPointParams


def wrap(a: Any) -> Any:
    """Angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def angle_mean(angles: Sequence[int]) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """Weighted sigma-point mean, angles averaged as wrapped offsets from the first (central) point.

    Offsets rather than sines and cosines: Merwe's weights can be negative, and the offsets
    stay exact for any weights as long as the points span less than pi.
    """
    idx = list(angles)

    def mean(sigmas: np.ndarray, Wm: np.ndarray) -> np.ndarray:
        d = sigmas - sigmas[0]
        d[:, idx] = wrap(d[:, idx])
        m = sigmas[0] + Wm @ d
        m[idx] = wrap(m[idx])
        return m

    return mean


def angle_residual(angles: Sequence[int]) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """a - b with the angles wrapped: a yaw of +179 deg against -179 deg is 2 deg apart, not 358."""
    idx = list(angles)

    def residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        d = np.subtract(a, b)
        d[..., idx] = wrap(d[..., idx])
        return d

    return residual


def unscented_transform_rows(sigmas: np.ndarray, Wm: np.ndarray, Wc: np.ndarray, noise_cov: Any = None,
                             mean_fn: Any = None, residual_fn: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """filterpy's ``unscented_transform`` for residual functions that take all sigma points at once."""
    x = Wm @ sigmas if mean_fn is None else mean_fn(sigmas, Wm)
    Y = (residual_fn or np.subtract)(sigmas, x)
    P = (Y.T * Wc) @ Y
    return x, P if noise_cov is None else P + noise_cov


class _BatchUKF(UnscentedKalmanFilter):
    """filterpy's UKF with the process model and the residuals applied to all sigma points in one call."""

    def __init__(self, fx_batch: Callable[[np.ndarray, float], np.ndarray], *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.fx_batch = fx_batch

    def compute_process_sigmas(self, dt: float, fx: Any = None, **fx_args: Any) -> None:
        self.sigmas_f = self.fx_batch(self.points_fn.sigma_points(self.x, self.P), dt)

    def cross_variance(self, x: np.ndarray, z: np.ndarray, sigmas_f: np.ndarray,
                       sigmas_h: np.ndarray) -> np.ndarray:
        return (self.residual_x(sigmas_f, x).T * self.Wc) @ self.residual_z(sigmas_h, z)


class TimedUKF:
    """A filterpy UKF with a clock, white-noise process densities, and counters of dropped measurements.

    ``fx_batch(sigmas, dt)`` propagates the sigma points (one per row) over dt.
    """

    def __init__(self, fx_batch: Callable[[np.ndarray, float], np.ndarray], x0: Any, P0: Any, t0: float,
                 q_density: Any, sigma: SigmaPointParams, angles: Sequence[int], late_tolerance_s: float):
        n = len(x0)
        self.points = MerweScaledSigmaPoints(n, sigma.alpha, sigma.beta, sigma.kappa)
        self._angles = list(angles)
        self._mean = angle_mean(angles)
        self._residual = angle_residual(angles)

        def state_add(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
            y = x + dx
            y[self._angles] = wrap(y[self._angles])
            return y

        self.ukf = _BatchUKF(fx_batch, n, 1, 0.0, None, None, self.points, x_mean_fn=self._mean,
                             residual_x=self._residual, state_add=state_add)
        self.ukf.x = np.array(x0, dtype=float)
        self.ukf.x[self._angles] = wrap(self.ukf.x[self._angles])
        self.ukf.P = np.array(P0, dtype=float)
        self._q = np.asarray(q_density, dtype=float) ** 2
        self.late_tolerance_s = late_tolerance_s
        self.t = float(t0)
        self.dropped: Counter[str] = Counter()
        """Dropped measurements by ``"<stream>.<reason>"``, reason ``stale``, ``nan`` or ``rejected``."""
        self.accepted: Counter[str] = Counter()
        """Fused measurements by stream."""

    @property
    def state(self) -> np.ndarray:
        return self.ukf.x.copy()

    @property
    def covariance(self) -> np.ndarray:
        return self.ukf.P.copy()

    def predict(self, t: float) -> None:
        """Propagate the process model to time t (no-op if t is not after the filter's time)."""
        if not np.isfinite(t):
            self.dropped["predict.nan"] += 1
            return
        if t <= self.t:
            return
        dt = t - self.t
        self.ukf.Q = np.diag(self._q * dt)
        self.ukf.predict(dt=dt, UT=unscented_transform_rows)
        self.ukf.P = 0.5 * (self.ukf.P + self.ukf.P.T)
        self.t = float(t)

    def set_process_noise(self, q_density: Any, late_tolerance_s: float) -> None:
        """White-noise densities (one per state) and the late tolerance, from the next step on."""
        q = np.asarray(q_density, dtype=float)
        if q.shape != self._q.shape:
            raise ValueError(f"{q.shape[0] if q.ndim else 1} process noise densities for {self._q.shape[0]} states")
        self._q = q ** 2
        self.late_tolerance_s = float(late_tolerance_s)

    def _accept(self, stream: str, t: float, *values: Any) -> bool:
        """Gate a measurement (module docstring) and bring the filter to its time."""
        if not np.isfinite(t) or not all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in values):
            self.dropped[f"{stream}.nan"] += 1
            return False
        if t < self.t - self.late_tolerance_s:
            self.dropped[f"{stream}.stale"] += 1
            return False
        if t > self.t:
            self.predict(t)
        else:
            # filterpy's update uses the sigma points of the last predict: after an update at
            # the same time they no longer describe (x, P).
            self.ukf.sigmas_f = self.points.sigma_points(self.ukf.x, self.ukf.P)
        return True

    def _update(self, stream: str, z: np.ndarray, R: np.ndarray, hx: Callable[[np.ndarray], np.ndarray],
                z_angles: Sequence[int] = (), rows: bool = False) -> bool:
        """filterpy's update; one that fails numerically is undone and counted.

        ``rows``: hx takes all sigma points at once (one per row) and returns one measurement per row.
        """
        self.ukf.residual_z = angle_residual(z_angles) if z_angles else np.subtract
        self.ukf.z_mean = angle_mean(z_angles) if z_angles else None
        x, P = self.ukf.x.copy(), self.ukf.P.copy()
        try:
            with np.errstate(all="ignore"):
                if rows:
                    # filterpy asks hx for one sigma point after the other, in order
                    Z = iter(hx(self.ukf.sigmas_f))
                    hx = lambda _s: next(Z)  # noqa: E731
                self.ukf.update(np.asarray(z, dtype=float), R=R, UT=unscented_transform_rows, hx=hx)
            self.ukf.P = 0.5 * (self.ukf.P + self.ukf.P.T)
            ok = bool(np.all(np.isfinite(self.ukf.x)) and np.all(np.isfinite(self.ukf.P)))
            np.linalg.cholesky(self.ukf.P)  # the next sigma points need P > 0
        except (np.linalg.LinAlgError, ValueError):
            ok = False
        if not ok:
            self.ukf.x, self.ukf.P = x, P
            self.dropped[f"{stream}.rejected"] += 1
            return False
        self.accepted[stream] += 1
        return True

    def transform(self, g: Callable[[np.ndarray], np.ndarray], angles: Sequence[int] = (),
                  t: float | None = None, rows: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Mean and covariance of g(x) by the unscented transform, at the filter's time or predicted to a later t.

        Predicting here leaves the filter where it is: a caller can publish at its own clock
        and still fuse measurements stamped before it (a camera's latency). ``rows``: g takes
        all sigma points at once, as in :meth:`_update`.
        """
        x, P = self.ukf.x, self.ukf.P
        if t is not None and np.isfinite(t) and t > self.t:
            dt = t - self.t
            x, P = unscented_transform_rows(self.ukf.fx_batch(self.points.sigma_points(x, P), dt),
                                            self.points.Wm, self.points.Wc, np.diag(self._q * dt),
                                            self._mean, self._residual)
        sigmas = self.points.sigma_points(x, P)
        Y = np.asarray(g(sigmas)) if rows else np.array([g(s) for s in sigmas])
        return unscented_transform_rows(Y, self.points.Wm, self.points.Wc, None,
                                        angle_mean(angles) if angles else None,
                                        angle_residual(angles) if angles else None)
