"""Fuzzed messages for every subscribed topic of the node graph: the generators shared by
test/test_fuzz.py (drawn through hypothesis) and benchmarks/soak.py (drawn from a seeded RNG).

A generator takes a :class:`Source` of choices and the receiving node's clock ``now`` [s] and
returns one message. Most fields are plausible (so that a message gets past the door and into the
filters now and then); any field may instead be one of the nasty values: NaN, +-inf, 1e300,
-0.0, the smallest subnormal, a zero or non-unit quaternion, a negative or huge covariance, a
stamp at 0, negative, 1e9 s ahead or behind, a wrong frame_id, an image whose size, encoding,
step and data disagree, a camera_info with a zero or NaN K.

:func:`valid` builds a message every node must accept, the probe of liveness after the fuzz.
:func:`nonfinite_fields` lists what a published message holds that is not finite.
"""

from __future__ import annotations

import math
import random
from typing import Any, Callable, Iterator, Protocol, Sequence

NASTY_FLOATS: tuple[float, ...] = (
    math.nan, math.inf, -math.inf, 1e300, -1e300, -0.0, 0.0, 5e-324, -5e-324, 1.7976931348623157e308,
    1e20, -1e20, 1e6, -1e6, 9007199254740993.0, 1e-300)
FRAME_IDS: tuple[str, ...] = ("", "ardrone_base_link", "map", "odom", "wrong_frame", "ardrone_front_camera",
                              " ", "/", "ü" * 300, "x" * 5000)
STATUS_STRINGS: tuple[str, ...] = (
    "", "IDLE", "APPROACH", "LANDING", "COMPLETE", "ABORT", "approach", " landing ", "FLYING", "HOVER",
    "LAND", "\t", "\n", "ü", "nan", "None", "COMPLETE\x01", "x" * 10000, "APPROACH;LANDING", "-1")
ENCODINGS: tuple[str, ...] = ("bgr8", "rgb8", "mono8", "mono16", "bgra8", "rgba8", "yuv422", "32FC1",
                              "16UC1", "", "garbage", "BGR8", "8UC3", "bayer_rggb8")
CHANNELS = {"bgr8": 3, "rgb8": 3, "mono8": 1, "mono16": 2, "bgra8": 4, "rgba8": 4, "8UC3": 3}
DISTORTION_MODELS: tuple[str, ...] = ("plumb_bob", "rational_polynomial", "equidistant", "", "garbage")


class Source(Protocol):
    """Where the choices come from."""

    def index(self, n: int) -> int:
        """An integer in [0, n)."""

    def chance(self, p: float) -> bool:
        """True with probability about p."""

    def uniform(self, lo: float, hi: float) -> float:
        """A float in [lo, hi]."""


class RandomSource:
    """A :class:`Source` from a seeded ``random.Random`` (the benchmark's)."""

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)

    def index(self, n: int) -> int:
        return self.rng.randrange(n)

    def chance(self, p: float) -> bool:
        return self.rng.random() < p

    def uniform(self, lo: float, hi: float) -> float:
        return self.rng.uniform(lo, hi)


# -- fields ------------------------------------------------------------------------------------
def pick(src: Source, seq: Sequence[Any]) -> Any:
    return seq[src.index(len(seq))]


def nasty(src: Source) -> float:
    return pick(src, NASTY_FLOATS)


def real(src: Source, good: float, p_nasty: float = 0.1) -> float:
    """``good``, or (with probability ``p_nasty``) a nasty value, or a wildly scaled one."""
    if src.chance(p_nasty):
        return nasty(src)
    if src.chance(0.03):
        return good * pick(src, (1e3, -1e3, 1e10, 1e-10))
    return float(good)


def f32(x: float) -> float:
    """A float32 field's version of x: finite values beyond its range saturate (the wire cannot carry them)."""
    return math.copysign(3.4e38, x) if math.isfinite(x) and abs(x) > 3.4e38 else x


def near(src: Source, centre: float, spread: float, p_nasty: float = 0.1) -> float:
    return real(src, centre + src.uniform(-spread, spread), p_nasty)


