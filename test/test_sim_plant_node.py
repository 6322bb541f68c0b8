"""sim_plant in-process: /clock, sensors, cmd_vel signs through the driver convention, reset, lockstep, outcome."""

import copy
import json
import math
import time

import numpy as np
import pytest
import rclpy
import yaml
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import CameraInfo, Image, Imu
from std_msgs.msg import Empty, String

from uav_landing.bag.topics import GRAPH_TOPICS, SIM_PLANT_TOPICS
from uav_landing.nodes.common import COMMAND_QOS, SENSOR_QOS
from uav_landing.nodes.sim_plant import SimPlant

FLAT = {
    "name": "test", "duration_s": 20.0, "seed": 0,
    "ground": {"slope_deg": 0.0, "slope_heading_deg": 0.0},
    "platform": {"size_m": [1.0, 0.7], "tilt_deg": 0.0, "tilt_axis": "pitch", "offset_m": [0.0, 0.0, 0.45],
                 "marker": {"dictionary": "DICT_4X4_50", "id": 0, "size_m": 0.3}},
    "robot": {"trajectory": [{"v_mps": 0.0, "omega_radps": 0.0, "duration_s": 1.0}]},
    "quad": {"start_relative_m": [0.0, 0.0, 3.0], "start_velocity_mps": [0.0, 0.0, 0.0], "start_yaw_deg": 0.0},
    "disturbances": {"wind_mps": [0.0, 0.0, 0.0], "sensor_noise": "none"},
}

from conftest import ProbeRig


def scenario_file(tmp_path, **quad):
    doc = copy.deepcopy(FLAT)
    doc["quad"].update(quad)
    path = tmp_path / f"scenario_{len(list(tmp_path.glob('scenario_*.yaml')))}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return str(path)


class Rig(ProbeRig):
    def __init__(self, context, overrides):
        self.sim = SimPlant(context=context, parameter_overrides=overrides)
        self.probe = Node("sim_probe", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.sim)
        self.executor.add_node(self.probe)
        self.got = {k: [] for k in ("clock", "imu", "quad", "outcome", "image", "info")}
        p = self.probe
        for kind, topic, qos in ((Clock, "/clock", COMMAND_QOS), (Imu, "/ardrone/imu", SENSOR_QOS),
                                 (Odometry, "/sim/quad_state", SENSOR_QOS), (String, "/sim/outcome", COMMAND_QOS),
                                 (Image, "/ardrone/front/image_raw", SENSOR_QOS),
                                 (CameraInfo, "/ardrone/front/camera_info", SENSOR_QOS)):
            key = {"/clock": "clock", "/ardrone/imu": "imu", "/sim/quad_state": "quad", "/sim/outcome": "outcome",
                   "/ardrone/front/image_raw": "image", "/ardrone/front/camera_info": "info"}[topic]
            p.create_subscription(kind, topic, self.got[key].append, qos)
        self.cmd_pub = p.create_publisher(Twist, "/ardrone/cmd_vel", COMMAND_QOS)
        self.reset_pub = p.create_publisher(Empty, "/ardrone/reset", COMMAND_QOS)

    def connected(self):
        return self.spin_until(lambda: self.cmd_pub.get_subscription_count() > 0
                               and self.reset_pub.get_subscription_count() > 0
                               and self.sim.clock_pub.get_subscription_count() > 0
                               and self.sim.quad_pub.get_subscription_count() > 0
                               and self.sim.imu_pub.get_subscription_count() > 0)

    def cmd(self, x=0.0, z=0.0):
        msg = Twist()
        msg.linear.x, msg.linear.z = x, z
        self.cmd_pub.publish(msg)



@pytest.fixture
def make_rig(tmp_path):
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    rigs = []

    def make(render=False, **params):
        if "scenario" not in params:
            params["scenario"] = scenario_file(tmp_path)
        params["render_camera"] = render
        rig = Rig(ctx, [Parameter(k, value=v) for k, v in params.items()])
        rigs.append(rig)
        return rig

    yield make
    for rig in rigs:
        rig.close()
    rclpy.shutdown(context=ctx)


def t_of(msg):
    s = msg.clock if isinstance(msg, Clock) else msg.header.stamp
    return s.sec + s.nanosec * 1e-9


