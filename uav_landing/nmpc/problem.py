"""The inner NLP (9) for a given horizon K, built once per K and solved warm every period.

Layout, chosen so that fatrop's structure detection sees an optimal control problem:

- the state of stage k is z_k = [x_q(k), u_q(k)]: the quadrotor state and the command applied
  during period k. Carrying the command as a state keeps Delta u (10a) inside a stage, and
  fixes u_q(0) (9d) through the initial state rather than by an equality on a stage-0 input;
- the control of stage k is c_k = [u_q(k+1), s_k]: the next command and, for k >= 2, the
  slack s_k that softens g_c(x_q(k)) <= 0 (9e) as an exact L1 penalty. x_q(1) is fixed by
  u_q(0) whatever the integrator, so g_c starts at k = 2;
- at the steps that must keep the marker in view (:meth:`CostTerms.view_steps`; none by
  default), c_k (or the terminal stage) also carries the slack of the 16 marker-view rows;
- the terminal stage K carries its own slack s_K; u_q(K) is never applied, so its only cost is
  the Delta u regulariser that makes it equal to u_q(K - 1);
- within each stage the dynamics rows come first, then that stage's path constraints.

The mobile robot's prediction (constant u_m over the horizon, Section III) is computed
numerically before the solve and enters as parameters, stage by stage.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import casadi as ca
import numpy as np

from uav_landing.collision import g_b, lambda_qp
from uav_landing.geometry import euler_to_R
from uav_landing.nmpc.jit import cache_path, cached_nlpsol
from uav_landing.ops import BufferedCall
from uav_landing.models import CameraModel, MobileRobotModel, PlatformGeometry, QuadrotorModel
from uav_landing.params import CostWeights, ModelParams, MpcParams, ParameterError, solver_compatibility

NX = 12
NU = 4
NZ = NX + NU
# per-stage parameters: P_p (3), R_p (9, column-major), P_target (3), V_target (3), omega_p in
# the world frame (3)
NP_STAGE = 21
# Cost weights and input bounds are NLP parameters, not constants: a change made on a running
# controller takes effect at the next period without rebuilding (or recompiling) anything.
# Order: Q_A (12), R_A (4), W_L, Q_L position, velocity, alignment, rate, Q_lambda, slack
# penalty, eps_cone, u_B (4), position_huber, marker-view penalty, marker margin (px), marker
# half side (m), touchdown speed, Q_L normal acceleration.
NP_WEIGHTS = 12 + 4 + 8 + 4 + 1 + 3 + 2
NP_HEAD = NX + NU + 2 + NP_WEIGHTS  # x_q0, u_q0, w_a, w_v, weights
# Common subexpressions merged in each stage's Functions (the camera pose of the four marker
# corners and J_V, the rotations shared by the dynamics and the clearance), which the NLPs built
# from them inherit: K = 16's Hessian of the Lagrangian 165k -> 133k instructions.
CSE = {"cse": True}
# The marker-view price fades out over 0.2 m, but never to 0: a slack that costs nothing is
# unbounded, and the interior point iterations then double (measured: 51 against 32 per period).
VIEW_RAMP_M = 0.2
VIEW_FLOOR = 1e-3


def weight_vector(w: CostWeights, u_B: Sequence[float], marker_margin_px: float,
                  marker_size_m: float) -> np.ndarray:
    """The NLP's weight parameters, in the order the problem reads them."""
    return np.array([*w.Q_A, *w.R_A, w.W_L, w.Q_L_position, w.Q_L_velocity, w.Q_L_alignment,
                     w.Q_L_rate, w.Q_lambda, w.slack_penalty, w.eps_cone, *u_B, w.position_huber_m,
                     w.marker_view_penalty, marker_margin_px, marker_size_m / 2.0, w.touchdown_speed_mps,
                     w.Q_L_normal_acceleration], dtype=float)