def stamp_of(src: Source, now: float) -> tuple[int, int]:
    """(sec, nanosec): mostly now or a little before it, else 0, negative, 1e9 s ahead or behind,
    slightly ahead, the int32 limits or a nanosec out of range."""
    kind = src.index(20)
    if kind < 12:
        t = now - src.uniform(0.0, 0.05)
    elif kind == 12:
        return 0, 0
    elif kind == 13:
        return -int(src.uniform(1, 2**31 - 1)), src.index(1_000_000_000)
    elif kind == 14:
        t = now + 1e9
    elif kind == 15:
        t = max(now - 1e9, 1.0)
    elif kind == 16:
        t = now + src.uniform(0.1, 20.0)
    elif kind == 17:
        return pick(src, (2**31 - 1, -2**31, 1)), pick(src, (0, 999_999_999, 1))
    elif kind == 18:
        return int(now), pick(src, (1_000_000_000, 2**32 - 1))  # nanosec beyond a second
    else:
        t = now - src.uniform(0.05, 30.0)
    t = min(max(t, -2**31 + 1.0), 2**31 - 2.0)
    sec = math.floor(t)
    return int(sec), min(int((t - sec) * 1e9), 999_999_999)


def set_header(msg: Any, src: Source, now: float, frame_id: str) -> None:
    header = msg.header
    header.stamp.sec, header.stamp.nanosec = stamp_of(src, now)
    header.frame_id = pick(src, FRAME_IDS) if src.chance(0.1) else frame_id


def quaternion(src: Source) -> tuple[float, float, float, float]:
    """A unit quaternion near the identity, or a zero, scaled, huge or non-finite one."""
    kind = src.index(12)
    if kind < 7:
        x, y, z = (src.uniform(-0.2, 0.2) for _ in range(3))
        n = math.sqrt(1.0 + x * x + y * y + z * z)
        return x / n, y / n, z / n, 1.0 / n
    if kind == 7:
        return 0.0, 0.0, 0.0, 0.0
    if kind == 8:
        s = pick(src, (0.1, 0.49, 2.01, 10.0, 1e-7))
        return 0.0, 0.0, 0.0, s
    if kind == 9:
        return 1e200, 0.0, 0.0, 1.0
    if kind == 10:
        return nasty(src), 0.0, 0.0, 1.0
    return tuple(nasty(src) for _ in range(4))  # type: ignore[return-value]


def covariance(src: Source, n: int, good: float) -> list[float]:
    """An n x n row-major covariance: diagonal ``good``, or zero, negative, huge, NaN, asymmetric,
    correlated beyond 1, or one nasty entry."""
    kind = src.index(12)
    c = [0.0] * (n * n)
    if kind < 6:
        for i in range(n):
            c[i * n + i] = good
    elif kind == 6:
        pass  # all zero
    elif kind == 7:
        for i in range(n):
            c[i * n + i] = -good
    elif kind == 8:
        for i in range(n):
            c[i * n + i] = pick(src, (1e300, 1e7, math.inf))
    elif kind == 9:
        c = [src.uniform(-1.0, 1.0) for _ in range(n * n)]
    elif kind == 10:
        for i in range(n):
            c[i * n + i] = good
        c[1] = c[n] = 10.0 * good  # correlation beyond 1
    else:
        for i in range(n):
            c[i * n + i] = good
        c[src.index(n * n)] = nasty(src)
    return c


# -- messages ----------------------------------------------------------------------------------
def imu(src: Source, now: float):
    from sensor_msgs.msg import Imu

    msg = Imu()
    set_header(msg, src, now, "ardrone_base_link")
    o = msg.orientation
    o.x, o.y, o.z, o.w = quaternion(src)
    w = msg.angular_velocity
    w.x, w.y, w.z = (near(src, 0.0, 0.5) for _ in range(3))
    a = msg.linear_acceleration
    a.x, a.y, a.z = near(src, 0.0, 0.5), near(src, 0.0, 0.5), near(src, 9.81, 0.5)
    if src.chance(0.1):
        a.x = a.y = a.z = 0.0
    msg.orientation_covariance = covariance(src, 3, 1e-4)
    msg.angular_velocity_covariance = covariance(src, 3, 1e-4)
    msg.linear_acceleration_covariance = covariance(src, 3, 1e-2)
    if src.chance(0.05):
        msg.orientation_covariance[0] = -1.0
    if src.chance(0.05):
        msg.linear_acceleration_covariance[0] = -1.0
    return msg


