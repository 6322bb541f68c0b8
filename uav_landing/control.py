"""What a landing controller looks like to whoever runs it (the closed-loop sim, the node).

Timing follows the paper (Section III): at the start of period k the controller gets the state
x_q(0) measured now and knows u_q(0), the command already being applied during this period
(the one it returned last time). It returns u_q(1), which the runner applies during the next
period. K_opt = 0 means the manoeuvre is complete: motors off now. Where a command takes a
while to reach the drone, :class:`uav_landing.nmpc.NmpcController` plans from the state that far
ahead (``model.latency.command_s``) instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Protocol

import numpy as np

# The status of the periods after K_opt = 0 in which the last command keeps flying before the
# motors stop (mpc.horizon.touchdown_hold_s): a contact later than estimated comes under power.
TOUCHDOWN = "touchdown"


def contact_after_plan(ticks: Iterable[tuple[float, int]], t_contact: float, dt: float) -> float | None:
    """How much later [s] the contact came than the last plan before it had put it (-: earlier).

    ``ticks`` are the control periods' (start time, K_opt) in time order, on the clock of
    ``t_contact``. The plan's contact is its first K_opt = 0 period (the touchdown hold's come
    after it), else the last period before the contact plus K_opt periods. None without a period
    before the contact. Through the graph this is what the clearance estimate's error becomes: on
    a 31.5 deg platform every 10 ms of it costs about 3 cm/s along the slope (docs/user_guide.md, "Known
    limitations").
    """
    before = [(float(t), int(K)) for t, K in ticks if t <= t_contact + 1e-9]
    if not before:
        return None
    planned = next((t for t, K in before if K == 0), before[-1][0] + before[-1][1] * dt)
    return float(t_contact - planned)


@dataclass
class ControlOutput:
    """One control period's result."""

    u_q: np.ndarray
    """[zdot_des, phi_des, theta_des, r_des] to apply during the next period; always within bounds."""
    K_opt: int
    """The chosen horizon; 0 = touchdown: the manoeuvre is complete (cut the motors), unless the
    status is :data:`TOUCHDOWN` (the last command still flying, mpc.horizon.touchdown_hold_s)."""
    status: str
    """'ok', or why the command is a fallback ('fallback: ...', 'hover: ...', 'refused: ...')."""
    solve_ms: float = 0.0
    """Wall time of this period's solves, all candidate horizons together."""
    iterations: int = 0
    """NLP iterations of the chosen candidate."""
    iterations_total: int = 0
    """NLP iterations of all candidates together."""
    cost: float = float("nan")
    """J of the chosen candidate."""
    plan: np.ndarray | None = None
    """Predicted quadrotor states x_q(0..K_opt), shape (K_opt + 1, 12)."""
    candidates: dict[int, float] = field(default_factory=dict)
    """Cost of every candidate horizon solved this period (inf where it failed)."""

    @property
    def complete(self) -> bool:
        """The manoeuvre is over: the motors stop now."""
        return self.K_opt == 0 and self.status != TOUCHDOWN


class LandingController(Protocol):
    """The face every landing controller shows to a runner."""

    dt: float

    def reset(self, x_q: np.ndarray, x_m: np.ndarray, u_m: np.ndarray, u_applied: np.ndarray) -> None:
        """Start a manoeuvre from here; ``u_applied`` is the command the drone is flying now.

        Does the expensive cold solve (while the drone hovers), so the first period is warm.
        """

    def step(self, x_q: np.ndarray, x_m: np.ndarray, u_m: np.ndarray) -> ControlOutput:
        """One period: x_q, x_m (12 each, see models) and u_m = [v, omega] estimated now."""
