"""A flight through the node graph as its topics tell it, and the figures computed from it.

:class:`FlightLog` takes the graph's messages in the order they arrived (:meth:`FlightLog.feed`),
live from the stack runner's subscriptions (or, once recording exists, read back from a bag), and
:func:`flight_metrics` turns the log into the same figures ``uav-landing-sim`` prints. Keeping
the reduction here, apart from the runner, is what will let a flight report computed from a
bag reproduce the live summary exactly.

Times: message stamps are the plant's clock (``/clock``), which runs from the moment sim_plant
starts; the scenario starts later, when the drone is released from its hold
(``/sim/outcome`` ``start_time_s``). Every time in the figures is scenario time, as in
uav-landing-sim. The touchdown figures (position, velocity, attitude and tilt errors,
``min_clearance_m``) are the plant's own judgement at its physics step, from ``/sim/outcome``:
the graph samples the ground truth far too coarsely to recompute them.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from uav_landing.control import contact_after_plan
from uav_landing.nodes.common import FLYING, rotation_of, stamp_s

TOPICS: dict[str, str] = {
    "/sim/quad_state": "nav_msgs/msg/Odometry",
    "/sim/platform_state": "nav_msgs/msg/Odometry",
    "/uav_landing/quad_state": "nav_msgs/msg/Odometry",
    "/uav_landing/platform_state": "nav_msgs/msg/Odometry",
    "/uav_landing/command": "geometry_msgs/msg/TwistStamped",
    "/uav_landing/horizon": "std_msgs/msg/Int32",
    "/uav_landing/status": "std_msgs/msg/String",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "/uav_landing/marker_pose": "geometry_msgs/msg/PoseStamped",
    "/sim/outcome": "std_msgs/msg/String",
}
"""The topics (and their types) a FlightLog reads."""


def _R(q) -> np.ndarray:
    R = rotation_of(q)
    if isinstance(R, str):  # a zero quaternion reads as no rotation, a non-finite one as unknown
        return np.eye(3) if R.startswith("zero") else np.full((3, 3), np.nan)
    return R


def _odom_row(m) -> tuple:
    p, q, v, w = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist.linear, m.twist.twist.angular
    var_z = m.pose.covariance[14]
    std_z = math.sqrt(var_z) if math.isfinite(var_z) and var_z >= 0.0 else math.inf
    return (stamp_s(m.header.stamp), p.x, p.y, p.z, q.x, q.y, q.z, q.w, v.x, v.y, v.z, w.x, w.y, w.z, std_z)


class FlightLog:
    """The graph's messages of one flight, reduced to what the figures need."""

    topics: dict[str, str] = TOPICS
    """What a harness feeds it (a subclass that reads more topics extends this)."""

    def __init__(self) -> None:
        self.truth_q: list[tuple] = []
        """Rows (t, P, quaternion xyzw, body velocity, body rates, height std) of
        /sim/quad_state; likewise the others."""
        self.truth_m: list[tuple] = []
        self.est_q: list[tuple] = []
        self.est_m: list[tuple] = []
        self.commands: list[tuple] = []
        """(stamp, controller state when sent, zdot, phi, theta, r) of /uav_landing/command."""
        self.horizons: list[int] = []
        self.status: list[tuple[float, str]] = []
        """(plant time when received, state) of /uav_landing/status."""
        self.solve_ms: list[float] = []
        self.iterations: list[int] = []  # solver iterations of every candidate of a flying period
        self.plan_ticks: list[tuple[float, int]] = []
        """(stamp, K_opt) of /diagnostics while flying: the controller's periods."""
        self.markers: list[float] = []
        self.outcome: dict[str, Any] | None = None
        self.state = "IDLE"
        self._handlers = {
            "/sim/quad_state": lambda m: self.truth_q.append(_odom_row(m)),
            "/sim/platform_state": lambda m: self.truth_m.append(_odom_row(m)),
            "/uav_landing/quad_state": lambda m: self.est_q.append(_odom_row(m)),
            "/uav_landing/platform_state": lambda m: self.est_m.append(_odom_row(m)),
            "/uav_landing/command": self._on_command,
            "/uav_landing/horizon": lambda m: self.horizons.append(int(m.data)),
            "/uav_landing/status": self._on_status,
            "/diagnostics": self._on_diagnostics,
            "/uav_landing/marker_pose": lambda m: self.markers.append(stamp_s(m.header.stamp)),
            "/sim/outcome": self._on_outcome,
        }

    def feed(self, topic: str, msg: Any) -> None:
        """One message as it arrived; topics outside :data:`TOPICS` are ignored."""
        handler = self._handlers.get(topic)
        if handler is not None:
            handler(msg)

    def now(self) -> float:
        """The newest plant time seen in the state streams."""
        return max(self.truth_q[-1][0] if self.truth_q else 0.0, self.est_q[-1][0] if self.est_q else 0.0)

    def _on_command(self, m) -> None:
        t = m.twist
        self.commands.append((stamp_s(m.header.stamp), self.state, t.linear.z, t.angular.x, t.angular.y, t.angular.z))

    def _on_status(self, m) -> None:
        self.state = m.data
        self.status.append((self.now(), m.data))

    def _on_diagnostics(self, m) -> None:
        if self.state not in FLYING:
            return
        for st in m.status:
            values = {kv.key: kv.value for kv in st.values}
            # a period that hovered on stale estimates repeats the last K_opt: no plan of its own
            if "K_opt" in values and not values.get("stale_reason"):
                try:
                    # the period the plan was made at, which a background solve reports a tick later
                    t = float(values["plan_stamp_s"]) if values.get("plan_stamp_s") else stamp_s(m.header.stamp)
                    self.plan_ticks.append((t, int(values["K_opt"])))
                except ValueError:
                    pass
            try:
                v = float(values.get("solve_ms", "nan"))
            except ValueError:
                continue
            if math.isfinite(v):
                self.solve_ms.append(v)
                try:
                    self.iterations.append(int(values.get("iterations", "")))
                except ValueError:
                    pass

    def _on_outcome(self, m) -> None:
        try:
            self.outcome = json.loads(m.data)
        except ValueError:
            self.outcome = {"kind": "invalid", "time": None, "reason": m.data}


