"""The closed loop without ROS: a LandingController against the simulated plant, with perfect state feedback.

Timing is the one of :mod:`uav_landing.control`: at t_k = k dt the controller gets the true
x_q, x_m and the robot's current u_m, and returns u_q(1); the plant flies, during
[t_k, t_k + dt), the command returned at the previous period (the start's trim command at
k = 0). A complete output (K_opt = 0 and, once mpc.horizon.touchdown_hold_s of periods have flown
the last command on, status complete) cuts the motors at t_k, and the controller is not called
again. Each command takes effect ``disturbances.latency_s`` after it is issued. The flight stops
at its outcome.

The controller knows that latency as it knows the state, perfectly: :func:`controller_model`
gives it ``model.latency.command_s`` = the scenario's ``disturbances.latency_s`` (plus a
deliberate ``latency_error_s``, uav-landing-sim's ``--latency-error``), whatever the parameter
files say; their value is the hardware's, which sim_plant flies through the node graph.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from uav_landing.control import LandingController, contact_after_plan
from uav_landing.geometry import R_to_euler, euler_to_R, rotation_angle
from uav_landing.models import CameraModel, PlatformGeometry
from uav_landing.params import ModelParams, ParameterError, SimParams, latency_problem
from uav_landing.models.mobile_robot import marker_corners
from uav_landing.sim.plant import Outcome, Plant
from uav_landing.sim.scenario import Scenario


@dataclass(frozen=True)
class PeriodLog:
    """One row per control period k (arrays of length N)."""

    t: np.ndarray
    x_q: np.ndarray
    """(N, 12) true quadrotor state at t_k, as given to the controller."""
    x_m: np.ndarray
    u_m: np.ndarray
    P_p: np.ndarray
    euler_p: np.ndarray
    """(N, 3) ZYX Euler angles of R_p."""
    u_q: np.ndarray
    """(N, 4) the controller's output at t_k (for the next period); NaN once the motors are off."""
    K_opt: np.ndarray
    solve_ms: np.ndarray
    """NaN where the controller was not called."""
    status: np.ndarray
    controller_called: np.ndarray
    marker_visible: np.ndarray
    """(N, 4) each marker corner (OpenCV order) in front of the camera and inside the image."""


@dataclass(frozen=True)
class StepLog:
    """Every ``record_every``-th physics step, the last one always (arrays of length M)."""

    t: np.ndarray
    x_q: np.ndarray
    x_m: np.ndarray
    P_p: np.ndarray
    euler_p: np.ndarray
    u_applied: np.ndarray
    """(M, 4) the command in effect during the step that ended at t (NaN: motors off)."""
    lambda_p: np.ndarray
    """lambda_qp against the platform plane."""
    over_platform: np.ndarray
    """Whether the centre is over the rectangle grown by a: where ``min_clearance_m`` counts."""


def _stack(rows: list[dict[str, Any]], cls: type) -> Any:
    return cls(**{k: np.array([r[k] for r in rows]) for k in rows[0]})


@dataclass(frozen=True)
class FlightResult:
    """Everything a flight produced; :meth:`metrics` sums it up."""

    scenario: Scenario
    model_params: ModelParams
    outcome: Outcome
    periods: PeriodLog
    steps: StepLog
    x_q_end: np.ndarray
    x_m_end: np.ndarray
    min_clearance_m: float | None
    motors_off_time_s: float | None
    """When the motors really stopped (the complete period plus the latency), None if they never did."""

    def metrics(self) -> dict[str, Any]:
        """The flight's figures, JSON-serialisable.

        Touchdown figures are taken at the outcome's physics step (None at a timeout), against
        the platform even when the flight ended otherwise. ``min_clearance_m`` is the smallest
        -lambda_qp against the platform plane over every physics step up to and including that
        step, counted only while the quadrotor's centre projects (along the normal) into the
        rectangle grown by the superellipsoid's semi-axis a, so that flying past the plane's
        extension elsewhere does not count; at a touchdown it is the (small) depth reached in
        the detecting step, at most the contact speed times the physics step.
        """
        o, p = self.outcome, self.periods
        mp = self.model_params
        touched = o.kind != "timeout"
        called = p.controller_called
        u_B = np.asarray(mp.input_bounds.u_B)
        solve = p.solve_ms[called]
        seen = np.flatnonzero(np.all(p.marker_visible, axis=1))
        m: dict[str, Any] = {
            "scenario": self.scenario.name,
            "outcome": o.kind,
            "landed": o.kind == "landed",
            "crash_reason": o.reason if o.kind == "crashed" else None,
            "flight_time_s": o.time_s,
            "touchdown_time_s": o.time_s if touched else None,
            "motors_off_time_s": self.motors_off_time_s,
            "position_error_m": None, "velocity_error_mps": None, "attitude_error_deg": None,
            "tilt_error_deg": None, "contact_point_platform_m": None,
            "min_clearance_m": self.min_clearance_m,
            "input_bound_max": float(np.max(np.abs(p.u_q[called]) / u_B)) if called.any() else None,
            "marker_in_view_fraction": float(len(seen) / len(p.t)),
            "marker_lost_before_touchdown_s": float(o.time_s - p.t[seen[-1]]) if touched and len(seen) else None,
            "contact_after_plan_s": (contact_after_plan(zip(p.t[called], p.K_opt[called]), o.time_s, mp.dt)
                                     if touched else None),
            "solve_ms": {"median": float(np.median(solve)), "p95": float(np.percentile(solve, 95)),
                         "max": float(np.max(solve))} if len(solve) else None,
            "horizons": [int(k) for k in p.K_opt[called]],
            "periods": int(len(p.t)),
            "ignored_disturbances": self.scenario.ignored_by_perfect_feedback(),
        }
        if touched:
            m.update(touchdown_metrics(self.scenario, mp, o, self.x_q_end, self.x_m_end))
        return m


