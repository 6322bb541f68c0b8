"""The delay queue: latency and jitter per stream, each stream in its own order, repeatable draws."""

import numpy as np
import pytest

from uav_landing.sim.delay import DelayQueue, StreamDelays


def fill(queue, streams, period, until):
    """Push one message per stream every ``period`` up to ``until``, popping as time runs; (due, popped)."""
    popped, t = [], 0.0
    while t <= until + 1e-12:
        for s in streams:
            queue.push(s, t, (s, t))
        popped += [(t, d) for d in queue.pop_due(t)]
        t = round(t + period, 9)
    popped += [(np.inf, d) for d in queue.pop_due(np.inf)]
    return popped


def test_a_message_falls_due_its_latency_after_its_capture():
    q = DelayQueue(StreamDelays({"imu": 0.025, "camera": 0.1}))
    assert q.push("imu", 1.0, "a") == pytest.approx(1.025)
    assert q.push("camera", 1.0, "frame") == pytest.approx(1.1)
    assert q.pop_due(1.02) == [] and len(q) == 2
    [d] = q.pop_due(1.025)
    assert (d.stream, d.t_capture, d.t_due, d.payload) == ("imu", 1.0, pytest.approx(1.025), "a")
    assert q.pop_due(1.09) == []
    assert [d.payload for d in q.pop_due(1.1)] == ["frame"] and len(q) == 0


def test_zero_latency_releases_at_once_in_push_order():
    q = DelayQueue(StreamDelays(dict.fromkeys(("imu", "altitude", "velocity"), 0.0)))
    for s in ("imu", "altitude", "velocity", "imu"):
        q.push(s, 0.5, s)
    assert [d.payload for d in q.pop_due(0.5)] == ["imu", "altitude", "velocity", "imu"]


def test_jitter_stays_in_its_bound_and_reorders_streams_but_never_a_stream():
    latency = {"imu": 0.025, "altitude": 0.065, "camera": 0.1}
    jitter = {"imu": 0.005, "altitude": 0.04, "camera": 0.03}
    q = DelayQueue(StreamDelays(latency, jitter, seed=3))
    popped = fill(q, latency, 0.005, 2.0)
    assert len(popped) == 3 * 401
    ages = {s: [] for s in latency}
    for s in latency:
        mine = [d for _, d in popped if d.stream == s]
        captures = [d.t_capture for d in mine]
        assert captures == sorted(captures) and len(set(captures)) == len(captures)  # its own order
        due = np.array([d.t_due for d in mine])
        assert np.all(np.diff(due) >= 0)
        ages[s] = due - np.array(captures)
        # the order rule can only add delay; it never takes a message below its window
        assert ages[s].min() >= latency[s] - jitter[s] / 2 - 1e-12
    # at 5 ms spacing and 40 ms of jitter, the altitude stream is often held back by the one before
    assert latency["imu"] - jitter["imu"] / 2 - 1e-12 <= ages["imu"].min()
    assert ages["imu"].max() <= latency["imu"] + jitter["imu"] / 2 + 1e-12
    assert abs(np.mean(ages["imu"]) - latency["imu"]) < jitter["imu"] / 10  # the latency is the mean
    assert np.median(ages["altitude"]) > latency["altitude"]
    # whole-stream order in time: nothing is released before it is due, and the streams interleave
    assert all(d.t_due <= t + 1e-9 for t, d in popped)
    order = [d.stream for _, d in popped]
    captures = [d.t_capture for _, d in popped]
    assert any(b < a for a, b in zip(captures, captures[1:]))  # out of capture order across streams
    assert order.count("imu") == order.count("camera")


def test_each_stream_draws_from_its_own_generator():
    """Adding jitter to one stream, or another stream, changes no other stream's delays."""
    def imu_delays(jitter, streams):
        d = StreamDelays({s: 0.01 for s in streams}, {**jitter, "imu": 0.005}, seed=7)
        return [d.draw("imu") for _ in range(20)]

    base = imu_delays({}, ("imu", "camera"))
    assert imu_delays({"camera": 0.03}, ("imu", "camera")) == base
    assert imu_delays({}, ("imu", "camera", "altitude")) == base
    assert imu_delays({}, ("camera", "imu")) == base
    assert len(set(base)) == 20 and all(0.0075 <= v <= 0.0125 for v in base)
    assert StreamDelays({"imu": 0.01}, {"imu": 0.005}, seed=8).draw("imu") != base[0]  # the seed counts


def test_bad_delays_are_refused():
    with pytest.raises(ValueError, match="without a latency"):
        StreamDelays({"imu": 0.01}, {"camera": 0.01})
    with pytest.raises(ValueError, match="finite and >= 0"):
        StreamDelays({"imu": -0.01})
    with pytest.raises(ValueError, match="finite and >= 0"):
        StreamDelays({"imu": 0.01}, {"imu": float("nan")})
