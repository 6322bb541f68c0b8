"""``uav-landing-replay``: re-run the estimators and the controller on a recorded flight.

    uav-landing-replay BAG [--params FILE ...] [--json OUT] [--no-controller]

The real nodes (quad_estimator, platform_estimator, nmpc_controller), built in this process with
the parameter file the flight's nodes were started with (the bag's ``custom_data``
``params_yaml``; the controller's solvers interpreted, not compiled), are fed the bag's sensor
topics in recorded order: ``/clock``, ``/ardrone/imu``, ``altitude``, ``velocity``,
``/uav_landing/command_applied`` and the marker poses. Each message is handed over and taken
before the next one goes out, so the replay does not depend on CPU speed. The controller's
``~/start`` is called at the recorded start of the manoeuvre (the first APPROACH status),
without the controller's own settling check (the operator's decision is in the bag).
``--params`` files are merged over that file, section by section and key by key (later files
win), so that a recorded flight can be re-estimated with other settings; they are validated as
the nodes validate them, and a bad value is a one-line error naming it.

Open loop: the recorded commands are what flew. The report compares

- each replayed estimate with the recorded ground truth (``/sim/*_state``, when the bag has it),
  as uav-landing-stack's ``estimators`` figures, and with the estimate recorded in flight
  (the same nodes on the same inputs: they should agree within noise);
- each re-computed command with the recorded one of the same tick, and the horizons;
- with ground truth and a touchdown, the clearance (the drone's distance from the platform plane
  along its normal) each estimate gives at the control ticks of the last
  :data:`~uav_landing.report.CLEARANCE_WINDOW_S` before touchdown, against the truth: the
  figure the touchdown hinges on (:func:`uav_landing.report.clearance_errors`).

DDS traffic stays private (its own domain id, localhost only). Exit code 0 when the replay ran,
2 on a bad bag or bad input (one line, no traceback).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import yaml

from uav_landing.flight_log import FLYING, FlightLog, flight_metrics, odom_offset, rms_errors
from uav_landing.params import (ModelParams, ParameterError, check_node_parameters, load_model_params,
                                merge_parameter_files, upgrade_recorded_parameters)

PROG = "uav-landing-replay"
INPUTS = ("/clock", "/ardrone/imu", "/ardrone/altitude", "/ardrone/velocity", "/uav_landing/command_applied",
          "/uav_landing/marker_pose_cov", "/uav_landing/marker_pose")
RECORDED = ("/sim/quad_state", "/sim/platform_state", "/uav_landing/quad_state", "/uav_landing/platform_state",
            "/uav_landing/command", "/uav_landing/horizon", "/uav_landing/status", "/sim/outcome")
OUTPUTS = {"/uav_landing/quad_state": "nav_msgs/msg/Odometry", "/uav_landing/platform_state": "nav_msgs/msg/Odometry",
           "/uav_landing/command": "geometry_msgs/msg/TwistStamped", "/uav_landing/horizon": "std_msgs/msg/Int32",
           "/uav_landing/status": "std_msgs/msg/String"}
HANDOVER_TIMEOUT_S = 2.0
# The start service runs the controller's cold solve at K_init, interpreted here: about a second
# at K_max 16 on two cores, more on a slower machine. The bag's clock waits for it.
START_TIMEOUT_S = 120.0


class ReplayError(Exception):
    pass


def _stamp(msg: Any) -> float:
    s = msg.header.stamp
    return s.sec + 1e-9 * s.nanosec


def _commands(log: FlightLog) -> dict[float, np.ndarray]:
    return {round(c[0], 6): np.array(c[2:6]) for c in log.commands if c[1] in FLYING}


def _clearance(log: FlightLog, model_params: ModelParams, flown: ModelParams) -> dict[str, Any]:
    """Clearance error figures of ``log``'s estimates (read with ``model_params``) against its
    truth (the platform placed with the flight's own parameters, ``flown``)."""
    from uav_landing.report import clearance_errors, clearance_summary, report_data

    data = report_data(log, model_params, flight_metrics(log, model_params, ""))
    truth_p = None
    if flown is not model_params:
        truth_p = report_data(log, flown, flight_metrics(log, flown, "")).series["truth_p"]
    return clearance_summary(clearance_errors(data, truth_p=truth_p))


def compare(recorded: FlightLog, replayed: FlightLog, model_params: ModelParams | None = None,
            flown: ModelParams | None = None) -> dict[str, Any]:
    """The replay's figures: estimator errors against the truth and against the recorded
    estimates, re-computed against recorded commands (same tick stamps), horizons, and (given the
    replay's model parameters, and the flight's where they differ) the clearance errors of both
    estimates before touchdown."""
    o = recorded.outcome or {}
    t0 = float(o.get("start_time_s") or 0.0)
    t_end = t0 + float(o["time"]) if o.get("time") is not None else None
    out: dict[str, Any] = {}
    for name, est_rec, est_new, truth in (("quad", recorded.est_q, replayed.est_q, recorded.truth_q),
                                          ("platform", recorded.est_m, replayed.est_m, recorded.truth_m)):
        row: dict[str, Any] = {"replayed_samples": len(est_new), "recorded_samples": len(est_rec)}
        if truth:
            off_new = odom_offset(replayed.est_q, recorded.truth_q, t0)
            off_rec = odom_offset(recorded.est_q, recorded.truth_q, t0)
            row["replayed_vs_truth_position_rms_m"], row["replayed_vs_truth_attitude_rms_deg"] = \
                rms_errors(est_new, truth, t_end, off_new, t0)
            row["recorded_vs_truth_position_rms_m"], row["recorded_vs_truth_attitude_rms_deg"] = \
                rms_errors(est_rec, truth, t_end, off_rec, t0)
        # the replayed estimate against the one recorded in flight: each odom starts where its
        # filter started, so the two differ by a constant, taken at the scenario's start
        shift = odom_offset(replayed.est_q, recorded.est_q, t0)
        row["replayed_vs_recorded_position_rms_m"], row["replayed_vs_recorded_attitude_rms_deg"] = \
            rms_errors(est_new, est_rec, t_end, shift, t0)
        out[name] = row
    rec, new = _commands(recorded), _commands(replayed)
    common = sorted(set(rec) & set(new))
    if common:
        d = np.array([new[t] - rec[t] for t in common])
        out["commands"] = {"compared": len(common), "recorded": len(rec), "replayed": len(new),
                           "rms_difference": [float(v) for v in np.sqrt(np.mean(d ** 2, axis=0))],
                           "max_abs_difference": [float(v) for v in np.max(np.abs(d), axis=0)],
                           "components": ["zdot", "phi", "theta", "r"]}
    else:
        out["commands"] = {"compared": 0, "recorded": len(rec), "replayed": len(new)}
    out["horizons"] = {"recorded": list(recorded.horizons), "replayed": list(replayed.horizons)}
    if model_params is not None:
        from uav_landing.report import CLEARANCE_WINDOW_S

        # the replayed estimates with the flight's truth, commands and outcome
        again = copy.copy(recorded)
        again.est_q, again.est_m = replayed.est_q, replayed.est_m
        flown = flown or model_params
        out["clearance"] = {"window_s": CLEARANCE_WINDOW_S, "replayed": _clearance(again, model_params, flown),
                            "recorded": _clearance(recorded, flown, flown)}
    return out


def _private_dds() -> None:
    os.environ["ROS_DOMAIN_ID"] = str(101 + os.getpid() % 100)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_LOCALHOST_ONLY", None)


def replay_params(params_yaml: str, extra: Sequence[Path] = ()) -> str:
    """The parameter file of the replay: the flight's own (``params_yaml``) with ``extra`` files
    merged over it, validated as the nodes would (ReplayError naming the file or the value).
    Without ``extra`` the flight's file as it is: what its nodes flew with (an older bag's keys
    that the schemas no longer know are ignored by the nodes, as they were in flight)."""
    if not extra:
        return params_yaml
    try:
        doc = yaml.safe_load(params_yaml)
    except yaml.YAMLError as exc:
        raise ReplayError(f"the bag's params_yaml is not YAML: {exc}") from exc
    if not isinstance(doc, dict):
        raise ReplayError("the bag's params_yaml is not a ROS 2 parameter file")
    try:
        merge_parameter_files(doc, extra)
    except ParameterError as exc:
        raise ReplayError(str(exc)) from exc
    text = yaml.safe_dump(doc, sort_keys=False)
    with tempfile.TemporaryDirectory(prefix="uav_landing_replay_") as tmp:
        path = Path(tmp) / "params.yaml"
        path.write_text(text)
        try:  # what the nodes read through the schemas, before any node exists
            check_node_parameters(path, "the replay's parameter file "
                                        f"(the flight's, with --params {', '.join(map(str, extra))})")
        except ParameterError as exc:
            raise ReplayError(str(exc)) from exc
    return text


def _model_params(params_text: str) -> ModelParams:
    with tempfile.TemporaryDirectory(prefix="uav_landing_replay_") as tmp:
        path = Path(tmp) / "params.yaml"
        path.write_text(params_text)
        try:
            return load_model_params(path)
        except ParameterError as exc:
            raise ReplayError(str(exc)) from exc


def replay(bag: Path, controller: bool = True, reader: Any = None,
           extra_params: Sequence[Path] = ()) -> tuple[FlightLog, FlightLog, dict]:
    """Feed the bag's inputs to the nodes; (recorded log, replayed log, info)."""
    if reader is None:
        from uav_landing.bag import reader
    info = reader.bag_info(bag)
    params_yaml = info.get("custom_data", {}).get("params_yaml")
    if not params_yaml:
        raise ReplayError(f"{bag}: no 'params_yaml' in the bag's custom_data (not recorded by uav-landing-stack "
                          "or flight_recorder with parameters)")
    params_yaml = replay_params(upgrade_recorded_parameters(params_yaml), extra_params)
    present = {t for t, n in info.get("topics", {}).items() if (n.get("count") if isinstance(n, dict) else n)}
    needed = {"/ardrone/imu", "/clock"}
    missing = sorted(needed - present)
    if missing:
        raise ReplayError(f"{bag}: the bag has no messages on {', '.join(missing)}: nothing to replay")

    recorded = FlightLog()
    inputs: list[tuple[str, str, bytes]] = []
    for topic, msgtype, _t, raw in reader.read_messages(bag, [t for t in (*INPUTS, *RECORDED) if t in present]):
        if topic in RECORDED:
            recorded.feed(topic, reader.deserialize(msgtype, raw))
        if topic in INPUTS:
            inputs.append((topic, msgtype, raw))
    # the operator's start: the first flying status (LANDING at once where the first plan already
    # ends at the touchdown, as K_max = 16 does on paper.yaml)
    start_at = next((t for t, s in recorded.status if s in FLYING), None)

    _private_dds()
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger

    from uav_landing.bag.recorder import subscription_qos
    from uav_landing.bag.topics import qos_kind
    from uav_landing.nodes.nmpc_controller import NmpcControllerNode
    from uav_landing.nodes.platform_estimator import PlatformEstimatorNode
    from uav_landing.nodes.quad_estimator import QuadEstimatorNode

    replayed = FlightLog()
    t_wall = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="uav_landing_replay_") as tmp:
        params = Path(tmp) / "params.yaml"
        params.write_text(params_yaml)
        context = rclpy.Context()
        rclpy.init(args=["--ros-args", "--params-file", str(params)], context=context)
        executor = SingleThreadedExecutor(context=context)
        nodes: list[Any] = []
        try:
            sim = [Parameter("use_sim_time", value=True)]
            building = "quad_estimator"
            try:  # the nodes' own checks of what the schemas above do not cover (ranges, types)
                quad = QuadEstimatorNode(context=context, parameter_overrides=sim)
                nodes.append(quad)
                building = "platform_estimator"
                plat = PlatformEstimatorNode(context=context, parameter_overrides=sim)
                nodes.append(plat)
                ctrl = None
                if controller:
                    building = "nmpc_controller"
                    # started where the flight started: the operator's decision is in the bag, and a
                    # replayed UKF 2 that began at a later marker pose may not look settled yet
                    ctrl = NmpcControllerNode(context=context, parameter_overrides=[
                        # the replay's clock waits for nothing: each tick solves before the next
                        *sim, Parameter("mpc.solver.jit", value=False), Parameter("solve_in_background", value=False),
                        Parameter("start_max_input_std", value=[1e3, 1e3])])
                    nodes.append(ctrl)
            except (ParameterError, ParameterException, ValueError) as exc:
                raise ReplayError(f"{building}: {exc}") from exc
            player = rclpy.create_node("uav_landing_replay", context=context)
            nodes.append(player)
            for n in nodes:
                executor.add_node(n)
            types = {topic: msgtype for topic, msgtype, _ in inputs}
            pubs = {topic: player.create_publisher(reader.message_class(msgtype), topic, subscription_qos(qos_kind(topic)))
                    for topic, msgtype in types.items()}
            for topic, msgtype in OUTPUTS.items():
                player.create_subscription(reader.message_class(msgtype), topic,
                                           lambda m, t=topic: replayed.feed(t, m), subscription_qos(qos_kind(topic)))
            client = player.create_client(Trigger, "/nmpc_controller/start") if ctrl else None

            def spin_until(cond, timeout=HANDOVER_TIMEOUT_S) -> bool:
                end = time.monotonic() + timeout
                while time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.001)
                    if cond():
                        return True
                return False

            targets = {"/ardrone/imu": (quad, "imu"), "/ardrone/altitude": (quad, "altitude"),
                       "/ardrone/velocity": (quad, "velocity"), "/uav_landing/command_applied": (quad, "command")}
            markers = [t for t in pubs if t.startswith("/uav_landing/marker_pose")]
            if not spin_until(lambda: all(p.get_subscription_count() > 0 for t, p in pubs.items() if t not in markers)
                              and any(pubs[t].get_subscription_count() > 0 for t in markers), 10.0):
                raise ReplayError("the nodes did not subscribe to the replayed topics")
            # platform_estimator takes one of the two marker topics (use_covariance)
            unheard = {t for t in markers if pubs[t].get_subscription_count() == 0}
            inputs = [m for m in inputs if m[0] not in unheard]
            dropped = 0
            started = not controller or start_at is None
            for topic, msgtype, raw in inputs:
                if topic == "/clock":
                    t = reader.deserialize(msgtype, raw).clock
                    ns = t.sec * 1_000_000_000 + t.nanosec
                    pubs[topic].publish(raw)
                    spin_until(lambda: all(n.get_clock().now().nanoseconds >= ns for n in nodes[:-1]))
                    for _ in range(3):  # the timers due at this time
                        executor.spin_once(timeout_sec=0.0)
                    if not started and ns * 1e-9 >= start_at:
                        future = client.call_async(Trigger.Request())
                        spin_until(future.done, START_TIMEOUT_S)
                        started = bool(future.result() and future.result().success)
                    continue
                if topic in targets:
                    node, stream = targets[topic]
                    before = node.received[stream]
                    pubs[topic].publish(raw)
                    ok = spin_until(lambda: node.received[stream] > before)
                else:  # marker poses
                    before = plat.markers
                    pubs[topic].publish(raw)
                    ok = spin_until(lambda: plat.markers > before)
                dropped += not ok
            spin_until(lambda: False, 0.05)
        finally:
            executor.shutdown()
            for n in nodes:
                n.destroy_node()
            rclpy.try_shutdown(context=context)
    return recorded, replayed, {"inputs": len(inputs), "lost_in_handover": dropped,
                                "controller_started": bool(controller and start_at is not None and started), "wall_s": time.monotonic() - t_wall,
                                "params_files": [str(p) for p in extra_params]}


