"""Fuzz every subscribed topic of every node: the ROS-free cores, then the node callbacks.

Property-based (hypothesis, derandomized: CI is reproducible). The messages come from
uav_landing/fuzz.py's generators (shared with benchmarks/soak.py), their choices drawn by
hypothesis so that a failure shrinks to a small example. Each node is built in-process on wall
time (nmpc_controller with mpc.solver.jit false, no compiler), its publishers wrapped; its
subscription callbacks (and its timers' callbacks, the outputs) are called directly. Asserted: no
exception escapes a callback, every published message is finite, every cmd_vel is within +-1,
and the node still takes a valid message afterwards.
"""

import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from rclpy.parameter import Parameter

from uav_landing import fuzz

FAST = settings(deadline=None, derandomize=True, database=None, max_examples=60,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                       HealthCheck.data_too_large])
CORE = settings(FAST, max_examples=300)


class HypothesisSource:
    """A fuzz.Source whose choices hypothesis draws (and shrinks)."""

    def __init__(self, data):
        self.data = data

    def index(self, n):
        return self.data.draw(st.integers(0, n - 1)) if n > 1 else 0

    def chance(self, p):
        return self.data.draw(st.integers(0, 999)) < p * 1000

    def uniform(self, lo, hi):
        return self.data.draw(st.floats(lo, hi, allow_nan=False, allow_infinity=False))


def nasty_floats():
    return st.sampled_from(fuzz.NASTY_FLOATS) | st.floats(allow_nan=True, allow_infinity=True)


# -- the ROS-free cores --------------------------------------------------------------------------
@CORE
@given(st.lists(nasty_floats(), min_size=0, max_size=6))
def test_guards_never_raise_and_judge_what_they_pass(v):
    from uav_landing.estimation import guards

    n = guards.safe_norm(v)
    assert n >= 0.0 or math.isnan(n)
    for check in (guards.rate_reason, guards.accel_reason, guards.speed_reason, guards.position_reason,
                  guards.angle_reason):
        reason = check(v)
        if reason is None:
            assert all(math.isfinite(x) for x in v)
    q = guards.unit_quaternion(v)
    if not isinstance(q, str):
        assert len(v) == 4 and np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1.0) < 1e-9
    k = int(math.isqrt(len(v)))
    if k:
        C = np.asarray(v[:k * k], dtype=float).reshape(k, k)
        if guards.covariance_reason(C) is None:
            assert np.all(np.isfinite(C)) and np.all(np.diag(C) >= 0.0)


@CORE
@given(nasty_floats(), nasty_floats(), nasty_floats())
def test_stamp_reason_never_raises(t, now, ahead):
    from uav_landing.estimation.guards import stamp_reason

    if stamp_reason(t, now, ahead) is None:
        assert math.isfinite(t) and t > 0.0


@CORE
@given(st.data())
def test_message_conversions(data):
    from uav_landing.nodes.common import rotation_of, stamp_s
    from uav_landing.nodes.marker_detector import camera_info_intrinsics
    from uav_landing.nodes.nmpc_controller import platform_input_of, platform_state_of, quad_state_of
    from uav_landing.perception import image_from_buffer

    src, now = HypothesisSource(data), 1.7e9
    odom = fuzz.fuzzed("uav_landing/quad_state", src, now)
    R = rotation_of(odom.pose.pose.orientation)
    assert isinstance(R, str) or (np.all(np.isfinite(R)) and np.allclose(R @ R.T, np.eye(3), atol=1e-9))
    assert isinstance(stamp_s(odom.header.stamp), float)
    for conv, msg in ((quad_state_of, odom), (platform_state_of, fuzz.fuzzed("uav_landing/platform_state", src, now)),
                      (platform_input_of, fuzz.fuzzed("uav_landing/platform_input", src, now))):
        value = conv(msg)
        assert isinstance(value, str) or np.all(np.isfinite(value))
    intrinsics = camera_info_intrinsics(fuzz.fuzzed("ardrone/front/camera_info", src, now))
    if not isinstance(intrinsics, str):
        K, D, _ = intrinsics
        assert np.all(np.isfinite(K)) and np.all(np.isfinite(D)) and K[0, 0] > 0 and K[1, 1] > 0
    img = fuzz.fuzzed("ardrone/front/image_raw", src, now)
    image, reason = image_from_buffer(img.data, img.width, img.height, img.encoding, img.step)
    assert (image is None) == (reason is not None)


