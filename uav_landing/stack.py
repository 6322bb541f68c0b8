"""``uav-landing-stack``: the whole node graph against sim_plant, without ``launch``.

    uav-landing-stack --scenario FILE [--params FILE ...] [--json OUT] [--write-params FILE]
                      [--seed N] [--timeout S] [--free-run] [--real-time-factor F] [--wall-clock]
                      [--fault kill:NODE@T | sensors@T ...]

Every node runs as its own process, started by the executable ``ros2 run`` would start
(``<prefix>/lib/uav_landing/<exe>``) with ``--ros-args --params-file <generated YAML>`` and
``use_sim_time:=true``. sim_plant owns time: by default it waits at each control period for the
controller's tick and runs the period at ``--real-time-factor`` (0.5), without the drone's
latencies, so the flight does not depend on the machine's speed; ``--free-run`` runs it at that
factor (1.0 by default) regardless, with the latencies of ``model.latency``, as hardware would
(the controller then solves beside its ticks, ``solve_in_background``). ``--wall-clock`` is
hardware time: the plant stamps the wall clock and publishes no /clock, and every node runs
with ``use_sim_time`` false. The generated
file merges config/ardrone_pioneer.yaml, config/estimators.yaml and the ``--params`` files, puts
the scenario's platform into ``/**: model.platform`` and the scenario into ``sim_plant:
scenario``. ``--write-params FILE`` only writes that file and exits (so the same nodes can be
started by hand). DDS traffic stays private: a ROS_DOMAIN_ID derived from the pid,
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a temporary ROS_LOG_DIR.

The runner (this process, a small rclpy node) starts sim_plant last, once the controller's
~/start service is up and every node's subscriptions are discovered, with
``start_when_subscribed`` set to them and its own (so the plant's first message reaches every
node and the bag), waits for both estimates, calls /nmpc_controller/start until accepted,
records ground truth, estimates, commands, horizons, status and solve times, and waits for
/sim/outcome. Every child is started in its own process group and stopped at the end, on
failure and on Ctrl-C (SIGINT, then SIGTERM, then SIGKILL).

Every flight goes to ``--out`` (default ``runs/<YYYYmmdd-HHMMSS>-<scenario>/``): ``bag/``, a
rosbag2 bag (mcap, Jazzy metadata, message definitions) of every graph topic but the camera
image (``--record-images`` adds it, ``--no-record`` records nothing) with the parameter file
and the scenario name in its ``custom_data``; and ``report/`` (uav-landing-report's summary and
figures). The runner's FlightLog is fed from the recorded messages themselves, in recorded
order, so ``uav-landing-report <out>/bag`` reproduces the printed summary exactly.

Faults (``--fault``, repeatable), to try what the graph does when a part of it is lost:
``kill:NODE@T`` SIGKILLs NODE (one of driver_bridge, marker_detector, quad_estimator,
platform_estimator, nmpc_controller) T s of sim time after the controller accepted ~/start;
``sensors@T`` sets sim_plant's ``sensors_off_after_s`` to T (the drone's IMU, altitude,
velocity and camera stop T s after the release, which follows ~/start by a control period or
two). The expected answer: the controller hovers on its stale estimates (``stale_timeout_s``)
and, after ``abort_after_stale_s``, says ABORT; the bridge's supervisor climbs clear and sends
``ardrone/land`` (for a dead controller, after its own ``lost_timeout_s``); the plant judges the
flight as an aborted one (outcome ``aborted``: came down in the landing routine, on the ground
or the platform; ``collided``: the platform met the drone). Lockstep waits for the bridge's tick
of every period, so a dead controller or bridge freezes sim time: fly faults with
``--free-run`` (at a --real-time-factor the machine keeps up with, e.g. 0.3 on two cores).
The summary shows the outcome, the controller's status sequence and, with a fault, the
supervisor's states and the fault's timings (also in the JSON, under ``run.fault``).

Exit code 0 when the drone landed, 3 when an aborted flight ended safely (outcome ``aborted``:
the drone came down in its landing routine after an abort, with no collision), 1 otherwise
(crash, collision, timeout, a node failed), 2 on bad input.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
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

from uav_landing.flight_log import FlightLog, flight_metrics, summary
from uav_landing.nodes.common import FLYING as FLYING_STATES
from uav_landing.params import (ParameterError, check_node_parameters, config_dir, load_model_params,
                                merge_parameter_files)

PROG = "uav-landing-stack"
BASE_PARAMS = ("ardrone_pioneer.yaml", "estimators.yaml")
"""The config files every stack run starts from; --params files merge over them."""
NODES = ("driver_bridge", "marker_detector", "quad_estimator", "platform_estimator", "nmpc_controller")
PLANT = "sim_plant"
DDS_PROFILE = config_dir() / "dds" / "fastdds_large_shm.xml"
# Lockstep (sim_plant waits at each control period for the controller's tick, as driver_bridge
# relays it on /uav_landing/bridge_tick) at half speed stays the default until the graph lands
# free-running at real time, with the drone's latencies: on two cores the six processes need
# about 1.2 cores besides the plant, the solve then overruns its period, and with the latencies
# modelled the landing fails even at 0.3x (docs/benchmarks.md). --free-run runs as hardware runs.
DEFAULT_RTF = 0.5
FREE_RUN_RTF = 1.0
# /clock and the ground truth at 50 Hz: every node with use_sim_time takes each /clock message in
# Python (most of an idle node's CPU is the executor waking up), and 20 ms still divides every
# timer of the graph (the 80 ms control period, 50 Hz quad_state, 25 Hz platform_state).
PLANT_RATES = {"clock_rate_hz": 50.0, "truth_rate_hz": 50.0}
EXIT_LANDED, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_ABORTED_SAFELY = 0, 1, 2, 3


@dataclasses.dataclass(frozen=True)
class Fault:
    """A --fault: ``kind`` kill (of ``node``) or sensors, ``at_s`` s of sim time after ~/start
    (sensors: after the release)."""

    kind: str
    at_s: float
    node: str = ""

    def __str__(self) -> str:
        return f"kill:{self.node}@{self.at_s:g}" if self.kind == "kill" else f"sensors@{self.at_s:g}"


def parse_fault(text: str) -> Fault:
    """``kill:NODE@T`` or ``sensors@T`` (T seconds, >= 0); ValueError saying what is wrong."""
    what, sep, when = text.strip().rpartition("@")
    try:
        at = float(when)
    except ValueError:
        at = float("nan")
    if not sep or not (at >= 0.0 and at < 3600.0):
        raise ValueError(f"--fault {text!r}: expected kill:NODE@T or sensors@T, T seconds in [0, 3600)")
    if what == "sensors":
        return Fault("sensors", at)
    kind, _, node = what.partition(":")
    if kind != "kill" or node not in NODES:
        raise ValueError(f"--fault {text!r}: expected kill:NODE@T (NODE one of {', '.join(NODES)}) or sensors@T")
    return Fault("kill", at, node)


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
    p.add_argument("--seed", type=int, metavar="N",
                   help="fly the scenario with this seed of its random disturbances instead of its own "
                        "(a copy of the scenario file goes to the flight's directory)")
    p.add_argument("--write-params", type=Path, metavar="FILE",
                   help="write the generated parameter file and exit without running (the nodes "
                        "started by hand with --params-file FILE fly the same flight)")
    p.add_argument("--namespace", metavar="NS", default="",
                   help="with --write-params: key the file's sections for nodes started in NS "
                        "(-r __ns:=NS); a bare node name matches the root namespace only")
    p.add_argument("--real-time-factor", type=float, metavar="F",
                   help=f"sim time per wall time (default {DEFAULT_RTF}; {FREE_RUN_RTF} with --free-run)")
    p.add_argument("--free-run", action="store_true",
                   help="sim_plant runs at --real-time-factor whatever the nodes do, with the drone's "
                        "latencies (model.latency), as hardware would (default: it waits at each "
                        "control period for the controller's tick, without latencies)")
    p.add_argument("--wall-clock", action="store_true",
                   help="hardware time (implies --free-run at 1.0): sim_plant stamps the wall clock and "
                        "publishes no /clock, and every node runs with use_sim_time false")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="where the bag and the report go (default runs/<YYYYmmdd-HHMMSS>-<scenario>)")
    p.add_argument("--no-record", action="store_true", help="record no bag (the report is still written)")
    p.add_argument("--record-images", action="store_true",
                   help="record the camera image too (20 MB per second of flight)")
    p.add_argument("--record-topics", nargs="+", metavar="TOPIC",
                   help="record only these topics (names of the graph's, e.g. /ardrone/imu /sim/outcome); "
                        "the summary and the report still see every topic they read")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap", help="rosbag2 storage (default mcap)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault: kill:NODE@T SIGKILLs NODE (" + ", ".join(NODES) + ") T s of sim "
                        "time after ~/start; sensors@T stops the drone's sensors T s after the release "
                        "(sim_plant's sensors_off_after_s). Use with --free-run: lockstep waits for the "
                        "controller's ticks. Exit code 3 when the flight then ends aborted safely")
    p.add_argument("--timeout", type=float, default=1800.0, metavar="S",
                   help="wall-clock limit of the whole run (default 1800 s: the first run compiles the "
                        "solvers, about 5.5 min for K = 2..16 on 2 cores, more on a slower machine)")
    return p


def _reseeded(path: Path, seed: int) -> str:
    """The scenario file's text with ``seed`` set (load_scenario checks it like any other value)."""
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError:
        doc = None
    if not isinstance(doc, dict):
        return path.read_text()  # load_scenario says what is wrong with it
    doc["seed"] = seed
    return f"# {path.name} with seed {seed} (uav-landing-stack --seed)\n" + yaml.safe_dump(doc, sort_keys=False)


