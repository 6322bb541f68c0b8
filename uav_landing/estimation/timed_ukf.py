"""What both UKFs share: filterpy's UKF with angle-aware means and residuals, and time-stamped measurements.

Time handling, the same for every stream of both filters. Messages carry their capture time as
their stamp and reach a filter each with its stream's latency (navdata 25-65 ms, camera frames
100-150 ms), so they arrive out of stamp order: a marker pose after ranges 0.1 s newer, a
velocity after IMU samples 40 ms newer. Every measurement, and every command (an input event),
is fused at its own stamp, with the result the filter would have reached had all arrived in
stamp order (equal stamps in arrival order):

- an event stamped at or after the filter's time predicts the filter to its stamp and is
  applied. It predicts whatever becomes of it (fused, gated, rejected), so the steps the filter
  takes do not depend on a verdict that a replay may change;
- each event is kept, with a snapshot of the filter just before it (x, P, the sigma points, the
  time, and the subclass's own state named in ``_replayed``, as copies), while its stamp lies
  within ``replay_window_s`` of the filter's time;
- an event stamped before the filter's time is fused at its stamp: the filter goes back to the
  snapshot before the first kept event stamped after it, applies it, re-applies the later kept
  events in stamp order and predicts on to the time it had reached, so its clock never moves
  back. A replay re-applies at most the events of the window: at worst, an event at the window's
  edge, the window times the rate of all events (UKF 1 at 0.3 s: 45 events, 25-40 ms). With
  navdata's latencies UKF 1 costs about 1.5 times its in-order CPU time (the velocity 40 ms and
  the command 10 ms behind the IMU), UKF 2 twice (marker poses 0.12 s behind the ranges);
- one stamped before the oldest state the filter can go back to (its start, or the window's
  edge) by at most ``late_tolerance_s`` is fused at that state, as if taken then; the error that
  makes is at most the tolerance times the rate of change of the measured quantity;
- an older one, or one with a NaN or infinite field, is dropped before it enters the history
  and counted in ``dropped`` under ``"<stream>.stale"`` or ``"<stream>.nan"``, and one whose
  update fails numerically (a non-finite result, P no longer positive definite) is undone and
  counted as ``"<stream>.rejected"``; nothing raises, and the filter keeps predicting. There is
  no innovation (chi-square) gate here: a finite outlier is fused (the nodes refuse physically
  impossible values before they get here: :mod:`uav_landing.estimation.guards`);
- one stamped more than ``max_prediction_s`` after the filter's time raises ValueError before it
  enters the history (the filter unchanged): no prediction is longer than that bound, so none
  runs unbounded on a stamp from another clock (+1e5 s: ten million integration steps). The
  nodes drop such a message and, where the stamp is good and the filter is what is behind (its
  sensors were silent that long), start the filter again from the next measurement;
- each event counts once in ``accepted`` and ``dropped`` (the nodes publish them): when a replay
  changes what became of a kept event (a range fused on arrival, dropped once the older marker
  pose is in), its count moves with it, so the counts are those of the stamp-order run;
- ``predict(t)`` to a time at or before the filter's is a no-op, so no stream ever moves it back;
  one that moves it is kept as an event too, so a replay takes the same steps.

A replay applies the parameters in force (a ``retune`` is not an event), and what is not an
event (a caller setting ``ukf.x`` or an attribute directly) is undone by a replay from before it.

:meth:`TimedUKF.state_after` gives the filter as it was just after the events up to a time (the
newest measurement's, say, with the commands applied after it left out), for an output that must
not claim a time only commands have reached.
"""

from __future__ import annotations

import bisect
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from uav_landing.estimation.guards import MAX_PREDICTION_S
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


def _finite(t: Any, values: Sequence[Any]) -> bool:
    return bool(np.isfinite(t)) and all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in values)


def _copied(value: Any) -> Any:
    return value.copy() if isinstance(value, np.ndarray) else value


@dataclass(frozen=True)
class FilterState:
    """The filter at one time: mean, covariance and the subclass's ``_replayed`` attributes (copies)."""

    t: float
    x: np.ndarray
    P: np.ndarray
    extra: dict[str, Any] = field(default_factory=dict)


class _Event:
    """One kept event: how to apply it again, the filter just before it, and what it counted."""

    __slots__ = ("t", "stream", "method", "args", "before", "counts")

    def __init__(self, t: float, stream: str, method: str, args: tuple[Any, ...]):
        self.t, self.stream, self.method, self.args = t, stream, method, args
        self.before: tuple[Any, ...] | None = None
        self.counts: tuple[Counter[str], Counter[str]] | None = None


