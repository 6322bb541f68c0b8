"""Schema-declared ROS parameters: descriptors say unit and range; bad changes are refused with the schema's reason."""


import os
import signal
import threading
import time
from types import SimpleNamespace

import pytest
import rclpy
from rcl_interfaces.msg import ParameterType
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time
from rosgraph_msgs.msg import Clock

from uav_landing.nodes.common import (COMMAND_QOS, SENSOR_QOS, ClockWait, ThrottledWarner, declare_from_schema,
                                      read_params, spin_node)
from uav_landing.params import HorizonParams, MarkerParams, ParameterError, read_ros_yaml
from rclpy.qos import ReliabilityPolicy

from conftest import CONFIG

MARKER = {"dictionary": "DICT_4X4_50", "id": 0, "size_m": 0.3}


@pytest.fixture
def node(context):
    n = Node("schema_probe", context=context)
    yield n
    n.destroy_node()


def test_descriptors_carry_type_range_and_description(node):
    declare_from_schema(node, MarkerParams, "marker.", MARKER, read_only={"marker.dictionary"})
    size = node.describe_parameter("marker.size_m")
    assert size.type == ParameterType.PARAMETER_DOUBLE
    assert "[m]" in size.description and "marker" in size.description
    assert (size.floating_point_range[0].from_value, size.floating_point_range[0].to_value) == (0.02, 2.0)
    ident = node.describe_parameter("marker.id")
    assert ident.type == ParameterType.PARAMETER_INTEGER
    assert (ident.integer_range[0].from_value, ident.integer_range[0].to_value) == (0, 1023)
    dictionary = node.describe_parameter("marker.dictionary")
    assert dictionary.read_only and "DICT_4X4_50" in dictionary.additional_constraints
    assert not size.read_only


def test_defaults_come_from_the_shipped_yaml_and_read_back_typed(node):
    values = read_ros_yaml(CONFIG / "ardrone_pioneer.yaml", node="nmpc_controller")
    got = declare_from_schema(node, MarkerParams, "marker.", values["model"]["platform"]["marker"])
    assert got == MarkerParams("DICT_4X4_50", 0, 0.3)


def test_out_of_range_set_is_refused_and_leaves_the_value(node):
    declare_from_schema(node, MarkerParams, "marker.", MARKER)
    [result] = node.set_parameters([Parameter("marker.size_m", value=5.0)])
    assert not result.successful and "marker.size_m" in result.reason
    [result] = node.set_parameters([Parameter("marker.dictionary", value="DICT_BOGUS")])
    assert not result.successful
    assert "'marker.dictionary'" in result.reason and "is not one of" in result.reason
    assert read_params(node, MarkerParams, "marker.") == MarkerParams("DICT_4X4_50", 0, 0.3)


def test_cross_checks_of_the_schema_refuse_a_change(node):
    declare_from_schema(node, HorizonParams, "mpc.horizon.", {"K_max": 10, "K_init": 10, "search_radius": 1,
                                                             "touchdown_hold_s": 0.0})
    [result] = node.set_parameters([Parameter("mpc.horizon.K_max", value=8)])
    assert not result.successful and "K_init" in result.reason and "exceeds" in result.reason
    assert node.get_parameter("mpc.horizon.K_max").value == 10


def test_valid_set_is_accepted_and_read_back_typed(node):
    declare_from_schema(node, MarkerParams, "marker.", MARKER)
    results = node.set_parameters([Parameter("marker.size_m", value=0.25), Parameter("marker.id", value=7)])
    assert all(r.successful for r in results)
    assert read_params(node, MarkerParams, "marker.") == MarkerParams("DICT_4X4_50", 7, 0.25)


def test_read_only_parameter_cannot_change(node):
    declare_from_schema(node, MarkerParams, "marker.", MARKER, read_only={"marker"})
    [result] = node.set_parameters([Parameter("marker.size_m", value=0.25)])
    assert not result.successful and "read-only" in result.reason


def test_missing_value_stops_start_up_with_its_name(node):
    with pytest.raises(ParameterError, match="marker.size_m': missing"):
        declare_from_schema(node, MarkerParams, "marker.", {"dictionary": "DICT_4X4_50", "id": 0})


def test_overrides_win_over_defaults(context):
    n = Node("schema_probe_override", context=context,
             parameter_overrides=[Parameter("marker.size_m", value=0.5)])
    try:
        assert declare_from_schema(n, MarkerParams, "marker.", MARKER).size_m == 0.5
    finally:
        n.destroy_node()


def test_override_refused_by_rclpy_stops_start_up_with_its_name(context):
    n = Node("schema_probe_bad", context=context, parameter_overrides=[Parameter("marker.size_m", value=5.0)])
    try:
        with pytest.raises(ParameterError, match="marker.size_m.*out of range"):
            declare_from_schema(n, MarkerParams, "marker.", MARKER)
    finally:
        n.destroy_node()