def _error(message: str) -> int:
    print(f"{PROG}: error: " + " ".join(str(message).split()), file=sys.stderr)
    return 2


# -- parameters ------------------------------------------------------------------------------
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


def build_params(scenario_path: Path, scenario: Any, extra: Sequence[Path] = (),
                 real_time_factor: float = DEFAULT_RTF, lockstep: bool = True,
                 wall_clock: bool = False) -> dict[str, Any]:
    """The merged ROS 2 parameter document every node of the stack is started with."""
    doc = merge_parameter_files({}, [config_dir() / name for name in BASE_PARAMS] + list(extra))
    common = doc.setdefault("/**", {"ros__parameters": {}})["ros__parameters"]
    common.setdefault("model", {})["platform"] = _platform_dict(scenario.platform)
    # The altimeter's ground: odom's yaw is the IMU's, which the sim takes from its world frame.
    alt = doc.setdefault("quad_estimator", {"ros__parameters": {}})["ros__parameters"].setdefault("altitude", {})
    alt.setdefault("ground_slope_deg", float(scenario.ground.slope_deg))
    alt.setdefault("ground_slope_heading_deg", float(scenario.ground.slope_heading_deg))
    plant = doc.setdefault(PLANT, {"ros__parameters": {}})["ros__parameters"]
    plant.update({"scenario": str(Path(scenario_path).resolve()), "lockstep": bool(lockstep),
                  "lockstep_tick_topic": "uav_landing/bridge_tick" if lockstep else "",
                  "real_time_factor": float(real_time_factor)})
    for key, value in PLANT_RATES.items():
        plant.setdefault(key, value)
    if wall_clock:
        plant["stamp_clock"] = "wall"
    if lockstep:
        # the plant waits for the tick, so the tick waits for its solve; and a lockstepped plant
        # flies each tick's command from the tick on, so there is no latency to compensate
        ctrl = doc.setdefault("nmpc_controller", {"ros__parameters": {}})["ros__parameters"]
        ctrl.setdefault("solve_in_background", False)
        common["model"].setdefault("latency", {})["command_s"] = 0.0
    return doc


