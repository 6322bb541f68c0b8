"""What recording costs: the stack's sensor stream through the Recorder, CPU seconds per second of stream.

    .venv/bin/python benchmarks/bench_recording.py [--seconds 10] [--baseline-seconds 5]
                                                   [--storage mcap|sqlite3|both]

One process, one executor: a publisher node plays a stream like sim_plant's (IMU 100 Hz, a
640x360 bgr8 image 30 Hz, four Odometry topics 100 Hz, /clock 100 Hz) in real time, and the
Recorder (raw subscriptions into a BagWriter) records it into a temporary bag. Printed, per run:

- ``baseline``: the publisher alone (no reader, so DDS sends nothing), CPU s per stream s;
- ``recording``: publisher + Recorder, CPU s per stream s, and the difference, which is what
  recording adds (DDS delivery to the reader, which the publisher pays too once a reader
  matches, rclpy's executor and callbacks, the storage writes);
- ``writer only``: the same stream handed to BagWriter directly, without DDS (the storage's share);
- messages published and recorded (losses), payload bytes and the size on disk;
- ``own process``: the real node, flight_recorder with its default 27 topics, in a process of its
  own (as it runs next to the stack), its CPU read from /proc: the figure to hold against the
  stack's. Across processes Fast DDS loses some best-effort images (and a few IMU samples) on
  this machine whoever the reader is (a plain subscriber got 169 of 300 images), probably because
  a 691 kB image is larger than Fast DDS's default 512 KiB shared-memory segment.

CPU is ``time.process_time`` (every thread of the process, Fast DDS's included); a stream second
is a wall second. Figures, not assertions: the machine is shared and noisy.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import Quaternion
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, Imu

from uav_landing.bag import BagWriter, bag_info
from uav_landing.bag.recorder import Recorder
from uav_landing.bag.topics import GRAPH_TOPICS, qos_kind
from uav_landing.nodes.common import COMMAND_QOS, SENSOR_QOS

ODOM_TOPICS = ("/pioneer/odom", "/sim/quad_state", "/sim/platform_state", "/uav_landing/quad_state")


def stream() -> list[tuple[str, float, bytes]]:
    """(topic, rate [Hz], one serialized message) of each stream, as big as the stack's."""
    rng = np.random.default_rng(0)
    imu = Imu()
    imu.header.frame_id = "ardrone_base_link"
    imu.orientation = Quaternion(w=1.0)
    imu.linear_acceleration.z = 9.81
    image = Image(height=360, width=640, encoding="bgr8", step=640 * 3)
    image.header.frame_id = "ardrone_base_frontcam"
    image.data = rng.integers(0, 256, 640 * 360 * 3, dtype=np.uint8).tobytes()
    odom = Odometry()
    odom.header.frame_id, odom.child_frame_id = "odom", "ardrone_base_link"
    odom.pose.covariance = [float(v) for v in rng.normal(size=36)]
    return ([("/ardrone/imu", 100.0, serialize_message(imu)),
             ("/ardrone/front/image_raw", 30.0, serialize_message(image)),
             ("/clock", 100.0, serialize_message(Clock()))]
            + [(t, 100.0, serialize_message(odom)) for t in ODOM_TOPICS])


def play(node: Node, executor: SingleThreadedExecutor, items, seconds: float, readers: bool,
         done=lambda: ()) -> tuple[float, float, dict[str, int]]:
    """Publish ``items`` at their rates for ``seconds`` of wall time, spinning in between.

    With ``readers``, wait for them to match first and, at the end, until ``done()`` (counts
    recorded) stops changing.

    Returns (CPU seconds, wall seconds, messages published per topic).
    """
    kinds = {"/ardrone/imu": Imu, "/ardrone/front/image_raw": Image, "/clock": Clock}
    pubs = {t: node.create_publisher(kinds.get(t, Odometry), t,
                                     COMMAND_QOS if qos_kind(t) == "reliable" or t == "/clock" else SENSOR_QOS)
            for t, _, _ in items}
    # Let the readers (if any) match before the clock starts, so nothing is lost to discovery.
    end = time.monotonic() + 2.0
    while readers and time.monotonic() < end and not all(p.get_subscription_count() for p in pubs.values()):
        executor.spin_once(timeout_sec=0.01)
    sent = {t: 0 for t, _, _ in items}
    cpu0, wall0 = time.process_time(), time.monotonic()
    due = {t: wall0 for t, _, _ in items}
    period = {t: 1.0 / rate for t, rate, _ in items}
    data = {t: d for t, _, d in items}
    stop = wall0 + seconds
    while (now := time.monotonic()) < stop:
        for t in due:
            if due[t] <= now:
                pubs[t].publish(data[t])  # raw bytes, as serialized once: the publisher's cost stays small
                sent[t] += 1
                due[t] += period[t]
        executor.spin_once(timeout_sec=max(0.0, min(min(due.values()), stop) - time.monotonic()))
    wall = time.monotonic() - wall0
    # Drain what is still queued for the recorder: its work, so inside the CPU figure (not the wall one).
    if readers:
        quiet_since = last_count = None
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
            n = sum(done())
            if n != last_count:
                last_count, quiet_since = n, time.monotonic()
            elif time.monotonic() - quiet_since > 0.2:
                break
    cpu = time.process_time() - cpu0
    for p in pubs.values():
        node.destroy_publisher(p)
    return cpu, wall, sent


