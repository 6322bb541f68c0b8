"""The bridge's flight supervisor, ROS-free: what the drone flies when its controller is lost.

The driver bridge (topic mode, :mod:`uav_landing.nodes.driver_bridge`) and a direct AR.Drone
driver (Wi-Fi loss) share this state machine; it knows nothing of ROS. Its inputs are the
controller's commands (u_q, physical units, already checked finite), the controller's status
strings and the passing of time on an injectable clock (seconds, any epoch); its output, at any
moment, is the u_q to send and, once each, the events ``land`` / ``reset`` to send beside it.

States (``state``), and the u_q each sends:

========== ==================================================================================
FLYING     the newest command, as it came (the caller clamps it to the drone's limits)
HOVER      zero (the drone's own hover): no usable command
LAND       phase ``climb``: ``(climb_speed_mps, 0, 0, 0)`` for ``climb_s`` (level, no yaw);
           phase ``land``: zero, after the event ``land`` (the drone's own landing routine)
MOTORS_OFF zero, after the event ``motors_off`` names (``reset``, the emergency cut, or
           ``land``)
========== ==================================================================================

Transitions (T = ``command_timeout_s``, L = ``lost_timeout_s``). "Flying" is the controller's
own word: its last status was APPROACH or LANDING (it is armed from then on, and until a status
that is neither).

- start -> HOVER ("no command yet"); FLYING <-> HOVER as long as nothing is latched:
  - **commands missing**: no command for T (hover at exactly last command + T);
  - **status silent** (only while flying): no status for T (at last status + T);
  - **the controller hovers** (only while flying): its newest command is all zero, its own hover,
    which it sends in APPROACH or LANDING only when it cannot fly (stale estimates); from that
    command on.
  A fresh command that is not its hover, with a fresh status, flies again.
- HOVER -> LAND ("lost"): only while flying, once the hover has lasted L; the hover began at the
  earliest onset of the reasons still holding, or when the controller began flying if that is
  later. So a killed controller lands at last command + T + L, an estimator lost under a live
  controller at its first hover command + L. Before the controller flies (no status yet, or
  IDLE: the hold before ~/start, whose cold solve blocks the controller for seconds) a hover
  never escalates: the manoeuvre has not begun, and the operator holds the drone.
- FLYING or HOVER -> LAND on ABORT; -> MOTORS_OFF on COMPLETE (event ``motors_off`` at once).
- LAND: phase ``climb`` from the transition for ``climb_s`` (0: none), then phase ``land`` with
  the event ``land``. The climb takes the hover up and clear of a platform that drives on under
  it (an inclined platform carried under a hover a few cm above it meets the drone: the review's
  32 deg crash), then the drone's own landing routine comes down on whatever is below.
- LAND and MOTORS_OFF are latched: no command and no status leave them (a real drone's land is
  not undone by a late command, and a second reset would toggle the emergency state back); a
  COMPLETE while landing is ignored (motors off mid-climb would drop the drone), as is an ABORT
  once the motors are off. Only a new Supervisor flies again.
- The clock running backwards (a restarted simulation, a looped bag): nothing earlier can be
  trusted, so every heartbeat counts as lost from now: HOVER at once and, while flying, LAND
  L later unless commands come back.

``reason`` says why the state is what it is, every reason that holds, earliest first (``since``
says since when). ``next_deadline()`` is
the clock time of the next transition that time alone can make (None: only an input can), so a
caller can arm a one-shot timer for it instead of polling: the hover then goes out at
last command + T to within the timer's wake-up, not at the next resend.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Sequence

FLYING, HOVER, LAND, MOTORS_OFF = "FLYING", "HOVER", "LAND", "MOTORS_OFF"
STATES = (FLYING, HOVER, LAND, MOTORS_OFF)
CLIMB, DESCEND = "climb", "land"  # LAND's phases
CONTROLLER_FLYING = ("APPROACH", "LANDING")  # the controller's statuses whose commands fly
HOVER_U: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
# A deadline met within this is met: float seconds of a wall clock near 1.7e9 s resolve 0.24 us,
# and a timer armed for exactly a deadline must find it reached.
EDGE_S = 1e-6


@dataclass(frozen=True)
class Decision:
    """What to send now: ``u_q`` (physical units, FLU/ENU) and, once each, ``events`` (``land``,
    ``reset``) after it; the state it comes from, its LAND phase and the reason."""

    state: str
    u_q: tuple[float, float, float, float]
    events: tuple[str, ...] = ()
    phase: str = ""
    reason: str = ""


class Supervisor:
    """FLYING / HOVER / LAND (climb, land) / MOTORS_OFF on an injectable clock (module docstring)."""

    def __init__(self, command_timeout_s: float = 0.3, lost_timeout_s: float = 1.0, climb_speed_mps: float = 0.3,
                 climb_s: float = 1.0, motors_off: str = "reset", clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self.configure(command_timeout_s=command_timeout_s, lost_timeout_s=lost_timeout_s,
                       climb_speed_mps=climb_speed_mps, climb_s=climb_s, motors_off=motors_off)
        self.state, self.phase, self.reason = HOVER, "", "no command yet"
        self.since = clock()  # when the state (or LAND's phase) began
        self.controller_status = ""
        self._u_q = HOVER_U
        self._last_command: float | None = None
        self._last_status: float | None = None
        self._flying_since: float | None = None  # armed: the controller's status says it flies
        self._hover_command_since: float | None = None  # start of the current run of all-zero commands
        self._latest = -math.inf  # the latest clock reading seen (to catch it running backwards)
        self._events: list[str] = []

    @classmethod
    def from_params(cls, p, clock: Callable[[], float] = time.monotonic) -> "Supervisor":
        """From a :class:`uav_landing.drivers.params.BridgeParams` (or anything with its fields)."""
        s = cls(clock=clock)
        s.configure_from(p)
        return s

    def configure_from(self, p) -> None:
        self.configure(command_timeout_s=p.command_timeout_s, lost_timeout_s=p.lost_timeout_s,
                       climb_speed_mps=p.climb_speed_mps, climb_s=p.climb_s, motors_off=p.motors_off)

    def configure(self, *, command_timeout_s: float, lost_timeout_s: float, climb_speed_mps: float, climb_s: float,
                  motors_off: str) -> None:
        """New settings, live: they apply from the next evaluation (deadlines are recomputed)."""
        if motors_off not in ("reset", "land"):
            raise ValueError(f"motors_off must be reset or land, not {motors_off!r}")
        values = (command_timeout_s, lost_timeout_s, climb_speed_mps, climb_s)
        if not all(math.isfinite(v) and v >= 0.0 for v in values) or command_timeout_s <= 0.0:
            raise ValueError(f"timeouts and the climb must be finite and >= 0 (the command timeout > 0), got {values}")
        self.command_timeout_s, self.lost_timeout_s = float(command_timeout_s), float(lost_timeout_s)
        self.climb_speed_mps, self.climb_s, self.motors_off = float(climb_speed_mps), float(climb_s), motors_off

    # -- inputs ------------------------------------------------------------------------------
    def command(self, u_q: Sequence[float]) -> Decision:
        """A fresh command from the controller (4 finite numbers: zdot, phi, theta, r)."""
        now = self._now()
        u = tuple(float(v) for v in u_q)
        if len(u) != 4 or not all(math.isfinite(v) for v in u):
            raise ValueError(f"a command is 4 finite numbers, got {u_q!r}")
        self._u_q, self._last_command = u, now  # type: ignore[assignment]
        if any(u):
            self._hover_command_since = None
        elif self._hover_command_since is None:
            self._hover_command_since = now
        return self._evaluate(now)

    def status(self, text: str) -> Decision:
        """The controller's status (IDLE, APPROACH, LANDING, COMPLETE, ABORT; any case)."""
        now = self._now()
        status = text.strip().upper()
        self.controller_status, self._last_status = status, now
        if status in CONTROLLER_FLYING:
            if self._flying_since is None:
                self._flying_since = now
        else:
            self._flying_since = None
        if self.state in (FLYING, HOVER):
            if status == "COMPLETE":
                self._enter(MOTORS_OFF, "", "controller COMPLETE: motors off by " + self.motors_off, now)
                self._events.append(self.motors_off)
            elif status == "ABORT":
                self._land("controller ABORT", now)
        return self._evaluate(now)

    def update(self) -> Decision:
        """Time passed: make the transitions it makes, and say what to send now."""
        return self._evaluate(self._now())

    # -- read-outs ---------------------------------------------------------------------------
    @property
    def flying(self) -> bool:
        """The controller's last status says it flies (APPROACH or LANDING)."""
        return self._flying_since is not None

    @property
    def latched(self) -> bool:
        return self.state in (LAND, MOTORS_OFF)

    def command_age(self) -> float:
        """Seconds since the last command (inf before the first)."""
        return math.inf if self._last_command is None else self._clock() - self._last_command

    def status_age(self) -> float:
        """Seconds since the last status (inf before the first)."""
        return math.inf if self._last_status is None else self._clock() - self._last_status

    def next_deadline(self) -> float | None:
        """Clock time of the next transition time alone can make; None if only an input can."""
        if self.state == MOTORS_OFF or (self.state == LAND and self.phase == DESCEND):
            return None
        if self.state == LAND:
            return self.since + self.climb_s
        if self.state == HOVER:
            land_at = self._land_at()
            return None if land_at is None else land_at
        deadlines = [self._command_deadline()]
        if self.flying and self._last_status is not None:
            deadlines.append(self._last_status + self.command_timeout_s)
        deadline = min(deadlines)
        return deadline if math.isfinite(deadline) else None

    # -- the machine -------------------------------------------------------------------------
    def _now(self) -> float:
        now = float(self._clock())
        if now < self._latest - EDGE_S:
            self._rebase(now)
        self._latest = max(self._latest, now)
        return now

    def _rebase(self, now: float) -> None:
        """The clock ran backwards: every heartbeat is lost from now on."""
        expired = now - self.command_timeout_s
        if self._last_command is not None:
            self._last_command = expired
        if self._last_status is not None:
            self._last_status = expired
        if self._flying_since is not None:
            self._flying_since = now
        if self._hover_command_since is not None:
            self._hover_command_since = now
        self.since = now  # the state's start is in the future: it (a hover, a climb) starts over
        self._latest = now

    def _command_deadline(self) -> float:
        return (-math.inf if self._last_command is None else self._last_command) + self.command_timeout_s

    def _hover_reasons(self, now: float) -> list[tuple[float, str]]:
        """(onset, reason) of each reason to hover that holds now, earliest first."""
        reasons = []
        onset = self._command_deadline()
        if now >= onset - EDGE_S:
            reasons.append((onset, "no command yet" if self._last_command is None else
                            f"commands missing for {self.command_timeout_s:g} s"))
        if self.flying:
            onset = self._last_status + self.command_timeout_s  # type: ignore[operator]
            if now >= onset - EDGE_S:
                reasons.append((onset, f"status silent for {self.command_timeout_s:g} s in {self.controller_status}"))
            if self._hover_command_since is not None:
                reasons.append((self._hover_command_since, f"the controller hovers in {self.controller_status}"))
        return sorted(reasons)

    def _land_at(self) -> float | None:
        """When the current hover turns into LAND (None: it never does by itself)."""
        if self.state != HOVER or not self.flying:
            return None
        return max(self.since, self._flying_since) + self.lost_timeout_s  # type: ignore[type-var]

    def _evaluate(self, now: float) -> Decision:
        if self.state in (FLYING, HOVER):
            reasons = self._hover_reasons(now)
            if not reasons:
                if self.state != FLYING:
                    self._enter(FLYING, "", "commands fresh", now)
            else:
                onset, why = reasons[0][0], ", ".join(r for _, r in reasons)
                if self.state != HOVER:
                    # at the reason's onset (a deadline a timer met late still counts from itself),
                    # never before FLYING began: the hover is continuous from here
                    self._enter(HOVER, "", why, max(onset, self.since) if math.isfinite(onset) else now)
                self.reason = why
                land_at = self._land_at()
                if land_at is not None and now >= land_at - EDGE_S:
                    self._land(f"lost, hovering for {self.lost_timeout_s:g} s: {why}", now)
        if self.state == LAND and self.phase == CLIMB and now >= self.since + self.climb_s - EDGE_S:
            self.phase, self.since = DESCEND, now
            self._events.append("land")
        events, self._events = tuple(self._events), []
        return Decision(self.state, self._output(), events, self.phase, self.reason)

    def _output(self) -> tuple[float, float, float, float]:
        if self.state == FLYING:
            return self._u_q
        if self.state == LAND and self.phase == CLIMB:
            return (self.climb_speed_mps, 0.0, 0.0, 0.0)
        return HOVER_U

    def _land(self, reason: str, now: float) -> None:
        self._enter(LAND, CLIMB, reason, now)

    def _enter(self, state: str, phase: str, reason: str, now: float) -> None:
        self.state, self.phase, self.reason, self.since = state, phase, reason, now