def write_params(doc: dict[str, Any], path: Path) -> None:
    path.write_text("# generated by uav-landing-stack\n" + yaml.safe_dump(doc, sort_keys=False))


# -- processes -------------------------------------------------------------------------------
def executable_dir() -> Path:
    from uav_landing.paths import executable_dir as find

    return find()


class Processes:
    """The children, each in its own process group, with logs under ``log_dir``."""

    def __init__(self, env: dict[str, str], log_dir: Path, params_file: Path, sim_time: bool = True) -> None:
        self.env, self.log_dir, self.params_file, self.sim_time = env, log_dir, params_file, sim_time
        self.procs: dict[str, subprocess.Popen] = {}
        self.killed: set[str] = set()  # killed on purpose (--fault): not a failure
        self._logs: list[Any] = []

    def start(self, name: str, extra_params: Path | None = None) -> subprocess.Popen:
        exe = executable_dir() / name
        if not exe.exists():
            raise FileNotFoundError(f"no executable {exe}")
        cmd = [str(exe), "--ros-args", "--params-file", str(self.params_file)]
        if extra_params is not None:
            cmd += ["--params-file", str(extra_params)]
        if name != PLANT:
            cmd += ["-p", f"use_sim_time:={'true' if self.sim_time else 'false'}"]
        log = open(self.log_dir / f"{name}.log", "wb")
        self._logs.append(log)
        proc = subprocess.Popen(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
        self.procs[name] = proc
        return proc

    def cpu_seconds(self) -> dict[str, float]:
        """CPU time (user + system) each child has used so far, from /proc (Linux; empty elsewhere)."""
        tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        out = {}
        for name, p in self.procs.items():
            try:
                fields = Path(f"/proc/{p.pid}/stat").read_text().rsplit(")", 1)[1].split()
                out[name] = (int(fields[11]) + int(fields[12])) / tick  # utime, stime
            except (OSError, IndexError, ValueError):
                pass
        return out

    def dead(self) -> list[str]:
        return [f"{n} (exit {p.returncode})" for n, p in self.procs.items()
                if p.poll() is not None and n not in self.killed]

    def kill(self, name: str) -> None:
        """SIGKILL the child ``name``'s process group (a fault injected: :meth:`dead` leaves it out)."""
        self.killed.add(name)
        try:
            os.killpg(self.procs[name].pid, signal.SIGKILL)
        except ProcessLookupError:
            pass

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
def recorded_topics(images: bool = False) -> dict[str, str]:
    """What the stack records by default: every graph topic, the camera image only when asked
    (640x360 bgr8 at 30 Hz is 20 MB per second of flight; the marker poses it gives are recorded)."""
    from uav_landing.bag.topics import GRAPH_TOPICS

    # RViz's markers are drawn from what is recorded (estimates, plan): a replay draws them again
    skip = {"/uav_landing/markers"} | (set() if images else {"/ardrone/front/image_raw"})
    return {t: m for t, m in GRAPH_TOPICS.items() if t not in skip}


def plant_subscribers(node, names: Sequence[str]) -> dict[str, int] | None:
    """Subscriptions on sim_plant's topics (``bag.topics.SIM_PLANT_TOPICS``) in the graph as
    ``node`` sees it: the nodes ``names`` and ``node``'s own. None until every node of ``names``
    is discovered with its subscriptions.

    sim_plant starts only when its publishers have matched this many (start_when_subscribed).
    Else a subscriber discovered late, the runner's recorder above all (it took up to 4 s to
    discover sim_plant), misses the first messages: 36 of 80 bags began after quad_estimator had
    started on messages the bag does not hold, so their replays started the filter elsewhere
    (one CI run's replay ended 1.05 m from the flight's estimate).
    """
    from rclpy.node import NodeNameNonExistentError

    from uav_landing.bag.topics import SIM_PLANT_TOPICS

    counts = dict.fromkeys(SIM_PLANT_TOPICS, 0)
    for topic, _ in node.get_subscriber_names_and_types_by_node(node.get_name(), node.get_namespace()):
        if topic in counts:
            counts[topic] += 1
    for name in names:
        try:
            subs = node.get_subscriber_names_and_types_by_node(name, "/")
        except NodeNameNonExistentError:  # not discovered yet
            return None
        if not subs:
            return None
        for topic, _ in subs:
            if topic in counts:
                counts[topic] += 1
    return {t: n for t, n in counts.items() if n}


def _subscribe_log(node, log: FlightLog, skip: set[str] = frozenset()) -> None:
    """Feed ``log`` from the graph's topics (but ``skip``), each with the QoS its publisher offers."""
    import importlib

    from uav_landing.bag.topics import SENSOR, qos_kind
    from uav_landing.nodes.common import COMMAND_QOS, SENSOR_QOS

    for topic, type_name in log.topics.items():
        if topic in skip:
            continue
        pkg, _, name = type_name.split("/")
        kind = getattr(importlib.import_module(f"{pkg}.msg"), name)
        node.create_subscription(kind, topic, lambda m, t=topic: log.feed(t, m),
                                 SENSOR_QOS if qos_kind(topic) == SENSOR else COMMAND_QOS)


class StackLog(FlightLog):
    """A FlightLog that also keeps, from /diagnostics, each change of the controller's state and
    of the bridge's supervisor (state and LAND phase), stamped: what a fault's timings need."""

    def __init__(self) -> None:
        super().__init__()
        self.controller_states: list[tuple[float, str, str]] = []
        """(stamp, state, abort_reason) at each change of nmpc_controller's state."""
        self.supervisor_states: list[tuple[float, str, str, str]] = []
        """(stamp, state, phase, reason) at each change of driver_bridge's supervisor state or phase."""

    def _on_diagnostics(self, m) -> None:
        super()._on_diagnostics(m)
        from uav_landing.nodes.common import stamp_s

        t = stamp_s(m.header.stamp)
        for st in m.status:
            v = {kv.key: kv.value for kv in st.values}
            if st.name.startswith("nmpc_controller") and "state" in v:
                if not self.controller_states or self.controller_states[-1][1] != v["state"]:
                    self.controller_states.append((t, v["state"], v.get("abort_reason", "")))
            elif st.name.startswith("driver_bridge: supervisor") and "state" in v:
                key = (v["state"], v.get("phase", ""))
                if not self.supervisor_states or self.supervisor_states[-1][1:3] != key:
                    self.supervisor_states.append((t, *key, v.get("reason", "")))


def status_sequence(status: Sequence[tuple[float, str]]) -> list[tuple[float, str]]:
    """The controller's statuses as (first time received, status) at each change."""
    out: list[tuple[float, str]] = []
    for t, st in status:
        if not out or out[-1][1] != st:
            out.append((round(float(t), 3), st))
    return out


def fault_figures(log: StackLog, fault: Fault | None, t_fault: float | None) -> dict[str, Any]:
    """A faulted flight's timings, each from ``t_fault`` (plant time of the fault): the controller's
    first hover command, its ABORT, the supervisor's HOVER, LAND (climb) and land event."""
    out: dict[str, Any] = {"spec": None if fault is None else str(fault),
                           "at_sim_s": t_fault,
                           "controller_states": [[round(t, 3), st, why] for t, st, why in log.controller_states],
                           "supervisor_states": [[round(t, 3), st, ph, why] for t, st, ph, why in log.supervisor_states]}
    if t_fault is None:
        return out

    def first(times) -> float | None:
        times = [t for t in times if t >= t_fault - 1e-6]
        return round(min(times) - t_fault, 3) if times else None

    # the hover that lasts: the first command after the fault's last one that flew (the
    # controller hovers now and then in flight, on a briefly stale estimate)
    after = [c for c in log.commands if c[0] >= t_fault - 1e-6]
    last_flown = max((i for i, c in enumerate(after) if c[1] in FLYING_STATES and any(c[2:6])), default=-1)
    out["hover_command_after_s"] = (round(after[last_flown + 1][0] - t_fault, 3)
                                    if last_flown + 1 < len(after) else None)
    out["abort_after_s"] = first(t for t, st, _ in log.controller_states if st == "ABORT")
    out["abort_reason"] = next((why for _, st, why in log.controller_states if st == "ABORT"), "")
    out["supervisor_hover_after_s"] = first(t for t, st, _, _ in log.supervisor_states if st == "HOVER")
    out["supervisor_land_after_s"] = first(t for t, st, ph, _ in log.supervisor_states if st == "LAND")
    out["land_event_after_s"] = first(t for t, st, ph, _ in log.supervisor_states if st == "LAND" and ph == "land")
    out["supervisor_land_reason"] = next((why for _, st, _, why in log.supervisor_states if st == "LAND"), "")
    o = log.outcome or {}
    if o.get("time") is not None:
        out["outcome_after_s"] = round(float(o.get("start_time_s") or 0.0) + float(o["time"]) - t_fault, 3)
    return out


class _Stop(Exception):
    pass


def _raise_interrupt(signum, _frame) -> None:
    raise KeyboardInterrupt


def run_stack(scenario: Any, model_params: Any, params_file: Path, work: Path, timeout: float,
              bag: Path | None = None, topics: dict[str, str] | None = None,
              storage: str = "mcap", faults: Sequence[Fault] = ()) -> tuple[dict, dict, FlightLog]:
    """Start the graph, fly, stop it; returns (metrics, info, the flight's log).

    ``faults``: the kill faults are injected here (SIGKILL of the node's process group once the
    plant's time is the fault's T past ~/start); a sensors fault is the plant's parameter, which
    the caller sets in ``params_file``. ``info["fault"]`` holds the timings (:func:`fault_figures`).

    With ``bag``, the flight's ``topics`` (default: every graph topic but the camera image) are
    recorded there, and the FlightLog is fed from the very messages recorded, in the order
    recorded: a report from the bag then sees what the live summary saw.
    """
    env = dict(os.environ)
    domain = str(1 + os.getpid() % 100)
    env.update({"ROS_DOMAIN_ID": domain, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                "ROS_LOG_DIR": str(work / "ros_log"), "PYTHONUNBUFFERED": "1"})
    env.pop("ROS_LOCALHOST_ONLY", None)
    # Fast DDS's default 512 KiB shared-memory segment is smaller than one 640x360 bgr8 image:
    # 27-44 % of the frames never reached marker_detector. A user's own profile wins.
    if not (env.get("FASTRTPS_DEFAULT_PROFILES_FILE") or env.get("FASTDDS_DEFAULT_PROFILES_FILE")):
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(DDS_PROFILE)
    for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR"):
        os.environ[k] = env[k]
    if "FASTRTPS_DEFAULT_PROFILES_FILE" in env:  # the runner records images with --record-images
        os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = env["FASTRTPS_DEFAULT_PROFILES_FILE"]
    os.environ.pop("ROS_LOCALHOST_ONLY", None)

    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from std_srvs.srv import Trigger

    plant_doc = (yaml.safe_load(Path(params_file).read_text()) or {}).get(PLANT, {}).get("ros__parameters", {})
    wall = plant_doc.get("stamp_clock") == "wall"  # hardware time: no /clock, every node on the wall clock
    procs = Processes(env, work, params_file, sim_time=not wall)
    failure: str | None = None
    info: dict[str, Any] = {"domain_id": int(domain), "log_dir": str(work), "seed": int(scenario.seed)}
    t0, cpu0 = time.monotonic(), time.process_time()
    deadline = t0 + timeout
    context = rclpy.Context()
    rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
    old = {s: signal.signal(s, _raise_interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
    node = rclpy.create_node("uav_landing_stack", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    rec = StackLog()
    writer = recorder = None
    if bag is None:
        _subscribe_log(node, rec)
    else:
        from uav_landing.bag import BagWriter, deserialize
        from uav_landing.bag.recorder import Recorder

        writer = BagWriter(bag, storage)
        writer.set_custom_data("params_yaml", Path(params_file).read_text())
        writer.set_custom_data("scenario", scenario.name)
        writer.set_custom_data("seed", str(scenario.seed))
        topics = dict(topics or recorded_topics())

        def feed(topic: str, msgtype: str, data: bytes) -> None:
            if topic in rec.topics:
                rec.feed(topic, deserialize(msgtype, data))

        recorder = Recorder(node, writer, topics, on_message=feed)
        _subscribe_log(node, rec, skip=set(topics))  # what the summary reads but the bag does not hold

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
        spin_until(client.service_is_ready, "/nmpc_controller/start", min(deadline, time.monotonic() + 900.0))
        waiting: dict[str, dict[str, int] | None] = {"counts": None}

        def discovered() -> bool:
            waiting["counts"] = plant_subscribers(node, NODES)
            return waiting["counts"] is not None

        spin_until(discovered, "every node's subscriptions", min(deadline, time.monotonic() + 60.0))
        info["nodes_ready_s"] = time.monotonic() - t0
        info["plant_waits_for"] = waiting["counts"]
        plant_params = work / "sim_plant_start.yaml"
        plant_params.write_text(yaml.safe_dump({PLANT: {"ros__parameters": {"start_when_subscribed": [
            f"{t}:{n}" for t, n in waiting["counts"].items() if not (wall and t == "/clock")]}}}))
        procs.start(PLANT, plant_params)
        info["pids"] = {n: p.pid for n, p in procs.procs.items()}
        # Not for the ground truth: it is the first thing sim_plant sends to the runner's matched
        # subscriptions, and the scenario means the flight to start at once.
        try:
            spin_until(lambda: bool(rec.est_q) and bool(rec.est_m), "both estimates",
                       min(deadline, time.monotonic() + 30.0))
        except _Stop:
            missing = [f"{what} ({why})" for what, why, got in (
                ("/uav_landing/quad_state", "no IMU data reached quad_estimator?", rec.est_q),
                ("/uav_landing/platform_state", f"{len(rec.markers)} marker poses: the marker was "
                 "never detected from the start pose" if not rec.markers else "platform_estimator "
                 "did not start", rec.est_m)) if not got]
            raise _Stop("timed out waiting for " + "; ".join(missing)) from None
        cpu_hold, wall_hold = procs.cpu_seconds(), time.monotonic()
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
                    [round(rec.now(), 3), res.message if res else "no answer"])
                end = time.monotonic() + 0.2
                spin_until(lambda: time.monotonic() > end, "retry", deadline)
        info["started_at_sim_s"] = rec.now()
        info["started_after_s"] = time.monotonic() - t0
        cpu_start, wall_start = procs.cpu_seconds(), time.monotonic()
        # the hover before the manoeuvre: every stream flowing, nothing solved
        info["hold_wall_s"] = wall_start - wall_hold
        info["hold_cpu_s"] = {k: round(v - cpu_hold.get(k, 0.0), 3) for k, v in cpu_start.items()}
        kills = [f for f in faults if f.kind == "kill"]

        def inject() -> None:
            for f in list(kills):
                if rec.now() >= info["started_at_sim_s"] + f.at_s:
                    procs.kill(f.node)
                    kills.remove(f)
                    info.setdefault("killed", {})[f.node] = round(rec.now(), 3)

        def ended() -> bool:
            inject()
            return rec.outcome is not None

        spin_until(ended, "/sim/outcome", deadline)
        # each process's CPU over the manoeuvre alone (start-up, discovery and the hold left out)
        info["flight_wall_s"] = time.monotonic() - wall_start
        info["flight_cpu_s"] = {k: round(v - cpu_start.get(k, 0.0), 3) for k, v in procs.cpu_seconds().items()}
        end = time.monotonic() + 0.3  # the last messages in flight
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    except _Stop as exc:
        failure = str(exc)
    except KeyboardInterrupt:
        failure = "interrupted"
    finally:
        info["cpu_s"] = {k: round(v, 2) for k, v in procs.cpu_seconds().items()}
        try:
            procs.stop()
        finally:
            info["wall_s"] = time.monotonic() - t0
            if writer is not None:
                recorder.stop()
                if failure:
                    writer.set_custom_data("failure", failure)
                writer.close()
                info["bag"] = {"path": str(bag), "messages": sum(recorder.counts.values()),
                               "failed_writes": recorder.failed}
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
    metrics = flight_metrics(rec, model_params, scenario.name, failure)
    info["status_sequence"] = status_sequence(rec.status)
    if faults or (rec.outcome or {}).get("abort_time_s") is not None:
        o = rec.outcome or {}
        t_fault = None
        if info.get("killed"):
            t_fault = min(info["killed"].values())
        elif o.get("sensors_off_time_s") is not None:
            t_fault = float(o.get("start_time_s") or 0.0) + float(o["sensors_off_time_s"])
        fig = fault_figures(rec, faults[0] if faults else None, t_fault)
        fig["specs"] = [str(f) for f in faults]
        fig.update({k: o.get(k) for k in ("abort_time_s", "landing_routine_time_s", "surface",
                                          "contact_speed_mps", "sensors_off_time_s") if k in o})
        fig["plant_abort_reason"] = o.get("abort_reason")
        fig["outcome_reason"] = o.get("reason")
        info["fault"] = fig
    info["runner_cpu_s"] = round(time.process_time() - cpu0, 2)
    metrics["run"] = info
    return metrics, info, rec


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    from uav_landing.sim.scenario import ScenarioError, load_scenario

    for path in (args.json, args.write_params):
        if path is None:
            continue
        # --out is created before the flight, so the JSON may go straight into it
        made = path is args.json and args.out is not None and path.resolve().parent == args.out.resolve()
        if not made and not path.resolve().parent.is_dir():
            return _error(f"cannot write {path}: no such directory")
    if args.timeout <= 0:
        return _error("--timeout must be positive")
    try:
        faults = [parse_fault(f) for f in args.fault]
    except ValueError as exc:
        return _error(str(exc))
    if sum(f.kind == "sensors" for f in faults) > 1:
        return _error("--fault sensors@T: at most once (the plant's sensors stop once)")
    if args.wall_clock:
        if args.real_time_factor not in (None, 1.0):
            return _error("--wall-clock runs at real time: --real-time-factor must be 1")
        args.free_run = True
    if args.real_time_factor is None:
        args.real_time_factor = FREE_RUN_RTF if args.free_run else DEFAULT_RTF
    if not 0.0 < args.real_time_factor <= 10.0:
        return _error("--real-time-factor must be in (0, 10]")
    if args.seed is not None and not 0 <= args.seed <= 2**32 - 1:
        return _error(f"--seed {args.seed}: a scenario's seed is in 0 .. {2**32 - 1}")
    if args.namespace and not args.write_params:
        return _error("--namespace goes with --write-params (the stack's own flights run in the root namespace)")
    if args.seed is not None and args.write_params:
        return _error("--seed with --write-params: set the seed in a copy of the scenario file instead")
    with tempfile.TemporaryDirectory(prefix="uav_landing_stack_") as tmp:
        work = Path(tmp)
        scenario_path = args.scenario
        try:
            if args.seed is not None:
                scenario_path = work / Path(args.scenario).name
                scenario_path.write_text(_reseeded(Path(args.scenario), args.seed))
            scenario = load_scenario(scenario_path)
            doc = build_params(scenario_path, scenario, args.params or [], args.real_time_factor,
                               not args.free_run, wall_clock=args.wall_clock)
            for f in faults:
                if f.kind == "sensors":
                    doc[PLANT]["ros__parameters"]["sensors_off_after_s"] = float(f.at_s)
        except (ScenarioError, ParameterError) as exc:
            return _error(str(exc))
        except OSError as exc:
            return _error(f"{args.scenario}: {exc}")
        params_file = work / "params.yaml"
        write_params(doc, params_file)
        try:  # the same validation the nodes do, before anything starts
            merged = ", ".join([*(f"config/{name}" for name in BASE_PARAMS), *map(str, args.params or [])])
            check_node_parameters(params_file, f"the nodes' parameters (merged from {merged})")
            model_params = load_model_params(params_file)
        except ParameterError as exc:
            return _error(str(exc))
        if args.write_params:
            from uav_landing.launching import namespaced

            try:
                write_params(namespaced(doc, args.namespace), args.write_params)
            except ParameterError as exc:
                return _error(str(exc))
            print(f"wrote {args.write_params}")
            return 0
        topics = recorded_topics(args.record_images)
        if args.record_topics:
            from uav_landing.bag.topics import KNOWN_TOPICS

            unknown = sorted(set(args.record_topics) - set(KNOWN_TOPICS))
            if unknown:
                return _error(f"--record-topics: not a topic of the graph: {', '.join(unknown)} "
                              f"(known: {', '.join(KNOWN_TOPICS)})")
            topics = {t: KNOWN_TOPICS[t] for t in args.record_topics}
        out = args.out or Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-{scenario.name}"
        bag = None if args.no_record else out / "bag"
        try:
            out.mkdir(parents=True, exist_ok=True)
            if bag is not None and bag.exists():
                return _error(f"{bag} exists already: choose another --out")
            if args.seed is not None:  # what was flown, beside its bag
                (out / Path(args.scenario).name).write_text(scenario_path.read_text())
            metrics, info, log = run_stack(scenario, model_params, params_file, work, args.timeout, bag,
                                           topics, args.storage, faults)
        except (FileNotFoundError, OSError) as exc:
            return _error(str(exc))
        from uav_landing.report import write_report

        report = {k: v for k, v in metrics.items() if k != "run"}  # what a bag can reproduce
        written = write_report(log, model_params, scenario.name, out / "report", metrics=report)
    print(summary(metrics))
    print("status        " + (" -> ".join(f"{st} ({t:.2f} s)" for t, st in info.get("status_sequence", [])) or "-"))
    fault = info.get("fault")
    if fault:
        print(fault_summary(fault, metrics["outcome"]))
    print(f"wall time     {info['wall_s']:.1f} s (nodes ready after {info.get('nodes_ready_s', float('nan')):.1f} s)")
    if info.get("log_tails"):
        for name, tail in info["log_tails"].items():
            print(f"--- {name} log (last lines)\n{tail}", file=sys.stderr)
    if args.json:
        args.json.write_text(json.dumps(metrics, indent=2, default=str) + "\n")
    if bag is not None:
        print(f"bag           {bag} ({info['bag']['messages']} messages)")
    print(f"report        {written['summary.md']} and {len(written) - 2} figures beside it")
    return exit_code(metrics)


def exit_code(metrics: dict[str, Any]) -> int:
    """0 landed, 3 aborted safely (came down in the landing routine after an abort), 1 otherwise."""
    if metrics["landed"]:
        return EXIT_LANDED
    return EXIT_ABORTED_SAFELY if metrics["outcome"] == "aborted" and not metrics.get("failure") else EXIT_FAILED


def fault_summary(fault: dict[str, Any], kind: str) -> str:
    """The summary's lines on a faulted (or aborted) flight."""
    f = lambda v: "-" if v is None else f"{v:.2f} s"  # noqa: E731
    sup = " -> ".join(f"{st}{'/' + ph if ph else ''} ({t:.2f} s)" for t, st, ph, _ in fault["supervisor_states"])
    lines = [f"fault         {', '.join(fault.get('specs') or []) or '-'} at {f(fault.get('at_sim_s'))} (plant time); "
             f"after it: hover command {f(fault.get('hover_command_after_s'))}, ABORT {f(fault.get('abort_after_s'))}, "
             f"supervisor LAND {f(fault.get('supervisor_land_after_s'))}, land event "
             f"{f(fault.get('land_event_after_s'))}, outcome {f(fault.get('outcome_after_s'))}",
             f"supervisor    {sup or '-'}",
             f"abort         {kind.upper()}: {fault.get('outcome_reason') or '-'}"]
    if fault.get("abort_reason"):
        lines.append(f"              controller: {fault['abort_reason']}")
    if fault.get("supervisor_land_reason"):
        lines.append(f"              supervisor: {fault['supervisor_land_reason']}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
