"""State feedback with a known, constant error: how much estimate error does a tuning survive?

The closed loop of :mod:`uav_landing.sim.closed_loop` feeds the controller the true state. Through
the node graph the controller sees the two UKFs' estimates instead, and what decides a landing is
their error along the platform's normal in the last tenth of a second: where the motors stop
(K_opt = 0) and how fast the hull then meets the plane. :class:`BiasedFeedback` puts exactly that
error, and nothing else, between the plant and a controller, so that it can be measured in seconds
of CPU instead of whole graph flights (``benchmarks/bench_sensitivity.py``).
"""

from __future__ import annotations

import numpy as np

from uav_landing.control import ControlOutput, LandingController
from uav_landing.models import PlatformGeometry


class BiasedFeedback:
    """A LandingController that sees the quadrotor displaced along the platform's normal.

    ``clearance_bias_m`` > 0: the controller believes the drone that much further from the
    platform plane than it is (so it meets the plane before its plan ends); < 0: closer (so the
    motors stop above the plane). ``velocity_bias_mps`` > 0: it believes the drone moving away from
    the plane that much faster (approaching slower) than it is. The robot's state and input pass
    unchanged.
    """

    def __init__(self, controller: LandingController, geometry: PlatformGeometry,
                 clearance_bias_m: float = 0.0, velocity_bias_mps: float = 0.0):
        if not (np.isfinite(clearance_bias_m) and np.isfinite(velocity_bias_mps)):
            raise ValueError("the feedback biases must be finite")
        self.controller = controller
        self.geometry = geometry
        self.clearance_bias_m = float(clearance_bias_m)
        self.velocity_bias_mps = float(velocity_bias_mps)

    @property
    def dt(self) -> float:
        return self.controller.dt

    def seen(self, x_q: np.ndarray, x_m: np.ndarray) -> np.ndarray:
        """x_q as the controller sees it, with the platform at x_m."""
        n = np.asarray(self.geometry.normal(x_m), dtype=float)
        x = np.array(x_q, dtype=float)
        x[0:3] += self.clearance_bias_m * n
        x[3:6] += self.velocity_bias_mps * n
        return x

    def reset(self, x_q: np.ndarray, x_m: np.ndarray, u_m: np.ndarray, u_applied: np.ndarray) -> None:
        self.controller.reset(self.seen(x_q, x_m), x_m, u_m, u_applied)

    def step(self, x_q: np.ndarray, x_m: np.ndarray, u_m: np.ndarray) -> ControlOutput:
        return self.controller.step(self.seen(x_q, x_m), x_m, u_m)
