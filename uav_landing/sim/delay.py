"""Messages held back by their stream's latency: what a sensor's link does to its samples.

Each stream has a latency and a jitter bound: a message captured at t_c is due at
t_c + latency + u, u uniform in [-jitter/2, jitter/2] (the latency is the mean: what a consumer
compensates), never before t_c, drawn per message from a generator of the stream's
own (seeded by the seed and the stream's name, so the draws of one stream do not depend on
another's jitter, nor on which streams exist). Streams interleave out of capture order, as a
link's jitter makes them, but a stream keeps its own order: a message is never due before the
one captured before it.
"""

from __future__ import annotations

import heapq
import math
import zlib
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np


@dataclass(frozen=True)
class Delayed:
    """A message that fell due: its stream, capture time, due time and payload."""

    stream: str
    t_capture: float
    t_due: float
    payload: Any


class StreamDelays:
    """Per stream: a latency, a jitter bound and a generator; :meth:`draw` gives one message's delay."""

    def __init__(self, latency_s: Mapping[str, float], jitter_s: Mapping[str, float] | None = None,
                 seed: int = 0) -> None:
        jitter_s = dict(jitter_s or {})
        unknown = set(jitter_s) - set(latency_s)
        if unknown:
            raise ValueError(f"jitter for streams without a latency: {', '.join(sorted(unknown))}")
        self.latency_s = {k: float(v) for k, v in latency_s.items()}
        self.jitter_s = {k: float(jitter_s.get(k, 0.0)) for k in latency_s}
        for name, value in (*self.latency_s.items(), *self.jitter_s.items()):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"stream {name!r}: latency and jitter must be finite and >= 0, got {value!r}")
        # crc32, not hash(): Python salts str hashes per process, and the draws must repeat
        self._rng = {k: np.random.default_rng([int(seed), zlib.crc32(k.encode())]) for k in latency_s}

    def draw(self, stream: str) -> float:
        """One message's delay on ``stream``: its latency plus a uniform draw in [-jitter/2, jitter/2], at least 0."""
        half = 0.5 * self.jitter_s[stream]
        return max(self.latency_s[stream] + float(self._rng[stream].uniform(-half, half)), 0.0)


class DelayQueue:
    """A heap of (due time, sequence, message): :meth:`push` on capture, :meth:`pop_due` as time runs."""

    def __init__(self, delays: StreamDelays) -> None:
        self.delays = delays
        self._heap: list[tuple[float, int, Delayed]] = []
        self._seq = 0
        self._last_due: dict[str, float] = {}

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, stream: str, t_capture: float, payload: Any) -> float:
        """Hold ``payload``, captured at ``t_capture`` on ``stream``; returns the time it falls due."""
        t_due = max(t_capture + self.delays.draw(stream), self._last_due.get(stream, -math.inf))
        self._last_due[stream] = t_due
        # the sequence number breaks ties in push order, so equal due times keep the stream's order
        heapq.heappush(self._heap, (t_due, self._seq, Delayed(stream, t_capture, t_due, payload)))
        self._seq += 1
        return t_due

    def pop_due(self, t: float) -> list[Delayed]:
        """Every message due at or before ``t``, in due order (ties: in push order)."""
        out = []
        while self._heap and self._heap[0][0] <= t + 1e-9:
            out.append(heapq.heappop(self._heap)[2])
        return out
