"""The bridge's watchdog on the wall clock: how long after the last command the hover goes out.

    .venv/bin/python benchmarks/bench_watchdog.py [--repeats 20] [--timeout 0.3] [--in-process]

driver_bridge runs as a process of its own, as in the stack (``--in-process``: on the probe's
executor, as in test/test_driver_bridge_node.py's rig), with ``use_sim_time`` false, so its
clock is the wall clock. A probe node publishes one command on /uav_landing/command, then none,
and waits for the hover; ``--repeats`` times, alternating the command's pitch so each repeat's
command is told from the last one's. No status is sent: the controller never flies, so the
supervisor only hovers (it would climb and land ``bridge.lost_timeout_s`` later if it did).
Printed, per repeat, then as median and max:

- ``at bridge``: the hover's /uav_landing/command_applied stamp minus that of the command's
  forward on arrival (both the bridge's clock): the watchdog's own lateness, the figure the
  bridge promises within ``command_timeout_s`` + 5 ms;
- ``end to end``: from the probe's publication to its receiving the hover cmd_vel, both DDS hops
  and both executors included.

Before the one-shot timer (the timeout checked at each 50 Hz resend only) a safety review
measured 302-318 ms, median 312, over 12 repeats for 0.3 s. Figures, not assertions: the machine
is shared and noisy (the test asserts the timeout + 20 ms).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

import rclpy
from geometry_msgs.msg import Twist, TwistStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions


def _stamp(msg: TwistStamped) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--timeout", type=float, default=0.3, help="bridge.command_timeout_s [s] (default 0.3)")
    ap.add_argument("--in-process", action="store_true", help="the bridge on the probe's executor")
    args = ap.parse_args(argv)

    os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="uav_landing_roslog_"))
    from uav_landing.nodes.common import COMMAND_QOS
    from uav_landing.paths import executable_dir

    context = rclpy.Context()
    rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
    executor = SingleThreadedExecutor(context=context)
    probe = rclpy.create_node("watchdog_probe", context=context)
    executor.add_node(probe)
    proc = bridge = None
    if args.in_process:
        from uav_landing.nodes.driver_bridge import DriverBridge

        bridge = DriverBridge(context=context, parameter_overrides=[
            Parameter("bridge.command_timeout_s", value=args.timeout)])
        executor.add_node(bridge)
        how = "driver_bridge in-process (one executor with the probe)"
    else:
        cmd = [str(executable_dir() / "driver_bridge"), "--ros-args", "-p", "use_sim_time:=false",
               "-p", f"bridge.command_timeout_s:={args.timeout}"]
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
                                start_new_session=True)
        how = "driver_bridge as its own process: " + " ".join(cmd[1:])
    cmd_vel: list[tuple[float, Twist]] = []
    applied: list[TwistStamped] = []
    probe.create_subscription(Twist, "/ardrone/cmd_vel", lambda m: cmd_vel.append((time.monotonic(), m)), COMMAND_QOS)
    probe.create_subscription(TwistStamped, "/uav_landing/command_applied", applied.append, COMMAND_QOS)
    pub = probe.create_publisher(TwistStamped, "/uav_landing/command", COMMAND_QOS)

    def spin_until(cond, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.002)
            if cond():
                return True
        return False

    def hover(m: Twist) -> bool:
        return not any((m.linear.x, m.linear.y, m.linear.z, m.angular.z))

    try:
        if not spin_until(lambda: pub.get_subscription_count() > 0 and len(cmd_vel) > 5, 30.0):
            print("the bridge never came up", file=sys.stderr)
            return 1
        print(f"command: {how}; command_timeout_s {args.timeout:g} s, wall clock, {args.repeats} repeats")
        at_bridge, end_to_end = [], []
        for k in range(args.repeats):
            theta = 0.1 if k % 2 else 0.2
            n, m = len(cmd_vel), len(applied)
            msg = TwistStamped()
            msg.header.stamp = probe.get_clock().now().to_msg()
            msg.twist.angular.y = theta
            sent = time.monotonic()
            pub.publish(msg)
            flew = lambda: any(not hover(c) for _, c in cmd_vel[n:])  # noqa: E731
            if not (spin_until(flew, 2.0) and spin_until(lambda: hover(cmd_vel[-1][1]) and len(applied) > m
                                                         and applied[-1].twist.angular.y == 0.0, 2.0 + args.timeout)):
                print(f"repeat {k}: no command or no hover", file=sys.stderr)
                return 1
            first = next(i for i in range(n, len(cmd_vel)) if not hover(cmd_vel[i][1]))
            e2e = next(t for t, c in cmd_vel[first:] if hover(c)) - sent
            mine = applied[m:]
            i = next(i for i, a in enumerate(mine) if abs(a.twist.angular.y - theta) < 1e-9)
            out = next(a for a in mine[i:] if a.twist.angular.y == 0.0)
            at_bridge.append(_stamp(out) - _stamp(mine[i]))
            end_to_end.append(e2e)
            print(f"  {k + 1:2d}: at bridge {at_bridge[-1] * 1e3:7.2f} ms   end to end {e2e * 1e3:7.2f} ms")
            spin_until(lambda: False, 0.05)  # a little hover between repeats
        for name, xs in (("at bridge", at_bridge), ("end to end", end_to_end)):
            print(f"{name:>10}: median {statistics.median(xs) * 1e3:.2f} ms, max {max(xs) * 1e3:.2f} ms, "
                  f"min {min(xs) * 1e3:.2f} ms (timeout {args.timeout * 1e3:.0f} ms; "
                  f"worst lateness {(max(xs) - args.timeout) * 1e3:.2f} ms)")
        return 0
    finally:
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        executor.shutdown()
        if bridge is not None:
            bridge.destroy_node()
        probe.destroy_node()
        rclpy.try_shutdown(context=context)


if __name__ == "__main__":
    sys.exit(main())