GRAPH_ACCEPTANCE = {"position_error_m": 0.08, "velocity_error_mps": 0.3, "attitude_error_deg": 4.0}
"""Issue 4's largest touchdown errors through the node graph (with ``min_clearance_m`` >= -5 mm
and ``input_bound_max`` <= 1: :func:`meets_graph_acceptance`)."""


def meets_graph_acceptance(m: dict[str, Any]) -> bool:
    """Whether a flight's metrics (:func:`flight_metrics`, or uav-landing-sim's) meet every figure
    of issue 4's acceptance: landed, within :data:`GRAPH_ACCEPTANCE`, ``min_clearance_m`` >= -5 mm
    and ``input_bound_max`` <= 1."""
    def at_most(key: str, limit: float) -> bool:
        v = m.get(key)
        return v is not None and v <= limit

    return (m.get("outcome") == "landed" and all(at_most(k, v) for k, v in GRAPH_ACCEPTANCE.items())
            and m.get("min_clearance_m") is not None and m["min_clearance_m"] >= -0.005
            and at_most("input_bound_max", 1.0 + 1e-9))


ALIGN_MAX_HEIGHT_STD_M = 0.5
"""An estimate is aligned with the truth only once its height std is at most this (the default of
platform_estimator's ``max_quad_height_std_m``: a filter that has fused a range says about
0.23 m, the unknown surface under it; one that has not, 1 m). Its x and y stds say nothing here:
odom's origin is wherever the filter started, 1 m std for ever."""


