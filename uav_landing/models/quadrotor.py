"""The quadrotor and its on-board low-level controller, eqs (1)-(2), continuous and discrete (4).

State x_q = [P (world), V (world), euler (ZYX phi, theta, psi), omega (body p, q, r)] (12);
input u_q = [zdot_des, phi_des, theta_des, r_des] (4). The discrete model integrates the
continuous one over dt with a chosen one-step method: forward Euler is the paper's (4); the
default explicit midpoint (RK2) is the one ``test_models`` justifies against a fine RK4
reference.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from uav_landing.geometry import euler_rates, euler_to_R
from uav_landing.ops import ops_for
from uav_landing.params import LowLevelGains, ModelParams, QuadrotorParams

NX = 12
NU = 4
# Slices into x_q, named as in the paper.
P = slice(0, 3)
V = slice(3, 6)
EULER = slice(6, 9)
OMEGA = slice(9, 12)

INTEGRATORS = ("euler", "rk2", "rk4")


def _integrate(f: Any, x: Any, u: Any, dt: float, method: str, substeps: int) -> Any:
    """One period of dt of x' = f(x, u) with u held, by ``substeps`` steps of ``method``."""
    h = dt / substeps
    for _ in range(substeps):
        if method == "euler":
            x = x + h * f(x, u)
        elif method == "rk2":
            x = x + h * f(x + 0.5 * h * f(x, u), u)
        elif method == "rk4":
            k1 = f(x, u)
            k2 = f(x + 0.5 * h * k1, u)
            k3 = f(x + 0.5 * h * k2, u)
            k4 = f(x + h * k3, u)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        else:
            raise ValueError(f"unknown integrator {method!r}; expected one of {', '.join(INTEGRATORS)}")
    return x


@dataclass(frozen=True)
class QuadrotorModel:
    """Eqs (1)-(2) for one set of parameters (the controller's nominal set, or the plant's own)."""

    body: QuadrotorParams
    gains: LowLevelGains
    dt: float = 0.08
    integrator: str = "rk2"
    substeps: int = 1

    @classmethod
    def from_params(cls, p: ModelParams) -> "QuadrotorModel":
        return cls(p.quadrotor, p.low_level, p.dt, p.integrator, p.substeps)

    # -- eqs (2): the low-level controller -------------------------------------------------
    def thrust_torque(self, x: Any, u: Any) -> tuple[Any, Any, Any, Any]:
        """F_z and tau = [tau_x, tau_y, tau_z] commanded by the on-board controller (2a)-(2d)."""
        b, k = self.body, self.gains
        phi, theta = x[6], x[7]
        p, q, r = x[9], x[10], x[11]
        o = ops_for(x, u)
        F_z = b.mass / (o.cos(theta) * o.cos(phi)) * (k.K_zdot * (u[0] - x[5]) + b.gravity)
        tau_x = b.Ixx * (k.K_phi * (u[1] - phi) - k.K_p * p) - (b.Iyy - b.Izz) * q * r
        tau_y = b.Iyy * (k.K_theta * (u[2] - theta) - k.K_q * q) - (b.Izz - b.Ixx) * p * r
        tau_z = b.Izz * k.K_r * (u[3] - r) - (b.Ixx - b.Iyy) * p * q
        return F_z, tau_x, tau_y, tau_z

    # -- eqs (1): rigid body ---------------------------------------------------------------
    def xdot(self, x: Any, u: Any, wind: Any = None) -> Any:
        """Continuous dynamics x_q' = f(x_q, u_q); ``wind`` [m/s, world] makes the drag airspeed-based."""
        o = ops_for(x, u, wind)
        b = self.body
        R = euler_to_R(x[EULER])
        F_z, tau_x, tau_y, tau_z = self.thrust_torque(x, u)
        v_air = x[V] if wind is None else x[V] - wind
        v_body = o.transpose(R) @ v_air
        d_u, d_v, d_w = b.drag_linear
        d_p, d_q, d_r = b.drag_angular
        F_body = o.vec(-d_u * v_body[0], -d_v * v_body[1], F_z - d_w * v_body[2])
        accel = (R @ F_body) / b.mass + o.vec(0.0, 0.0, -b.gravity)
        p, q, r = x[9], x[10], x[11]
        # omega x (I omega), written out; the controller's decoupling terms cancel it in (1d).
        gyro_x = (b.Izz - b.Iyy) * q * r
        gyro_y = (b.Ixx - b.Izz) * p * r
        gyro_z = (b.Iyy - b.Ixx) * p * q
        omega_dot = o.vec(
            (tau_x - d_p * p - gyro_x) / b.Ixx,
            (tau_y - d_q * q - gyro_y) / b.Iyy,
            (tau_z - d_r * r - gyro_z) / b.Izz,
        )
        return o.concat(x[V], accel, euler_rates(x[EULER], x[OMEGA]), omega_dot)

    def step(self, x: Any, u: Any, dt: float | None = None, wind: Any = None,
             integrator: str | None = None, substeps: int | None = None) -> Any:
        """The discrete model (4): x_q(k+1) = f_q(x_q(k), u_q(k)) over one period (default ``self.dt``)."""
        f = lambda xx, uu: self.xdot(xx, uu, wind)  # noqa: E731 - closes over wind
        return _integrate(f, x, u, self.dt if dt is None else dt, integrator or self.integrator,
                          substeps or self.substeps)

    def casadi_step(self, name: str = "f_q") -> ca.Function:
        """The discrete model as a CasADi Function (x[12], u[4]) -> x_next[12], SX-built."""
        x = ca.SX.sym("x", NX)
        u = ca.SX.sym("u", NU)
        return ca.Function(name, [x, u], [self.step(x, u)], ["x", "u"], ["x_next"])

    def hover_state(self, position: Any = (0.0, 0.0, 1.0), yaw: float = 0.0) -> np.ndarray:
        x = np.zeros(NX)
        x[P] = position
        x[8] = yaw
        return x