class TimedUKF:
    """A filterpy UKF with a clock, white-noise process densities, counters of dropped measurements,
    and the history that fuses late measurements at their stamps (module docstring).

    ``fx_batch(sigmas, dt)`` propagates the sigma points (one per row) over dt. A subclass applies
    each event through :meth:`_event`, by a method that first brings the filter to the event's
    stamp (:meth:`_advance`); it names in ``_replayed`` the attributes its events change, and
    overrides :meth:`_predict` (not :meth:`predict`) to act on every step.

    ``max_prediction_s``: the longest prediction taken, by an event or :meth:`transform`; a longer
    one raises ValueError (module docstring).
    """

    _replayed: tuple[str, ...] = ()
    """The subclass's attributes that events change: kept (copied) with each snapshot, restored with it."""

    def __init__(self, fx_batch: Callable[[np.ndarray, float], np.ndarray], x0: Any, P0: Any, t0: float,
                 q_density: Any, sigma: SigmaPointParams, angles: Sequence[int], late_tolerance_s: float,
                 replay_window_s: float, max_prediction_s: float = MAX_PREDICTION_S):
        if not max_prediction_s > 0.0:
            raise ValueError(f"max_prediction_s must be positive, got {max_prediction_s}")
        self.max_prediction_s = float(max_prediction_s)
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
        self.late_tolerance_s = float(late_tolerance_s)
        self.replay_window_s = float(replay_window_s)
        self.t = float(t0)
        self.dropped: Counter[str] = Counter()
        """Dropped measurements by ``"<stream>.<reason>"``, reason ``stale``, ``nan`` or ``rejected``."""
        self.accepted: Counter[str] = Counter()
        """Fused measurements by stream."""
        # the kept events in stamp order, and their stamps (for bisect)
        self._events: list[_Event] = []
        self._stamps: list[float] = []

    @property
    def state(self) -> np.ndarray:
        return self.ukf.x.copy()

    @property
    def covariance(self) -> np.ndarray:
        return self.ukf.P.copy()

    @property
    def finite(self) -> bool:
        """Whether the state, its covariance and the clock are all finite (else the filter is lost:
        the nodes start it again from their next measurement)."""
        return bool(np.isfinite(self.t) and np.all(np.isfinite(self.ukf.x)) and np.all(np.isfinite(self.ukf.P)))

    @property
    def healthy(self) -> bool:
        """:attr:`finite`, and the covariance positive definite (the next sigma points need it)."""
        if not self.finite:
            return False
        try:
            np.linalg.cholesky(self.ukf.P)
        except np.linalg.LinAlgError:
            return False
        return True

    @property
    def unhealthy_reason(self) -> str:
        """Why the filter is not :attr:`healthy`, in the words the nodes' reset reports use."""
        return "the state went non-finite" if not self.finite else "the covariance is no longer positive definite"

    def _check_span(self, what: str, t: float) -> None:
        """ValueError for a prediction from the filter's time to t longer than ``max_prediction_s``."""
        if t - self.t > self.max_prediction_s:
            raise ValueError(f"{what} at t = {t:.6g} s is {t - self.t:.6g} s after the filter's time "
                             f"{self.t:.6g} s: predictions longer than {self.max_prediction_s:g} s are refused")

    def state_after(self, t: float) -> FilterState | None:
        """The filter just after its events stamped at or before t (those after t left out), or None
        when the history no longer reaches back to t.

        Its time is that of the last of those events (t itself when one is stamped t); the current
        state when no kept event is stamped after t.
        """
        i = bisect.bisect_right(self._stamps, t)
        if i == len(self._events):
            return FilterState(self.t, self.ukf.x.copy(), self.ukf.P.copy(),
                               {name: _copied(getattr(self, name)) for name in self._replayed})
        x, P, _sigmas, t_before, extra = self._events[i].before
        if i == 0 and t_before > t:
            return None  # the events up to t have left the window, and later ones are in the state
        return FilterState(t_before, x.copy(), P.copy(), {n: _copied(v) for n, v in zip(self._replayed, extra)})

    def predict(self, t: float) -> None:
        """Propagate the process model to time t (no-op if t is not after the filter's time).

        Kept in the history like a measurement: a replay over it takes the same steps.
        """
        if np.isfinite(t) and t <= self.t:
            return
        self._event("predict", t, (), "_predict", t)

    def _predict(self, t: float) -> None:
        """The process model to time t (no-op if t is not after the filter's time), outside the history."""
        if t <= self.t:
            return
        self._check_span("a prediction", t)
        dt = t - self.t
        self.ukf.Q = np.diag(self._q * dt)
        self.ukf.predict(dt=dt, UT=unscented_transform_rows)
        self.ukf.P = 0.5 * (self.ukf.P + self.ukf.P.T)
        self.t = float(t)

    def set_process_noise(self, q_density: Any, late_tolerance_s: float, replay_window_s: float) -> None:
        """White-noise densities (one per state), the late tolerance and the replay window, from the next step on."""
        q = np.asarray(q_density, dtype=float)
        if q.shape != self._q.shape:
            raise ValueError(f"{q.shape[0] if q.ndim else 1} process noise densities for {self._q.shape[0]} states")
        self._q = q ** 2
        self.late_tolerance_s = float(late_tolerance_s)
        self.replay_window_s = float(replay_window_s)

    # -- the history -------------------------------------------------------------------------

    def _event(self, stream: str, t: float, values: Sequence[Any], method: str, *args: Any) -> bool:
        """Apply ``self.<method>(*args)``, an event stamped t, at its stamp (module docstring).

        ``values``: what must be finite for the event to enter the history. The method brings the
        filter to t itself (:meth:`_advance`) and returns whether it fused the event.
        """
        if not _finite(t, values):
            self.dropped[f"{stream}.nan"] += 1
            return False
        t = float(t)
        self._check_span(f"a {stream} event", t)  # before it enters the history: the filter stays as it was
        i = bisect.bisect_right(self._stamps, t)  # after the kept events stamped at t: arrival order
        oldest = self._events[i].before[3] if i < len(self._events) else self.t
        # older than the window (by more than the tolerance), or before the state it would be
        # fused at by more than the tolerance (the filter's start; the window's edge)
        if (t < self.t - self.replay_window_s - self.late_tolerance_s
                or t < oldest - self.late_tolerance_s):
            self.dropped[f"{stream}.stale"] += 1
            return False
        event = _Event(t, stream, method, args)
        if i == len(self._events):
            ok = self._apply(event)
            self._events.append(event)
            self._stamps.append(t)
        else:
            ok = self._replay(i, event)
        edge = bisect.bisect_left(self._stamps, self.t - self.replay_window_s)
        if edge:
            del self._events[:edge], self._stamps[:edge]
        return ok

    def _replay(self, i: int, event: _Event) -> bool:
        """Apply ``event`` before the kept events from index i on, and those again after it."""
        reached = self.t
        now = self._snapshot()
        self._restore(self._events[i].before)
        try:
            ok = self._apply(event)
        except BaseException:
            self._restore(now)  # a malformed late event leaves the filter (and the history) as it was
            raise
        later = self._events[i:]
        self._events.insert(i, event)
        self._stamps.insert(i, event.t)
        for e in later:
            self._apply(e)
        # the events took the filter back to where it was, as each predicts to its stamp; this
        # keeps the clock from moving back should one not
        self._predict(reached)
        return ok

    def _apply(self, event: _Event) -> bool:
        """Snapshot, then apply the event; its counts replace those of its previous application."""
        event.before = self._snapshot()
        totals = self.accepted, self.dropped
        self.accepted, self.dropped = Counter(), Counter()
        try:
            ok = bool(getattr(self, event.method)(*event.args))
        finally:
            counts = self.accepted, self.dropped
            self.accepted, self.dropped = totals
        if event.counts is not None:
            self.accepted -= event.counts[0]
            self.dropped -= event.counts[1]
        self.accepted += counts[0]
        self.dropped += counts[1]
        event.counts = counts
        return ok

    def _snapshot(self) -> tuple[Any, ...]:
        # the arrays only: filterpy's other attributes (K, S, x_prior...) are outputs, recomputed by
        # every step, and Q is set before every predict
        u = self.ukf
        return (u.x.copy(), u.P.copy(), u.sigmas_f.copy(), self.t,
                tuple(_copied(getattr(self, name)) for name in self._replayed))

    def _restore(self, snapshot: tuple[Any, ...]) -> None:
        # copies: an event may change the arrays in place, and the snapshot stays in the history
        x, P, sigmas, t, extra = snapshot
        self.ukf.x, self.ukf.P, self.ukf.sigmas_f, self.t = x.copy(), P.copy(), sigmas.copy(), t
        for name, value in zip(self._replayed, extra):
            setattr(self, name, _copied(value))

    def _advance(self, t: float) -> None:
        """Bring the filter to the stamp t of the event being applied (at or before t: it stays)."""
        if t > self.t:
            self._predict(t)
        else:
            # filterpy's update uses the sigma points of the last predict: after an update at
            # the same time they no longer describe (x, P).
            self.ukf.sigmas_f = self.points.sigma_points(self.ukf.x, self.ukf.P)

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
                  t: float | None = None, rows: bool = False,
                  at: FilterState | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Mean and covariance of g(x) by the unscented transform, at the filter's time or predicted to a later t.

        Predicting here leaves the filter where it is: a caller can publish at its own clock
        and still fuse measurements stamped before it (a camera's latency). ``rows``: g takes
        all sigma points at once, as in :meth:`_update`. ``at``: of that state instead
        (:meth:`state_after`), as it is (t is ignored). A prediction longer than
        ``max_prediction_s`` raises ValueError.
        """
        x, P = self.ukf.x, self.ukf.P
        if at is not None:
            x, P, t = at.x, at.P, None
        if t is not None and np.isfinite(t) and t > self.t:
            self._check_span("an output", t)
            dt = t - self.t
            x, P = unscented_transform_rows(self.ukf.fx_batch(self.points.sigma_points(x, P), dt),
                                            self.points.Wm, self.points.Wc, np.diag(self._q * dt),
                                            self._mean, self._residual)
        sigmas = self.points.sigma_points(x, P)
        Y = np.asarray(g(sigmas)) if rows else np.array([g(s) for s in sigmas])
        return unscented_transform_rows(Y, self.points.Wm, self.points.Wc, None,
                                        angle_mean(angles) if angles else None,
                                        angle_residual(angles) if angles else None)
