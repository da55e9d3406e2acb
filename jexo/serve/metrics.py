"""Server counters and latency percentiles, safe to read from another thread."""

from __future__ import annotations

import math
import threading
from collections import Counter

import numpy as np

from jexo.serve.protocol import DROP_REASONS

SENSOR_PERIOD_S = 1.0 / 333.0  # the X2's 333 Hz loop: a step slower than this misses it

# Whole-run histograms: log-spaced bins from 1 us to 100 s, 2 % wide (percentiles to ~1 %).
_HIST_LOW_S = 1e-6
_HIST_RATIO = 1.02
_HIST_BINS = int(math.ceil(math.log(1e8) / math.log(_HIST_RATIO))) + 2
_LOG_RATIO = math.log(_HIST_RATIO)


def _bin(seconds: float) -> int:
    if not seconds > _HIST_LOW_S:
        return 0
    return min(_HIST_BINS - 1, 1 + int(math.log(seconds / _HIST_LOW_S) / _LOG_RATIO))


def _bin_upper_s(index: np.ndarray) -> np.ndarray:
    return _HIST_LOW_S * _HIST_RATIO ** index.astype(np.float64)


class Metrics:
    """Messages in/out, drops by reason, fallbacks by reason and latencies.

    Latencies per handled sample: the *step* latency (the wall time of the controller's
    push: ingest, and the step when one runs), the *server path* (everything else the server
    does for that datagram between ``recvfrom`` returning and the reply handed to
    ``sendto``: checks, ramp, reply, recording, metrics) and the *send* (the ``sendto`` call
    itself: on loopback the kernel delivers the reply inside it, then wakes the client, which
    on a busy machine may pre-empt the server's thread before the call returns; the reply is
    already delivered by then). The step and server path live in a ring of the last
    ``window`` samples (recent percentiles, fixed memory); all three in a whole-run
    histogram of 2 %-wide log bins (percentiles over the whole run, to about 1 %).
    ``deadline_misses`` counts step latencies over ``deadline_s`` over the whole run.
    """

    def __init__(self, window: int = 20_000, deadline_s: float = SENSOR_PERIOD_S):
        self.deadline_s = deadline_s
        self._lock = threading.Lock()
        self._latency = np.zeros(window)
        self._server = np.zeros(window)
        self._count = 0
        self._server_count = 0
        self._latency_hist = [0] * _HIST_BINS
        self._server_hist = [0] * _HIST_BINS
        self._send_hist = [0] * _HIST_BINS
        self.max_latency_s = 0.0
        self.max_server_s = 0.0
        self.max_send_s = 0.0
        self.messages_in = 0
        self.messages_out = 0
        self.deadline_misses = 0
        self.controller_steps = 0
        self.drops: Counter[str] = Counter({reason: 0 for reason in DROP_REASONS})
        self.fallbacks: Counter[str] = Counter()

    def received(self) -> None:
        with self._lock:
            self.messages_in += 1

    def sent(self, server_s: float | None = None, send_s: float | None = None) -> None:
        """A reply went out; ``server_s``: the server's own time on that datagram before
        ``sendto``, ``send_s``: the ``sendto`` call."""
        with self._lock:
            self.messages_out += 1
            if server_s is not None:
                self._server[self._server_count % len(self._server)] = server_s
                self._server_count += 1
                self._server_hist[_bin(server_s)] += 1
                if server_s > self.max_server_s:
                    self.max_server_s = server_s
            if send_s is not None:
                self._send_hist[_bin(send_s)] += 1
                if send_s > self.max_send_s:
                    self.max_send_s = send_s

    def dropped(self, reason: str) -> None:
        with self._lock:
            self.drops[reason] += 1

    def pushed(self, latency_s: float, stepped: bool = False) -> None:
        """Record one sample pushed into the controller (the step thread): the time from
        its arrival to the result (queueing, ingest and the step when one ran)."""
        with self._lock:
            self._latency[self._count % len(self._latency)] = latency_s
            self._count += 1
            self._latency_hist[_bin(latency_s)] += 1
            if latency_s > self.max_latency_s:
                self.max_latency_s = latency_s
            self.deadline_misses += latency_s > self.deadline_s
            self.controller_steps += bool(stepped)

    def answered(self, status: str) -> None:
        """Record one reply's status (the UDP thread); a fallback is counted by reason."""
        if status != "ok":
            with self._lock:
                self.fallbacks[status] += 1

    def latency_percentiles(self, which: str = "step") -> dict[str, float | None]:
        """p50, p90, p99, max of recent step latencies (``which="server"``: the server's own
        path) in milliseconds (None before any)."""
        ring, count = ((self._latency, self._count) if which == "step"
                       else (self._server, self._server_count))
        with self._lock:
            recent = ring[:min(count, len(ring))].copy()
        if recent.size == 0:
            return dict.fromkeys(("p50_ms", "p90_ms", "p99_ms", "max_ms"))
        p50, p90, p99 = np.percentile(recent, [50, 90, 99]) * 1e3
        return {"p50_ms": float(p50), "p90_ms": float(p90), "p99_ms": float(p99),
                "max_ms": float(recent.max() * 1e3)}

    def whole_run_percentiles(self, which: str = "step") -> dict[str, float | None]:
        """p50, p99, p99.9 (bin upper edges, within 2 %) and the exact max over the whole
        run, in milliseconds, with the sample count; ``which``: step, server or send."""
        with self._lock:
            hist, worst = {"step": (self._latency_hist, self.max_latency_s),
                           "server": (self._server_hist, self.max_server_s),
                           "send": (self._send_hist, self.max_send_s)}[which]
            hist = np.asarray(hist)
        total = int(hist.sum())
        if total == 0:
            return {"count": 0, **dict.fromkeys(("p50_ms", "p99_ms", "p999_ms", "max_ms"))}
        cumulative = np.cumsum(hist)
        out = {"count": total}
        for name, q in (("p50_ms", 0.5), ("p99_ms", 0.99), ("p999_ms", 0.999)):
            index = int(np.searchsorted(cumulative, q * total))
            out[name] = float(min(_bin_upper_s(np.asarray(index)), worst) * 1e3)
        out["max_ms"] = worst * 1e3
        return out

    def snapshot(self) -> dict:
        """Everything above as a JSON-ready dict (the /health body)."""
        percentiles = self.latency_percentiles()
        server = self.latency_percentiles("server")
        whole = {"step_latency": self.whole_run_percentiles(),
                 "server_path_latency": self.whole_run_percentiles("server"),
                 "send_latency": self.whole_run_percentiles("send")}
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
                "server_path_latency": server,
                "whole_run": whole,
            }