def test_array_elements_are_checked_by_the_schema(node):
    from uav_landing.params import PlantMismatch

    values = {"mass_scale": 1.0, "inertia_scale": 1, "drag_scale": 1.0, "gain_scale": [1, 1, 1, 1, 1, 1]}
    got = declare_from_schema(node, PlantMismatch, "sim.mismatch.", values)
    assert got.gain_scale == (1.0,) * 6 and got.inertia_scale == 1.0
    [result] = node.set_parameters([Parameter("sim.mismatch.gain_scale", value=[1.0, 1.0, 1.0, 1.0, 1.0, 9.0])])
    assert not result.successful and "gain_scale" in result.reason
    [result] = node.set_parameters([Parameter("sim.mismatch.gain_scale", value=[1.0, 1.0])])
    assert not result.successful and "expected 6 values" in result.reason


def test_qos_profiles():
    assert SENSOR_QOS.reliability == ReliabilityPolicy.BEST_EFFORT and SENSOR_QOS.depth == 5
    assert COMMAND_QOS.reliability == ReliabilityPolicy.RELIABLE and COMMAND_QOS.depth == 10


def test_throttled_warner_counts_what_it_suppresses():
    now = [0.0]
    logged = []
    w = ThrottledWarner(logged.append, period_s=2.0, clock=lambda: now[0])
    assert w.warn("nan", "bad command")
    now[0] = 0.5
    assert not w.warn("nan", "bad command")
    assert w.warn("other", "bad image")  # keys are throttled independently
    now[0] = 1.0
    assert not w.warn("nan", "bad command")
    now[0] = 2.5
    assert w.warn("nan", "bad command")
    assert logged == ["bad command", "bad image", "bad command (2 more suppressed in the last 2.5 s)"]
    assert w.total == {"nan": 4, "other": 1}


def test_spin_node_returns_on_interrupt_and_shuts_down():
    created = []

    def factory():
        n = Node("spin_probe")
        created.append(n)

        def stop():
            raise KeyboardInterrupt

        n.create_timer(0.01, stop)
        return n

    assert spin_node(factory, args=[]) == 0
    assert not rclpy.ok()


def test_spin_node_reports_refused_parameters(capsys):
    def factory():
        raise ParameterError("invalid parameters:\n  parameter 'x': missing")

    assert spin_node(factory, args=[]) == 1
    assert "parameter 'x': missing" in capsys.readouterr().err
    assert not rclpy.ok()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_spin_node_stops_on_a_signal_after_the_running_callback(sig):
    """The signal is a request: the callback that runs when it comes finishes (its publish after
    the signal included), then the node is destroyed and rclpy shut down; the handlers are put back."""
    before = signal.getsignal(sig)
    seen = []

    def factory():
        n = Node("signal_probe")
        pub = n.create_publisher(Clock, "signal_probe/out", 10)

        def busy():
            if not seen:
                seen.append(threading.current_thread().name)
                os.kill(os.getpid(), sig)
                time.sleep(0.2)  # still in the callback when the main thread has the signal
                pub.publish(Clock())
                seen.append("published")

        n.create_timer(0.01, busy)
        return n

    t0 = time.monotonic()
    assert spin_node(factory, args=[]) == 0
    assert time.monotonic() - t0 < 5.0
    assert seen == ["node", "published"]  # in the node's thread, not the main one
    assert not rclpy.ok()
    assert signal.getsignal(sig) is before


def test_clock_wait_is_quiet_until_the_sim_clock_runs(context):
    node = Node("clock_wait_probe", context=context, parameter_overrides=[Parameter("use_sim_time", value=True)])
    probe = Node("clock_wait_source", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(probe)
    told = []
    # the node's clock, a logger that keeps what it is told
    wait = ClockWait(SimpleNamespace(get_clock=node.get_clock, get_logger=lambda: SimpleNamespace(info=told.append)))
    wall_node = Node("clock_wait_wall", context=context)
    on_wall = ClockWait(wall_node)
    try:
        assert wait.waiting() and wait.waiting() and len(told) == 1 and "waiting for /clock" in told[0]
        assert not on_wall.waiting()  # use_sim_time false: the wall clock always runs
        pub = probe.create_publisher(Clock, "/clock", 10)
        end = time.monotonic() + 5.0
        while time.monotonic() < end and node.get_clock().now().nanoseconds == 0:
            pub.publish(Clock(clock=Time(seconds=3).to_msg()))
            executor.spin_once(timeout_sec=0.02)
        assert node.get_clock().now().nanoseconds > 0
        assert not wait.waiting() and len(told) == 1
    finally:
        executor.shutdown()
        for n in (node, probe, wall_node):
            n.destroy_node()