def touchdown_metrics(scenario: Scenario, model_params: ModelParams, outcome: Outcome,
                      x_q: np.ndarray, x_m: np.ndarray) -> dict[str, Any]:
    """The touchdown figures of an outcome, against the platform (its landing target c above the
    surface, its attitude, the contact's relative speed and tilt); empty without a contact."""
    if outcome.contact is None:
        return {}
    geometry = PlatformGeometry.from_params(scenario.platform)
    _, R_p = geometry.pose(x_m)
    target = geometry.landing_target(x_m, model_params.superellipsoid.c)
    return {
        "position_error_m": float(np.linalg.norm(x_q[0:3] - target)),
        "velocity_error_mps": outcome.contact.relative_speed,
        "attitude_error_deg": math.degrees(rotation_angle(R_p.T @ euler_to_R(x_q[6:9]))),
        "tilt_error_deg": outcome.contact.tilt_deg,
        "contact_point_platform_m": [float(v) for v in outcome.contact.point_platform],
    }


def controller_model(scenario: Scenario, base: ModelParams, latency_error_s: float = 0.0) -> ModelParams:
    """The model a controller flies ``scenario`` with in :func:`run`: the scenario's platform, and
    as command latency the one the plant flies (``disturbances.latency_s``) plus ``latency_error_s``.

    Raises ParameterError when that latency is negative or not shorter than ``base.dt``.
    """
    truth = scenario.disturbances.latency_s
    command_s = truth + latency_error_s
    where = f"(disturbances.latency_s {truth:g} s + a latency error of {latency_error_s:g} s)"
    if not (math.isfinite(command_s) and command_s >= 0.0):
        raise ParameterError(f"the controller's command latency {command_s:g} s is negative {where}")
    problem = latency_problem(command_s, base.dt)
    if problem:
        raise ParameterError(f"{problem} {where}")
    model = scenario.model_params(base)
    return dataclasses.replace(model, latency=dataclasses.replace(model.latency, command_s=command_s))


def run(scenario: Scenario, model_params: ModelParams, sim_params: SimParams,
        controller: LandingController, *, record_every: int = 1) -> FlightResult:
    """Fly ``controller`` through ``scenario`` until it lands, crashes or times out.

    ``model_params`` are the nominal ones (the plant applies the scenario's platform and
    ``sim_params.mismatch`` itself); pass the controller ``controller_model(scenario, base)``.
    Raises ValueError on a non-finite or ill-shaped command, or a control period that is not
    a whole number of physics steps.
    """
    if record_every < 1:
        raise ValueError(f"record_every must be >= 1, got {record_every}")
    plant = Plant(scenario, model_params, sim_params)
    mp = plant.model_params
    n_sub = round(controller.dt * sim_params.rate_hz)
    if n_sub < 1 or abs(n_sub - controller.dt * sim_params.rate_hz) > 1e-6:
        raise ValueError(f"control period {controller.dt} s is not a whole number of physics steps "
                         f"at {sim_params.rate_hz} Hz")
    camera = CameraModel(mp.camera)
    marker_size = scenario.platform.marker.size_m
    init = plant.initial
    controller.reset(init.x_q.copy(), init.x_m.copy(), init.u_m.copy(), init.u_trim.copy())

    periods: list[dict[str, Any]] = []
    steps: list[dict[str, Any]] = []

    def pose_row() -> dict[str, Any]:
        P_p, R_p = plant.platform_pose()
        return {"t": plant.t, "x_q": plant.x_q.copy(), "x_m": plant.x_m.copy(), "P_p": P_p,
                "euler_p": R_to_euler(R_p)}

    def record_step(u_applied: np.ndarray | None) -> None:
        steps.append({**pose_row(), "u_applied": np.full(4, np.nan) if u_applied is None else u_applied,
                      "lambda_p": plant.lambda_platform(), "over_platform": plant.over_platform()})

    record_step(init.u_trim)
    u_next: np.ndarray | None = None
    complete = False
    outcome: Outcome | None = None
    k = 0
    while outcome is None:
        t_k = k * controller.dt
        if u_next is not None:
            plant.send(u_next, t_k)
        row = pose_row()
        P_c, R_c = camera.pose(plant.x_q)
        corners = marker_corners(*plant.platform_pose(), marker_size)
        row.update(marker_visible=camera.in_image((corners - P_c) @ R_c), u_m=plant.u_m.copy())
        if not complete:
            out = controller.step(plant.x_q.copy(), plant.x_m.copy(), plant.u_m.copy())
            u = np.array(out.u_q, dtype=float).reshape(-1)  # a copy: the controller may reuse its buffer
            if u.shape != (4,) or not np.all(np.isfinite(u)):
                raise ValueError(f"controller returned the command {out.u_q!r} at t = {t_k:.2f} s")
            row.update(u_q=u, K_opt=int(out.K_opt), solve_ms=float(out.solve_ms), status=out.status,
                       controller_called=True)
            if out.complete:
                plant.cut_motors(t_k)
                complete, u_next = True, None
            else:
                u_next = u
        else:
            row.update(u_q=np.full(4, np.nan), K_opt=0, solve_ms=np.nan, status="motors off",
                       controller_called=False)
        periods.append(row)
        for _ in range(n_sub):
            outcome = plant.step()
            if outcome is not None or plant.i % record_every == 0:
                record_step(plant.u_applied)  # the command the step just flew
            if outcome is not None:
                break
        k += 1

    return FlightResult(scenario, mp, outcome, _stack(periods, PeriodLog), _stack(steps, StepLog),
                        plant.x_q.copy(), plant.x_m.copy(), plant.min_clearance, plant.motors_off_time)