def odom_offset(est: list[tuple], truth: list[tuple], t_from: float = 0.0) -> np.ndarray | None:
    """World minus ``odom`` position at the first estimate from plant time ``t_from`` on whose
    height std is at most :data:`ALIGN_MAX_HEIGHT_STD_M` and with a ground-truth sample (likewise)
    within 10 ms.

    quad_estimator puts its origin where the drone is when it starts, so its positions differ
    from the sim's world by a constant offset. It is taken at the scenario's start, but not from
    an estimate that has not yet fused a range: a filter that starts before its first altitude
    says height 0 with a std of 1 m, and on a slow machine that estimate can come after the
    scenario's start (an offset 1 m off in height, and every figure after it). The error after
    the offset is the estimator's own.
    """
    if not est or not truth:
        return None
    T = np.array(sorted(r for r in truth if r[14] <= ALIGN_MAX_HEIGHT_STD_M))  # the truth may be another estimate
    if not len(T):
        return None
    for row in sorted(r for r in est if r[0] >= t_from and r[14] <= ALIGN_MAX_HEIGHT_STD_M):
        j = int(np.argmin(np.abs(T[:, 0] - row[0])))
        if abs(T[j, 0] - row[0]) <= 0.01:
            return T[j, 1:4] - np.array(row[1:4])
    return None


def rms_errors(est: list[tuple], truth: list[tuple], t_end: float | None,
               offset: np.ndarray | None = None, t_start: float = 0.0) -> tuple[float | None, float | None]:
    """RMS position [m] and attitude [deg] error of estimates (shifted by ``offset``) against the
    ground truth at the nearest stamp (within 10 ms), from plant time ``t_start`` to ``t_end``
    (the flight: the filters' start-up transients during the hold are not the flight's)."""
    if not est or not truth:
        return None, None
    shift = np.zeros(3) if offset is None else np.asarray(offset)
    T = np.array(sorted(truth))
    pos, att = [], []
    for row in est:
        t = row[0]
        if t <= 0.0 or t < t_start - 1e-9 or (t_end is not None and t > t_end + 1e-6):
            continue
        i = int(np.searchsorted(T[:, 0], t))
        j = min((j for j in (i - 1, i) if 0 <= j < len(T)), key=lambda j: abs(T[j, 0] - t))
        if abs(T[j, 0] - t) > 0.01:
            continue
        pos.append(float(np.sum((np.array(row[1:4]) + shift - T[j, 1:4]) ** 2)))
        qa = type("Q", (), dict(zip("xyzw", row[4:8])))
        qb = type("Q", (), dict(zip("xyzw", T[j, 4:8])))
        R = _R(qa).T @ _R(qb)
        att.append(math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0)))) ** 2)
    if not pos:
        return None, None
    return math.sqrt(float(np.mean(pos))), math.sqrt(float(np.mean(att)))