@dataclass
class PlatformPrediction:
    """The platform over the horizon k = 0..K, from the mobile robot's model with u_m held."""

    P_p: np.ndarray        # (K+1, 3) platform centre
    R_p: np.ndarray        # (K+1, 3, 3) platform orientation
    P_target: np.ndarray   # (K+1, 3) where the quadrotor's centre sits when landed
    V_target: np.ndarray   # (K+1, 3) velocity of that point
    omega_p: np.ndarray    # (K+1, 3) platform angular velocity, world frame
    table: np.ndarray = field(default=None, repr=False)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        # one row of NLP parameters per stage, in the order the problem reads them (R_p column-major)
        if self.table is None:
            self.table = np.hstack([self.P_p, self.R_p.transpose(0, 2, 1).reshape(-1, 9), self.P_target,
                                    self.V_target, self.omega_p])

    @classmethod
    def from_table(cls, table: np.ndarray) -> "PlatformPrediction":
        """The prediction whose parameter rows are ``table`` (K+1, NP_STAGE); the parts are views of it."""
        return cls(table[:, 0:3], table[:, 3:12].reshape(-1, 3, 3).transpose(0, 2, 1), table[:, 12:15],
                   table[:, 15:18], table[:, 18:21], table)

    def stage_params(self, k: int) -> np.ndarray:
        return self.table[k]


class PlatformPredictor:
    """The platform over the horizon for one geometry, period, horizon and c_land, built once in CasADi.

    Each stage is (7) over k dt in one step (the arc is exact for u_m held) mapped through (8),
    from the models' own expressions. The numpy prediction it replaced cost 0.3-0.5 ms a period,
    in the controller's thread before any candidate can start; this 0.03 ms.
    """

    def __init__(self, geometry: PlatformGeometry, dt: float, K: int, c_land: float):
        x_m, u_m = ca.SX.sym("x_m", 12), ca.SX.sym("u_m", 2)
        rows = []
        for k in range(K + 1):
            x_k = MobileRobotModel.step(x_m, u_m, k * dt)
            P_p, R_p = geometry.pose(x_k)
            V_p, omega_p = geometry.velocity(x_k)
            omega_w = R_p @ omega_p
            P_t = P_p + c_land * R_p[:, 2]
            # the landing target moves with the platform as a rigid body (8b)
            V_t = V_p + ca.cross(omega_w, P_t - P_p)
            rows.append(ca.vertcat(P_p, ca.reshape(R_p, 9, 1), P_t, V_t, omega_w))
        self.K = K
        # stages as columns: column-major out, the table's rows
        self._call = BufferedCall(ca.Function("predict_platform", [x_m, u_m], [ca.horzcat(*rows)],
                                              ["x_m", "u_m"], ["table"]))

    def __call__(self, x_m: np.ndarray, u_m: np.ndarray) -> PlatformPrediction:
        return PlatformPrediction.from_table(self._call.evaluate(x_m, u_m).reshape(self.K + 1, NP_STAGE))


def predict_platform(x_m: np.ndarray, u_m: np.ndarray, geometry: PlatformGeometry, dt: float,
                     K: int, c_land: float) -> PlatformPrediction:
    """Propagate the robot with (7) and constant u_m, and map it to the platform with (8), once
    (a controller keeps its :class:`PlatformPredictor`)."""
    return PlatformPredictor(geometry, dt, K, c_land)(np.asarray(x_m, dtype=float), np.asarray(u_m, dtype=float))