def test_clock_advances_and_imu_reads_level_hover(make_rig):
    rig = make_rig(real_time_factor=1.0)
    assert rig.connected()
    rig.got["clock"].clear()
    rig.got["imu"].clear()
    t0 = time.monotonic()
    rig.spin_until(lambda: False, 1.0)
    wall = time.monotonic() - t0
    clocks = [t_of(m) for m in rig.got["clock"]]
    assert np.all(np.diff(clocks) > 0)
    advanced = clocks[-1] - clocks[0]
    assert 0.5 * wall < advanced < 1.2 * wall  # about real time
    imu = rig.got["imu"]
    # 100 Hz of sim time: the stamps lie on its 10 ms grid, and some come 10 ms apart. (Counting
    # them would test delivery: best effort drops some on a busy machine, 57 a second once in CI.)
    steps = np.diff([t_of(m) for m in imu]) / 0.01
    assert len(imu) > 10 and np.all(steps > 0.5)
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-3)
    assert steps.min() == pytest.approx(1.0, abs=1e-3)
    f = np.array([[m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z] for m in imu])
    assert f.mean(axis=0) == pytest.approx([0.0, 0.0, 9.81], abs=0.02)
    assert imu[0].header.frame_id == "ardrone_base_link"


def test_forward_cmd_vel_pitches_nose_down_and_accelerates_forward(make_rig):
    rig = make_rig(real_time_factor=0.0)
    assert rig.connected()
    rig.cmd(x=0.5)
    assert rig.spin_until(lambda: rig.got["quad"] and t_of(rig.got["quad"][-1]) > 1.5)
    last = rig.got["quad"][-1]
    q = last.pose.pose.orientation
    roll, pitch, _ = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_euler("xyz")
    # FLU/ENU: nose down = positive rotation about body y; x_q[7] = theta > 0
    assert rig.sim.plant.x_q[7] == pytest.approx(0.5 * 0.35, abs=0.03)
    assert pitch > 0.1
    assert rig.sim.plant.x_q[3] > 0.5  # world vx: forward (the drone faces +x)
    assert last.twist.twist.linear.x > 0.5  # body frame forward speed
    assert last.pose.pose.position.x > 0.3


def test_reset_cuts_the_motors_and_the_drone_falls(make_rig):
    rig = make_rig(real_time_factor=0.0)
    assert rig.connected()
    z0 = rig.sim.plant.x_q[2]
    rig.reset_pub.publish(Empty())
    assert rig.spin_until(lambda: rig.sim.motors_cut and rig.got["quad"] and t_of(rig.got["quad"][-1]) > 0.8)
    assert not rig.sim.plant.motors_on
    assert rig.got["quad"][-1].pose.pose.position.z < z0 - 0.5
    assert rig.sim.plant.x_q[5] < -2.0


def test_lockstep_advances_exactly_one_period_per_command(make_rig):
    rig = make_rig(lockstep=True, hold_until_command=False)
    assert rig.connected()
    dt = rig.sim.plant.model_params.dt
    rig.spin_until(lambda: False, 0.2)
    assert rig.sim.plant.t == 0.0  # no command, no time
    for k in range(1, 4):
        rig.cmd()
        assert rig.spin_until(lambda: rig.sim.plant.t > (k - 0.5) * dt)
        rig.spin_until(lambda: False, 0.1)
        assert rig.sim.plant.t == pytest.approx(k * dt)
        assert t_of(rig.got["clock"][-1]) == pytest.approx(k * dt)


def test_hold_keeps_station_on_the_moving_robot_until_a_real_command_then_lockstep(make_rig, tmp_path):
    doc = copy.deepcopy(FLAT)
    doc["robot"]["trajectory"] = [{"v_mps": 0.5, "omega_radps": 0.0, "duration_s": 1.0}]
    doc["quad"].update(start_relative_m=[-1.5, 0.0, 0.3], start_velocity_mps=[0.5, 0.0, 0.0])
    path = tmp_path / "moving.yaml"
    path.write_text(yaml.safe_dump(doc))
    rig = make_rig(lockstep=True, scenario=str(path))
    assert rig.connected()
    plant = rig.sim.plant
    rig.cmd()  # hover: still held
    assert rig.spin_until(lambda: plant.t > 0.5)  # time runs while held, also in lockstep
    P_p, _ = plant.platform_pose()
    assert plant.x_m[0] == pytest.approx(0.5 * plant.t, abs=1e-6)  # the robot drives
    assert plant.x_q[0:3] - P_p == pytest.approx([-1.5, 0.0, 0.3], abs=1e-9)  # the drone keeps station
    assert plant.x_q[3] == pytest.approx(0.5, abs=1e-6)  # flying with it
    assert plant.t_scenario == 0.0
    rig.cmd(x=0.2)  # released: the scenario starts, one period per command from the next boundary
    dt, h = plant.model_params.dt, plant.h
    assert rig.spin_until(lambda: plant.t_scenario > 0)
    rig.spin_until(lambda: False, 0.1)
    t_release = plant.i0 * h
    first = math.ceil(t_release / dt - 1e-9) * dt
    assert plant.t == pytest.approx(first if first > t_release + 1e-9 else first + dt)
    t1 = plant.t
    rig.cmd(x=0.2)
    assert rig.spin_until(lambda: plant.t > t1 + dt / 2)
    rig.spin_until(lambda: False, 0.1)
    assert plant.t == pytest.approx(t1 + dt)
    assert plant.x_q[7] > 0.0  # nose down: the command flies


