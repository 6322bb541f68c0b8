"""What every node needs, once: schema-declared parameters, QoS profiles, throttled warnings, main().

Parameters come from the typed schema (:mod:`uav_landing.params`): each leaf becomes a ROS
parameter whose descriptor carries its unit, range and description, and every proposed change is
validated by the same ``build()`` that checks the YAML files, so a value is judged in one place.

Topic names are relative (``ardrone/imu``, ``uav_landing/command``): in the default namespace they
resolve to ``/ardrone/imu`` and so on, and ``-r __ns:=/drone1`` moves the whole graph. ``/clock``
and ``/diagnostics`` stay absolute: one clock and one diagnostics aggregator per system.
"""

from __future__ import annotations

import dataclasses
import os
import select
import signal
import sys
import threading
import time
from typing import Any, Callable, Collection, Iterator, Mapping, get_args, get_origin, get_type_hints

import numpy as np
import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import (InvalidHandle, InvalidParameterTypeException, InvalidParameterValueException,
                               ParameterUninitializedException)
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from scipy.spatial.transform import Rotation
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from uav_landing.estimation.guards import unit_quaternion
from uav_landing.params import ParamInfo, ParameterError, build, iter_params

# Sensor topics: best effort and volatile, so a subscriber matches any publisher (docs/design.md 8);
# a short queue because only the newest sample matters.
SENSOR_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE,
                        history=HistoryPolicy.KEEP_LAST, depth=5)
# Commands and status: reliable, never transient-local (nothing may need it to connect).
COMMAND_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                         history=HistoryPolicy.KEEP_LAST, depth=10)
# The controller's states (its /uav_landing/status) in which its commands fly the drone; the
# node, the flight log and the replay must agree on them.
FLYING = ("APPROACH", "LANDING")

_SCALAR_TYPES = {float: Parameter.Type.DOUBLE, int: Parameter.Type.INTEGER,
                 str: Parameter.Type.STRING, bool: Parameter.Type.BOOL}
_ARRAY_TYPES = {float: Parameter.Type.DOUBLE_ARRAY, int: Parameter.Type.INTEGER_ARRAY,
                str: Parameter.Type.STRING_ARRAY, bool: Parameter.Type.BOOL_ARRAY}


def _leaves(cls: type, prefix: str = "") -> Iterator[tuple[ParamInfo, type, Any]]:
    """(info, element type, schema default) of every leaf, in iter_params' order."""
    infos = iter_params(cls, prefix)

    def walk(c: type) -> Iterator[tuple[type, Any]]:
        hints = get_type_hints(c)
        for f in dataclasses.fields(c):
            t = hints[f.name]
            if dataclasses.is_dataclass(t):
                yield from walk(t)
            else:
                yield (get_args(t)[0] if get_origin(t) is tuple else t), f.default

    for info, (elem, default) in zip(infos, walk(cls)):
        yield info, elem, default


def _lookup(values: Mapping[str, Any], dotted: str) -> Any:
    for key in dotted.split("."):
        if not isinstance(values, Mapping) or key not in values:
            return None
        values = values[key]
    return values


def _nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    nested: dict[str, Any] = {}
    for name, value in flat.items():
        *groups, leaf = name.split(".")
        d = nested
        for g in groups:
            d = d.setdefault(g, {})
        d[leaf] = value
    return nested


def _ros_value(elem: type, is_array: bool, value: Any) -> Any:
    """A YAML value as rclpy wants it: ints widened to floats where the schema says float."""
    def one(v: Any) -> Any:
        if elem is float and isinstance(v, int) and not isinstance(v, bool):
            return float(v)
        return v
    if is_array and isinstance(value, (list, tuple)):
        return [one(v) for v in value]
    return one(value)


def _plain(value: Any) -> Any:
    """rclpy hands arrays back as array.array or list; the schema wants lists."""
    if value is not None and not isinstance(value, (str, bytes, bool, int, float)):
        return list(value)
    return value


def float_range(lo: float, hi: float) -> FloatingPointRange:
    """A continuous [lo, hi] range for a ParameterDescriptor (step 0: any value in between)."""
    return FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)


