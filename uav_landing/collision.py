"""The superellipsoid-plane signed distance lambda_qp (Appendix) and the input superellipse g_b (14).

The quadrotor is bounded by |x/a|^n + |y/b|^n + |z/c|^n <= 1 (n = 2 nu) in its body frame. For
a plane with unit normal V (body frame, pointing towards the quadrotor) at signed distance D of
the quadrotor's centre, the deepest point of the body below the plane's level is the support
value h(V) = (|aA|^p + |bB|^p + |cC|^p)^(1/p), p = n/(n-1) (the Hoelder conjugate of n; the
paper's appendix drops the radii, docs/design.md section 5 restores them), and
lambda_qp = (h(V) - D) / ||V||, negative iff the body and the plane do not meet.
"""

from __future__ import annotations

from typing import Any, Sequence

from uav_landing.geometry import euler_to_R
from uav_landing.ops import ops_for
from uav_landing.params import SuperellipsoidParams


def support_value(V: Any, radii: Sequence[float], nu: int, eps: float = 0.0) -> Any:
    """h(V) = max over the superellipsoid surface of -V . y (by symmetry, also of +V . y).

    ``eps`` > 0 replaces |V_i|^p by (V_i^2 + eps^2)^(p/2), smooth where a component of V
    vanishes: exactly the aligned touchdown, where |V_i|^(4/3) has an unbounded second
    derivative. It overestimates h (errs on the safe side) by at most ~0.1 mm for eps = 1e-3
    and the AR.Drone's radii.
    """
    o = ops_for(V)
    n = 2.0 * nu
    p = n / (n - 1.0)
    total = 0.0
    for i, r in enumerate(radii):
        total = total + r**p * (o.smooth_abs_pow(V[i], p, eps) if eps > 0 else o.fabs(V[i]) ** p)
    return total ** (1.0 / p)


def lambda_qp(x_q: Any, P_p: Any, n_p: Any, se: SuperellipsoidParams, eps: float = 0.0) -> Any:
    """Signed distance of the quadrotor's superellipsoid past the platform plane (positive = crossed).

    ``P_p`` is a point of the plane and ``n_p`` its unit outward normal (world); the plane is
    A x + B y + C z + D = 0 in the quadrotor frame with [A, B, C] = R_q^T n_p, D = n_p . (P_q - P_p).
    """
    o = ops_for(x_q, P_p, n_p)
    R_q = euler_to_R(x_q[6:9])
    V = o.transpose(R_q) @ n_p
    D = o.dot(n_p, x_q[0:3] - P_p)
    # ||V|| = 1 for a unit n_p; kept to match the Appendix for unnormalised planes.
    return (support_value(V, (se.a, se.b, se.c), se.nu, eps) - D) / o.sqrt(o.dot(V, V))


def g_b(u: Any, u_B: Sequence[float], mu: int) -> Any:
    """Input superellipse (14): sum_i (u_i / u_B,i)^(2 mu) - 1, negative inside the bounds."""
    total = 0.0
    for i, b in enumerate(u_B):
        total = total + (u[i] / b) ** (2 * mu)
    return total - 1.0