@CORE
@given(st.lists(st.tuples(*[nasty_floats()] * 4), max_size=5), st.lists(st.sampled_from(fuzz.STATUS_STRINGS), max_size=5))
def test_supervisor_and_cmd_vel_within_bounds(commands, statuses):
    from uav_landing.drivers.ardrone import command_to_cmd_vel
    from uav_landing.drivers.params import BridgeParams
    from uav_landing.drivers.supervisor import Supervisor
    from uav_landing.params import config_dir, load_group

    params = load_group(BridgeParams, config_dir() / "ardrone_pioneer.yaml", "bridge", "driver_bridge")
    sup = Supervisor.from_params(params, clock=time.monotonic)
    for u, s in zip(commands, statuses + ["APPROACH"] * len(commands)):
        sup.status(s)
        if all(math.isfinite(x) for x in u):
            d = sup.command(u)
        else:
            with pytest.raises(ValueError):
                sup.command(u)
            d = sup.update()
        linear, angular = command_to_cmd_vel(d.u_q, params.limits)
        assert all(abs(x) <= 1.0 for x in (*linear, *angular)), (u, linear, angular)
    for u in commands:  # the conversion alone: finite in, within bounds out
        if all(math.isfinite(x) for x in u):
            linear, angular = command_to_cmd_vel(u, params.limits)
            assert all(abs(x) <= 1.0 for x in (*linear, *angular)), (u, linear, angular)


# -- the nodes -----------------------------------------------------------------------------------
class Harness:
    """A node whose subscriptions' callbacks are called directly, its publishers recorded."""

    def __init__(self, node):
        self.node = node
        self.callbacks = {sub.topic_name.lstrip("/"): sub.callback for sub in node.subscriptions}
        self.timers = [t.callback for t in node.timers]
        self.out = []
        for pub in node.publishers:
            if pub.topic_name in ("/rosout", "/parameter_events"):
                continue
            pub.publish = lambda msg, topic=pub.topic_name.lstrip("/"): self.out.append((topic, msg))

    def now(self):
        return self.node.get_clock().now().nanoseconds * 1e-9

    def deliver(self, topic, msg):
        self.callbacks[topic](msg)

    def tick(self):
        for timer in self.timers:
            timer()

    def check(self):
        """Every output finite, every cmd_vel within +-1; the outputs are cleared."""
        out, self.out = self.out, []
        for topic, msg in out:
            if topic == "uav_landing/marker_debug":
                continue
            bad = list(fuzz.nonfinite_fields(msg))
            assert not bad, f"{topic} published non-finite {bad}: {msg}"
            if topic == "ardrone/cmd_vel":
                assert not fuzz.cmd_vel_beyond(msg), f"cmd_vel beyond +-1: {msg}"
        return out


def fuzz_node(harness, data, topics):
    """A short burst of fuzzed messages on the node's topics, interleaved with its timers."""
    src = HypothesisSource(data)
    for _ in range(data.draw(st.integers(1, 6))):
        topic = data.draw(st.sampled_from(topics))
        harness.deliver(topic, fuzz.fuzzed(topic, src, harness.now()))
        if data.draw(st.booleans()):
            harness.tick()
        harness.check()


