"""PeriodScheduler: the command of every period goes out on time, whatever the solve takes."""

import threading
from types import SimpleNamespace

import numpy as np

from uav_landing.control import TOUCHDOWN, ControlOutput
from uav_landing.nmpc.scheduler import PeriodScheduler

U_B = np.array([1.0, 0.35, 0.35, 1.57])


class FakeController:
    """Plans u_q(i) = [tick + i/10, 0, 0, 0] for K periods; a solve waits for ``gate`` when set."""

    def __init__(self, K=5, max_failures=3):
        self.mpc = SimpleNamespace(solver=SimpleNamespace(max_failures=max_failures))
        self.u_B = U_B
        self.K, self.tick = K, 0
        self.plan = None
        self.u_previous = self.u_applied = np.zeros(4)
        self.advanced: list[int] = []
        self.seen: list[tuple] = []
        self.gate: threading.Event | None = None
        self.complete_at: int | None = None

    def advance(self, periods):
        self.advanced.append(periods)
        self.tick += periods

    def step(self, x_q, x_m, u_m):
        if self.gate is not None:
            assert self.gate.wait(5.0)
        self.seen.append((self.tick, self.u_previous.copy(), self.u_applied.copy()))
        U = np.zeros((self.K, 4))
        U[:, 0] = 0.01 * self.tick + 0.001 * np.arange(self.K)
        self.plan = SimpleNamespace(U=U)
        K_opt = 0 if self.complete_at == self.tick else self.K
        out = ControlOutput(U[1].copy(), K_opt, "ok" if K_opt else "complete")
        self.tick += 1
        return out


def _solve(s, tick, u=np.zeros(4)):
    return s.solve(tick, np.zeros(12), np.zeros(10), np.zeros(2), np.zeros(4), u)


def test_in_tick_each_period_flies_the_previous_solves_u1():
    c = FakeController()
    s = PeriodScheduler(c, background=False)
    assert s.command(0) == (None, None)  # nothing solved yet: the caller hovers
    assert _solve(s, 0)
    u, out = s.command(0)  # the solve of this very tick: its output, no command for now
    assert u is None and out.K_opt == 5
    u, out = s.command(1)
    assert np.allclose(u, [0.001, 0, 0, 0]) and out is None  # u_q(1) of tick 0's plan, reported once
    assert _solve(s, 1, u)
    assert np.allclose(c.seen[-1][2], u)  # the solve fixes what was sent as its u_q(0)
    assert c.advanced == []


def test_an_overrun_flies_the_newest_plan_shifted_and_the_next_solve_catches_up():
    c = FakeController()
    c.gate = threading.Event()
    s = PeriodScheduler(c, background=True)
    try:
        c.gate.set()
        assert _solve(s, 0) and s.wait(5.0)
        c.gate.clear()
        u1, _ = s.command(1)
        assert _solve(s, 1, u1)  # this one hangs on the gate: a solve longer than a period
        u2, fresh = s.command(2)
        # period 2 flies u_q(2) of tick 0's plan, on time, clipped to the bounds
        assert np.allclose(u2, [0.002, 0, 0, 0]) and fresh is None
        assert not _solve(s, 2, u2) and s.overruns == 1  # the running solve is not doubled
        c.gate.set()
        assert s.wait(5.0)
        u3, fresh = s.command(3)  # tick 1's plan, two periods on
        assert fresh is not None and np.allclose(u3, [0.01 + 0.002, 0, 0, 0])
        assert _solve(s, 3, u3) and s.wait(5.0)
        assert c.advanced == [1]  # tick 2 had no solve: the controller counts it down
    finally:
        c.gate.set()
        s.close()


def test_a_plan_older_than_max_failures_periods_means_hover():
    c = FakeController(K=10, max_failures=2)
    s = PeriodScheduler(c, background=False)
    _solve(s, 0)
    assert s.command(3)[0] is not None  # u_q(3): two periods flown on the shifted plan
    assert s.command(4)[0] is None


def test_complete_and_drop_give_no_command():
    c = FakeController()
    c.complete_at = 0
    s = PeriodScheduler(c, background=False)
    _solve(s, 0)
    u, out = s.command(1)
    assert u is None and out.complete
    c.complete_at = None
    _solve(s, 1)
    s.drop()  # hover, abort or a new start: no plan flies on
    assert s.command(2) == (None, None)


def test_touchdown_hold_flies_the_held_command_and_a_failing_solve_leaves_no_plan():
    c = FakeController()
    held = ControlOutput(np.array([-0.1, 0.0, -0.3, 0.0]), 0, TOUCHDOWN)
    c.step = lambda *a: held
    s = PeriodScheduler(c, background=False)
    _solve(s, 0)
    assert np.allclose(s.command(1)[0], held.u_q)

    def boom(*a):
        raise RuntimeError("solver crashed")

    c2 = FakeController()
    c2.step = boom
    s2 = PeriodScheduler(c2, background=True)
    try:
        _solve(s2, 0)
        assert s2.wait(5.0)
        assert s2.command(1) == (None, None) and "solver crashed" in s2.error
        assert _solve(s2, 1)  # the thread lives on
        assert s2.wait(5.0)
    finally:
        s2.close()
