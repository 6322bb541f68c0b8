"""A namespace moves the whole graph: nodes started with ``-r __ns:=/drone1`` name their topics under /drone1.

sim_plant, quad_estimator and flight_recorder run as processes in /drone1 (the test run's DDS
domain, conftest); /clock and /diagnostics stay where they are, one per system.
"""

import signal

import pytest
from nav_msgs.msg import Odometry

from test_clean_stop import SIM_TIME, Graph, assert_clean
from uav_landing.bag import bag_info
from uav_landing.nodes.common import SENSOR_QOS

NS = ["-r", "__ns:=/drone1"]


@pytest.fixture
def graph(context, tmp_path):
    g = Graph(context, tmp_path)
    yield g
    g.close()


@pytest.mark.slow
def test_sim_plant_quad_estimator_and_recorder_in_a_namespace(graph, tmp_path):
    # relative names in sim_plant's topic parameters resolve in its namespace too: the plant waits
    # for quad_estimator's /drone1/ardrone/imu and /clock readers, and listens to /drone1's ticks
    graph.start("sim_plant", *NS, "-p", "start_when_subscribed:=['ardrone/imu:1', '/clock:1']",
                "-p", "lockstep:=true", "-p", "lockstep_tick_topic:=uav_landing/bridge_tick",
                "-p", "render_camera:=false")
    graph.start("quad_estimator", *NS, *SIM_TIME)
    bag = tmp_path / "bag"
    graph.start("flight_recorder", *NS, *SIM_TIME, "-p", f"output_dir:={bag}",
                "-p", "topics:=[ardrone/imu, uav_landing/quad_state, /clock]")
    states = []
    graph.probe.create_subscription(Odometry, "/drone1/uav_landing/quad_state", states.append, SENSOR_QOS)
    assert graph.spin_until(lambda: graph.alive() and len(states) >= 5, 30.0)
    # the recorder's reader too (the probe's is the other), then a few more states for it to record
    assert graph.spin_until(lambda: graph.probe.count_subscribers("/drone1/uav_landing/quad_state") >= 2, 10.0)
    n = len(states)
    assert graph.spin_until(lambda: len(states) >= n + 75, 10.0)  # 1.5 s: discovery on a loaded machine

    nodes = set(graph.probe.get_node_names_and_namespaces())
    assert {("sim_plant", "/drone1"), ("quad_estimator", "/drone1"), ("flight_recorder", "/drone1")} <= nodes
    topics = {name for name, _ in graph.probe.get_topic_names_and_types()}
    moved = {"/drone1/ardrone/imu", "/drone1/ardrone/altitude", "/drone1/ardrone/velocity", "/drone1/ardrone/cmd_vel",
             "/drone1/sim/outcome", "/drone1/sim/quad_state", "/drone1/pioneer/odom",
             "/drone1/uav_landing/bridge_tick", "/drone1/uav_landing/quad_state",
             "/drone1/uav_landing/command_applied"}
    assert moved <= topics, sorted(moved - topics)
    assert {"/clock", "/diagnostics"} <= topics
    assert not {t for t in topics if t.startswith(("/ardrone", "/sim", "/pioneer", "/uav_landing"))}
    # quad_estimator's output, stamped on the plant's clock
    assert states[-1].header.stamp.sec > 0 or states[-1].header.stamp.nanosec > 0

    assert_clean(graph.stop(signal.SIGINT))
    # the recorder subscribed by the relative names and recorded the resolved ones
    info = bag_info(bag)
    assert set(info["topics"]) == {"/drone1/ardrone/imu", "/drone1/uav_landing/quad_state", "/clock"}
    assert info["topics"]["/drone1/ardrone/imu"]["count"] > 0
    assert info["topics"]["/drone1/uav_landing/quad_state"]["count"] > 0