def test_outcome_once_at_the_end_of_a_drop_onto_the_platform(make_rig, tmp_path):
    rig = make_rig(real_time_factor=0.0, scenario=scenario_file(tmp_path, start_relative_m=[0.0, 0.0, 0.2]))
    assert rig.connected()
    rig.reset_pub.publish(Empty())
    assert rig.spin_until(lambda: rig.got["outcome"])
    t_end = rig.sim.plant.t
    rig.spin_until(lambda: False, 0.3)
    assert len(rig.got["outcome"]) == 1
    assert rig.sim.plant.t == t_end  # stopped advancing
    out = json.loads(rig.got["outcome"][0].data)
    assert {"kind", "time", "reason", "start_time_s", "min_clearance_m", "position_error_m",
            "velocity_error_mps", "attitude_error_deg", "tilt_error_deg"} <= set(out)
    # a free fall of 0.125 m (0.2 m less the hull's c = 0.075) reaches about 1.5 m/s: too fast
    assert out["kind"] == "crashed" and "contact speed" in out["reason"], out
    assert out["velocity_error_mps"] == pytest.approx(math.sqrt(2 * 9.81 * 0.125), rel=0.1)
    assert out["time"] == pytest.approx(t_end - out["start_time_s"])
    assert out["start_time_s"] == pytest.approx(rig.sim.plant.i0 * rig.sim.plant.h)  # the reset released it


def test_camera_image_and_info(make_rig):
    rig = make_rig(render=True, real_time_factor=1.0)
    assert rig.connected()
    assert rig.spin_until(lambda: rig.got["image"] and rig.got["info"])
    img, info = rig.got["image"][-1], rig.got["info"][-1]
    assert (img.width, img.height, img.encoding, img.step) == (640, 360, "bgr8", 640 * 3)
    assert len(img.data) == 640 * 360 * 3
    assert img.header.frame_id == info.header.frame_id == "ardrone_base_frontcam"
    assert info.distortion_model == "plumb_bob" and list(info.d) == [0.0] * 5
    assert info.k[0] == pytest.approx(569.9) and info.k[5] == pytest.approx(135.9)
    assert info.p[0] == pytest.approx(569.9) and info.p[3] == 0.0


def test_non_finite_cmd_vel_is_dropped_and_land_descends_to_contact(make_rig, tmp_path):
    rig = make_rig(real_time_factor=0.0, scenario=scenario_file(tmp_path, start_relative_m=[0.0, 0.0, 0.4]))
    assert rig.connected()
    rig.cmd(x=float("nan"))
    assert rig.spin_until(lambda: rig.sim.warner.total.get("non-finite", 0) == 1)
    assert rig.sim.n_commands == 0
    land_pub = rig.probe.create_publisher(Empty, "/ardrone/land", COMMAND_QOS)
    assert rig.spin_until(lambda: land_pub.get_subscription_count() > 0)
    land_pub.publish(Empty())
    assert rig.spin_until(lambda: rig.got["outcome"], 5.0)
    out = json.loads(rig.got["outcome"][0].data)
    # 0.3 m/s onto the level platform; ardrone/land is the bridge's abort, so it is judged as one
    assert out["kind"] == "aborted" and out["surface"] == "platform" and out["landing_routine_time_s"] is not None, out
    assert rig.sim.motors_cut  # cut at contact (queued: the plant no longer steps)