def disk_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.iterdir())


def writer_only(items, seconds: float, storage: str, out: Path) -> tuple[float, int]:
    """CPU seconds to write ``seconds`` of the stream straight into a BagWriter (no DDS)."""
    events = sorted((k / rate, t, d) for t, rate, d in items for k in range(int(seconds * rate)))
    cpu0 = time.process_time()
    with BagWriter(out, storage) as w:
        for t, _, _ in items:
            w.add_topic(t, GRAPH_TOPICS[t], qos_kind(t))
        for s, t, d in events:
            w.write(t, int(s * 1e9), d)
    return time.process_time() - cpu0, disk_bytes(out)


def _cpu_of(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def separate_process(source: Node, ex: SingleThreadedExecutor, items, seconds: float, out: Path) -> None:
    """The real node: flight_recorder in its own process, its CPU read from /proc while the stream plays.

    With its default topics (all 27 of the graph, as deployed): rclpy's executor costs grow with
    the number of subscriptions it waits on, even silent ones.
    """
    child = subprocess.Popen([sys.executable, "-c", "import sys; from uav_landing.nodes.flight_recorder import main; "
                              "sys.exit(main())", "--ros-args", "-p", f"output_dir:={out}", "--log-level", "warn"])
    try:
        end = time.monotonic() + 20.0
        while time.monotonic() < end and source.count_subscribers(items[-1][0]) == 0:
            time.sleep(0.05)  # the child's imports and discovery
        time.sleep(0.5)
        c0 = _cpu_of(child.pid)
        cpu, wall, sent = play(source, ex, items, seconds, readers=True)
        time.sleep(0.5)  # its queue drains
        child_cpu = _cpu_of(child.pid) - c0
    finally:
        child.send_signal(signal.SIGINT)
        child.wait(timeout=30)
    info = bag_info(out)
    got = {t: info["topics"][t]["count"] for t in sent}
    lost = {t: sent[t] - got[t] for t in sent if sent[t] != got[t]}
    print(f"own process  mcap   : flight_recorder (27 topics) {child_cpu / wall:.3f} CPU s per stream s "
          f"(publisher's process {cpu / wall:.3f}); {sum(got.values())} of {sum(sent.values())} recorded"
          + (f", lost {lost}" if lost else ", none lost"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="stream length of each recording run [s]")
    ap.add_argument("--baseline-seconds", type=float, default=5.0, help="stream length of the baseline run [s]")
    ap.add_argument("--storage", choices=("mcap", "sqlite3", "both"), default="both")
    ap.add_argument("--no-process", action="store_true",
                    help="skip the run with flight_recorder in a process of its own")
    args = ap.parse_args()
    os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    items = stream()
    per_s = sum(rate for _, rate, _ in items)
    mb_s = sum(rate * len(d) for _, rate, d in items) / 1e6
    print(f"stream: {len(items)} topics, {per_s:.0f} messages/s, {mb_s:.1f} MB/s "
          f"(image {len(items[1][2])} bytes at 30 Hz)")

    rclpy.init()
    try:
        with tempfile.TemporaryDirectory(prefix="bench_recording_") as tmp:
            source = Node("bench_stream")
            ex = SingleThreadedExecutor()
            ex.add_node(source)
            cpu, wall, _ = play(source, ex, items, args.baseline_seconds, readers=False)
            base = cpu / wall
            print(f"baseline     publisher alone: {base:.3f} CPU s per stream s ({wall:.1f} s)")
            for storage in (("mcap", "sqlite3") if args.storage == "both" else (args.storage,)):
                out = Path(tmp) / f"rec_{storage}"
                rec_node = Node(f"bench_recorder_{storage}")
                writer = BagWriter(out, storage)
                recorder = Recorder(rec_node, writer, {t: GRAPH_TOPICS[t] for t, _, _ in items})
                ex.add_node(rec_node)
                cpu, wall, sent = play(source, ex, items, args.seconds, readers=True,
                                       done=lambda: recorder.counts.values())
                close0 = time.process_time()
                recorder.stop()
                writer.close()
                close_cpu = time.process_time() - close0
                ex.remove_node(rec_node)
                rec_node.destroy_node()
                got = recorder.counts
                lost = {t: sent[t] - got[t] for t in sent if sent[t] != got[t]}
                print(f"recording    {storage:7s}: {cpu / wall:.3f} CPU s per stream s ({wall:.1f} s), "
                      f"adds {cpu / wall - base:.3f} (+ {close_cpu:.2f} s to close)")
                print(f"             {sum(sent.values())} published, {sum(got.values())} recorded"
                      + (f", lost {lost}" if lost else ", none lost")
                      + f"; payload {writer.bytes_written / 1e6:.1f} MB, on disk {disk_bytes(out) / 1e6:.1f} MB")
                wcpu, wbytes = writer_only(items, args.seconds, storage, Path(tmp) / f"direct_{storage}")
                print(f"writer only  {storage:7s}: {wcpu / args.seconds:.3f} CPU s per stream s, "
                      f"{wbytes / 1e6:.1f} MB on disk")
            if not args.no_process:
                separate_process(source, ex, items, args.seconds, Path(tmp) / "own_process")
            source.destroy_node()
    finally:
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