def range_(src: Source, now: float):
    from sensor_msgs.msg import Range

    msg = Range()
    set_header(msg, src, now, "ardrone_base_link")
    msg.radiation_type = pick(src, (Range.ULTRASOUND, Range.INFRARED, 7, 255))
    msg.field_of_view = f32(real(src, 0.5))
    msg.min_range = f32(real(src, 0.0))
    msg.max_range = f32(real(src, 6.0))
    msg.range = f32(near(src, 1.0, 0.8, p_nasty=0.2))
    return msg


def twist_stamped(frame_id: str, linear: float, angular: float, frames: Sequence[str] = ()) -> Callable:
    """TwistStamped generator: components within +-linear / +-angular, nasty at times."""
    def make(src: Source, now: float):
        from geometry_msgs.msg import TwistStamped

        msg = TwistStamped()
        set_header(msg, src, now, frame_id)
        if frames and src.chance(0.3):
            msg.header.frame_id = pick(src, frames)
        lin, ang = msg.twist.linear, msg.twist.angular
        lin.x, lin.y, lin.z = (near(src, 0.0, linear) for _ in range(3))
        ang.x, ang.y, ang.z = (near(src, 0.0, angular) for _ in range(3))
        return msg
    return make


def twist(src: Source, now: float):
    from geometry_msgs.msg import Twist

    msg = Twist()
    for v in (msg.linear, msg.angular):
        v.x, v.y, v.z = (near(src, 0.0, 1.2, p_nasty=0.15) for _ in range(3))
    return msg


def empty(src: Source, now: float):
    from std_msgs.msg import Empty

    return Empty()


def odometry(position: Sequence[float], spread: float, pose_var: float) -> Callable:
    def make(src: Source, now: float):
        from nav_msgs.msg import Odometry

        msg = Odometry()
        set_header(msg, src, now, "map")
        msg.child_frame_id = pick(src, FRAME_IDS) if src.chance(0.2) else "ardrone_base_link"
        p, o = msg.pose.pose.position, msg.pose.pose.orientation
        p.x, p.y, p.z = (near(src, c, spread) for c in position)
        o.x, o.y, o.z, o.w = quaternion(src)
        lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
        lin.x, lin.y, lin.z = (near(src, 0.0, 0.5) for _ in range(3))
        ang.x, ang.y, ang.z = (near(src, 0.0, 0.3) for _ in range(3))
        msg.pose.covariance = covariance(src, 6, pose_var)
        msg.twist.covariance = covariance(src, 6, 1e-3)
        return msg
    return make


def marker_pose_cov(src: Source, now: float):
    from geometry_msgs.msg import PoseWithCovarianceStamped

    msg = PoseWithCovarianceStamped()
    set_header(msg, src, now, "ardrone_front_camera")
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y, p.z = near(src, 0.0, 0.3), near(src, 0.0, 0.3), near(src, 1.5, 0.5)
    o.x, o.y, o.z, o.w = quaternion(src)
    msg.pose.covariance = covariance(src, 6, 1e-4)
    return msg