def _tick_msg(t, x=0.0, frame="cmd_vel"):
    """driver_bridge's tick: the cmd_vel it sent (normalised pitch x), stamped with the tick's time."""
    msg = TwistStamped()
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(t), round((t - int(t)) * 1e9)
    msg.header.frame_id = frame
    msg.twist.linear.x = x
    return msg


def test_lockstep_on_the_controllers_ticks_flies_the_ticks_command(make_rig):
    """With lockstep_tick_topic the plant waits at each period's start for the controller's tick
    of that period (geometry_msgs/TwistStamped, as driver_bridge sends it) and flies the cmd_vel
    the tick carries: a cmd_vel on its own topic, which DDS may deliver before or after the tick,
    does not count, and a tick of an earlier period (a controller whose clock lags) does not
    release it."""
    rig = make_rig(lockstep=True, hold_until_command=False, lockstep_tick_topic="/uav_landing/bridge_tick",
                   real_time_factor=0.0)
    tick = rig.probe.create_publisher(TwistStamped, "/uav_landing/bridge_tick", COMMAND_QOS)
    assert rig.connected() and rig.spin_until(lambda: tick.get_subscription_count() > 0)
    plant, dt = rig.sim.plant, rig.sim.plant.model_params.dt
    theta_max = rig.sim.limits.euler_angle_max
    rig.spin_until(lambda: False, 0.2)
    assert plant.t == 0.0  # no tick, no time
    for k, (old, new) in enumerate([(0.0, 0.3), (0.3, 0.5), (0.5, -0.2)], start=1):
        rig.cmd(x=0.9)  # a cmd_vel that no tick carries
        rig.spin_until(lambda: False, 0.05)
        assert plant.t == pytest.approx((k - 1) * dt)  # commands alone do not move it
        if k > 1:
            tick.publish(_tick_msg((k - 2) * dt, old))  # the previous period's tick, late
            rig.spin_until(lambda: False, 0.1)
            assert plant.t == pytest.approx((k - 1) * dt)
        tick.publish(_tick_msg((k - 1) * dt, new))
        assert rig.spin_until(lambda: plant.t > (k - 0.5) * dt)
        rig.spin_until(lambda: False, 0.1)
        assert plant.t == pytest.approx(k * dt)  # one period per tick
        assert plant.u_applied[2] == pytest.approx(new * theta_max)
    assert rig.sim.n_cmd_vel == 3
    # a tick that also cut the motors cuts them at its period's start, whichever topic comes first
    tick.publish(_tick_msg(3 * dt, 0.0, frame="reset"))
    assert rig.spin_until(lambda: rig.sim.motors_cut)
    assert rig.spin_until(lambda: plant.motors_off_time is not None)
    assert plant.motors_off_time == pytest.approx(3 * dt, abs=plant.h + 1e-9)


def test_lockstep_hold_releases_at_the_tick_that_issued_the_first_command(make_rig):
    """Once ticks flow, the hold waits at each period's start too: the first command starts the
    scenario exactly at its period's start, however far the sim would otherwise have run on."""
    rig = make_rig(lockstep=True, hold_until_command=True, lockstep_tick_topic="/uav_landing/bridge_tick",
                   real_time_factor=0.0)
    tick = rig.probe.create_publisher(TwistStamped, "/uav_landing/bridge_tick", COMMAND_QOS)
    assert rig.connected() and rig.spin_until(lambda: tick.get_subscription_count() > 0)
    plant, n = rig.sim.plant, rig.sim.n_period
    tick.publish(_tick_msg(0.0))  # the controller is up: from the next period's start on, the hold waits
    assert rig.spin_until(lambda: rig.sim._waiting_tick and plant.i % n == 0 and plant.i > 0)
    i_wait = plant.i
    rig.spin_until(lambda: False, 0.2)
    assert plant.i == i_wait and rig.sim.holding  # waiting, not running on
    tick.publish(_tick_msg(plant.t))  # a hover tick: still held, on to the next period
    assert rig.spin_until(lambda: plant.i == i_wait + n and rig.sim._waiting_tick)
    assert rig.sim.holding
    i_wait = plant.i
    tick.publish(_tick_msg(plant.t, 0.3))  # the first real command, at the tick of t = i_wait h
    assert rig.spin_until(lambda: not rig.sim.holding)
    assert plant.i0 == i_wait and plant.t_scenario == 0.0
    tick.publish(_tick_msg(plant.t, 0.3))
    assert rig.spin_until(lambda: plant.i >= i_wait + n)
    assert plant.u_applied[2] == pytest.approx(0.3 * rig.sim.limits.euler_angle_max)