def _fmt(v: Any, unit: str, scale: float = 1.0, digits: int = 3) -> str:
    return "-" if v is None else f"{v * scale:.{digits}f} {unit}"


def text(result: dict[str, Any]) -> str:
    lines = []
    for name in ("quad", "platform"):
        r = result[name]
        lines.append(f"{name:9s} replayed vs truth: position RMS {_fmt(r.get('replayed_vs_truth_position_rms_m'), 'm')}"
                     f" (in flight {_fmt(r.get('recorded_vs_truth_position_rms_m'), 'm')}); replayed vs recorded "
                     f"estimate: {_fmt(r.get('replayed_vs_recorded_position_rms_m'), 'm')}, "
                     f"{_fmt(r.get('replayed_vs_recorded_attitude_rms_deg'), 'deg', digits=2)}")
    c = result["commands"]
    if c["compared"]:
        rms = ", ".join(f"{k} {v:.3f}" for k, v in zip(c["components"], c["rms_difference"]))
        lines.append(f"commands  {c['compared']} ticks compared (of {c['recorded']} recorded): RMS difference {rms}")
    else:
        lines.append(f"commands  none compared ({c['recorded']} recorded, {c['replayed']} replayed)")
    from uav_landing.sim.cli import _run_lengths

    h = result["horizons"]
    lines.append(f"K_opt     recorded {_run_lengths(h['recorded'])}; replayed {_run_lengths(h['replayed'])}")
    c = result.get("clearance")
    if c and c["replayed"]["ticks"]:
        r, f = c["replayed"], c["recorded"]
        lines.append(f"clearance estimate minus truth at the {r['ticks']} ticks of the last {c['window_s']:g} s: "
                     f"RMS {_fmt(r['rms_m'], 'cm', 100, 2)}, mean {_fmt(r['mean_m'], 'cm', 100, 2)} "
                     f"(in flight {_fmt(f['rms_m'], 'cm', 100, 2)}, {_fmt(f['mean_m'], 'cm', 100, 2)})")
    elif c is not None:
        lines.append("clearance no figure (the bag has no touchdown, or no ground truth)")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None, reader: Any = None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description="Re-run the estimators and the controller on a bag.")
    ap.add_argument("bag", type=Path, help="rosbag2 directory recorded by uav-landing-stack or flight_recorder")
    ap.add_argument("--params", type=Path, nargs="+", metavar="FILE", default=[],
                    help="ROS 2 parameter files merged over the flight's own (later files win)")
    ap.add_argument("--json", type=Path, metavar="OUT", help="write the figures as JSON")
    ap.add_argument("--no-controller", action="store_true", help="replay the estimators only")
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        if reader is None:
            from uav_landing.bag import reader
        recorded, replayed, info = replay(args.bag, not args.no_controller, reader, args.params)
        flight_yaml = upgrade_recorded_parameters(reader.bag_info(args.bag)["custom_data"]["params_yaml"])
    except (ReplayError, getattr(reader, "BagError", ReplayError)) as exc:
        print(f"{PROG}: error: " + " ".join(str(exc).split()), file=sys.stderr)
        return 2
    try:  # the platform's geometry, for the clearance figures
        model_params = _model_params(replay_params(flight_yaml, args.params))
        flown = _model_params(flight_yaml) if args.params else model_params
    except ReplayError as exc:  # an older bag's parameters: the replay stands, without that figure
        print(f"{PROG}: no clearance figures: " + " ".join(str(exc).split()), file=sys.stderr)
        model_params = flown = None
    result = {**compare(recorded, replayed, model_params, flown), "replay": info}
    print(text(result))
    print(f"replayed {info['inputs']} messages in {info['wall_s']:.1f} s"
          + (f", {info['lost_in_handover']} not taken" if info["lost_in_handover"] else ""))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2, default=lambda v: None if v is None or
                                        (isinstance(v, float) and math.isnan(v)) else str(v)) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