@pytest.fixture
def make(context):
    nodes = []

    def build(factory, **params):
        node = factory(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        nodes.append(node)
        return Harness(node)

    yield build
    for node in nodes:
        node.destroy_node()


def test_every_node_subscribes_to_the_fuzzed_topics(make):
    from uav_landing.nodes.driver_bridge import DriverBridge
    from uav_landing.nodes.marker_detector import MarkerDetectorNode
    from uav_landing.nodes.platform_estimator import PlatformEstimatorNode
    from uav_landing.nodes.quad_estimator import QuadEstimatorNode

    for name, factory in (("quad_estimator", QuadEstimatorNode), ("platform_estimator", PlatformEstimatorNode),
                          ("marker_detector", MarkerDetectorNode), ("driver_bridge", DriverBridge)):
        h = make(factory)
        assert set(h.callbacks) == set(fuzz.SUBSCRIBED[name]), name


@pytest.fixture
def quad(make):
    from uav_landing.nodes.quad_estimator import QuadEstimatorNode

    return make(QuadEstimatorNode)


@FAST
@given(data=st.data())
def test_quad_estimator(quad, data):
    fuzz_node(quad, data, fuzz.SUBSCRIBED["quad_estimator"])
    # still alive: a valid IMU message (twice: the first may only start the filter) gives a finite quad_state
    for _ in range(2):
        quad.deliver("ardrone/imu", fuzz.valid("ardrone/imu", quad.now()))
    quad.deliver("ardrone/altitude", fuzz.valid("ardrone/altitude", quad.now()))
    quad.tick()
    out = quad.check()
    assert quad.node.ukf is not None
    assert any(t == "uav_landing/quad_state" for t, _ in out), "no quad_state after a valid IMU message"


@pytest.fixture
def platform(make):
    from uav_landing.nodes.platform_estimator import PlatformEstimatorNode

    return make(PlatformEstimatorNode)


@FAST
@given(data=st.data())
def test_platform_estimator(platform, data):
    fuzz_node(platform, data, fuzz.SUBSCRIBED["platform_estimator"])
    t = platform.now()
    platform.deliver("uav_landing/quad_state", fuzz.valid("uav_landing/quad_state", t))
    platform.deliver("uav_landing/marker_pose_cov", fuzz.valid("uav_landing/marker_pose_cov", t))
    platform.tick()
    platform.check()
    # still alive: the valid quad state was buffered (found at its own stamp)
    assert platform.node._quad.at(t, 0.1) is not None


@pytest.fixture
def bridge(make):
    return make(__import__("uav_landing.nodes.driver_bridge", fromlist=["DriverBridge"]).DriverBridge)


@FAST
@given(data=st.data())
def test_driver_bridge(bridge, data):
    fuzz_node(bridge, data, fuzz.SUBSCRIBED["driver_bridge"])
    bridge.deliver("uav_landing/status", fuzz.valid("uav_landing/status", bridge.now()))
    bridge.deliver("uav_landing/command", fuzz.valid("uav_landing/command", bridge.now()))
    bridge.tick()
    out = bridge.check()
    assert any(t == "ardrone/cmd_vel" for t, _ in out), "no cmd_vel after a valid command"


@pytest.fixture
def detector(make):
    from uav_landing.nodes.marker_detector import MarkerDetectorNode

    return make(MarkerDetectorNode)


@FAST
@given(data=st.data())
def test_marker_detector(detector, data):
    fuzz_node(detector, data, fuzz.SUBSCRIBED["marker_detector"])
    detector.deliver("ardrone/front/camera_info", fuzz.valid("ardrone/front/camera_info", detector.now()))
    frames = detector.node.frames
    detector.deliver("ardrone/front/image_raw", fuzz.valid("ardrone/front/image_raw", detector.now()))
    detector.tick()
    detector.check()
    assert detector.node.frames == frames + 1
    assert detector.node._camera_info is not None


@pytest.fixture
def nmpc(make):
    from uav_landing.nodes.nmpc_controller import NmpcControllerNode

    return make(NmpcControllerNode, **{"mpc.solver.jit": False, "solve_in_background": False})


@settings(FAST, max_examples=40)
@given(data=st.data())
def test_nmpc_controller(nmpc, data):
    fuzz_node(nmpc, data, fuzz.SUBSCRIBED["nmpc_controller"])
    t = nmpc.now()
    for topic in fuzz.SUBSCRIBED["nmpc_controller"]:
        nmpc.deliver(topic, fuzz.valid(topic, t))
    nmpc.tick()
    nmpc.check()
    assert all(s in nmpc.node.est and nmpc.node.est[s][0] >= t - 1e-6 for s in nmpc.node.est)
    assert set(nmpc.node.est) == {"quad_state", "platform_state", "platform_input"}


@pytest.fixture
def plant(make):
    from uav_landing.nodes.sim_plant import SimPlant

    return make(SimPlant)


@settings(FAST, max_examples=40)
@given(data=st.data())
def test_sim_plant(plant, data):
    topics = tuple(t for t in fuzz.SUBSCRIBED["sim_plant"] if t in plant.callbacks)
    fuzz_node(plant, data, topics)
    plant.deliver("ardrone/cmd_vel", fuzz.valid("ardrone/cmd_vel", plant.now()))
    plant.tick()
    plant.check()