class CostTerms:
    """The costs (10)-(12) and the constraint g_c as CasADi Functions of one stage's variables.

    The same Functions build every NLP and evaluate the roll-out costs of K = 0 and K = 1, so a
    candidate's cost means the same thing whichever way it was obtained. ``wv`` is the weight
    vector of :func:`weight_vector`.
    """

    def __init__(self, model: ModelParams, mpc: MpcParams):
        self.model = model
        self.mpc = mpc
        self.quad = QuadrotorModel.from_params(model)
        self.camera = CameraModel(model.camera)
        self.mu = model.input_bounds.mu
        se = model.superellipsoid
        x = ca.SX.sym("x", NX)
        u = ca.SX.sym("u", NU)
        v = ca.SX.sym("v", NU)
        p = ca.SX.sym("p", NP_STAGE)
        wv = ca.SX.sym("wv", NP_WEIGHTS)
        w_a = ca.SX.sym("w_a")
        w_v = ca.SX.sym("w_v")
        K = ca.SX.sym("K")
        P_p, R_p = p[0:3], ca.reshape(p[3:12], 3, 3)
        P_t, V_t, omega_w = p[12:15], p[15:18], p[18:21]
        Q_A, R_A = wv[0:12], wv[12:16]
        W_L, Q_Lp, Q_Lv, Q_La, Q_Lr, Q_lam = (wv[16 + i] for i in range(6))
        eps_cone, u_B, huber = wv[23], wv[24:28], wv[28]
        v_td, Q_Lan = wv[32], wv[33]

        self.f_z = ca.Function("f_z", [x, u], [self.quad.step(x, u)], ["x", "u"], ["x_next"], CSE)

        lam = lambda_qp(x, P_p, R_p[:, 2], se, eps=mpc.solver.lambda_eps)
        self.g_c = ca.Function("g_c", [x, p], [lam], CSE)
        self._rollouts: dict[Any, ca.Function] = {}
        # The superellipse (14) over the bounds in wv, as the paper writes it.
        self.g_b = ca.Function("g_b", [v, wv], [g_b([v[i] for i in range(NU)], [u_B[i] for i in range(NU)], self.mu)])

        # J_A (10a), per stage: x_A = [P_q - P_target, V_q, euler_q, omega_q]. The paper writes
        # P_p; pulling the centre towards the platform surface pulls the hull into the plane.
        x_A = ca.vertcat(x[0:3] - P_t, x[3:12])
        du = v - u
        # J_V (11), per stage: squared distance times the cone quantity of P_pc (11a)
        P_pc = self.camera.point_in_camera(x, P_p)
        J_V = ca.dot(P_pc, P_pc) * self.camera.cone_quantity(P_pc, eps=eps_cone)
        self.stage_state = ca.Function("stage_state", [x, p, wv, w_a, w_v],
                                       [w_a * ca.dot(x_A, Q_A * x_A) + w_v * J_V], CSE)
        self.stage_input = ca.Function("stage_input", [u, v, wv, w_a], [w_a * ca.dot(du, R_A * du)])

        # J_L (12) with the smooth alignment sum_i 2 (1 - cos gamma_i) and the clearance term
        R_q = euler_to_R(x[6:9])
        R_rel = R_q.T @ R_p
        align = 2.0 * (3.0 - ca.trace(R_rel))
        rate_err = x[9:12] - R_q.T @ omega_w
        # pseudo-Huber: |e|^2 near the target, 2 huber |e| far from it, so that a target out of
        # reach does not drown every other term (huber = 0: the paper's quadratic)
        e2 = ca.sumsqr(x[0:3] - P_t)
        h2 = huber**2
        J_pos = ca.if_else(huber > 0, 2.0 * h2 * (ca.sqrt(1.0 + e2 / (h2 + 1e-12)) - 1.0), e2)
        # the target velocity: the platform's, plus v_td into it along -n_p
        J_L = (W_L * K**2 + Q_Lp * J_pos + Q_Lv * ca.sumsqr(x[3:6] - V_t + v_td * R_p[:, 2])
               + Q_La * align + Q_Lr * ca.sumsqr(rate_err) + Q_lam * lam**2)
        self.terminal = ca.Function("terminal", [x, p, wv, K], [J_L], CSE)
        # J_L's term on the acceleration relative to the platform along n_p at touchdown, under
        # the command u that flies into it and then on (horizon.touchdown_hold_s): near zero, a
        # contact a little later or earlier than planned comes at about the planned speed. The
        # platform's acceleration is that of its rigid rotation at constant speed, omega x V_t.
        a_n = ca.dot(R_p[:, 2], self.quad.xdot(x, u)[3:6] - ca.cross(omega_w, V_t))
        self.touchdown_acceleration = ca.Function("touchdown_acceleration", [x, u, p, wv], [Q_Lan * a_n**2], CSE)

        # The whole marker in the image: each corner margin pixels inside each edge, as
        # rows <= 0 that are linear in the corner's optical-frame coordinates (x, y, z), in metres.
        cam = model.camera
        margin, half = wv[30], wv[31]
        rows = []
        for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1)):
            c = self.camera.point_in_camera(x, P_p + R_p @ ca.vertcat(sx * half, sy * half, 0.0))
            cx_, cy_, cz = c[0], c[1], c[2]
            rows += [-(cx_ + (cam.cx - margin) / cam.fx * cz), cx_ - (cam.width - margin - cam.cx) / cam.fx * cz,
                     -(cy_ + (cam.cy - margin) / cam.fy * cz), cy_ - (cam.height - margin - cam.cy) / cam.fy * cz]
        self.marker_view = ca.Function("marker_view", [x, p, wv], [ca.vertcat(*rows)], CSE)

    def weights_for(self, K: int, d_init: float) -> tuple[float, float]:
        """w_a (10b) and w_v for horizon K at the current distance d_init."""
        w = self.mpc.weights
        w_a = (w.delta + (1.0 - w.delta) * (d_init / (w.d_aref + d_init)) ** 2) / (K + 1)
        w_v = w.W_V * (d_init / (w.d_vref + d_init)) ** 2 / (K + 1)
        return w_a, w_v

    def weight_vector(self, d_init: float | None = None) -> np.ndarray:
        """The NLP's weights; with d_init, the marker-view price faded out near the platform."""
        wv = weight_vector(self.mpc.weights, self.model.input_bounds.u_B,
                           self.mpc.constraints.marker_margin_px, self.model.platform.marker.size_m)
        if d_init is not None:
            wv[29] *= self.view_activation(d_init)
        return wv

    def view_activation(self, d_init: float) -> float:
        """1 far from the platform, VIEW_FLOOR within constraints.marker_view_until_m, linear over
        VIEW_RAMP_M between (1 everywhere when it is 0)."""
        d_off = self.mpc.constraints.marker_view_until_m
        if d_off <= 0.0:
            return 1.0
        return float(np.clip((d_init - d_off) / VIEW_RAMP_M, VIEW_FLOOR, 1.0))

    def view_steps(self, K: int) -> list[int]:
        """Steps of a K-step plan at which the whole marker must be in view: from k = 2 (x_q(1)
        is fixed by u_q(0)) up to blind_landing_s before the plan's end."""
        blind = self.mpc.constraints.blind_landing_s
        return [k for k in range(2, K + 1) if (K - k) * self.model.dt >= blind - 1e-9]

    def view_slack_function(self, n: int) -> ca.Function:
        """(x_q at n steps (NX, n), their stage parameters (NP_STAGE, n), wv) -> the smallest
        marker-view slack of each step, max(0, max of its rows): the initial guess, one call."""
        key = ("view_slack", n)
        if key not in self._rollouts:
            X, P = ca.SX.sym("X", NX, n), ca.SX.sym("P", NP_STAGE, n)
            wv = ca.SX.sym("wv", NP_WEIGHTS)
            s = [ca.fmax(0.0, ca.mmax(self.marker_view(X[:, i], P[:, i], wv))) for i in range(n)]
            self._rollouts[key] = ca.Function("view_slack", [X, P, wv], [ca.vertcat(*s)],
                                              ["X", "P", "wv"], ["s"])
        return self._rollouts[key]

    def g_c_map(self, X: np.ndarray, pred: PlatformPrediction, ks: Any) -> np.ndarray:
        """g_c(x_q(k)) for the rows of X at the steps ks (one CasADi call)."""
        ks = list(ks)
        if not ks:
            return np.zeros(0)
        if ("g_c", len(ks)) not in self._rollouts:
            self._rollouts["g_c", len(ks)] = self.g_c.map(len(ks))
        P = pred.table[ks].T
        return np.asarray(self._rollouts["g_c", len(ks)](X.T, P)).ravel()

    def rollout_clearance_function(self, K: int) -> ca.Function:
        """(x_q0, U (4, K), stage parameters of k = 2..K) -> (x_q(0..K), g_c(x_q(2..K))), built once per K."""
        key = ("rollout_clearance", K)
        if key not in self._rollouts:
            x0 = ca.SX.sym("x0", NX)
            Us = ca.SX.sym("U", NU, K)
            P = ca.SX.sym("P", NP_STAGE, K - 1)
            X = self.f_z.mapaccum(K)(x0, Us)
            lam = self.g_c.map(K - 1)(X[:, 1:], P)
            self._rollouts[key] = ca.Function("rollout_clearance", [x0, Us, P], [ca.horzcat(x0, X), lam],
                                              ["x_q0", "U", "P"], ["X", "g_c"])
        return self._rollouts[key]

    def rollout_cost(self, K: int, x_q0: np.ndarray, u_q0: np.ndarray, pred: PlatformPrediction,
                     d_init: float) -> tuple[float, np.ndarray]:
        """J for K = 0 or 1, where no input is free: x_q(1) = f_q(x_q0, u_q0) is all there is."""
        w_a, w_v = self.weights_for(K, d_init)
        wv = self.weight_vector()
        X = [np.asarray(x_q0, dtype=float)]
        if K == 1:
            X.append(np.asarray(self.f_z(x_q0, u_q0)).ravel())
        J = sum(float(self.stage_state(X[k], pred.stage_params(k), wv, w_a, w_v)) for k in range(K + 1))
        J += float(self.terminal(X[K], pred.stage_params(K), wv, K))
        J += float(self.touchdown_acceleration(X[K], u_q0, pred.stage_params(K), wv))
        return J, np.array(X)