def descriptor_for(info: ParamInfo, elem: type, read_only: bool = False) -> ParameterDescriptor:
    """The ROS descriptor of one schema leaf: type, description with unit, range, read-only."""
    if dataclasses.is_dataclass(elem):
        raise TypeError(f"parameter '{info.name}': a list of records cannot be a ROS parameter")
    is_array = info.type is tuple
    d = ParameterDescriptor(name=info.name, type=(_ARRAY_TYPES if is_array else _SCALAR_TYPES)[elem].value,
                            description=info.describe(), read_only=read_only)
    if info.length is not None:
        d.additional_constraints = f"exactly {info.length} values"
    if info.choices:
        d.additional_constraints = "one of " + ", ".join(info.choices)
    # Ranges only for scalars (rclpy and ros2 param check them for scalars alone); arrays are
    # checked element-wise by the schema in the on-set callback.
    if not is_array and info.lo is not None and info.hi is not None:
        if elem is float:
            d.floating_point_range = [float_range(info.lo, info.hi)]
        elif elem is int:
            d.integer_range = [IntegerRange(from_value=int(info.lo), to_value=int(info.hi), step=0)]
    return d


def declare_from_schema(node: Node, cls: type, prefix: str = "", values: Mapping[str, Any] | None = None,
                        read_only: Collection[str] = ()) -> Any:
    """Declare every leaf of schema ``cls`` as ``prefix + name`` on ``node``; return the typed values.

    Defaults come from the nested ``values`` (e.g. the group's part of ``read_ros_yaml``), else
    the schema's own default; overrides (``--params-file``, ``parameter_overrides``) win as
    usual. ``read_only`` holds full names, or group names that cover every leaf below them.
    Every later change is validated by ``build()`` on the merged values and refused with the
    schema's reason. Raises ParameterError (naming every bad or missing value) at start-up.
    """
    values = values or {}
    leaves = list(_leaves(cls, prefix))
    names = {info.name for info, _, _ in leaves}
    frozen = {r.rstrip(".") for r in read_only}
    for info, elem, default in leaves:
        ro = any(info.name == r or info.name.startswith(r + ".") for r in frozen)
        descriptor = descriptor_for(info, elem, ro)
        value = _lookup(values, info.name[len(prefix):])
        if value is None and default is not dataclasses.MISSING:
            value = default
        if value is None:
            # Declared by type alone: an override may still fill it, else build() reports it missing.
            value = (_ARRAY_TYPES if info.type is tuple else _SCALAR_TYPES)[elem]
        else:
            value = _ros_value(elem, info.type is tuple, value)
        try:
            node.declare_parameter(info.name, value, descriptor)
        except (InvalidParameterValueException, InvalidParameterTypeException) as exc:
            # An override (--params-file, -p) rclpy itself refused: stop with the schema's words too.
            raise ParameterError(f"invalid parameters in node {node.get_fully_qualified_name()}:\n"
                                 f"  parameter '{info.name}': {exc} ({info.describe()})") from exc

    def on_set(params: list[Parameter]) -> SetParametersResult:
        mine = {p.name: _plain(p.value) for p in params if p.name in names}
        if not mine:
            return SetParametersResult(successful=True)
        merged = {**current_values(node, cls, prefix), **mine}
        try:
            build(cls, _nest({k[len(prefix):]: v for k, v in merged.items()}), prefix=prefix)
        except ParameterError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    # Registered after declaring, so the first declarations are not judged against a half-declared set.
    node.add_on_set_parameters_callback(on_set)
    return read_params(node, cls, prefix)


def current_values(node: Node, cls: type, prefix: str = "") -> dict[str, Any]:
    """The node's current values of schema ``cls``, flat by full name."""
    out: dict[str, Any] = {}
    for info in iter_params(cls, prefix):
        try:
            out[info.name] = _plain(node.get_parameter(info.name).value)
        except ParameterUninitializedException:
            out[info.name] = None  # declared by type alone and never set: build() says "missing"
    return out


def read_params(node: Node, cls: type, prefix: str = "") -> Any:
    """The node's current values of schema ``cls`` as the typed (validated) dataclass."""
    flat = current_values(node, cls, prefix)
    return build(cls, _nest({k[len(prefix):]: v for k, v in flat.items()}), prefix=prefix,
                 source=f"node {node.get_fully_qualified_name()}")


