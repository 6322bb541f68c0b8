"""Every node executable stops cleanly on SIGINT and on SIGTERM: exit code 0, no traceback, within 2 s.

The nodes run as ``ros2 run`` starts them (the console scripts in lib/uav_landing), in this test
run's DDS domain (conftest), and are signalled once they spin: all eight at once with the graph
busy (sim_plant as fast as it renders and publishes, the estimators and the detector on its
streams, the recorder writing, the player looping a bag), nmpc_controller solving every period
inside its tick, and nmpc_controller still building its solvers (a C call the stop cannot cut
short, so the process leaves it behind).
"""

import os
import signal
import subprocess
import time

import pytest
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.srv import GetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String
from std_srvs.srv import Trigger

from conftest import CONFIG
from uav_landing.bag import BagWriter
from uav_landing.nodes.common import COMMAND_QOS, FLYING, SENSOR_QOS
from uav_landing.stack import executable_dir

STOP_S = 2.0
SIGNALS = [pytest.param(signal.SIGINT, id="SIGINT"), pytest.param(signal.SIGTERM, id="SIGTERM")]
NO_JIT = ["-p", "mpc.solver.jit:=false"]  # interpreted solvers: nothing compiles
SIM_TIME = ["-p", "use_sim_time:=true"]


class Graph:
    """Node executables as child processes, each in its own session with its log in a file, and a
    probe node in the test's own context that sees them in the graph."""

    def __init__(self, context, tmp_path):
        self.tmp_path = tmp_path
        self.procs: dict[str, subprocess.Popen] = {}
        self.env = dict(os.environ, PYTHONUNBUFFERED="1")
        # as uav-landing-stack runs them: one camera image does not fit Fast DDS's default segment
        self.env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(CONFIG / "dds" / "fastdds_large_shm.xml"))
        self.probe = Node("clean_stop_probe", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.probe)

    def start(self, exe, *ros_args, name=None):
        """Start ``exe``, as node ``name`` if given (a node left behind by a stop lingers in the graph
        until its lease runs out: a later test must not take it for its own)."""
        name = name or exe
        log = open(self.tmp_path / f"{name}.log", "wb")
        rename = ["-r", f"__node:={name}"] if name != exe else []
        self.procs[name] = subprocess.Popen([str(executable_dir() / exe), "--ros-args", *rename, *ros_args],
                                            env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                            stdin=subprocess.DEVNULL, start_new_session=True)
        log.close()

    def log(self, name):
        return (self.tmp_path / f"{name}.log").read_text(errors="replace")

    def spin_until(self, condition, timeout_s):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)
            if condition():
                return True
        return False

    def dead(self):
        return {n: (p.returncode, self.log(n)[-2000:]) for n, p in self.procs.items() if p.poll() is not None}

    def alive(self):
        """True, or fail at once with the logs of those that died."""
        assert not self.dead(), self.dead()
        return True

    def in_graph(self, names, timeout_s):
        """Until every node of ``names`` is in the graph (created: it may still be building)."""
        def there():
            return self.alive() and set(names) <= {n for n, _ in self.probe.get_node_names_and_namespaces()}
        assert self.spin_until(there, timeout_s), (set(names), self.probe.get_node_names_and_namespaces())

    def spinning(self, names, timeout_s):
        """Until every node of ``names`` answers its get_parameters service: its executor spins."""
        end = time.monotonic() + timeout_s
        for name in names:
            client = self.probe.create_client(GetParameters, f"/{name}/get_parameters")
            assert self.spin_until(lambda: self.alive() and client.service_is_ready(), end - time.monotonic()), name
            future = client.call_async(GetParameters.Request(names=["use_sim_time"]))
            assert self.spin_until(lambda: self.alive() and future.done(), end - time.monotonic()), name
            self.probe.destroy_client(client)

    def stop(self, sig, names=None, while_waiting=lambda: None):
        """Signal the nodes at once; {name: (exit code, seconds to exit or None, log)}."""
        names = list(names or self.procs)
        t0 = time.monotonic()
        for name in names:
            os.killpg(self.procs[name].pid, sig)
        exited: dict[str, float] = {}
        while len(exited) < len(names) and time.monotonic() < t0 + 3 * STOP_S:
            while_waiting()
            for name in names:
                if name not in exited and self.procs[name].poll() is not None:
                    exited[name] = time.monotonic() - t0
            time.sleep(0.005)
        return {n: (self.procs[n].poll(), exited.get(n), self.log(n)) for n in names}

    def close(self):
        for p in self.procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        self.executor.shutdown()
        self.probe.destroy_node()


@pytest.fixture
def graph(context, tmp_path):
    g = Graph(context, tmp_path)
    yield g
    g.close()


def assert_clean(results):
    bad = {n: (code, s, log[-3000:]) for n, (code, s, log) in results.items()
           if code != 0 or s is None or s > STOP_S or "Traceback" in log}
    assert not bad, "\n\n".join(f"{n}: exit code {code}, {s} s\n{log}" for n, (code, s, log) in bad.items())


def chatter_bag(path):
    """A second of /clean_stop/chatter at 100 Hz, for the player to loop."""
    with BagWriter(path, "mcap") as w:
        w.add_topic("/clean_stop/chatter", "std_msgs/msg/String", "reliable")
        for i in range(100):
            w.write("/clean_stop/chatter", 1_000_000_000 + i * 10_000_000, serialize_message(String(data=f"m{i}")))
    return path