def flight_metrics(log: FlightLog, model_params: Any, scenario_name: str,
                   failure: str | None = None) -> dict[str, Any]:
    """The figures of ``uav-landing-sim`` (same keys), plus estimator errors, from a FlightLog."""
    o = log.outcome or {"kind": "failed" if failure else "timeout", "time": None, "reason": failure}
    kind = o.get("kind")
    touched = kind in ("landed", "crashed")
    t_out = o.get("time")
    t0 = float(o.get("start_time_s") or 0.0)  # the scenario's start on the plant clock
    t_end = None if t_out is None else t0 + float(t_out)
    u_B = np.asarray(model_params.input_bounds.u_B)
    flying = [c for c in log.commands if c[1] in FLYING]
    U = np.array([c[2:6] for c in flying]) if flying else np.zeros((0, 4))
    flying_status = [s for s in log.status if s[1] in FLYING]
    periods = len(flying_status)
    dt = model_params.dt
    markers = np.sort(np.array(log.markers)) if log.markers else np.zeros(0)
    seen = [t for t, _ in flying_status
            if len(markers) and np.any((markers > t - dt - 1e-6) & (markers <= t + 1e-6))]
    s = np.array(log.solve_ms)
    m: dict[str, Any] = {
        "scenario": scenario_name,
        "outcome": kind,
        "landed": kind == "landed",
        # a collision after an abort (the platform met the drone) is a crash's failure, with its reason
        "crash_reason": o.get("reason") if kind in ("crashed", "collided") else None,
        "failure": failure,
        "flight_time_s": float(t_out) if t_out is not None else log.now() - t0,
        "touchdown_time_s": float(t_out) if touched and t_out is not None else None,
        "motors_off_time_s": o.get("motors_off_time_s"),
        "position_error_m": o.get("position_error_m"),
        "velocity_error_mps": o.get("velocity_error_mps"),
        "attitude_error_deg": o.get("attitude_error_deg"),
        "tilt_error_deg": o.get("tilt_error_deg"),
        "contact_point_platform_m": o.get("contact_point_platform_m"),
        "min_clearance_m": o.get("min_clearance_m"),
        "input_bound_max": float(np.max(np.abs(U) / u_B)) if len(U) else None,
        "marker_in_view_fraction": float(len(seen) / periods) if periods else 0.0,
        "marker_lost_before_touchdown_s": (float(t_end - max(seen)) if touched and seen and t_end is not None
                                           else None),
        "contact_after_plan_s": (contact_after_plan(log.plan_ticks, t_end, dt)
                                 if touched and t_end is not None else None),
        "solve_ms": {"median": float(np.median(s)), "p95": float(np.percentile(s, 95)),
                     "max": float(np.max(s))} if len(s) else None,
        "horizons": list(log.horizons),
        "periods": periods,
        "ignored_disturbances": [],
        "start_time_s": t0,
    }
    offset = odom_offset(log.est_q, log.truth_q, t0)
    qp, qa = rms_errors(log.est_q, log.truth_q, t_end, offset, t0)
    mp, _ = rms_errors(log.est_m, log.truth_m, t_end, offset, t0)
    m["estimator"] = {"quad_position_rms_m": qp, "quad_attitude_rms_deg": qa, "platform_position_rms_m": mp,
                      "odom_offset_m": None if offset is None else [float(v) for v in offset],
                      "quad_samples": len(log.est_q), "platform_samples": len(log.est_m)}
    # The clearance error before touchdown: what decides how hard it lands (docs/user_guide.md, "Known limitations").
    from uav_landing.report import CLEARANCE_WINDOW_S, clearance_errors, clearance_summary, report_data

    c = clearance_summary(clearance_errors(report_data(log, model_params, m)))
    m["estimator"].update({"clearance_window_s": CLEARANCE_WINDOW_S, "clearance_ticks": c["ticks"],
                           "clearance_rms_m": c["rms_m"], "clearance_mean_m": c["mean_m"]})
    return m


def summary(m: dict[str, Any]) -> str:
    """The uav-landing-sim summary of :func:`flight_metrics`, with the estimator errors."""
    from uav_landing.sim.cli import format_summary

    text = format_summary(m)
    e = m["estimator"]
    f = lambda v, fmt, u: "-" if v is None else f"{v:{fmt}}{u}"  # noqa: E731
    text += (f"\nestimators    quad position RMS {f(e['quad_position_rms_m'], '.3f', ' m')} (over the flight, odom "
             f"aligned at its start), attitude RMS {f(e['quad_attitude_rms_deg'], '.2f', ' deg')}; platform position RMS "
             f"{f(e['platform_position_rms_m'], '.3f', ' m')}")
    if e.get("clearance_ticks"):
        text += (f"\n              clearance estimate minus truth at the {e['clearance_ticks']} ticks of the last "
                 f"{e['clearance_window_s']:g} s: RMS {100 * e['clearance_rms_m']:.2f} cm, "
                 f"mean {100 * e['clearance_mean_m']:+.2f} cm")
    if m.get("failure"):
        text += f"\nfailure       {m['failure']}"
    return text