@dataclass
class InnerSolution:
    """One inner solve: the trajectories, the cost, and whether it is usable."""

    K: int
    X: np.ndarray           # (K+1, 12) quadrotor states
    U: np.ndarray           # (K, 4) u_q(0..K-1); U[0] is the fixed u_q(0)
    cost: float
    iterations: int
    usable: bool
    status: str
    max_violation: float = 0.0


class InnerSolver:
    """The NLP (9) for one fixed K >= 2, built once at start-up."""

    def __init__(self, terms: CostTerms, K: int, mpc: MpcParams, backend: str | None = None,
                 jit: bool = False, build: bool = True):
        if K < 2:
            raise ValueError("K = 0 and K = 1 have no free input; evaluate them by roll-out")
        self.K = K
        self.terms = terms
        self.settings = mpc.solver
        backend = backend or mpc.solver.backend
        self.backend = backend
        superellipse = mpc.constraints.input_constraint == "superellipse"
        problems = solver_compatibility(backend, mpc.constraints.input_constraint)
        if problems:
            raise ParameterError("; ".join(problems))

        p = ca.SX.sym("p", NP_HEAD + (K + 1) * NP_STAGE)
        x_q0, u_q0 = p[0:NX], p[NX:NX + NU]
        w_a, w_v = p[NX + NU], p[NX + NU + 1]
        wv = p[NX + NU + 2:NP_HEAD]
        rho, u_B, rho_view = wv[22], wv[24:28], wv[29]
        stage_p = [p[NP_HEAD + k * NP_STAGE: NP_HEAD + (k + 1) * NP_STAGE] for k in range(K + 1)]

        view = set(terms.view_steps(K))
        self.view_steps = sorted(view)
        z = [ca.SX.sym(f"z{k}", NZ) for k in range(K + 1)]
        c = [ca.SX.sym(f"c{k}", NU + (1 if k >= 2 else 0) + (1 if k in view else 0)) for k in range(K)]
        s_K = ca.SX.sym("s_K", 1 + (1 if K in view else 0))

        w_vars, g, lbg, ubg, equality = [], [], [], [], []
        J = 0

        def add(expr: Any, lo: Any, hi: Any, eq: bool) -> None:
            n = expr.shape[0]
            g.append(expr)
            lbg.extend(np.broadcast_to(lo, (n,)).tolist())
            ubg.extend(np.broadcast_to(hi, (n,)).tolist())
            equality.extend([eq] * n)

        cons = mpc.constraints

        def path(k: int, x: Any, slack: Any, view_slack: Any) -> None:
            if k >= 2:  # g_c(x_q(k)) <= -funnel(k) + s_k, s_k >= 0
                funnel = min(cons.clearance_margin_m, cons.approach_speed_mps * (K - k) * terms.model.dt)
                add(terms.g_c(x, stage_p[k]) - slack, -ca.inf, -funnel, False)
                add(slack, 0.0, ca.inf, False)
            if k in view:  # every marker corner inside the image, softened by one slack
                add(terms.marker_view(x, stage_p[k], wv) - view_slack, -ca.inf, 0.0, False)
                add(view_slack, 0.0, ca.inf, False)

        for k in range(K):
            x_k, u_k = z[k][0:NX], z[k][NX:NZ]
            v_k = c[k][0:NU]
            w_vars += [z[k], c[k]]
            add(z[k + 1] - ca.vertcat(terms.f_z(x_k, u_k), v_k), 0.0, 0.0, True)
            if k == 0:
                add(z[0] - ca.vertcat(x_q0, u_q0), 0.0, 0.0, True)
            if superellipse:
                add(terms.g_b(v_k, wv), -ca.inf, 0.0, False)
            else:  # the box (3), scaled so the bounds can be parameters
                add(v_k / u_B, -1.0, 1.0, False)
            slack = c[k][NU] if k >= 2 else None
            view_slack = c[k][c[k].shape[0] - 1] if k in view else None
            path(k, x_k, slack, view_slack)
            J += terms.stage_state(x_k, stage_p[k], wv, w_a, w_v) + terms.stage_input(u_k, v_k, wv, w_a)
            if k == K - 1:  # in this stage's own variables: x_q(K) = f_z(x_k, u_k) under u_k
                J += terms.touchdown_acceleration(terms.f_z(x_k, u_k), u_k, stage_p[K], wv)
            if slack is not None:
                J += rho * slack
            if view_slack is not None:
                J += rho_view * view_slack
        w_vars += [z[K], s_K]
        path(K, z[K][0:NX], s_K[0], s_K[1] if K in view else None)
        J += (terms.stage_state(z[K][0:NX], stage_p[K], wv, w_a, w_v) + rho * s_K[0]
              + terms.terminal(z[K][0:NX], stage_p[K], wv, K))
        if K in view:
            J += rho_view * s_K[1]

        nlp = {"x": ca.vertcat(*w_vars), "f": J, "g": ca.vertcat(*g), "p": p}
        self.nw = nlp["x"].shape[0]
        self.lbg = np.array(lbg)
        self.ubg = np.array(ubg)
        # offsets of each stage's variables in the flat vector
        sizes = []
        for k in range(K):
            sizes += [NZ, c[k].shape[0]]
        sizes += [NZ, s_K.shape[0]]
        self._offsets = np.concatenate([[0], np.cumsum(sizes)])
        self._index()
        # built here, not in the first period of a flight
        self._rollout = BufferedCall(terms.rollout_clearance_function(K))
        self._view_slack = BufferedCall(terms.view_slack_function(len(self.view_steps))) if self.view_steps else None
        self._nlp, self._equality, self._jit = nlp, equality, jit
        self.compiled_now = False
        if build:
            self.solver = self._make_solver()
            self._bind_buffers()

    def _options(self) -> dict[str, Any]:
        st, backend = self.settings, self.backend
        opts: dict[str, Any] = {"expand": True, "print_time": False}
        if backend == "fatrop":
            opts.update(structure_detection="auto", equality=self._equality,
                        fatrop={"print_level": 0, "max_iter": st.max_iter, "tol": st.tol,
                                "mu_init": st.mu_init})
        else:
            opts.update(ipopt={"print_level": 0, "max_iter": st.max_iter, "tol": st.tol,
                               "sb": "yes", "mu_init": st.mu_init})
        return opts

    @property
    def name(self) -> str:
        return f"uav_landing_K{self.K}"

    def cache_path(self) -> Path:
        """Where this solver's compiled build is cached."""
        return cache_path(self.name, self.backend, self._nlp, self._options())

    def _make_solver(self) -> ca.Function:
        if self._jit:
            solver, self.compiled_now = cached_nlpsol(self.name, self.backend, self._nlp, self._options())
            return solver
        return ca.nlpsol(self.name, self.backend, self._nlp, self._options())

    def _bind_buffers(self) -> None:
        """The solver's arguments as arrays bound once; the bounds never change."""
        self._call = BufferedCall(self.solver)
        x_in = self._call.inputs
        x_in["lbx"][:], x_in["ubx"][:] = -np.inf, np.inf
        x_in["lbg"][:], x_in["ubg"][:] = self.lbg, self.ubg

    # -- flat vector <-> trajectories ------------------------------------------------------
    def _index(self) -> None:
        """Where each block of :meth:`pack` lives in the flat vector (one fancy index each)."""
        K, o = self.K, self._offsets
        self._iz = np.array([o[2 * k] + np.arange(NZ) for k in range(K + 1)])            # z_k
        self._iv = np.array([o[2 * k + 1] + np.arange(NU) for k in range(K)])            # u_q(k+1)
        # the collision slack s_k (k >= 2): after u_q(k+1) in c_k, first in the terminal stage's
        self._is = np.array([o[2 * k + 1] + (NU if k < K else 0) for k in range(2, K + 1)], dtype=int)
        # the marker-view slack: last in its stage's controls
        self._iview = np.array([o[2 * k + 2] - 1 for k in self.view_steps], dtype=int)

    def pack(self, Z: np.ndarray, V: np.ndarray, S: np.ndarray, S_view: np.ndarray | None = None) -> np.ndarray:
        """Flat initial guess from Z (K+1, 16), V (K, 4), collision slacks S (K+1,) and
        marker-view slacks S_view (K+1,; zero if None)."""
        w = np.zeros(self.nw)
        w[self._iz] = Z
        w[self._iv] = V
        w[self._is] = np.asarray(S)[2:]
        if S_view is not None and self.view_steps:
            w[self._iview] = np.asarray(S_view)[self.view_steps]
        return w

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return w[self._iz], w[self._iv]

    def solve(self, x_q0: np.ndarray, u_q0: np.ndarray, pred: PlatformPrediction, d_init: float,
              V_guess: np.ndarray, max_iter: int | None = None) -> InnerSolution:
        """Solve from a guess of the free inputs V_guess = u_q(1..K) (K, 4); states are rolled out.

        ``max_iter`` above the solver's own cap (the cold solve) restarts the solver from its
        last iterate until converged or that many iterations are spent, so no second solver
        (and no second compiled binary) is needed.
        """
        return self.finish(self.run(self.prepare(x_q0, u_q0, pred, d_init, V_guess, max_iter)))

    def prepare(self, x_q0: np.ndarray, u_q0: np.ndarray, pred: PlatformPrediction, d_init: float,
                V_guess: np.ndarray, max_iter: int | None = None) -> "_Solve":
        """The Python half before a solve: parameters and the rolled-out initial guess."""
        terms, K = self.terms, self.K
        w_a, w_v = terms.weights_for(K, d_init)
        wv = terms.weight_vector(d_init)
        p = np.concatenate([x_q0, u_q0, [w_a, w_v], wv, pred.table[:K + 1].ravel()])
        U = np.vstack([u_q0, V_guess])  # u_q(0..K)
        # x_q(0..K) under u_q(0..K-1) and g_c(x_q(k)) for k = 2..K, column-major in and out
        roll = self._rollout
        roll.inputs["x_q0"][:] = x_q0
        roll.inputs["U"][:] = U[:K].ravel()
        roll.inputs["P"][:] = pred.table[2:K + 1].ravel()
        roll()
        X = roll.outputs["X"].reshape(K + 1, NX).copy()
        lam = roll.outputs["g_c"].copy()
        Z = np.hstack([X, U[:K + 1]])
        S = np.zeros(K + 1)
        S[2:] = np.maximum(0.0, lam)
        S_view = np.zeros(K + 1)
        if self._view_slack is not None:
            vs, steps = self._view_slack, self.view_steps
            vs.inputs["X"][:] = X[steps].ravel()
            vs.inputs["P"][:] = pred.table[steps].ravel()
            vs.inputs["wv"][:] = wv
            vs()
            S_view[steps] = vs.outputs["s"]
        return _Solve(self.pack(Z, V_guess, S, S_view), p, max_iter or self.settings.max_iter, X, U[:K])

    def run(self, job: "_Solve") -> "_Solve":
        """The solver itself: nothing but CasADi calls, which let go of Python's lock, so the
        candidates of a period run this side by side on threads without waiting on each other."""
        call = self._call
        x0, out = call.inputs["x0"], call.outputs
        x0[:] = job.w0
        call.inputs["p"][:] = job.p
        while job.iterations < job.budget:
            try:
                call()
            except RuntimeError as exc:  # evaluation errors inside the solver
                job.error = str(exc)
                return job
            job.stats = call.stats()
            job.iterations += max(int(job.stats.get("iter_count", 0)), 1)
            x0[:] = out["x"]  # a restart (the cold solve) goes on from the last iterate
            if job.stats.get("success", False) or not np.all(np.isfinite(x0)):
                break
        job.w, job.g, job.cost = out["x"].copy(), out["g"].copy(), float(out["f"][0])
        return job

    def finish(self, job: "_Solve") -> InnerSolution:
        """The Python half after a solve: trajectories, cost and whether the result is usable."""
        K = self.K
        if job.error is not None:
            return InnerSolution(K, job.X, job.U, np.inf, job.iterations, False, f"error: {job.error}")
        g, cost = job.g, job.cost
        violation = float(np.max(np.concatenate([[0.0], g - self.ubg, self.lbg - g])))
        Zs, _ = self.unpack(job.w)
        finite = bool(np.all(np.isfinite(job.w)) and np.isfinite(cost))
        converged = bool(job.stats.get("success", False))
        usable = finite and (converged or violation <= self.settings.feasibility_tol)
        status = "converged" if converged else (
            f"iteration cap, violation {violation:.1e}" if usable else
            f"failed ({job.stats.get('return_status', '?')}, violation {violation:.1e})")
        return InnerSolution(K, Zs[:, 0:NX], Zs[:K, NX:], cost, job.iterations, usable, status, violation)


@dataclass
class _Solve:
    """One solve between :meth:`InnerSolver.prepare` and :meth:`InnerSolver.finish`."""

    w0: np.ndarray
    p: np.ndarray
    budget: int
    X: np.ndarray  # the rolled-out guess, returned as is if the solver raises
    U: np.ndarray
    iterations: int = 0
    stats: dict = field(default_factory=dict)
    w: np.ndarray | None = None
    g: np.ndarray | None = None
    cost: float = np.inf
    error: str | None = None


def compile_solver(model: ModelParams, mpc: MpcParams, K: int, backend: str) -> str:
    """Build and cache the compiled solver for one K (run in a worker process)."""
    solver = InnerSolver(CostTerms(model, mpc), K, mpc, backend, jit=True)
    return str(solver.cache_path())
