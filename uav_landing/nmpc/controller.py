"""The variable-horizon NMPC (Section III-D): the outer search over K around K_mean.

Each period: predict the platform, solve the inner NLP for every feasible candidate
K_mean - r .. K_mean + r, keep the cheapest (K_opt, X, U), set K_mean = K_opt and send u_q(1).
K_opt = 0 is the touchdown: the last command flies on for mpc.horizon.touchdown_hold_s (status
``touchdown``), then the manoeuvre is complete (motors off). Nothing unsafe leaves this class:
non-finite inputs are refused, a period whose solves all fail flies the previous plan shifted by
one step, and after ``max_failures`` such periods the command is hover; every command is clipped
to u_B.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np

from uav_landing.control import TOUCHDOWN, ControlOutput
from uav_landing.models import MobileRobotModel, PlatformGeometry
from uav_landing.nmpc.jit import cache_dir
from uav_landing.nmpc.problem import CostTerms, InnerSolution, InnerSolver, PlatformPredictor, compile_solver
from uav_landing.params import (InputBounds, LatencyParams, ModelParams, MpcParams, ParameterError, latency_problem,
                                load_model_params, load_mpc_params)

HOVER = np.zeros(4)


@dataclass
class _Plan:
    """The plan being flown: from the period it was made in, K steps of inputs and states."""

    K: int
    X: np.ndarray  # (K+1, 12)
    U: np.ndarray  # (K, 4), U[0] = the command applied while it was made

    def shifted(self) -> "_Plan":
        """The same plan one period later (what the drone should now be doing)."""
        return _Plan(max(self.K - 1, 0), self.X[1:], self.U[1:])


class NmpcController:
    """Variable-horizon NMPC; see :class:`uav_landing.control.LandingController` for the timing."""

    def __init__(self, model: ModelParams, mpc: MpcParams, backend: str | None = None):
        self.model = model
        self.mpc = mpc
        self.dt = model.dt
        self._check_latency(model.latency)
        self.backend = backend or mpc.solver.backend
        self.terms = CostTerms(model, mpc)
        self.geometry = PlatformGeometry.from_params(model.platform)
        self.u_B = np.array(model.input_bounds.u_B)
        self.c_land = model.superellipsoid.c
        K_max = mpc.horizon.K_max
        self._predict = PlatformPredictor(self.geometry, self.dt, K_max, self.c_land)
        if mpc.solver.jit:
            self._compile_missing(range(2, K_max + 1))
        # Every inner NLP is built here, once; a period only fills in parameters and guesses.
        self.solvers = {K: InnerSolver(self.terms, K, mpc, self.backend, jit=mpc.solver.jit)
                        for K in range(2, K_max + 1)}
        # The candidates of a period are independent NLPs with solvers of their own, and CasADi
        # lets go of Python's lock while it solves: threads run them side by side. The calling
        # thread is one of them (_solve_all).
        self._helpers = mpc.solver.threads - 1
        self._pool = ThreadPoolExecutor(self._helpers, "nmpc") if self._helpers > 0 else None
        self.K_mean = mpc.horizon.K_init
        self.u_applied = HOVER.copy()
        # The command that flies until u_applied takes effect, model.latency.command_s into a period.
        self.u_previous = HOVER.copy()
        self.plan: _Plan | None = None
        # last period's usable candidate solutions by K: the warm starts of this period's
        self._previous: dict[int, InnerSolution] = {}
        self.failures = 0
        self.done = False
        self.hold_left = 0  # periods the last command still flies after K_opt = 0

    def close(self) -> None:
        """Stop the solver threads (the controller cannot step after this)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)

    def retune(self, mpc: MpcParams, input_bounds: InputBounds, latency: LatencyParams | None = None) -> None:
        """New cost weights, input bounds u_B, search radius r and command latency (``latency``;
        None: unchanged), used from the next step on.

        They are NLP parameters or outer-loop settings, so nothing is rebuilt. What the solvers
        were built from (K_max, K_init, the solver and constraint settings, the superellipse
        exponent mu) cannot change here: ValueError names it.
        """
        fixed = {"mpc.horizon.K_max": (mpc.horizon.K_max, self.mpc.horizon.K_max),
                 "mpc.horizon.K_init": (mpc.horizon.K_init, self.mpc.horizon.K_init),
                 "mpc.solver": (mpc.solver, self.mpc.solver),
                 "mpc.constraints": (mpc.constraints, self.mpc.constraints),
                 "model.input_bounds.mu": (input_bounds.mu, self.model.input_bounds.mu)}
        changed = [name for name, (new, old) in fixed.items() if new != old]
        if changed:
            raise ValueError(f"built into the solvers, cannot change while running: {', '.join(changed)}")
        latency = self.model.latency if latency is None else latency
        self._check_latency(latency)
        self.model = dataclasses.replace(self.model, input_bounds=input_bounds, latency=latency)
        self.mpc = mpc
        self.terms.model, self.terms.mpc = self.model, mpc  # the NLPs read both at every solve
        self.u_B = np.array(input_bounds.u_B)

    @classmethod
    def from_files(cls, paths: Iterable[str | Path], model: ModelParams | None = None,
                   backend: str | None = None) -> "NmpcController":
        """Build from ROS 2 parameter files (``model`` may override, e.g. a scenario's platform)."""
        paths = list(paths)
        return cls(model or load_model_params(paths, "nmpc_controller"),
                   load_mpc_params(paths, "nmpc_controller"), backend)

    def _compile_missing(self, horizons: Iterable[int]) -> None:
        """Compile the solvers not yet in the cache, one worker process per core."""
        missing = [K for K in horizons
                   if not InnerSolver(self.terms, K, self.mpc, self.backend, jit=True, build=False)
                   .cache_path().is_file()]
        if not missing:
            return
        print(f"uav_landing: compiling the {self.backend} solvers for K = {', '.join(map(str, missing))} "
              f"once (cached in {cache_dir()}) ...", file=sys.stderr, flush=True)
        workers = min(len(missing), os.cpu_count() or 1)
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            list(pool.map(compile_solver, *zip(*[(self.model, self.mpc, K, self.backend) for K in missing])))

    # -- the LandingController face ----------------------------------------------------------
    def reset(self, x_q: np.ndarray, x_m: np.ndarray, u_m: np.ndarray, u_applied: np.ndarray) -> None:
        """Start a manoeuvre: a cold solve at K_init (many iterations, before the flight)."""
        self.K_mean = self.mpc.horizon.K_init
        self.u_applied = self._clip(np.asarray(u_applied, dtype=float))
        self.u_previous = self.u_applied.copy()
        self.plan = None
        self._previous = {}
        self.failures = 0
        self.done = False
        self.hold_left = 0
        if not self._finite(x_q, x_m, u_m):
            raise ValueError("cannot start a manoeuvre from a non-finite state")
        K = max(self.K_mean, 2)
        pred = self._predict(x_m, u_m)
        guess = np.tile(self.u_applied, (K, 1))
        sol = self.solvers[K].solve(x_q, self.u_applied, pred, self._d_init(x_q, pred), guess,
                                    max_iter=self.mpc.solver.cold_max_iter)
        if sol.usable:  # the first period starts warm from it
            self.plan = _Plan(K, sol.X, sol.U)
            self._previous = {K: sol}

    def step(self, x_q: np.ndarray, x_m: np.ndarray, u_m: np.ndarray) -> ControlOutput:
        t0 = time.perf_counter()
        if self.done:
            return self._touched_down()
        if not self._finite(x_q, x_m, u_m):
            return self._fallback("refused: non-finite state or platform input", t0)
        x_q, x_m, u_m = (np.asarray(a, dtype=float) for a in (x_q, x_m, u_m))
        x_q, x_m = self._at_command_time(x_q, x_m, u_m)
        K_max = self.mpc.horizon.K_max
        pred = self._predict(x_m, u_m)
        d_init = self._d_init(x_q, pred)
        best: InnerSolution | None = None
        candidates: dict[int, float] = {}
        total_iterations = 0
        Ks = self._candidates()
        guesses = {K: self._guess(K) for K in Ks if K >= 2}

        def roll_out(K: int) -> InnerSolution:  # K = 0, 1: nothing to solve
            J, X = self.terms.rollout_cost(K, x_q, self.u_applied, pred, d_init)
            return InnerSolution(K, X, np.tile(self.u_applied, (K, 1)), J, 0, np.isfinite(J), "roll-out")

        # Only the solver calls go to the threads: the Python around them would hold the
        # interpreter's lock while the other thread waits for it between its CasADi calls.
        jobs = {K: self.solvers[K].prepare(x_q, self.u_applied, pred, d_init, guesses[K]) for K in guesses}
        self._solve_all(jobs)
        solutions = {K: self.solvers[K].finish(jobs[K]) if K in jobs else roll_out(K) for K in Ks}
        for K, sol in solutions.items():  # in candidate order, so that ties go the same way
            candidates[K] = sol.cost if sol.usable else np.inf
            total_iterations += sol.iterations
            if sol.usable and (best is None or sol.cost < best.cost):
                best = sol
        self._previous = {K: sol for K, sol in solutions.items() if sol.usable and K >= 2}
        if best is None:
            return self._fallback("fallback: every candidate horizon failed", t0, candidates)
        self.failures = 0
        self.K_mean = best.K
        self.plan = _Plan(best.K, best.X, best.U)
        if best.K == 0:
            self.done = True
            self.hold_left = int(np.ceil(self.mpc.horizon.touchdown_hold_s / self.dt - 1e-9))
            return self._touched_down(solve_ms=self._ms(t0), iterations_total=total_iterations, cost=best.cost,
                                      plan=best.X, candidates=candidates)
        # u_q(1) of the plan; a K = 1 plan has none and holds u_q(0) for its last period
        u_next = self._clip(best.U[1] if best.K >= 2 else best.U[0])
        self.u_previous, self.u_applied = self.u_applied, u_next
        return ControlOutput(u_next, best.K, "ok", self._ms(t0), best.iterations, total_iterations,
                             best.cost, best.X, candidates)

    def advance(self, periods: int) -> None:
        """Account for ``periods`` control periods that flew without a solve (a caller whose
        solve overran sent the plan's own inputs meanwhile): the plan, the horizon's countdown
        and the warm starts move on by as many periods, as if each had been a fallback."""
        if periods <= 0 or self.done:
            return
        for _ in range(periods):
            if self.plan is not None:
                self.plan = self.plan.shifted()
        # last period's candidates are guesses for one period later only; the shifted plan serves
        self._previous = {}
        self.K_mean = max(self.K_mean - periods, 0)

    # -- helpers ---------------------------------------------------------------------------
    def _touched_down(self, **figures) -> ControlOutput:
        """A period after K_opt = 0: the last command again while the hold lasts, then complete.

        The command is the one flying (u_applied): the plan's last, which J_L's normal-acceleration
        term made one that keeps approaching the plane at weights.touchdown_speed_mps."""
        if self.hold_left > 0:
            self.hold_left -= 1
            return ControlOutput(self.u_applied.copy(), 0, TOUCHDOWN, **figures)
        return ControlOutput(HOVER.copy(), 0, "complete", **figures)

    def _solve_all(self, jobs: dict) -> None:
        """Run the prepared solves, longest first, each on the next free thread, this one included.

        The calling thread takes jobs as the helper threads do, instead of waking two pool
        threads and waiting for them: paired over eight uav-landing-bench runs on two cores, the
        period's median 10.5 against 11.3 ms (lower in 7 of 8), p95 17.0 against 17.6, max 19.4
        against 20.2, with the same plans.
        """
        order = iter(sorted(jobs, reverse=True))
        if self._pool is None or len(jobs) < 2:
            for K in order:
                self.solvers[K].run(jobs[K])
            return
        lock = threading.Lock()

        def drain() -> None:
            while True:
                with lock:
                    K = next(order, None)
                if K is None:
                    return
                self.solvers[K].run(jobs[K])

        helpers = [self._pool.submit(drain) for _ in range(min(self._helpers, len(jobs) - 1))]
        drain()
        for h in helpers:
            h.result()

    def _check_latency(self, latency: LatencyParams) -> None:
        problem = latency_problem(latency.command_s, self.dt)
        if problem:
            raise ParameterError(problem)

    def _at_command_time(self, x_q: np.ndarray, x_m: np.ndarray, u_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The state when u_applied starts to act: model.latency.command_s on, under u_previous.

        A plan assumes u_q(0) acts from x_q(0) on. Measured, a command reached the simulated drone
        6-24 ms after its tick through free-running ROS nodes, and 10 ms of it unaccounted for
        lands the paper's scenario at 0.43 m/s instead of 0.15 (30 ms: a crash): the flare comes
        late. So the plan starts where the drone will be when its first command arrives.
        """
        tau = self.model.latency.command_s
        if tau <= 0.0:
            return x_q, x_m
        x_q = np.asarray(self.terms.quad.step(x_q, self.u_previous, dt=tau, integrator="rk4",
                                              substeps=max(1, int(np.ceil(tau / 0.01)))), dtype=float)
        return x_q.reshape(-1), MobileRobotModel.step(x_m, u_m, tau)

    def _candidates(self) -> list[int]:
        r, K_max = self.mpc.horizon.search_radius, self.mpc.horizon.K_max
        return [K for K in range(self.K_mean - r, self.K_mean + r + 1) if 0 <= K <= K_max]

    def _guess(self, K: int) -> np.ndarray:
        """u_q(1..K) for a candidate K: a plan of last period shifted by one, its last input held.

        That plan is last period's K + 1 candidate where it was solved: it ends when this one
        does, so its funnel and landing cost sit at the same times. The others start from the
        K_opt plan, as all did before. ROS-free, iterations per period: paper.yaml 36.8 -> 33.1
        on average (worst 63 -> 52), steep 40.4 -> 37.0; the flat scenarios +1 to +3 (worst
        period still lower); the same landings.
        """
        source = self._previous.get(K + 1)
        if source is None:
            if self.plan is None or self.plan.K < 2:
                return np.tile(self.u_applied, (K, 1))
            source = self.plan
        U = source.U[2:]  # u_q(2..) of that plan = u_q(1..) of this one
        if len(U) == 0:
            U = source.U[-1:]
        idx = np.minimum(np.arange(K), len(U) - 1)
        return U[idx]

    def _fallback(self, why: str, t0: float, candidates: dict[int, float] | None = None) -> ControlOutput:
        self.failures += 1
        self._previous = {}  # a period behind now: only the plan itself is shifted on
        if self.plan is not None and self.failures <= self.mpc.solver.max_failures:
            self.plan = self.plan.shifted()
            if self.plan.K >= 2:
                u_next = self._clip(self.plan.U[1])
                self.u_previous, self.u_applied = self.u_applied, u_next
                # a fallback never ends the manoeuvre: it keeps at least one step to go
                return ControlOutput(u_next, max(self.plan.K, 1), f"{why}; flying the shifted plan",
                                     self._ms(t0), plan=self.plan.X, candidates=candidates or {})
        self.plan = None
        self.u_previous, self.u_applied = self.u_applied, HOVER.copy()
        self.K_mean = self.mpc.horizon.K_init
        return ControlOutput(HOVER.copy(), max(self.K_mean, 1), f"hover: {why}", self._ms(t0),
                             candidates=candidates or {})

    def _clip(self, u: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(u, dtype=float), -self.u_B, self.u_B)

    def _d_init(self, x_q: np.ndarray, pred) -> float:
        # to the landing target, not the robot's origin: it must reach 0 at touchdown
        return float(np.linalg.norm(x_q[0:3] - pred.P_target[0]))

    @staticmethod
    def _finite(*arrays: np.ndarray) -> bool:
        try:
            return all(np.all(np.isfinite(np.asarray(a, dtype=float))) for a in arrays)
        except (TypeError, ValueError):
            return False

    @staticmethod
    def _ms(t0: float) -> float:
        return (time.perf_counter() - t0) * 1e3
