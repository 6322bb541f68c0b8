"""``uav-landing-stack``: the whole node graph against sim_plant, without ``launch``.

    uav-landing-stack --scenario FILE [--params FILE ...] [--json OUT] [--write-params FILE]
                      [--timeout S]

Every node runs as its own process, started by the executable ``ros2 run`` would start
(``<prefix>/lib/uav_landing/<exe>``) with ``--ros-args --params-file <generated YAML>`` and
``use_sim_time:=true`` (sim_plant owns time and runs free at real_time_factor 1). The generated
file merges config/ardrone_pioneer.yaml, config/estimators.yaml and the ``--params`` files, puts
the scenario's platform into ``/**: model.platform`` and the scenario into ``sim_plant:
scenario``. ``--write-params FILE`` only writes that file and exits (so the same nodes can be
started by hand). DDS traffic stays private: a ROS_DOMAIN_ID derived from the pid,
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a temporary ROS_LOG_DIR.

The runner (this process, a small rclpy node) starts sim_plant last, once the controller's
~/start service is up, waits for both estimates, calls /nmpc_controller/start until accepted,
records ground truth, estimates, commands, horizons, status and solve times, and waits for
/sim/outcome. Every child is started in its own process group and stopped at the end, on
failure and on Ctrl-C (SIGINT, then SIGTERM, then SIGKILL).

Exit code 0 when the drone landed, 1 otherwise (crash, timeout, a node failed), 2 on bad input.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import yaml

from uav_landing.params import ParameterError, config_dir, load_model_params, load_mpc_params

PROG = "uav-landing-stack"
NODES = ("driver_bridge", "marker_detector", "quad_estimator", "platform_estimator", "nmpc_controller")
PLANT = "sim_plant"
FLYING = ("APPROACH", "LANDING")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:
        print(f"{PROG}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Run the ROS 2 node graph against sim_plant and sum up the flight.")
    p.add_argument("--scenario", required=True, type=Path, metavar="FILE", help="scenario YAML")
    p.add_argument("--params", nargs="+", action="extend", type=Path, metavar="FILE",
                   help="extra ROS 2 parameter files, merged over ardrone_pioneer.yaml + estimators.yaml")
    p.add_argument("--json", type=Path, metavar="OUT", help="write the metrics as JSON")
    p.add_argument("--write-params", type=Path, metavar="FILE",
                   help="write the generated parameter file and exit without running")
    p.add_argument("--timeout", type=float, default=180.0, metavar="S",
                   help="wall-clock limit of the whole run (default 180 s)")
    return p


def _error(message: str) -> int:
    print(f"{PROG}: error: " + " ".join(str(message).split()), file=sys.stderr)
    return 2


# -- parameters ------------------------------------------------------------------------------
def _deep_merge(dst: dict, src: dict) -> dict:
    for k, v in src.items():
        if isinstance(v, dict) and isinstance(dst.get(k), dict):
            _deep_merge(dst[k], v)
        else:
            dst[k] = copy.deepcopy(v)
    return dst


def _plain(value: Any) -> Any:
    """Dataclass values as ROS-parameter YAML wants them: lists, floats stay floats."""
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    return value


def _platform_dict(platform: Any) -> dict[str, Any]:
    d = _plain(platform)
    d["size_m"] = [float(v) for v in d["size_m"]]
    d["offset_m"] = [float(v) for v in d["offset_m"]]
    d["tilt_deg"] = float(d["tilt_deg"])
    d["marker"]["size_m"] = float(d["marker"]["size_m"])
    d["marker"]["id"] = int(d["marker"]["id"])
    return d


def build_params(scenario_path: Path, scenario: Any, extra: Sequence[Path] = ()) -> dict[str, Any]:
    """The merged ROS 2 parameter document every node of the stack is started with."""
    doc: dict[str, Any] = {}
    for path in [config_dir() / "ardrone_pioneer.yaml", config_dir() / "estimators.yaml", *extra]:
        try:
            part = yaml.safe_load(Path(path).read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise ParameterError(f"cannot read parameter file {path}: {exc}") from exc
        if not isinstance(part, dict):
            raise ParameterError(f"{path}: expected 'node_name: ros__parameters: ...' at the top level")
        for section, body in part.items():
            if not isinstance(body, dict) or "ros__parameters" not in body:
                raise ParameterError(f"{path}: section '{section}' has no 'ros__parameters'")
            _deep_merge(doc.setdefault(section, {"ros__parameters": {}}), {"ros__parameters": body["ros__parameters"] or {}})
    common = doc.setdefault("/**", {"ros__parameters": {}})["ros__parameters"]
    common.setdefault("model", {})["platform"] = _platform_dict(scenario.platform)
    plant = doc.setdefault(PLANT, {"ros__parameters": {}})["ros__parameters"]
    plant.update({"scenario": str(Path(scenario_path).resolve()), "lockstep": False, "real_time_factor": 1.0})
    return doc


def write_params(doc: dict[str, Any], path: Path) -> None:
    path.write_text("# generated by uav-landing-stack\n" + yaml.safe_dump(doc, sort_keys=False))


# -- processes -------------------------------------------------------------------------------
def executable_dir() -> Path:
    return Path(sys.prefix) / "lib" / "uav_landing"


class Processes:
    """The children, each in its own process group, with logs under ``log_dir``."""

    def __init__(self, env: dict[str, str], log_dir: Path, params_file: Path) -> None:
        self.env, self.log_dir, self.params_file = env, log_dir, params_file
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs: list[Any] = []

    def start(self, name: str) -> subprocess.Popen:
        exe = executable_dir() / name
        if not exe.exists():
            raise FileNotFoundError(f"no executable {exe}")
        cmd = [str(exe), "--ros-args", "--params-file", str(self.params_file)]
        if name != PLANT:
            cmd += ["-p", "use_sim_time:=true"]
        log = open(self.log_dir / f"{name}.log", "wb")
        self._logs.append(log)
        proc = subprocess.Popen(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
        self.procs[name] = proc
        return proc

    def dead(self) -> list[str]:
        return [f"{n} (exit {p.returncode})" for n, p in self.procs.items() if p.poll() is not None]

    def _signal_all(self, sig: int) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    os.killpg(p.pid, sig)
                except ProcessLookupError:
                    pass

    def _wait_all(self, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if all(p.poll() is not None for p in self.procs.values()):
                return True
            time.sleep(0.05)
        return all(p.poll() is not None for p in self.procs.values())

    def stop(self) -> None:
        for sig, wait in ((signal.SIGINT, 5.0), (signal.SIGTERM, 3.0), (signal.SIGKILL, 2.0)):
            if self._wait_all(0.0):
                break
            self._signal_all(sig)
            self._wait_all(wait)
        for p in self.procs.values():  # the groups may hold grandchildren
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        for log in self._logs:
            log.close()

    def tail(self, name: str, n: int = 15) -> str:
        try:
            lines = (self.log_dir / f"{name}.log").read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(lines[-n:])


# -- the runner node -------------------------------------------------------------------------
def _stamp(h) -> float:
    from uav_landing.nodes.common import stamp_s

    return stamp_s(h.stamp)


def _quat_R(q) -> np.ndarray:
    from uav_landing.nodes.common import rotation_of

    R = rotation_of(q)
    if isinstance(R, str):  # a zero quaternion reads as no rotation, a non-finite one as unknown
        return np.eye(3) if R.startswith("zero") else np.full((3, 3), np.nan)
    return R


def _odom_row(m) -> tuple:
    p, q, v, w = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist.linear, m.twist.twist.angular
    return (_stamp(m.header), p.x, p.y, p.z, q.x, q.y, q.z, q.w, v.x, v.y, v.z, w.x, w.y, w.z)


class _Recorder:
    def __init__(self, node) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped
        from nav_msgs.msg import Odometry
        from std_msgs.msg import Int32, String

        from uav_landing.nodes.common import COMMAND_QOS, SENSOR_QOS

        self.node = node
        self.truth_q: list[tuple] = []
        self.truth_m: list[tuple] = []
        self.est_q: list[tuple] = []
        self.est_m: list[tuple] = []
        self.commands: list[tuple] = []
        self.horizons: list[int] = []
        self.status: list[tuple[float, str]] = []
        self.solve_ms: list[float] = []
        self.markers: list[float] = []
        self.outcome: dict[str, Any] | None = None
        self.state = "IDLE"
        sub = node.create_subscription
        sub(Odometry, "/sim/quad_state", lambda m: self.truth_q.append(_odom_row(m)), SENSOR_QOS)
        sub(Odometry, "/sim/platform_state", lambda m: self.truth_m.append(_odom_row(m)), SENSOR_QOS)
        sub(Odometry, "/uav_landing/quad_state", lambda m: self.est_q.append(_odom_row(m)), SENSOR_QOS)
        sub(Odometry, "/uav_landing/platform_state", lambda m: self.est_m.append(_odom_row(m)), SENSOR_QOS)
        sub(TwistStamped, "/uav_landing/command", self._on_command, COMMAND_QOS)
        sub(Int32, "/uav_landing/horizon", lambda m: self.horizons.append(int(m.data)), COMMAND_QOS)
        sub(String, "/uav_landing/status", self._on_status, COMMAND_QOS)
        sub(DiagnosticArray, "/diagnostics", self._on_diag, COMMAND_QOS)
        sub(PoseStamped, "/uav_landing/marker_pose", lambda m: self.markers.append(_stamp(m.header)), SENSOR_QOS)
        sub(PoseWithCovarianceStamped, "/uav_landing/marker_pose_cov",
            lambda m: self.markers.append(_stamp(m.header)), SENSOR_QOS)
        sub(String, "/sim/outcome", self._on_outcome, COMMAND_QOS)

    def sim_now(self) -> float:
        return max(self.truth_q[-1][0] if self.truth_q else 0.0, self.est_q[-1][0] if self.est_q else 0.0)

    def _on_command(self, m) -> None:
        t = m.twist
        self.commands.append((_stamp(m.header), self.state, t.linear.z, t.angular.x, t.angular.y, t.angular.z))

    def _on_status(self, m) -> None:
        self.state = m.data
        self.status.append((self.sim_now(), m.data))

    def _on_diag(self, m) -> None:
        if self.state not in FLYING:
            return
        for st in m.status:
            for kv in st.values:
                if kv.key == "solve_ms":
                    try:
                        v = float(kv.value)
                    except ValueError:
                        continue
                    if math.isfinite(v):
                        self.solve_ms.append(v)

    def _on_outcome(self, m) -> None:
        try:
            self.outcome = json.loads(m.data)
        except ValueError:
            self.outcome = {"kind": "invalid", "time": None, "reason": m.data}


def odom_origin(scenario: Any, model_params: Any, params_file: Path, est_q: list[tuple],
                truth_q: list[tuple]) -> np.ndarray | None:
    """Where the estimators' ``odom`` frame sits in the sim's world frame.

    quad_estimator starts at (0, 0, h) with the IMU's (world-aligned) attitude on the first IMU
    message it gets (seconds into the flight when discovery is slow): its origin is the ground
    point below the drone at the first estimate's stamp, from the ground truth then, else from
    the plant's initial state flown on at its start velocity (the runner may miss the first
    ground-truth messages while discovery completes).
    """
    from uav_landing.params import load_sim_params
    from uav_landing.sim.plant import Plant

    try:
        sim = load_sim_params([config_dir() / "sim.yaml", params_file])
        plant = Plant(scenario, model_params, sim)
    except Exception:  # noqa: BLE001 - a metric only
        return None
    x0, y0 = float(plant.x_q[0]), float(plant.x_q[1])
    if est_q:
        t0 = min(r[0] for r in est_q)
        T = np.array(sorted(truth_q)) if truth_q else np.zeros((0, 14))
        j = int(np.argmin(np.abs(T[:, 0] - t0))) if len(T) else -1
        if j >= 0 and abs(T[j, 0] - t0) < 0.05:
            x0, y0 = float(T[j, 1]), float(T[j, 2])
        else:  # truth not yet received then: the start, flown on at the start velocity
            x0, y0 = x0 + t0 * float(plant.x_q[3]), y0 + t0 * float(plant.x_q[4])
    n = np.asarray(scenario.ground_normal(), dtype=float)
    return np.array([x0, y0, -(n[0] * x0 + n[1] * y0) / n[2]])


def _rms_errors(est: list[tuple], truth: list[tuple], t_end: float | None,
                origin: np.ndarray | None = None) -> tuple[float | None, float | None]:
    """RMS position [m] and attitude [deg] error of estimates (``odom``, shifted by ``origin``)
    against the ground truth at the nearest stamp."""
    if not est or not truth:
        return None, None
    shift = np.zeros(3) if origin is None else np.asarray(origin)
    T = np.array(truth)
    order = np.argsort(T[:, 0])
    T = T[order]
    pos, att = [], []
    for row in est:
        t = row[0]
        if t <= 0.0 or (t_end is not None and t > t_end + 1e-6):
            continue
        i = int(np.searchsorted(T[:, 0], t))
        cand = [j for j in (i - 1, i) if 0 <= j < len(T)]
        j = min(cand, key=lambda j: abs(T[j, 0] - t))
        if abs(T[j, 0] - t) > 0.01:
            continue
        pos.append(float(np.sum((np.array(row[1:4]) + shift - T[j, 1:4]) ** 2)))
        qa = type("Q", (), dict(zip("xyzw", row[4:8])))
        qb = type("Q", (), dict(zip("xyzw", T[j, 4:8])))
        R = _quat_R(qa).T @ _quat_R(qb)
        att.append(math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0)))) ** 2)
    if not pos:
        return None, None
    return math.sqrt(float(np.mean(pos))), math.sqrt(float(np.mean(att)))


def compute_metrics(rec: _Recorder, scenario: Any, model_params: Any, failure: str | None,
                    params_file: Path) -> dict[str, Any]:
    from uav_landing.geometry import R_to_euler, rotation_angle
    from uav_landing.models.mobile_robot import PlatformGeometry

    o = rec.outcome or {"kind": "failed" if failure else "timeout", "time": None, "reason": failure}
    kind = o.get("kind")
    touched = kind in ("landed", "crashed")
    t_out = o.get("time")
    u_B = np.asarray(model_params.input_bounds.u_B)
    flying = [c for c in rec.commands if c[1] in FLYING]
    U = np.array([c[2:6] for c in flying]) if flying else np.zeros((0, 4))
    flying_status = [s for s in rec.status if s[1] in FLYING]
    periods = len(flying_status)
    dt = model_params.dt
    markers = np.sort(np.array(rec.markers)) if rec.markers else np.zeros(0)
    seen = [t for t, _ in flying_status
            if len(markers) and np.any((markers > t - dt - 1e-6) & (markers <= t + 1e-6))]
    s = np.array(rec.solve_ms)
    m: dict[str, Any] = {
        "scenario": scenario.name,
        "outcome": kind,
        "landed": kind == "landed",
        "crash_reason": o.get("reason") if kind == "crashed" else None,
        "failure": failure,
        "flight_time_s": float(t_out) if t_out is not None else rec.sim_now(),
        "touchdown_time_s": float(t_out) if touched and t_out is not None else None,
        "motors_off_time_s": None,
        "position_error_m": None, "velocity_error_mps": None, "attitude_error_deg": None,
        "tilt_error_deg": None,
        "min_clearance_m": None,
        "input_bound_max": float(np.max(np.abs(U) / u_B)) if len(U) else None,
        "marker_in_view_fraction": float(len(seen) / periods) if periods else 0.0,
        "marker_lost_before_touchdown_s": (float(t_out - max(seen)) if touched and seen and t_out is not None else None),
        "solve_ms": {"median": float(np.median(s)), "p95": float(np.percentile(s, 95)),
                     "max": float(np.max(s))} if len(s) else None,
        "horizons": list(rec.horizons),
        "periods": periods,
        "ignored_disturbances": [],
    }
    if touched and rec.truth_q and rec.truth_m:
        q, r = rec.truth_q[-1], rec.truth_m[-1]
        Rq = _quat_R(type("Q", (), dict(zip("xyzw", q[4:8]))))
        Rm = _quat_R(type("Q", (), dict(zip("xyzw", r[4:8]))))
        x_m = np.zeros(12)
        x_m[0:3] = r[1:4]
        x_m[6:9] = R_to_euler(Rm)
        x_m[3:6] = Rm @ np.array(r[8:11])
        x_m[9:12] = r[11:14]
        geometry = PlatformGeometry.from_params(scenario.platform)
        _, R_p = geometry.pose(x_m)
        target = geometry.landing_target(x_m, model_params.superellipsoid.c)
        V_p, _ = geometry.velocity(x_m)
        V_q = Rq @ np.array(q[8:11])
        m.update({
            "position_error_m": float(np.linalg.norm(np.array(q[1:4]) - target)),
            "velocity_error_mps": float(np.linalg.norm(V_q - V_p)),
            "attitude_error_deg": math.degrees(rotation_angle(R_p.T @ Rq)),
            "tilt_error_deg": math.degrees(math.acos(float(np.clip(Rq[:, 2] @ R_p[:, 2], -1.0, 1.0)))),
            "truth_time_s": q[0],
        })
    origin = odom_origin(scenario, model_params, params_file, rec.est_q, rec.truth_q)
    qp, qa = _rms_errors(rec.est_q, rec.truth_q, t_out, origin)
    mp, _ = _rms_errors(rec.est_m, rec.truth_m, t_out, origin)
    qp_raw, _ = _rms_errors(rec.est_q, rec.truth_q, t_out)
    mp_raw, _ = _rms_errors(rec.est_m, rec.truth_m, t_out)
    m["estimator"] = {"quad_position_rms_m": qp, "quad_attitude_rms_deg": qa, "platform_position_rms_m": mp,
                      "odom_origin_in_world_m": None if origin is None else [float(v) for v in origin],
                      "quad_position_rms_unaligned_m": qp_raw, "platform_position_rms_unaligned_m": mp_raw,
                      "quad_samples": len(rec.est_q), "platform_samples": len(rec.est_m)}
    return m


def summary(m: dict[str, Any]) -> str:
    from uav_landing.sim.cli import format_summary

    text = "\n".join(line for line in format_summary(m).splitlines()
                     if not line.startswith("clearance     min -"))  # not observable through the graph
    e = m["estimator"]
    f = lambda v, fmt, u: "-" if v is None else f"{v:{fmt}}{u}"  # noqa: E731
    text += (f"\nestimators    (odom aligned to world) quad position RMS {f(e['quad_position_rms_m'], '.3f', ' m')}, attitude RMS "
             f"{f(e['quad_attitude_rms_deg'], '.2f', ' deg')}; platform position RMS "
             f"{f(e['platform_position_rms_m'], '.3f', ' m')}")
    if m.get("failure"):
        text += f"\nfailure       {m['failure']}"
    return text


class _Stop(Exception):
    pass


def _raise_interrupt(signum, _frame) -> None:
    raise KeyboardInterrupt


def run_stack(scenario: Any, model_params: Any, params_file: Path, work: Path, timeout: float) -> tuple[dict, dict]:
    """Start the graph, fly, stop it; returns (metrics, info)."""
    env = dict(os.environ)
    domain = str(1 + os.getpid() % 100)
    env.update({"ROS_DOMAIN_ID": domain, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                "ROS_LOG_DIR": str(work / "ros_log"), "PYTHONUNBUFFERED": "1"})
    env.pop("ROS_LOCALHOST_ONLY", None)
    for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR"):
        os.environ[k] = env[k]
    os.environ.pop("ROS_LOCALHOST_ONLY", None)

    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from std_srvs.srv import Trigger

    procs = Processes(env, work, params_file)
    failure: str | None = None
    info: dict[str, Any] = {"domain_id": int(domain), "log_dir": str(work)}
    t0 = time.monotonic()
    deadline = t0 + timeout
    context = rclpy.Context()
    rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
    old = {s: signal.signal(s, _raise_interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
    node = rclpy.create_node("uav_landing_stack", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    rec = _Recorder(node)

    def spin_until(cond, what: str, until: float) -> None:
        while not cond():
            if time.monotonic() > until:
                raise _Stop(f"timed out waiting for {what}")
            dead = procs.dead()
            if dead:
                raise _Stop("node died: " + ", ".join(dead))
            executor.spin_once(timeout_sec=0.05)

    try:
        for name in NODES:
            procs.start(name)
        client = node.create_client(Trigger, "/nmpc_controller/start")
        spin_until(client.service_is_ready, "/nmpc_controller/start", min(deadline, time.monotonic() + 120.0))
        info["nodes_ready_s"] = time.monotonic() - t0
        procs.start(PLANT)
        info["pids"] = {n: p.pid for n, p in procs.procs.items()}
        # Not the ground truth too: the runner's own discovery of sim_plant took up to 4 s
        # (sim time running), and the scenario means the flight to start at once.
        spin_until(lambda: bool(rec.est_q) and bool(rec.est_m), "both estimates",
                   min(deadline, time.monotonic() + 30.0))
        accepted = False
        while not accepted:
            if rec.outcome is not None:
                raise _Stop("the flight ended before the controller accepted ~/start")
            future = client.call_async(Trigger.Request())
            spin_until(future.done, "the ~/start answer", min(deadline, time.monotonic() + 10.0))
            res = future.result()
            accepted = bool(res and res.success)
            if not accepted:
                info.setdefault("start_refusals", []).append(
                    [round(rec.sim_now(), 3), res.message if res else "no answer"])
                end = time.monotonic() + 0.2
                spin_until(lambda: time.monotonic() > end, "retry", deadline)
        info["started_at_sim_s"] = rec.sim_now()
        info["started_after_s"] = time.monotonic() - t0
        spin_until(lambda: rec.outcome is not None, "/sim/outcome", deadline)
        end = time.monotonic() + 0.3  # the last messages in flight
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    except _Stop as exc:
        failure = str(exc)
    except KeyboardInterrupt:
        failure = "interrupted"
    finally:
        try:
            procs.stop()
        finally:
            info["wall_s"] = time.monotonic() - t0
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=context)
            for s, h in old.items():
                signal.signal(s, h)
    info.setdefault("pids", {n: p.pid for n, p in procs.procs.items()})
    info["exit_codes"] = {n: p.returncode for n, p in procs.procs.items()}
    info["received"] = {"sim_quad_state": len(rec.truth_q), "sim_platform_state": len(rec.truth_m),
                        "quad_state": len(rec.est_q), "platform_state": len(rec.est_m),
                        "command": len(rec.commands), "marker_pose": len(rec.markers)}
    keep = os.environ.get("UAV_LANDING_STACK_KEEP_LOGS")
    if keep:
        import shutil

        shutil.copytree(work, keep, dirs_exist_ok=True)
    if failure and failure != "interrupted":
        for name in procs.procs:
            tail = procs.tail(name, 8)
            if tail:
                info.setdefault("log_tails", {})[name] = tail
    metrics = compute_metrics(rec, scenario, model_params, failure, params_file)
    metrics["run"] = info
    return metrics, info


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    from uav_landing.sim.scenario import ScenarioError, load_scenario

    for out in (args.json, args.write_params):
        if out is not None and not out.resolve().parent.is_dir():
            return _error(f"cannot write {out}: no such directory")
    if args.timeout <= 0:
        return _error("--timeout must be positive")
    try:
        scenario = load_scenario(args.scenario)
        doc = build_params(args.scenario, scenario, args.params or [])
    except (ScenarioError, ParameterError) as exc:
        return _error(str(exc))
    with tempfile.TemporaryDirectory(prefix="uav_landing_stack_") as tmp:
        work = Path(tmp)
        params_file = work / "params.yaml"
        write_params(doc, params_file)
        try:  # the same validation the nodes do, before anything starts
            model_params = load_model_params(params_file)
            load_mpc_params(params_file)
        except ParameterError as exc:
            return _error(str(exc))
        if args.write_params:
            write_params(doc, args.write_params)
            print(f"wrote {args.write_params}")
            return 0
        try:
            metrics, info = run_stack(scenario, model_params, params_file, work, args.timeout)
        except FileNotFoundError as exc:
            return _error(str(exc))
    print(summary(metrics))
    print(f"wall time     {info['wall_s']:.1f} s (nodes ready after {info.get('nodes_ready_s', float('nan')):.1f} s)")
    if info.get("log_tails"):
        for name, tail in info["log_tails"].items():
            print(f"--- {name} log (last lines)\n{tail}", file=sys.stderr)
    if args.json:
        args.json.write_text(json.dumps(metrics, indent=2, default=str) + "\n")
    return 0 if metrics["landed"] else 1


if __name__ == "__main__":
    sys.exit(main())