def test_start_waits_for_the_subscribers_asked_for_then_publishes_from_t_0(make_rig):
    # The probe's /ardrone/imu reader is one; the plant waits for a second, as the stack's plant
    # waits for its recorder, and nothing (not even /clock) goes out before it.
    rig = make_rig(real_time_factor=1.0, start_when_subscribed=["/ardrone/imu:2", "/clock:1"])
    assert rig.spin_until(lambda: rig.sim.imu_pub.get_subscription_count() == 1)
    rig.spin_until(lambda: False, 0.5)
    assert rig.got["clock"] == [] and rig.got["imu"] == []
    late = []
    rig.probe.create_subscription(Imu, "/ardrone/imu", late.append, SENSOR_QOS)
    assert rig.spin_until(lambda: len(rig.got["clock"]) > 5 and late)
    assert t_of(rig.got["clock"][0]) == 0.0  # reliable: the very first one
    assert t_of(late[0]) <= 0.02 and t_of(rig.got["imu"][0]) <= 0.02  # best effort may drop one


def test_publishes_exactly_the_topics_the_stack_waits_for(make_rig):
    # uav-landing-stack counts the graph's subscribers on SIM_PLANT_TOPICS to start the plant; a
    # topic the plant publishes but the table lacks would start without its readers.
    rig = make_rig()
    published = {(p.topic_name, f"{p.msg_type.__module__.split('.')[0]}/msg/{p.msg_type.__name__}")
                 for p in rig.sim.publishers if p.topic_name != "/rosout" and not p.topic_name.startswith("/parameter_events")}
    assert published == {(t, GRAPH_TOPICS[t]) for t in SIM_PLANT_TOPICS}


def test_start_runs_anyway_after_the_timeout_and_refuses_a_bad_entry(make_rig):
    rig = make_rig(real_time_factor=1.0, start_when_subscribed=["/ardrone/imu:5"], start_wait_timeout_s=0.3)
    t0 = time.monotonic()
    assert rig.spin_until(lambda: rig.got["clock"])
    assert time.monotonic() - t0 >= 0.25 and t_of(rig.got["clock"][0]) == 0.0
    for bad, why in ((["/ardrone/imu"], "not 'TOPIC:N'"), (["/ardrone/imu:two"], "not 'TOPIC:N'"),
                     (["/ardrone/cmd_vel:1"], "not a topic sim_plant publishes")):
        with pytest.raises(ValueError, match=why):
            make_rig(start_when_subscribed=bad)


# -- latencies and the wall clock ---------------------------------------------------------------


def _record(rig, kind, topic, qos, key):
    """Append (key, stamp or clock [s], the plant's time then) to rig.events as the probe receives them."""
    if not hasattr(rig, "events"):
        rig.events = []
    return rig.probe.create_subscription(kind, topic, lambda m: rig.events.append((key, t_of(m), rig.sim.plant.t)),
                                         qos)


def _published(rig, *names):
    """Log (publisher name, stamp or clock [s]) of every message the plant publishes on ``names``,
    in publish order. A subscriber's view is not that order: DDS keeps none across topics, and on
    a loaded machine a /clock subscription lagged the IMU's by 90 ms."""
    log = []
    for name in names:
        pub = getattr(rig.sim, name)
        pub.publish = lambda m, name=name, publish=pub.publish: (log.append((name, t_of(m))), publish(m))[1]
    return log


def _ages_against_the_clock(log, name):
    """Per message of publisher ``name``: the /clock published last before it, less its stamp."""
    ages, clock = [], None
    for n, t in log:
        if n == "clock_pub":
            clock = t
        elif n == name and clock is not None:
            ages.append(clock - t)
    return np.array(ages)


