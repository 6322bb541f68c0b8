"""``uav-landing-report``: a flight's summary and figures (the paper's Figs. 4-9) from a FlightLog.

    uav-landing-report BAG [-o DIR]

:func:`write_report` turns a :class:`~uav_landing.flight_log.FlightLog` into ``summary.json``
(exactly :func:`~uav_landing.flight_log.flight_metrics`' output), ``summary.md`` and six PNGs.
The metrics come from the same function the stack runner calls, on the same messages, so a
report computed from a recorded bag reproduces the live summary exactly. :func:`main` reads a
bag through ``uav_landing.bag.reader`` (imported only when a bag is read), the node parameters
the flight was started with from its metadata, and writes the report.

Every time in the figures is scenario time, t - ``start_time_s`` of ``/sim/outcome`` (the
stamps are the plant's clock, which starts earlier). Estimates are in ``odom``; they are drawn
shifted by the same odom offset the estimator errors of the metrics use, so the curves compare
as the RMS figures do. A missing stream, a missing outcome or a failed flight never stops the
report: each figure shows what exists, says what is missing, and ``summary.md`` lists it.

Exit code 0 when the report was written (whatever the flight's outcome), 2 on a bad bag or bad
input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Sequence

import numpy as np

from uav_landing.flight_log import FLYING, TOPICS, FlightLog, _R, flight_metrics, summary
from uav_landing.geometry import R_to_euler
from uav_landing.models import CameraModel, PlatformGeometry
from uav_landing.models.mobile_robot import marker_corners
from uav_landing.params import ModelParams

PROG = "uav-landing-report"
FIGURES = ("positions", "attitudes", "inputs", "velocities", "horizon", "path3d")
DPI = 100  # as uav-landing-sim --plot
CONE_INSTANTS = 4
# Pairing a robot row with the quad row whose attitude expresses its angular velocity in C_q:
# truth rows share stamps, estimates come at 50 Hz (quad) and 25 Hz (robot).
PAIR_TOLERANCE_S = 0.05

TRUTH, EST = "-", "--"  # line styles: ground truth solid, estimates dashed (as the paper's figures)
COLORS = {"quad": "C0", "robot": "C1", "platform": "C2"}
INPUTS = (("zdot_des [m/s]", 1.0), ("phi_des [deg]", 180 / np.pi), ("theta_des [deg]", 180 / np.pi),
          ("r_des [deg/s]", 180 / np.pi))


# -- the figures' data -----------------------------------------------------------------------
@dataclass
class Series:
    """One body's state stream in scenario time and the world frame (what the figures plot).

    ``omega`` is expressed in C_q for the quadrotor and the robot alike (the paper's Fig. 8 and
    the controller's rate error omega_q - R_q^T omega_p): the drone's body rates, the robot's
    angular velocity rotated into the drone's body frame at the nearest drone sample.
    """

    t: np.ndarray
    P: np.ndarray
    R: np.ndarray
    euler_deg: np.ndarray
    V: np.ndarray
    omega: np.ndarray

    @classmethod
    def empty(cls) -> "Series":
        z = np.zeros((0, 3))
        return cls(np.zeros(0), z, np.zeros((0, 3, 3)), z, z, z)

    def __len__(self) -> int:
        return len(self.t)


@dataclass
class ReportData:
    """Everything the figures draw, computed once from the log and the metrics (tests read it)."""

    t0: float
    """Scenario start on the plant clock (metrics ``start_time_s``); figure time is t - t0."""
    touchdown_s: float | None
    end_s: float | None
    """Scenario time of the outcome (touchdown or not), None without an outcome time."""
    offset: np.ndarray | None
    """World minus odom, added to the estimates' positions (metrics ``estimator.odom_offset_m``)."""
    series: dict[str, Series]
    """truth_q, est_q, truth_m, est_m (mobile robot), truth_p, est_p (platform centre and attitude)."""
    command_t: np.ndarray
    commands: np.ndarray
    """(N, 4) zdot, phi, theta, r as sent [SI units]; ``command_t`` in scenario time."""
    u_B: np.ndarray
    flying: list[tuple[float, float]]
    """Scenario-time intervals in which the controller's state was APPROACH or LANDING."""
    horizons: np.ndarray
    platform_at: float | None
    """Scenario time of the platform pose drawn in path3d (touchdown, else the last sample)."""
    platform_outline: np.ndarray | None
    marker_outline: np.ndarray | None
    cones: list[dict[str, Any]] = field(default_factory=list)
    """Camera view cones in the world: t, apex (3,), rim (M, 3)."""
    missing: list[str] = field(default_factory=list)
    """What the log lacks, in words; shown in summary.md and on the figures concerned."""


def _euler_deg(R: np.ndarray) -> np.ndarray:
    """ZYX Euler angles [deg] of (N, 3, 3) rotations, unwrapped over time, NaN where R is unknown."""
    euler = np.array([R_to_euler(Ri) if np.all(np.isfinite(Ri)) else np.full(3, np.nan) for Ri in R])
    out = np.full((len(R), 3), np.nan)
    finite = np.all(np.isfinite(euler), axis=1) if len(R) else np.zeros(0, bool)
    if finite.any():  # unwrap over the finite samples only: np.unwrap spreads a NaN
        out[finite] = np.degrees(np.unwrap(euler[finite], axis=0))
    return out


def _series(rows: list[tuple], t0: float, offset: np.ndarray | None) -> Series:
    if not rows:
        return Series.empty()
    A = np.array(sorted(rows), dtype=float)
    # The same rotation of each quaternion as flight_log's error figures (zero -> identity,
    # non-finite -> NaN), so a curve and the RMS it sits next to agree.
    R = np.array([_R(SimpleNamespace(x=r[4], y=r[5], z=r[6], w=r[7])) for r in A])
    P = A[:, 1:4] + (0.0 if offset is None else offset)
    V = np.einsum("nij,nj->ni", R, A[:, 8:11])  # the twist is in the child (body) frame
    return Series(A[:, 0] - t0, P, R, _euler_deg(R), V, A[:, 11:14].copy())


def _in_quad_frame(robot: Series, quad: Series) -> np.ndarray:
    """The robot's angular velocity R_q^T R_m omega_m at the nearest quad sample, NaN without one."""
    out = np.full((len(robot), 3), np.nan)
    if not len(robot) or not len(quad):
        return out
    for n, t in enumerate(robot.t):
        j = int(np.argmin(np.abs(quad.t - t)))
        if abs(quad.t[j] - t) <= PAIR_TOLERANCE_S:
            out[n] = quad.R[j].T @ robot.R[n] @ robot.omega[n]
    return out


def _platform(robot: Series, geometry: PlatformGeometry) -> Series:
    """The platform's centre and attitude from the robot's pose (8a), by PlatformGeometry."""
    if not len(robot):
        return Series.empty()
    P, R = [], []
    for Pm, Rm in zip(robot.P, robot.R):
        if not np.all(np.isfinite(Rm)):
            P.append(np.full(3, np.nan))
            R.append(np.full((3, 3), np.nan))
            continue
        x_m = np.concatenate([Pm, np.zeros(3), R_to_euler(Rm), np.zeros(3)])
        Pp, Rp = geometry.pose(x_m)
        P.append(Pp)
        R.append(Rp)
    R = np.array(R)
    nan = np.full((len(robot), 3), np.nan)  # the figures draw the robot's velocities, not these
    return Series(robot.t.copy(), np.array(P), R, _euler_deg(R), nan, nan)


def _flying_intervals(log: FlightLog, t0: float) -> list[tuple[float, float]]:
    """Where the status said APPROACH or LANDING; an interval still open ends at the log's end."""
    spans, start = [], None
    for t, state in log.status:
        if state in FLYING and start is None:
            start = t
        elif state not in FLYING and start is not None:
            spans.append((start - t0, t - t0))
            start = None
    if start is not None:
        end = max([log.now(), start] + [c[0] for c in log.commands])
        spans.append((start - t0, end - t0))
    return spans


def _rectangle(P: np.ndarray, R: np.ndarray, size: Sequence[float]) -> np.ndarray:
    """The platform's four corners in the world: +-length/2 along its x, +-width/2 along its y."""
    a, b = size[0] / 2.0, size[1] / 2.0
    local = np.array([[a, b, 0.0], [a, -b, 0.0], [-a, -b, 0.0], [-a, b, 0.0]])
    return P + local @ R.T


def _cone(camera: CameraModel, P_q: np.ndarray, R_q: np.ndarray, depth: float, n: int = 24) -> tuple:
    """Apex and rim (at ``depth`` along the optical axis) of the elliptic cone (11a) in the world.

    The rim is where the cone quantity is 1: x = (x0 + alpha cos s) z, y = (y0 + beta sin s) z.
    """
    x_q = np.concatenate([P_q, np.zeros(3), R_to_euler(R_q), np.zeros(3)])
    P_c, R_c = camera.pose(x_q)
    alpha, beta, x0, y0 = camera.cone
    s = np.linspace(0.0, 2.0 * np.pi, n + 1)
    rim_c = np.stack([(x0 + alpha * np.cos(s)) * depth, (y0 + beta * np.sin(s)) * depth, np.full_like(s, depth)], 1)
    return np.asarray(P_c), rim_c @ np.asarray(R_c).T + P_c


def _nearest(series: Series, t: float) -> int | None:
    if not len(series):
        return None
    return int(np.argmin(np.abs(series.t - t)))


def report_data(log: FlightLog, model_params: ModelParams, metrics: dict[str, Any]) -> ReportData:
    """The figures' arrays: scenario time, estimates in the world, the platform, cones, gaps."""
    t0 = float(metrics.get("start_time_s") or 0.0)
    off = (metrics.get("estimator") or {}).get("odom_offset_m")
    offset = None if off is None else np.asarray(off, dtype=float)
    missing: list[str] = []
    names = {"truth_q": ("/sim/quad_state", "quadrotor ground truth"),
             "est_q": ("/uav_landing/quad_state", "quadrotor estimate"),
             "truth_m": ("/sim/platform_state", "mobile robot ground truth"),
             "est_m": ("/uav_landing/platform_state", "mobile robot estimate")}
    series: dict[str, Series] = {}
    for key, (topic, what) in names.items():
        series[key] = _series(getattr(log, key), t0, offset if key.startswith("est") else None)
        if not len(series[key]):
            missing.append(f"no {what} ({topic})")
    if offset is None and (len(series["est_q"]) or len(series["est_m"])):
        missing.append("no odom offset (no estimate with ground truth within 10 ms after the start): "
                       "estimates drawn in odom")
    for src, dst in (("truth_q", "truth_m"), ("est_q", "est_m")):
        series[dst].omega = _in_quad_frame(series[dst], series[src])
    geometry = PlatformGeometry.from_params(model_params.platform)
    series["truth_p"] = _platform(series["truth_m"], geometry)
    series["est_p"] = _platform(series["est_m"], geometry)

    if log.commands:
        C = np.array([c[0:1] + c[2:6] for c in log.commands], dtype=float)
        command_t, commands = C[:, 0] - t0, C[:, 1:5]
    else:
        command_t, commands = np.zeros(0), np.zeros((0, 4))
        missing.append("no commands (/uav_landing/command)")
    if not log.horizons:
        missing.append("no horizons (/uav_landing/horizon)")
    if not log.status:
        missing.append("no controller status (/uav_landing/status)")
    if log.outcome is None:
        missing.append("no outcome (/sim/outcome): scenario time is the plant clock, touchdown figures missing")
    elif log.outcome.get("kind") == "invalid":
        missing.append(f"unreadable outcome (/sim/outcome): {log.outcome.get('reason')!r}")
    if metrics.get("failure"):
        missing.append(f"the run failed: {metrics['failure']}")

    touchdown = metrics.get("touchdown_time_s")
    end = None if (log.outcome or {}).get("time") is None else float(log.outcome["time"])

    # The platform at touchdown (or at the last sample): truth if there is any, else the estimate.
    platform_at = outline = marker = None
    plat = series["truth_p"] if len(series["truth_p"]) else series["est_p"]
    if len(plat):
        j = _nearest(plat, touchdown if touchdown is not None else float(plat.t[-1]))
        if np.all(np.isfinite(plat.R[j])):
            platform_at = float(plat.t[j])
            outline = _rectangle(plat.P[j], plat.R[j], model_params.platform.size_m)
            marker = marker_corners(plat.P[j], plat.R[j], model_params.platform.marker.size_m)

    # The camera's view cone at a few instants of the flight, from the truth (else the estimate).
    cones: list[dict[str, Any]] = []
    camera = CameraModel(model_params.camera)
    quad = series["truth_q"] if len(series["truth_q"]) else series["est_q"]
    if len(quad):
        lo = 0.0 if quad.t[-1] >= 0.0 else float(quad.t[0])
        hi = end if end is not None else float(quad.t[-1])
        sel = (quad.t >= lo - 1e-9) & (quad.t <= hi + 1e-9) & np.all(np.isfinite(quad.R.reshape(-1, 9)), axis=1)
        idx = np.flatnonzero(sel)
        if len(idx):
            for j in idx[np.unique(np.linspace(0, len(idx) - 1, CONE_INSTANTS).round().astype(int))]:
                depth = 1.0
                k = _nearest(plat, float(quad.t[j]))
                if k is not None and np.all(np.isfinite(plat.P[k])):
                    depth = float(np.clip(np.linalg.norm(plat.P[k] - quad.P[j]), 0.3, 3.0))
                apex, rim = _cone(camera, quad.P[j], quad.R[j], depth)
                cones.append({"t": float(quad.t[j]), "apex": apex, "rim": rim})

    return ReportData(t0=t0, touchdown_s=touchdown, end_s=end, offset=offset, series=series,
                      command_t=command_t, commands=commands,
                      u_B=np.asarray(model_params.input_bounds.u_B, dtype=float),
                      flying=_flying_intervals(log, t0), horizons=np.asarray(log.horizons, dtype=int),
                      platform_at=platform_at, platform_outline=outline, marker_outline=marker,
                      cones=cones, missing=missing)


CLEARANCE_WINDOW_S = 0.6
"""The last stretch before touchdown whose clearance estimate decides the landing (docs/user_guide.md, *Known
limitations*: on paper.yaml 5 mm off along the normal there adds 0.15-0.2 m/s at contact,
``bench_sensitivity.py``)."""


def _at(series: Series, t: float) -> int | None:
    """The last sample at or before t (what a controller ticking at t had), None if none."""
    i = int(np.searchsorted(series.t, t + 1e-9, side="right")) - 1
    return i if i >= 0 else None


def _interp_position(series: Series, t: float) -> np.ndarray:
    return np.array([np.interp(t, series.t, series.P[:, k]) for k in range(3)])


def clearance_errors(data: ReportData, window_s: float = CLEARANCE_WINDOW_S,
                     truth_p: Series | None = None) -> list[tuple[float, float]]:
    """(tick time before touchdown [s], estimated minus true clearance [m]) at each control tick
    of the last ``window_s`` before touchdown: the distance of the drone's centre from the
    platform plane along its normal, from the newest quad and platform estimates at the tick,
    against the truth at those estimates' own stamps (an estimate's age is not its error).
    ``truth_p`` replaces ``data``'s true platform where that was computed with another platform
    geometry than the flight's (a replay with other model parameters). Empty without a
    touchdown, estimates or ground truth."""
    S, td = dict(data.series), data.touchdown_s
    if truth_p is not None:
        S["truth_p"] = truth_p
    if td is None or not all(len(S[k]) for k in ("est_q", "est_p", "truth_q", "truth_p")):
        return []
    out = []
    for t in data.command_t:
        if not td - window_s - 1e-9 <= t <= td + 1e-9:
            continue
        iq, ip, jp = _at(S["est_q"], t), _at(S["est_p"], t), _at(S["truth_p"], t)
        if iq is None or ip is None or jp is None:
            continue
        tq, tp = float(S["est_q"].t[iq]), float(S["est_p"].t[ip])
        n_est, n_true = S["est_p"].R[ip][:, 2], S["truth_p"].R[jp][:, 2]
        d_est = float(n_est @ (S["est_q"].P[iq] - S["est_p"].P[ip]))
        d_true = float(n_true @ (_interp_position(S["truth_q"], tq) - _interp_position(S["truth_p"], tp)))
        if math.isfinite(d_est) and math.isfinite(d_true):
            out.append((float(t - td), d_est - d_true))
    return out


def clearance_summary(errors: list[tuple[float, float]]) -> dict[str, Any]:
    """ticks, rms_m, mean_m, max_abs_m of :func:`clearance_errors` (None each without a tick)."""
    e = np.array([err for _, err in errors])
    if not len(e):
        return {"ticks": 0, "rms_m": None, "mean_m": None, "max_abs_m": None}
    return {"ticks": int(len(e)), "rms_m": float(np.sqrt(np.mean(e ** 2))), "mean_m": float(np.mean(e)),
            "max_abs_m": float(np.max(np.abs(e)))}


# -- the figures -----------------------------------------------------------------------------
def _figure(rows: int, cols: int, size: tuple[float, float], **kw):
    # A bare Figure (Agg through savefig), not pyplot: no global backend switch, no figure
    # registry to leak from a long-running process.
    from matplotlib.figure import Figure

    fig = Figure(figsize=size)
    axes = fig.subplots(rows, cols, squeeze=False, **kw)
    return fig, axes


def _title(fig, metrics: dict[str, Any], what: str) -> None:
    kind = metrics.get("outcome") or "unknown"
    t = metrics.get("flight_time_s")
    head = f"{metrics.get('scenario')}: {kind}" + ("" if t is None else f" at {t:.2f} s")
    if metrics.get("crash_reason"):
        head += f" ({metrics['crash_reason']})"
    fig.suptitle(f"{head}\n{what}", fontsize="medium")


def _footnote(fig, notes: list[str]) -> None:
    if notes:
        fig.text(0.01, 0.005, "missing: " + "; ".join(notes), fontsize="x-small", color="firebrick",
                 ha="left", va="bottom", wrap=True)


def _mark_touchdown(ax, data: ReportData) -> None:
    if data.touchdown_s is not None:
        ax.axvline(data.touchdown_s, color="0.4", linestyle=":", linewidth=0.8)


def _floor_span(ax, span: float) -> None:
    """At least ``span`` of y range: a constant curve otherwise autoscales to 1e-16 noise."""
    lo, hi = ax.get_ylim()
    if hi - lo < span:
        mid = (lo + hi) / 2.0
        ax.set_ylim(mid - span / 2.0, mid + span / 2.0)


def _no_data(ax, text: str = "no data") -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.5")


def _streams(data: ReportData, keys: Sequence[str]) -> list[tuple[str, Series, str, str, float]]:
    labels = {"truth_q": "quadrotor", "est_q": "quadrotor estimate", "truth_m": "mobile robot",
              "est_m": "mobile robot estimate", "truth_p": "platform", "est_p": "platform estimate"}
    colors = {"q": COLORS["quad"], "m": COLORS["robot"], "p": COLORS["platform"]}
    return [(labels[k], data.series[k], colors[k[-1]], TRUTH if k.startswith("truth") else EST,
             1.2 if k.startswith("truth") else 1.0) for k in keys]


def _missing_for(data: ReportData, topics: Sequence[str]) -> list[str]:
    return [m for m in data.missing if any(t in m for t in topics)]


def plot_positions(data: ReportData, metrics: dict[str, Any]):
    """Fig. 4: x, y, z of the quadrotor and the mobile robot (truth and estimate), and the platform centre."""
    fig, axes = _figure(3, 1, (10, 9), sharex=True)
    keys = ("truth_q", "est_q", "truth_m", "est_m")
    for i, name in enumerate("xyz"):
        ax = axes[i, 0]
        for label, s, color, ls, lw in _streams(data, keys):
            if len(s):
                ax.plot(s.t, s.P[:, i], ls, color=color, linewidth=lw, label=label)
        p = data.series["truth_p"]
        if len(p):
            ax.plot(p.t, p.P[:, i], ":", color=COLORS["platform"], linewidth=1.0, label="platform centre")
        if not ax.lines:
            _no_data(ax)
        _mark_touchdown(ax, data)
        _floor_span(ax, 0.1)
        ax.set_ylabel(f"{name} [m]")
    if axes[0, 0].lines:
        axes[0, 0].legend(loc="best", fontsize="small")
    axes[-1, 0].set_xlabel("t [s] (scenario time)")
    _title(fig, metrics, "positions (world; estimates shifted by the odom offset)")
    _footnote(fig, _missing_for(data, ("quad_state", "platform_state", "odom", "outcome")))
    return fig


def plot_attitudes(data: ReportData, metrics: dict[str, Any]):
    """Fig. 5: ZYX roll, pitch, yaw of the quadrotor, the mobile robot and the platform."""
    fig, axes = _figure(3, 1, (10, 9), sharex=True)
    keys = ("truth_q", "est_q", "truth_m", "est_m", "truth_p", "est_p")
    for i, name in enumerate(("roll", "pitch", "yaw")):
        ax = axes[i, 0]
        for label, s, color, ls, lw in _streams(data, keys):
            if len(s):
                ax.plot(s.t, s.euler_deg[:, i], ls, color=color, linewidth=lw, label=label)
        if not ax.lines:
            _no_data(ax)
        _mark_touchdown(ax, data)
        _floor_span(ax, 1.0)
        ax.set_ylabel(f"{name} [deg]")
    if axes[0, 0].lines:
        axes[0, 0].legend(loc="best", fontsize="small", ncol=3)
    axes[-1, 0].set_xlabel("t [s] (scenario time)")
    _title(fig, metrics, "attitudes (ZYX Euler angles, unwrapped)")
    _footnote(fig, _missing_for(data, ("quad_state", "platform_state", "outcome")))
    return fig


def plot_inputs(data: ReportData, metrics: dict[str, Any]):
    """Fig. 6: the commands as sent, held until the next one, with +-u_B dashed; flying shaded."""
    fig, axes = _figure(2, 2, (12, 7), sharex=True)
    for i, (label, scale) in enumerate(INPUTS):
        ax = axes[i // 2, i % 2]
        for a, b in data.flying:
            ax.axvspan(a, b, color="0.9", zorder=0)
        if len(data.command_t):
            ax.plot(data.command_t, data.commands[:, i] * scale, drawstyle="steps-post", color=COLORS["quad"],
                    label="command")
        else:
            _no_data(ax)
        for sign in (-1, 1):
            ax.axhline(sign * data.u_B[i] * scale, color="k", linestyle="--", linewidth=0.8)
        _mark_touchdown(ax, data)
        ax.set_ylabel(label)
    for ax in axes[-1]:
        ax.set_xlabel("t [s] (scenario time)")
    _title(fig, metrics, "commands (dashed: +-u_B; shaded: APPROACH/LANDING)")
    _footnote(fig, _missing_for(data, ("command", "status", "outcome")))
    return fig


def plot_velocities(data: ReportData, metrics: dict[str, Any]):
    """Figs. 7-8: linear velocities in the world, angular velocities expressed in C_q."""
    fig, axes = _figure(2, 3, (13, 7), sharex=True)
    keys = ("truth_q", "est_q", "truth_m", "est_m")
    for row, (attr, unit, names) in enumerate((("V", "m/s", ("v_x", "v_y", "v_z")),
                                               ("omega", "deg/s", ("omega_x", "omega_y", "omega_z")))):
        scale = 1.0 if attr == "V" else 180 / np.pi
        for i, name in enumerate(names):
            ax = axes[row, i]
            for label, s, color, ls, lw in _streams(data, keys):
                if len(s):
                    ax.plot(s.t, getattr(s, attr)[:, i] * scale, ls, color=color, linewidth=lw, label=label)
            if not ax.lines:
                _no_data(ax)
            _mark_touchdown(ax, data)
            _floor_span(ax, 0.1 if attr == "V" else 1.0)
            ax.set_ylabel(f"{name} [{unit}]" + (" (world)" if attr == "V" else " (in C_q)"))
    if axes[0, 0].lines:
        axes[0, 0].legend(loc="best", fontsize="small")
    for ax in axes[-1]:
        ax.set_xlabel("t [s] (scenario time)")
    _title(fig, metrics, "velocities (linear: world frame; angular: expressed in the quadrotor's body frame)")
    _footnote(fig, _missing_for(data, ("quad_state", "platform_state", "outcome")))
    return fig


def plot_horizon(data: ReportData, metrics: dict[str, Any]):
    """Fig. 9: K_opt of each control period, stepped (horizons carry no stamp: x is the period)."""
    fig, axes = _figure(1, 1, (9, 4))
    ax = axes[0, 0]
    if len(data.horizons):
        k = np.arange(len(data.horizons))
        ax.step(k, data.horizons, where="post", color=COLORS["quad"])
        ax.set_ylim(bottom=0)
    else:
        _no_data(ax)
    ax.set_xlabel("control period k")
    ax.set_ylabel("K_opt")
    _title(fig, metrics, "optimal horizon K_opt per control period")
    _footnote(fig, _missing_for(data, ("horizon",)))
    return fig


def plot_path3d(data: ReportData, metrics: dict[str, Any]):
    """The drone's path in 3-D, the platform at touchdown (or last) and the camera's view cones."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 8))
    ax = fig.add_subplot(projection="3d")
    pts: list[np.ndarray] = []
    for key, label, color, ls in (("truth_q", "quadrotor", COLORS["quad"], TRUTH),
                                  ("est_q", "quadrotor estimate", COLORS["quad"], EST),
                                  ("truth_m", "mobile robot", COLORS["robot"], TRUTH)):
        s = data.series[key]
        if len(s):
            ax.plot(s.P[:, 0], s.P[:, 1], s.P[:, 2], ls, color=color, label=label)
            pts.append(s.P)
    q = data.series["truth_q"] if len(data.series["truth_q"]) else data.series["est_q"]
    if len(q):
        # The scenario's start and its end (touchdown), not the log's: the drone is held on
        # station relative to the robot before the start.
        i = int(np.searchsorted(q.t, 0.0)) if q.t[-1] >= 0.0 else 0
        end = data.end_s if data.end_s is not None else float(q.t[-1])
        j = max(i, int(np.searchsorted(q.t, end + 1e-9)) - 1)
        ax.scatter(*q.P[i], color=COLORS["quad"], marker="o", label=f"drone at t = {q.t[i]:.2f} s")
        ax.scatter(*q.P[j], color=COLORS["quad"], marker="x",
                   label=f"drone at {'touchdown' if data.touchdown_s is not None else 't'} = {q.t[j]:.2f} s")
    if data.platform_outline is not None:
        ax.add_collection3d(Poly3DCollection([data.platform_outline], facecolor=COLORS["platform"], alpha=0.35,
                                             edgecolor="k", linewidth=0.8))
        ax.add_collection3d(Poly3DCollection([data.marker_outline], facecolor="k", alpha=0.6))
        ax.plot([], [], color=COLORS["platform"], linewidth=6, alpha=0.5,
                label=f"platform at t = {data.platform_at:.2f} s")
        pts.append(data.platform_outline)
    for n, c in enumerate(data.cones):
        apex, rim = c["apex"], c["rim"]
        ax.plot(rim[:, 0], rim[:, 1], rim[:, 2], color="goldenrod", linewidth=0.8,
                label="camera view cone (11a)" if n == 0 else None)
        for k in range(0, len(rim) - 1, max(1, (len(rim) - 1) // 4)):
            ax.plot(*np.stack([apex, rim[k]]).T, color="goldenrod", linewidth=0.6)
        ax.text(*apex, f"{c['t']:.1f} s", fontsize="x-small")
        pts.append(rim)
    if pts:
        allp = np.concatenate([p for p in pts if len(p)])
        allp = allp[np.all(np.isfinite(allp), axis=1)]
        if len(allp):
            lo, hi = allp.min(axis=0), allp.max(axis=0)
            mid, half = (lo + hi) / 2.0, np.maximum((hi - lo) / 2.0, 0.25)
            for setter, m, h in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), mid, half):
                setter(m - h, m + h)
            ax.set_box_aspect(tuple(half))  # metres are metres on every axis
        ax.legend(loc="upper left", fontsize="small")
    else:
        ax.text2D(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", color="0.5")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    _title(fig, metrics, "3-D path (world)")
    _footnote(fig, _missing_for(data, ("quad_state", "platform_state", "odom")))
    return fig


PLOTS = {"positions": plot_positions, "attitudes": plot_attitudes, "inputs": plot_inputs,
         "velocities": plot_velocities, "horizon": plot_horizon, "path3d": plot_path3d}


# -- the summary -----------------------------------------------------------------------------
def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:.6g}" if math.isfinite(value) else str(value)
    if isinstance(value, (list, tuple)):
        if value and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            from uav_landing.sim.cli import _run_lengths  # the K_opt notation of the text summary

            return _run_lengths(list(value))
        return "[" + ", ".join(_cell(v) for v in value) + "]" if value else "-"
    return str(value).replace("|", "\\|").replace("\n", " ")


def _rows(d: dict[str, Any], prefix: str = "") -> list[tuple[str, str]]:
    rows = []
    for k, v in d.items():
        if isinstance(v, dict):
            rows += _rows(v, f"{prefix}{k}.")
        else:
            rows.append((prefix + k, _cell(v)))
    return rows


def summary_markdown(metrics: dict[str, Any], figures: dict[str, Path], missing: Sequence[str]) -> str:
    """summary.md: the metrics as a table, the stack's summary text, what is missing, the figures."""
    lines = [f"# Flight report: {metrics.get('scenario')}", "",
             f"Outcome: **{metrics.get('outcome')}**. Times are scenario time (since the drone's release, "
             f"`start_time_s` = {_cell(metrics.get('start_time_s'))} s on the plant clock). "
             "The exact values are in [summary.json](summary.json).", "",
             "| metric | value |", "|---|---|"]
    lines += [f"| `{k}` | {v} |" for k, v in _rows(metrics)]
    lines += ["", "## Summary (as uav-landing-stack prints it)", "", "```text", summary(metrics), "```", ""]
    if missing:
        lines += ["## Missing", ""] + [f"- {m}" for m in missing] + [""]
    lines += ["## Figures", ""]
    for name, path in figures.items():
        lines += [f"- [{path.name}]({path.name})", "", f"  ![{name}]({path.name})", ""]
    return "\n".join(lines)


def write_report(log: FlightLog, model_params: ModelParams, scenario_name: str, out_dir: Path,
                 metrics: dict | None = None) -> dict[str, Path]:
    """Write summary.json, summary.md and the figures of one flight into ``out_dir``.

    ``metrics`` defaults to ``flight_metrics(log, model_params, scenario_name)``: the runner's own
    reduction, so a bag's report matches the live summary. Returns {file name: path}.
    """
    if metrics is None:
        metrics = flight_metrics(log, model_params, scenario_name)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    p = out_dir / "summary.json"
    p.write_text(json.dumps(metrics, indent=2, default=str) + "\n")
    paths[p.name] = p

    data = report_data(log, model_params, metrics)
    figures: dict[str, Path] = {}
    for name, plot in PLOTS.items():
        fig = plot(data, metrics)
        path = out_dir / f"{name}.png"
        fig.tight_layout(rect=(0, 0.03, 1, 1))
        fig.savefig(path, dpi=DPI)
        figures[name] = path
    p = out_dir / "summary.md"
    p.write_text(summary_markdown(metrics, figures, data.missing))
    paths[p.name] = p
    paths.update({path.name: path for path in figures.values()})
    return paths


# -- the command -----------------------------------------------------------------------------
class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, no usage block
        print(f"{PROG}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Summary and figures of a flight recorded in a rosbag2 bag.")
    p.add_argument("bag", type=Path, metavar="BAG", help="the recorded bag (a rosbag2 directory)")
    p.add_argument("-o", "--out", type=Path, metavar="DIR", help="where to write the report (default BAG/report)")
    return p


def _error(message: str) -> int:
    print(f"{PROG}: error: " + " ".join(str(message).split()), file=sys.stderr)
    return 2


def default_out_dir(bag: Path) -> Path:
    """``BAG/report`` for a bag directory; ``<name>_report`` beside a single-file bag."""
    return bag / "report" if bag.is_dir() else bag.with_name(bag.stem + "_report")


def read_bag(bag: Path, reader: Any) -> tuple[FlightLog, ModelParams, str, str | None, list[str]]:
    """(log, model parameters, scenario name, failure, warnings) of a bag; raises reader.BagError,
    ParameterError or ValueError on bad input."""
    from uav_landing.params import load_model_params, upgrade_recorded_parameters

    info = reader.bag_info(bag)
    custom = (info or {}).get("custom_data") or {}
    params_yaml = custom.get("params_yaml")
    if not params_yaml:
        raise ValueError(f"{bag}: no 'params_yaml' in the bag's custom_data (the parameters the flight's "
                         "nodes were started with), so the model parameters are unknown")
    with tempfile.TemporaryDirectory(prefix="uav_landing_report_") as tmp:
        path = Path(tmp) / "params.yaml"
        path.write_text(upgrade_recorded_parameters(params_yaml))
        model_params = load_model_params(path)
    scenario = custom.get("scenario") or bag.name
    failure = custom.get("failure") or None  # the runner's own failure, when it recorded one
    log = FlightLog()
    warnings: list[str] = []
    skipped: dict[str, str] = {}
    for topic, msgtype, _t_ns, raw in reader.read_messages(bag, topics=list(TOPICS)):
        if topic not in TOPICS:
            continue
        if msgtype != TOPICS[topic]:  # a topic of that name but another type: not ours to read
            skipped[topic] = msgtype
            continue
        log.feed(topic, reader.deserialize(msgtype, raw))
    warnings += [f"skipped {t}: type {m}, expected {TOPICS[t]}" for t, m in skipped.items()]
    return log, model_params, scenario, failure, warnings


def main(argv: Sequence[str] | None = None, reader: Any = None) -> int:
    """``uav-landing-report BAG [-o DIR]``; ``reader`` (the bag reader module's functions and
    BagError) defaults to ``uav_landing.bag.reader``."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    from uav_landing.params import ParameterError

    bag: Path = args.bag
    if not bag.exists():
        return _error(f"no such bag: {bag}")
    if reader is None:
        try:
            from uav_landing.bag import reader  # lazily: the report itself needs no bag support
        except ImportError as exc:
            return _error(f"no bag reader: {exc}")
    try:
        log, model_params, scenario, failure, warnings = read_bag(bag, reader)
    except reader.BagError as exc:
        return _error(f"{bag}: {exc}")
    except (ParameterError, ValueError) as exc:
        return _error(str(exc))
    for w in warnings:
        print(f"{PROG}: warning: {w}", file=sys.stderr)
    out = args.out if args.out is not None else default_out_dir(bag)
    metrics = flight_metrics(log, model_params, scenario, failure)
    try:
        paths = write_report(log, model_params, scenario, out, metrics)
    except OSError as exc:
        return _error(f"cannot write the report into {out}: {exc}")
    print(summary(metrics))
    for path in paths.values():
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
