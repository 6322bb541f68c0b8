"""The NMPC on a clock that does not wait: each period's solve runs beside its caller.

A controller node ticks once per control period k and must publish period k's command at the
tick, on time, whatever the solver does: the drone flies on while it computes. The solve made at
tick j plans u_q(0..K) for periods j, j+1, ...; its u_q(1) is period j+1's command. When a solve
takes longer than a period (two cores shared by a whole graph), the tick that needed it sends
the newest finished plan's input for this period instead (its u_q(k - j): the plan shifted on,
as the controller's own fallback does), and the next solve starts only once the running one has
finished. :class:`PeriodScheduler` holds that bookkeeping, ROS-free; the node calls it.

With ``background`` false the solve runs inside :meth:`PeriodScheduler.solve`, as a lockstep
simulation wants (the plant waits for the tick, so the tick may wait for the solve).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from uav_landing.control import TOUCHDOWN, ControlOutput


@dataclass(frozen=True)
class Solved:
    """One finished solve: the tick it was made at, its output and the plan's inputs u_q(0..K-1)."""

    tick: int
    output: ControlOutput
    inputs: np.ndarray


class PeriodScheduler:
    """Runs ``controller.step`` for tick k while the caller goes on to tick k + 1.

    ``controller`` is an :class:`uav_landing.nmpc.NmpcController` (its ``step``, ``u_previous``,
    ``u_applied``, ``plan``, ``advance`` and ``mpc.solver.max_failures``). Every call to the
    controller, the caller's ``reset``/``retune`` included (:meth:`locked`), holds one lock, so a
    solve never sees its parameters change half-way.
    """

    def __init__(self, controller: Any, background: bool = True) -> None:
        self.controller = controller
        self.background = background
        self._lock = threading.Lock()
        self._done = threading.Condition()
        self._result: Solved | None = None  # the newest finished solve
        self._reported: Solved | None = None  # the newest one :meth:`command` handed out
        self._running = False
        self._last_tick: int | None = None  # the tick of the newest solve started
        self._generation = 0  # :meth:`drop` makes solves still running stale
        self.overruns = 0
        self.error: str | None = None
        """The last exception a background solve raised (its period then had no plan)."""
        """Ticks that found the previous solve still running (and flew the shifted plan)."""
        self._thread: threading.Thread | None = None
        self._job: tuple | None = None
        self._stop = False
        if background:
            self._thread = threading.Thread(target=self._work, name="nmpc-solve", daemon=True)
            self._thread.start()

    # -- what the caller sends at tick k --------------------------------------------------
    def command(self, tick: int) -> tuple[np.ndarray | None, ControlOutput | None]:
        """(the command for period ``tick``, the newest solve's output if not reported before).

        The command is u_q(tick - j) of the newest plan, made at tick j; None when there is none
        (nothing solved yet, or the newest plan is older than ``max_failures`` periods: hover).
        A complete manoeuvre's output comes with None: the motors stop.
        """
        with self._done:
            result = self._result
        fresh = None
        if result is not None and result is not self._reported:
            fresh, self._reported = result.output, result
        if result is None:
            return None, fresh
        out, age = result.output, tick - result.tick
        if out.complete or age < 1:
            return None, fresh
        if age == 1 or out.status == TOUCHDOWN:
            return np.array(out.u_q, dtype=float), fresh
        if age - 1 > self.controller.mpc.solver.max_failures or len(result.inputs) == 0:
            return None, fresh
        u = result.inputs[min(age, len(result.inputs) - 1)]
        return np.clip(u, -self.controller.u_B, self.controller.u_B), fresh

    @property
    def reported_tick(self) -> int | None:
        """The tick the newest output :meth:`command` handed out was solved at."""
        return None if self._reported is None else self._reported.tick

    def solve(self, tick: int, x_q: np.ndarray, x_m: np.ndarray, u_m: np.ndarray,
              u_previous: np.ndarray, u_applied: np.ndarray) -> bool:
        """Start the solve of ``tick`` from these estimates (the state at the tick), with
        ``u_applied`` the command sent for this period and ``u_previous`` the one flying until
        it acts. False if the previous solve is still running (counted in :attr:`overruns`)."""
        with self._done:
            if self._running:
                self.overruns += 1
                return False
            skipped = 0 if self._last_tick is None else max(tick - self._last_tick - 1, 0)
            self._last_tick = tick
            self._running = True
            job = (self._generation, tick, skipped, x_q, x_m, u_m, u_previous, u_applied)
            if self.background:
                self._job = job
                self._done.notify_all()
                return True
        self._run(job)
        return True

    def drop(self) -> None:
        """Forget every plan (hover, abort, a new manoeuvre): a solve still running is discarded."""
        with self._done:
            self._generation += 1
            self._result = self._reported = None
            self._last_tick = None

    def wait(self, timeout: float | None = None) -> bool:
        """Block until no solve runs (tests, shutdown); False on timeout."""
        with self._done:
            return self._done.wait_for(lambda: not self._running, timeout)

    def locked(self) -> threading.Lock:
        """The controller's lock: hold it to reset or retune the controller between solves."""
        return self._lock

    def close(self) -> None:
        with self._done:
            self._stop = True
            self._done.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    # -- the solving side -------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            with self._done:
                self._done.wait_for(lambda: self._job is not None or self._stop)
                if self._stop:
                    return
                job, self._job = self._job, None
            try:
                self._run(job)
            except Exception as exc:  # noqa: BLE001 - the thread must live on; the caller hovers
                self.error = f"{type(exc).__name__}: {exc}"

    def _run(self, job: tuple) -> None:
        generation, tick, skipped, x_q, x_m, u_m, u_previous, u_applied = job
        solved = None
        try:
            with self._lock:
                c = self.controller
                if skipped:
                    c.advance(skipped)
                c.u_previous, c.u_applied = np.array(u_previous, dtype=float), np.array(u_applied, dtype=float)
                out = c.step(x_q, x_m, u_m)
                inputs = np.array(c.plan.U, dtype=float) if c.plan is not None else np.zeros((0, 4))
            solved = Solved(tick, out, inputs)
        finally:
            with self._done:
                if solved is not None and generation == self._generation:
                    self._result = solved
                self._running = False
                self._done.notify_all()