class ThrottledWarner:
    """At most one warning per key every ``period_s``, reporting how many were suppressed since.

    Wall time on purpose: throttling is for the reader of the log, not part of the node's logic.
    """

    def __init__(self, log: Callable[[str], Any], period_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.log = log
        self.period_s = period_s
        self._clock = clock
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self.total: dict[str, int] = {}

    def warn(self, key: str, message: str) -> bool:
        """Log ``message`` unless ``key`` was logged within the period; True when logged."""
        now = self._clock()
        self.total[key] = self.total.get(key, 0) + 1
        last = self._last.get(key)
        if last is not None and now - last < self.period_s:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return False
        n = self._suppressed.pop(key, 0)
        self._last[key] = now
        self.log(message + (f" ({n} more suppressed in the last {now - last:.1f} s)" if n else ""))
        return True


def create_publisher(node: Node, msg_type: Any, topic: str, qos: QoSProfile) -> Any:
    """``node.create_publisher`` without rclpy's default QoS-event handler (a warning when a
    subscriber asks for an incompatible QoS).

    Every handler joins the executor's wait set at each wake-up: with a node's six to twelve
    publishers that was a fifth to a third of its executor's cost here (0.58 against 0.73 ms a
    wake-up with eight publishers, three subscriptions and the parameter services). The
    subscriber's side keeps its own handler, so an incompatible pair is still reported there.
    """
    return node.create_publisher(msg_type, topic, qos,
                                 event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
STOP_GRACE_S = 1.0
"""Wall time a stop gives the node's thread to finish its callback and destroy the node. A
supervisor (ros2 launch, uav-landing-stack) gives a node 2 s or so before it escalates; what is
left goes to rclpy's shutdown and the interpreter's exit."""


class _StopSignals:
    """SIGINT and SIGTERM turned into a stop request while the block runs: a flag and a byte in a pipe.

    The handler takes no lock: it runs between two bytecodes of the main thread, which may hold
    any lock then (an Event's included). The main thread sleeps in :meth:`wait` on the pipe, which
    the node's thread also pokes when it ends. The previous handlers are back after the block.
    """

    def __init__(self) -> None:
        self.received: int | None = None
        self._r, self._w = os.pipe()
        os.set_blocking(self._w, False)
        self._old: dict[int, Any] = {}

    def __enter__(self) -> "_StopSignals":
        for s in STOP_SIGNALS:
            self._old[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *_exc: Any) -> None:
        for s, old in self._old.items():
            # None: a handler installed outside Python (rclpy's, by an earlier rclpy.init in this
            # process) that cannot be put back from here; the interpreter's default then.
            signal.signal(s, old if old is not None else
                          (signal.default_int_handler if s == signal.SIGINT else signal.SIG_DFL))
        os.close(self._r)
        os.close(self._w)

    def _handle(self, signum: int, _frame: Any) -> None:
        if self.received is None:
            self.received = signum
        self.poke()

    def poke(self) -> None:
        """Wake :meth:`wait` (any thread, or the handler)."""
        try:
            os.write(self._w, b"\0")
        except OSError:
            pass  # the pipe is full: a wake-up is pending anyway

    def wait(self, timeout: float | None = None) -> None:
        """Sleep until poked or ``timeout`` [s]; a signal's handler pokes, so it ends the sleep."""
        if select.select([self._r], [], [], timeout)[0]:
            os.read(self._r, 4096)


class _NodeThread(threading.Thread):
    """Builds the node and spins it (or hands both to ``run``) until :meth:`request_stop`, then destroys it.

    A daemon: a callback that does not come back (a solve, a C call that cannot be interrupted)
    must not keep the process alive once the main thread gives up on it.
    """

    def __init__(self, node_factory: Callable[[], Node],
                 run: Callable[[Node, SingleThreadedExecutor, Callable[[], bool]], None] | None,
                 on_done: Callable[[], None]) -> None:
        super().__init__(name="node", daemon=True)
        self._factory, self._loop, self._on_done = node_factory, run, on_done
        self.node: Node | None = None
        self.error: BaseException | None = None
        self.done = False
        self._stop_asked = False
        self._wake: Any = None  # a guard condition of the node: its trigger ends a spin_once

    def stopping(self) -> bool:
        return self._stop_asked

    def request_stop(self) -> None:
        """Ask the thread to end after the callback it runs (any thread)."""
        self._stop_asked = True
        wake = self._wake
        if wake is not None:
            try:
                wake.trigger()
            except InvalidHandle:
                pass  # the node is being destroyed already

    def run(self) -> None:
        try:
            self.node = node = self._factory()
            executor = SingleThreadedExecutor(context=node.context)
            executor.add_node(node)
            # A callback of its own, so that spin_once returns once it is triggered: the executor's
            # own wake() only rebuilds its wait set and waits on.
            self._wake = node.create_guard_condition(lambda: None)
            try:
                if self._loop is not None:
                    self._loop(node, executor, self.stopping)
                else:
                    while not self._stop_asked and node.context.ok():
                        executor.spin_once()
            finally:
                executor.shutdown(timeout_sec=0.0)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread, which raises or reports it
            self.error = exc
        finally:
            try:
                if self.node is not None:
                    self.node.destroy_node()
            except BaseException as exc:  # noqa: BLE001 - as above
                self.error = self.error or exc
            finally:
                self.done = True
                self._on_done()


def _print_error(exc: BaseException) -> None:
    print(exc, file=sys.stderr)


def spin_node(node_factory: Callable[[], Node], args: list[str] | None = None, *,
              run: Callable[[Node, SingleThreadedExecutor, Callable[[], bool]], None] | None = None,
              errors: tuple[type[BaseException], ...] = (ParameterError,),
              report: Callable[[BaseException], None] = _print_error,
              grace_s: float = STOP_GRACE_S) -> int:
    """The nodes' ``main()``: build the node and spin it until SIGINT or SIGTERM, destroy it, shut rclpy down.

    Both signals are one clean stop: exit code 0, no traceback, within ``grace_s`` plus the
    interpreter's exit. rclpy's own handlers are not installed: they shut the context down from
    a thread of theirs while a callback still ran, whose next publish then raised RCLError
    ("publisher's context is invalid"; or the executor's next wait set did), a traceback and
    exit code 1. Here the context is shut down only after the node is destroyed.

    The node is built and spun in a thread of its own (:class:`_NodeThread`) and the main thread
    only waits, so a signal is seen at once whatever the node is doing. A stop lets the callback
    running finish and destroys the node; one still running after ``grace_s`` (a long solve or
    build, a C call that cannot be interrupted) is abandoned: the process exits at once with
    code 0, as a supervisor's SIGKILL would have ended it anyway, only later and with no word.

    ``run(node, executor, stopping)``, if given, replaces the spin (a node that drives its own
    loop); it must return soon after ``stopping()`` turns True (the executor is woken then).
    An exception of ``errors`` from building, running or destroying the node goes to ``report``
    (one line) with exit code 1; any other is raised.
    """
    with _StopSignals() as signals:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        try:
            worker = _NodeThread(node_factory, run, signals.poke)
            worker.start()
            while not worker.done and signals.received is None:
                signals.wait()
            if not worker.done:
                worker.request_stop()
                worker.join(grace_s)
                if worker.is_alive():
                    _abandon(worker, grace_s)
            worker.join()
        finally:
            rclpy.try_shutdown()
    if worker.error is None:
        return 0
    if isinstance(worker.error, errors):
        report(worker.error)
        return 1
    raise worker.error


def _abandon(worker: _NodeThread, grace_s: float) -> None:
    """Exit now, code 0, leaving the node's thread where it is (see :func:`spin_node`)."""
    if worker.node is None:
        name, what = os.path.basename((sys.argv or [""])[0]) or "uav_landing", "the node still being built"
    else:
        name, what = worker.node.get_name(), "a callback still running"
    rclpy.logging.get_logger(name).warning(f"stopped {grace_s:g} s after the signal with {what}: exiting without it")
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


class ClockWait:
    """Whether a node on sim time still waits for its first /clock; the first time it does, one info line.

    With ``use_sim_time`` and no /clock yet the node's clock reads 0, so every stamp looks zero or
    far ahead of it (and at the plant's t = 0 the stamps are 0): a node that judges stamps against
    its clock would warn about each stream every 5 s (its ThrottledWarner) until /clock runs. On
    the wall clock it never waits. Asked only where an input is dropped, so it costs nothing else.
    """

    def __init__(self, node: Node) -> None:
        self._node = node
        self._running = False
        self._told = False

    def waiting(self) -> bool:
        """True while the node's clock is ROS time and has not started (the first call logs it)."""
        if self._running:
            return False
        clock = self._node.get_clock()
        if not getattr(clock, "ros_time_is_active", False) or clock.now().nanoseconds > 0:
            self._running = True
            return False
        if not self._told:
            self._told = True
            self._node.get_logger().info("waiting for /clock (use_sim_time is true): inputs whose stamps "
                                         "cannot be judged yet are dropped without a warning")
        return True


# -- message conversions shared by the nodes ---------------------------------------------------


def stamp_s(stamp: Any) -> float:
    """A builtin_interfaces/Time in seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def quaternion_xyzw(R: np.ndarray) -> tuple[float, float, float, float]:
    """A rotation matrix as geometry_msgs/Quaternion's (x, y, z, w), w >= 0."""
    q = Rotation.from_matrix(np.asarray(R, dtype=float)).as_quat()
    return tuple(float(v) for v in (-q if q[3] < 0 else q))


def rotation_of(q: Any) -> np.ndarray | str:
    """R of a geometry_msgs/Quaternion, normalised, or why it is unusable: non-finite, zero norm,
    or a norm outside [0.5, 2] (:func:`uav_landing.estimation.guards.unit_quaternion`, which
    computes the norm without overflow: (1e200, 0, 0, 1) once normalised to zeros here)."""
    v = unit_quaternion([q.x, q.y, q.z, q.w])
    if isinstance(v, str):
        return v
    return Rotation.from_quat(v).as_matrix()
