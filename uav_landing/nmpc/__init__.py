"""The variable-horizon nonlinear MPC of the paper (Section III)."""

from uav_landing.nmpc.controller import NmpcController

__all__ = ["NmpcController"]
