"""Server counters and step-latency percentiles, safe to read from another thread."""

from __future__ import annotations

import threading
from collections import Counter

import numpy as np

from jexo.serve.protocol import DROP_REASONS

SENSOR_PERIOD_S = 1.0 / 333.0  # the X2's 333 Hz loop: a step slower than this misses it


class Metrics:
    """Messages in/out, drops by reason, fallbacks by reason and step latencies.

    A sample's latency is the wall time of its push (ingest, and the controller step when
    one runs). Latencies live in a ring of the last ``window`` samples, so percentiles
    describe recent behaviour and memory stays fixed for a server that runs for days;
    ``deadline_misses`` counts over the whole run.
    """

    def __init__(self, window: int = 20_000, deadline_s: float = SENSOR_PERIOD_S):
        self.deadline_s = deadline_s
        self._lock = threading.Lock()
        self._latency = np.zeros(window)
        self._count = 0
        self.messages_in = 0
        self.messages_out = 0
        self.deadline_misses = 0
        self.controller_steps = 0
        self.drops: Counter[str] = Counter({reason: 0 for reason in DROP_REASONS})
        self.fallbacks: Counter[str] = Counter()

    def received(self) -> None:
        with self._lock:
            self.messages_in += 1

    def sent(self) -> None:
        with self._lock:
            self.messages_out += 1

    def dropped(self, reason: str) -> None:
        with self._lock:
            self.drops[reason] += 1

    def handled(self, latency_s: float, status: str, stepped: bool = False) -> None:
        """Record one sample pushed into the controller: the time it took and, unless "ok",
        the fallback reason of its reply."""
        with self._lock:
            self._latency[self._count % len(self._latency)] = latency_s
            self._count += 1
            self.deadline_misses += latency_s > self.deadline_s
            self.controller_steps += bool(stepped)
            if status != "ok":
                self.fallbacks[status] += 1

    def latency_percentiles(self) -> dict[str, float | None]:
        """p50, p90, p99, max of recent step latencies in milliseconds (None before any)."""
        with self._lock:
            recent = self._latency[:min(self._count, len(self._latency))].copy()
        if recent.size == 0:
            return dict.fromkeys(("p50_ms", "p90_ms", "p99_ms", "max_ms"))
        p50, p90, p99 = np.percentile(recent, [50, 90, 99]) * 1e3
        return {"p50_ms": float(p50), "p90_ms": float(p90), "p99_ms": float(p99),
                "max_ms": float(recent.max() * 1e3)}

    def snapshot(self) -> dict:
        """Everything above as a JSON-ready dict (the /health body)."""
        percentiles = self.latency_percentiles()
        with self._lock:
            return {
                "messages_in": self.messages_in,
                "messages_out": self.messages_out,
                "drops": dict(self.drops),
                "dropped_total": sum(self.drops.values()),
                "fallbacks": dict(self.fallbacks),
                "samples_handled": self._count,
                "controller_steps": self.controller_steps,
                "deadline_s": self.deadline_s,
                "deadline_misses": self.deadline_misses,
                "step_latency": percentiles,
            }