def test_sensor_messages_carry_their_capture_time_and_arrive_their_latency_later(make_rig):
    """model.latency.imu_s 0.05 s and a jitter 0.01 s wide: each IMU message is stamped with its
    capture (on the 10 ms grid of its rate) and published 0.045-0.055 s later on the plant's clock;
    the camera image is rendered at its capture and published model.latency.camera_s later."""
    rig = make_rig(render=True, real_time_factor=1.0, **{"model.latency.imu_s": 0.05, "sim.latency.imu_jitter_s": 0.01,
                                                         "model.latency.camera_s": 0.1, "sim.latency.camera_jitter_s": 0.0})
    log = _published(rig, "clock_pub", "imu_pub", "image_pub", "quad_pub")
    received = []
    rig.probe.create_subscription(Imu, "/ardrone/imu", lambda m: received.append((t_of(m), rig.sim.plant.t)),
                                  SENSOR_QOS)
    assert rig.connected() and rig.spin_until(lambda: rig.sim.imu_pub.get_subscription_count() == 2)
    assert rig.spin_until(lambda: sum(n == "image_pub" for n, _ in log) >= 6 and len(received) >= 25, 20.0)
    # /clock every 10 ms, the physics step 2 ms: the clock before a message is at most 10 ms
    # behind the step it went out in, which is at most a step after capture + latency + jitter
    h = rig.sim.plant.h
    imu = _ages_against_the_clock(log, "imu_pub")
    assert len(imu) > 20 and imu.min() > 0.045 - 0.01 - 1e-9 and imu.max() <= 0.055 + h + 1e-9, imu
    assert np.ptp(imu) > 0.005  # jittered
    image = _ages_against_the_clock(log, "image_pub")
    assert len(image) >= 5 and image.min() > 0.1 - 0.01 - 1e-9 and image.max() <= 0.1 + h + 1e-9, image
    # stamps are capture times, on the IMU's 10 ms grid, and the received ones never came early
    stamps = np.array([t for t, _ in received])
    np.testing.assert_allclose(stamps / 0.01, np.round(stamps / 0.01), atol=1e-6)
    assert all(t_rx >= t + 0.045 - 1e-9 for t, t_rx in received)  # never before its window
    # the ground truth is not delayed: when an IMU message goes out, the truth is 50 ms ahead of it
    truth = None
    for n, t in log:
        if n == "quad_pub":
            truth = t
        elif n == "imu_pub" and truth is not None:
            assert truth >= t + 0.05 - 0.01 - 1e-9


def test_a_command_acts_model_latency_command_s_after_it_arrives(make_rig):
    rig = make_rig(real_time_factor=1.0, hold_until_command=False,
                   **{"model.latency.command_s": 0.05, "sim.latency.command_jitter_s": 0.0})
    assert rig.connected()
    plant = rig.sim.plant
    trim = plant.u_applied.copy()
    flown, arrivals = [], []
    step, command = plant.step, rig.sim._command

    def recording_step():
        out = step()
        flown.append((plant.t, plant.u_applied.copy()))  # the command the step that ended at t flew
        return out

    def recording_command(msg, source):
        arrivals.append(plant.t_scenario)
        return command(msg, source)

    plant.step, rig.sim._command = recording_step, recording_command
    rig.spin_until(lambda: False, 0.2)
    rig.cmd(z=0.5)
    assert rig.spin_until(lambda: arrivals and plant.t > arrivals[0] + 0.3)
    t_arrival = arrivals[0]
    first = next(t for t, u in flown if not np.array_equal(u, trim))
    # flown from the first physics step at or after arrival + 0.05 s
    assert first - plant.h == pytest.approx(math.ceil((t_arrival + 0.05) / plant.h - 1e-9) * plant.h, abs=1e-9)
    assert all(np.array_equal(u, trim) for t, u in flown if t <= t_arrival + 0.05 - 1e-9)
    # the ground truth agrees: level hover until then, climbing after
    vz = [(t_of(m), m.twist.twist.linear.z) for m in rig.got["quad"]]
    assert all(abs(v) < 1e-6 for t, v in vz if t <= t_arrival + 0.05)
    assert all(v > 0.01 for t, v in vz if t >= t_arrival + 0.1)