@pytest.mark.slow
@pytest.mark.parametrize("sig", SIGNALS)
def test_every_node_stops_cleanly_with_the_graph_busy(graph, tmp_path, sig):
    # real_time_factor 0: a control period per tick, as fast as the plant renders and publishes
    graph.start("sim_plant", "-p", "real_time_factor:=0.0")
    for exe in ("marker_detector", "quad_estimator", "platform_estimator", "driver_bridge"):
        graph.start(exe, *SIM_TIME)
    graph.start("nmpc_controller", *SIM_TIME, *NO_JIT)
    graph.start("flight_recorder", *SIM_TIME, "-p", f"output_dir:={tmp_path / 'bag'}",
                "-p", "topics:=[/clock, ardrone/imu, uav_landing/quad_state, uav_landing/platform_state]")
    graph.start("bag_player", "-p", f"bag:={chatter_bag(tmp_path / 'chatter')}", "-p", "loop:=true",
                "-p", "publish_clock:=false", "-p", "delay_s:=0.0")
    graph.spinning(graph.procs, timeout_s=40.0)
    quad = []
    graph.probe.create_subscription(Odometry, "/uav_landing/quad_state", quad.append, SENSOR_QOS)
    assert graph.spin_until(lambda: graph.alive() and len(quad) > 5, 10.0)  # the graph flows: sim_plant -> quad_estimator
    assert_clean(graph.stop(sig))
    assert (tmp_path / "bag" / "metadata.yaml").is_file()  # the recorder closed its bag


class Estimates:
    """The probe as the estimators and the clock: the paper's start, fresh at every step of sim time."""

    def __init__(self, graph):
        from types import SimpleNamespace

        from test_nmpc import paper_like_start
        from test_nmpc_controller_node import odom, platform_msgs, set_stamp
        from uav_landing.models import PlatformGeometry
        from uav_landing.params import load_model_params

        self.odom, self.platform_msgs, self.set_stamp = odom, platform_msgs, set_stamp
        model = load_model_params(CONFIG / "ardrone_pioneer.yaml")
        self.dt = model.dt
        self.x_q, self.x_m, self.u_m = paper_like_start(SimpleNamespace(geometry=PlatformGeometry.from_params(model.platform)))
        p = graph.probe
        self.clock = p.create_publisher(Clock, "/clock", 10)
        self.quad = p.create_publisher(Odometry, "/uav_landing/quad_state", SENSOR_QOS)
        self.plat = p.create_publisher(Odometry, "/uav_landing/platform_state", COMMAND_QOS)
        self.input = p.create_publisher(TwistStamped, "/uav_landing/platform_input", COMMAND_QOS)
        self.t = 10.0

    def step(self):
        """Advance sim time one control period and publish the estimates stamped then."""
        self.t += self.dt
        msg = Clock()
        self.set_stamp(msg.clock, self.t)
        self.clock.publish(msg)
        self.quad.publish(self.odom(self.t, self.x_q))
        s, i = self.platform_msgs(self.t, self.x_m, self.u_m)
        self.plat.publish(s)
        self.input.publish(i)


@pytest.mark.slow
@pytest.mark.parametrize("sig", SIGNALS)
def test_nmpc_controller_stops_cleanly_mid_flight_solving_in_its_tick(graph, sig):
    name = f"nmpc_flying_{sig.name.lower()}"
    # solve_in_background false: each tick solves before it returns, as in a lockstep flight
    graph.start("nmpc_controller", *SIM_TIME, *NO_JIT, "-p", "solve_in_background:=false", name=name)
    graph.spinning([name], timeout_s=30.0)
    est = Estimates(graph)
    status = []
    graph.probe.create_subscription(String, "/uav_landing/status", lambda m: status.append(m.data), COMMAND_QOS)
    start = graph.probe.create_client(Trigger, f"/{name}/start")
    assert graph.spin_until(lambda: est.clock.get_subscription_count() and est.quad.get_subscription_count()
                            and est.plat.get_subscription_count() and est.input.get_subscription_count()
                            and start.service_is_ready(), 10.0)
    for _ in range(3):
        est.step()
        graph.spin_until(lambda: False, 0.05)
    future = start.call_async(Trigger.Request())
    assert graph.spin_until(future.done, 10.0) and future.result().success, future.result()

    def feed():  # sim time runs ahead of the solves: the node is always in one
        est.step()
        graph.executor.spin_once(timeout_sec=0.0)
    assert graph.spin_until(lambda: feed() or (status and status[-1] in FLYING), 10.0), status[-5:]
    for _ in range(20):
        feed()
        time.sleep(0.01)
    assert_clean(graph.stop(sig, while_waiting=feed))


@pytest.mark.slow
@pytest.mark.parametrize("sig", SIGNALS)
def test_nmpc_controller_stops_cleanly_while_building_its_solvers(graph, sig):
    # K_max 30: 8 s or so of building (2-3 s at the shipped 16), so the stop surely comes in the
    # middle of it, however late the probe discovers the node.
    name = f"nmpc_building_{sig.name.lower()}"
    graph.start("nmpc_controller", *SIM_TIME, *NO_JIT, "-p", "mpc.horizon.K_max:=30", "-p", "mpc.horizon.K_init:=30",
                name=name)
    graph.in_graph([name], timeout_s=30.0)  # the node is created first, then it builds
    results = graph.stop(sig)
    assert_clean(results)
    assert "still being built" in results[name][2]  # the stop did not wait for the build