def image(src: Source, now: float):
    """A small image (at most 64 x 48) whose size, encoding, step and data agree, or not."""
    from sensor_msgs.msg import Image

    msg = Image()
    set_header(msg, src, now, "ardrone_front_camera")
    enc = "bgr8" if src.chance(0.5) else pick(src, ENCODINGS)
    w, h = (64, 48) if src.chance(0.5) else (pick(src, (0, 1, 3, 17, 64)), pick(src, (0, 1, 2, 48)))
    ch = CHANNELS.get(enc, 3)
    step = w * ch
    if src.chance(0.3):
        step = pick(src, (0, step - 1, step + 1, step * 2, 2**32 - 1, 1))
        step = max(0, min(step, 2**32 - 1))
    n = step * h
    if src.chance(0.3):
        n = pick(src, (0, max(n - 1, 0), n + 1, 7, min(w * h * 4, 64 * 48 * 4)))
    n = min(n, 64 * 48 * 8)
    if src.chance(0.2):  # claims a huge frame, carries a small one
        w, h = pick(src, ((2**31, 2), (100000, 100000), (2**32 - 1, 2**32 - 1)))
    msg.width, msg.height, msg.encoding, msg.step = w, h, enc, step
    msg.is_bigendian = src.index(2)
    fill = src.index(256)
    msg.data = bytes([fill]) * n if src.chance(0.5) else (bytes(range(fill, 256)) + bytes(range(256)) * (n // 256 + 1))[:n]
    return msg


def camera_info(src: Source, now: float):
    from sensor_msgs.msg import CameraInfo

    msg = CameraInfo()
    set_header(msg, src, now, "ardrone_front_camera")
    msg.width, msg.height = (640, 360) if src.chance(0.7) else (pick(src, (0, 1, 64, 2**32 - 1)),
                                                                pick(src, (0, 1, 48, 2**32 - 1)))
    fx = real(src, 560.0, p_nasty=0.2)
    fy = real(src, 560.0, p_nasty=0.2)
    msg.k = [fx, 0.0, real(src, 320.0), 0.0, fy, real(src, 180.0), 0.0, 0.0, real(src, 1.0)]
    if src.chance(0.1):
        msg.k = [0.0] * 9
    if src.chance(0.1):
        msg.k = [math.nan] * 9
    msg.distortion_model = pick(src, DISTORTION_MODELS) if src.chance(0.3) else "plumb_bob"
    msg.d = [real(src, 0.0) for _ in range(pick(src, (5, 5, 0, 1, 4, 8, 14, 100)))]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [fx, 0.0, 320.0, 0.0, 0.0, fy, 180.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg


def status(src: Source, now: float):
    from std_msgs.msg import String

    msg = String()
    if src.chance(0.8):
        msg.data = pick(src, STATUS_STRINGS)
    else:
        msg.data = "".join(chr(pick(src, (0x41, 0x61, 0x20, 0xe9, 0x4e2d, 0x1f600, 0x7f))) for _ in range(src.index(40)))
    return msg


GENERATORS: dict[str, Callable[[Source, float], Any]] = {
    "ardrone/front/image_raw": image,
    "ardrone/front/camera_info": camera_info,
    "ardrone/imu": imu,
    "ardrone/altitude": range_,
    "ardrone/velocity": twist_stamped("ardrone_base_link", 1.0, 0.5),
    "uav_landing/command_applied": twist_stamped("ardrone_base_link", 0.8, 0.3),
    "uav_landing/marker_pose_cov": marker_pose_cov,
    "uav_landing/quad_state": odometry((0.0, 0.0, 1.5), 1.0, 1e-3),
    "uav_landing/platform_state": odometry((1.0, 0.0, 0.45), 1.0, 1e-3),
    "uav_landing/platform_input": twist_stamped("map", 0.5, 0.3),
    "uav_landing/command": twist_stamped("", 0.8, 0.3),
    "uav_landing/status": status,
    "ardrone/cmd_vel": twist,
    "ardrone/land": empty,
    "ardrone/reset": empty,
    "uav_landing/bridge_tick": twist_stamped("cmd_vel", 0.8, 0.3, frames=("cmd_vel", "land", "reset", "garbage")),
}
"""Each subscribed topic (relative name) and its generator."""

SUBSCRIBED: dict[str, tuple[str, ...]] = {
    "marker_detector": ("ardrone/front/image_raw", "ardrone/front/camera_info"),
    "quad_estimator": ("ardrone/imu", "ardrone/altitude", "ardrone/velocity", "uav_landing/command_applied"),
    "platform_estimator": ("uav_landing/marker_pose_cov", "uav_landing/quad_state", "ardrone/altitude"),
    "nmpc_controller": ("uav_landing/quad_state", "uav_landing/platform_state", "uav_landing/platform_input"),
    "driver_bridge": ("uav_landing/command", "uav_landing/status"),
    "sim_plant": ("ardrone/cmd_vel", "ardrone/land", "ardrone/reset", "uav_landing/bridge_tick"),
}
"""The topics each node subscribes to (test_fuzz checks this against the nodes' subscriptions)."""


def fuzzed(topic: str, src: Source, now: float) -> Any:
    return GENERATORS[topic](src, now)


# -- valid messages ----------------------------------------------------------------------------
def _stamp(msg: Any, t: float) -> None:
    sec = math.floor(t)
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(sec), min(int((t - sec) * 1e9), 999_999_999)


def valid(topic: str, now: float) -> Any:
    """A message of ``topic`` stamped ``now`` that its subscribers must take."""
    from geometry_msgs.msg import PoseWithCovarianceStamped, Twist, TwistStamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import CameraInfo, Image, Imu, Range
    from std_msgs.msg import Empty, String

    if topic == "ardrone/imu":
        msg = Imu()
        msg.header.frame_id = "ardrone_base_link"
        msg.orientation.w = 1.0
        msg.linear_acceleration.z = 9.81
    elif topic == "ardrone/altitude":
        msg = Range(radiation_type=Range.ULTRASOUND, min_range=0.0, max_range=6.0, range=1.5)
        msg.header.frame_id = "ardrone_base_link"
    elif topic in ("ardrone/velocity", "uav_landing/command_applied", "uav_landing/command",
                   "uav_landing/platform_input", "uav_landing/bridge_tick"):
        msg = TwistStamped()
        msg.header.frame_id = {"ardrone/velocity": "ardrone_base_link", "uav_landing/bridge_tick": "cmd_vel",
                               "uav_landing/platform_input": "map"}.get(topic, "")
        if topic == "uav_landing/command":
            msg.twist.linear.z = 0.1
        if topic == "uav_landing/platform_input":
            msg.twist.linear.x = 0.3
    elif topic in ("uav_landing/quad_state", "uav_landing/platform_state"):
        msg = Odometry()
        msg.header.frame_id, msg.child_frame_id = "map", "ardrone_base_link"
        msg.pose.pose.position.z = 1.5 if topic == "uav_landing/quad_state" else 0.45
        msg.pose.pose.orientation.w = 1.0
        msg.pose.covariance = [1e-4 if i % 7 == 0 else 0.0 for i in range(36)]
        msg.twist.covariance = [1e-4 if i % 7 == 0 else 0.0 for i in range(36)]
    elif topic == "uav_landing/marker_pose_cov":
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id = "ardrone_front_camera"
        msg.pose.pose.position.z = 1.0
        msg.pose.pose.orientation.w = 1.0
        msg.pose.covariance = [1e-4 if i % 7 == 0 else 0.0 for i in range(36)]
    elif topic == "ardrone/front/image_raw":
        msg = Image(height=48, width=64, encoding="bgr8", step=64 * 3, data=bytes(64 * 48 * 3))
        msg.header.frame_id = "ardrone_front_camera"
    elif topic == "ardrone/front/camera_info":
        msg = CameraInfo(width=640, height=360, distortion_model="plumb_bob")
        msg.header.frame_id = "ardrone_front_camera"
        msg.k = [560.0, 0.0, 320.0, 0.0, 560.0, 180.0, 0.0, 0.0, 1.0]
        msg.d = [0.0] * 5
        msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        msg.p = [560.0, 0.0, 320.0, 0.0, 0.0, 560.0, 180.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    elif topic == "uav_landing/status":
        return String(data="IDLE")
    elif topic == "ardrone/cmd_vel":
        return Twist()
    elif topic in ("ardrone/land", "ardrone/reset"):
        return Empty()
    else:
        raise KeyError(topic)
    _stamp(msg, now)
    return msg


# -- output checks -----------------------------------------------------------------------------
def nonfinite_fields(msg: Any, path: str = "") -> Iterator[str]:
    """The dotted names of the float fields of a ROS message that are not finite (arrays too)."""
    fields = getattr(msg, "get_fields_and_field_types", None)
    if fields is None:
        return
    for name, kind in fields().items():
        value = getattr(msg, name)
        where = f"{path}.{name}" if path else name
        if kind in ("double", "float"):
            if not math.isfinite(value):
                yield where
        elif kind.startswith(("double[", "float[", "sequence<double", "sequence<float")):
            for i, v in enumerate(value):
                if not math.isfinite(v):
                    yield f"{where}[{i}]"
        elif "/" in kind:
            if kind.startswith("sequence<") or kind.endswith("]"):
                for i, v in enumerate(value):
                    yield from nonfinite_fields(v, f"{where}[{i}]")
            else:
                yield from nonfinite_fields(value, where)


CMD_VEL_LIMIT = 1.0
"""Every component of an ardrone/cmd_vel is normalised to [-1, 1]."""


def cmd_vel_beyond(msg: Any) -> list[str]:
    """The components of a Twist beyond +-1 (or not finite)."""
    out = []
    for part in ("linear", "angular"):
        v = getattr(msg, part)
        for axis in "xyz":
            x = getattr(v, axis)
            if not abs(x) <= CMD_VEL_LIMIT:
                out.append(f"{part}.{axis}={x}")
    return out