def test_each_stream_keeps_its_order_under_jitter(make_rig):
    """Jitter of 50 ms at the IMU's 10 ms spacing would reorder nearly every message: a message
    waits for the one captured before it instead, while the streams interleave among each other."""
    from sensor_msgs.msg import Range

    rig = make_rig(real_time_factor=1.0, **{"model.latency.imu_s": 0.0, "sim.latency.imu_jitter_s": 0.05,
                                            "sim.latency.altitude_jitter_s": 0.05, "sim.latency.velocity_jitter_s": 0.05})
    for kind, topic, key in ((Imu, "/ardrone/imu", "imu"), (Range, "/ardrone/altitude", "altitude"),
                             (TwistStamped, "/ardrone/velocity", "velocity")):
        _record(rig, kind, topic, SENSOR_QOS, key)
    assert rig.connected() and rig.spin_until(lambda: rig.sim.imu_pub.get_subscription_count() == 2
                                              and rig.sim.alt_pub.get_subscription_count() == 1
                                              and rig.sim.vel_pub.get_subscription_count() == 1)
    rig.spin_until(lambda: False, 1.5)
    for key in ("imu", "altitude", "velocity"):
        stamps = [t for k, t, _ in rig.events if k == key]
        assert len(stamps) > 10 and np.all(np.diff(stamps) > 0), key
    # across streams the arrival order is not the capture order
    stamps = [t for _, t, _ in rig.events]
    assert any(b < a - 0.02 for a, b in zip(stamps, stamps[1:]))


def test_lockstep_and_model_latency_false_fly_no_latency(make_rig):
    rig = make_rig(lockstep=True, hold_until_command=False, **{"model.latency.imu_s": 0.05})
    assert rig.connected() and not rig.sim.latency_on
    rig.cmd()
    assert rig.spin_until(lambda: rig.got["imu"] and t_of(rig.got["imu"][-1]) > 0.07)
    rig.spin_until(lambda: False, 0.1)
    assert t_of(rig.got["imu"][-1]) == pytest.approx(rig.sim.plant.t)  # the sensors of t_k are out at t_k
    free = make_rig(real_time_factor=1.0, model_latency=False, **{"model.latency.imu_s": 0.05})
    assert not free.sim.latency_on and free.sim.delays.draw("command") == 0.0


def test_model_latency_parameters_default_to_the_model_file_and_are_refused_past_a_period(make_rig):
    from uav_landing.params import ParameterError, load_model_params

    from conftest import CONFIG

    rig = make_rig()
    shipped = load_model_params(CONFIG / "ardrone_pioneer.yaml").latency
    for name in ("command_s", "imu_s", "altitude_s", "velocity_s", "camera_s"):
        assert rig.sim.get_parameter(f"model.latency.{name}").value == getattr(shipped, name)
        assert rig.sim.describe_parameter(f"model.latency.{name}").read_only
    assert rig.sim.plant.model_params.latency == shipped
    with pytest.raises(ParameterError, match="model.latency.command_s.*model.dt"):
        make_rig(**{"model.latency.command_s": 0.08})


def test_stamp_clock_wall_stamps_the_system_clock_and_publishes_no_clock(make_rig, tmp_path):
    rig = make_rig(stamp_clock="wall", scenario=scenario_file(tmp_path, start_relative_m=[0.0, 0.0, 0.2]))
    assert rig.sim.clock_pub is None
    assert rig.spin_until(lambda: rig.sim.imu_pub.get_subscription_count() > 0
                          and rig.reset_pub.get_subscription_count() > 0)
    received = []
    rig.probe.create_subscription(Imu, "/ardrone/imu", lambda m: received.append((time.time(), t_of(m))), SENSOR_QOS)
    rig.spin_until(lambda: len(received) >= 10, 5.0)
    # the node's own publishers, not the graph's: an earlier test's plant can linger in discovery
    assert "/clock" not in {p.topic_name for p in rig.sim.publishers} and rig.got["clock"] == []
    assert len(received) >= 10
    ages = np.array([now - stamp for now, stamp in received])
    assert np.all(np.abs(ages) < 0.3), ages  # captured 25 ms (model.latency.imu_s) before it came
    rig.reset_pub.publish(Empty())
    assert rig.spin_until(lambda: rig.got["outcome"])
    out = json.loads(rig.got["outcome"][0].data)
    assert out["kind"] == "crashed" and out["time"] < 1.0  # scenario time
    assert abs(out["start_time_s"] - time.time()) < 5.0  # on the stamps' clock


@pytest.mark.parametrize("params", [dict(lockstep=True), dict(real_time_factor=0.0), dict(real_time_factor=2.0)])
def test_stamp_clock_wall_needs_a_free_run_in_real_time(make_rig, params):
    from uav_landing.params import ParameterError

    with pytest.raises(ParameterError, match="stamp_clock.*lockstep false and real_time_factor 1"):
        make_rig(stamp_clock="wall", **params)
    with pytest.raises(ParameterError, match="'gps' is not one of sim, wall"):
        make_rig(stamp_clock="gps")
