"""What can stall the server, watched: JIT compilations, garbage collections, slow replies.

- **Compilations**: jax reports every trace and every XLA compilation through
  :mod:`jax.monitoring` (``/jax/core/compile/jaxpr_trace_duration``,
  ``/jax/core/compile/backend_compile_duration``); after the warm-up a serving loop should
  see none (a new argument type, a weak type or a new shape would each cost a compilation,
  seconds on a small CPU).
- **Garbage collections**: :data:`gc.callbacks` times each collection by generation. With
  :class:`CollectAfterReply` (``jexo serve``) the collector never starts by itself, in the
  middle of a datagram or a step; the UDP loop runs it right after a reply has gone out.
- **Stalls**: a reply (recvfrom to sendto returned), or a push whose latency, passes its
  threshold is kept (the last :data:`MAX_STALLS`) with its wall-clock time, what the
  server was doing (the phase of the datagram it was in, the step thread's queue) and the
  events of the second before it (collections, compilations, therapist changes, recorder flushes).

The counters are plain integers written by the thread the event happens on; ``/health``
reads them (``Watch.snapshot``).
"""

from __future__ import annotations

import collections
import gc
import threading
import time
from datetime import UTC, datetime

import jax

TRACE_EVENT = "/jax/core/compile/jaxpr_trace_duration"
COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"
MAX_STALLS = 100
MAX_EVENTS = 512
CONTEXT_S = 1.0  # events this long before a stall are kept with it,
STALL_EVENTS = 16  # the longest this many of them
MIN_GC_EVENT_S = 2e-4  # shorter collections are counted, not listed as events


class CollectAfterReply:
    """Garbage collection at a moment the loop chooses: automatic collection off, and the UDP
    loop collects right after sending a reply (or while idle), by Python's own thresholds.

    An automatic collection starts in whichever thread allocates the object that crosses
    the threshold: the UDP thread between ``recvfrom`` and ``sendto``, or the step thread
    mid-push, and every other thread waits for it (it holds the GIL). The serving loop
    leaves no cycles (its objects are freed by reference counting: a soak's collections
    found 0 objects in nearly all runs), so the collections only cost; here they run when
    the next sample is still about a sensor period away. The same generations are
    collected as often as Python would (``gc.get_threshold()``).
    """

    def __init__(self):
        self.thresholds = gc.get_threshold()
        self.active = False
        self._was_enabled = gc.isenabled()

    def start(self) -> None:
        self._was_enabled = gc.isenabled()
        gc.disable()
        self.active = True

    def stop(self) -> None:
        if self.active and self._was_enabled:
            gc.enable()
        self.active = False

    def after_reply(self) -> None:
        """Collect now if Python would have by now (generation 0 past its threshold)."""
        young, middle, old = gc.get_count()
        first, second, third = self.thresholds
        if not self.active or young < first:
            return
        gc.collect(2 if middle >= second and old >= third else 1 if middle >= second else 0)


def _utc(unix_s: float) -> str:
    return datetime.fromtimestamp(unix_s, UTC).isoformat(timespec="milliseconds")


class Watch:
    """Counts compilations and collections, keeps recent events and stalls.

    Args:
        reply_s: a reply that took longer from ``recvfrom`` returning to ``sendto``
            returning is a stall (its phases say where the time went: the server's own
            path, or the sendto call, in which the kernel may switch to the client).
        push_s: a push (arrival -> result) longer than this is a stall (the deadline).
    """

    def __init__(self, reply_s: float = 1e-3, push_s: float = 3e-3):
        self.reply_s, self.push_s = reply_s, push_s
        self.traces = 0
        self.compilations = 0
        self.compile_s = 0.0
        self.last_compilation: dict | None = None
        self.collections = [0, 0, 0]
        self.gc_pause_s = [0.0, 0.0, 0.0]
        self.gc_max_pause_s = 0.0
        self._warm = {"traces": 0, "compilations": 0, "collections": [0, 0, 0],
                      "pause_s": [0.0, 0.0, 0.0]}
        self.warm_since: float | None = None
        self._events: collections.deque = collections.deque(maxlen=MAX_EVENTS)
        self.stalls: collections.deque = collections.deque(maxlen=MAX_STALLS)
        self.stall_count = 0
        self._gc_started = 0.0
        self._lock = threading.Lock()  # stalls and events: appended from several threads
        jax.monitoring.register_event_duration_secs_listener(self._on_jax_duration)
        gc.callbacks.append(self._on_gc)

    def close(self) -> None:
        """Stop listening (a second server in one process registers its own)."""
        jax.monitoring.unregister_event_duration_listener(self._on_jax_duration)
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)

    def warmed_up(self) -> None:
        """From now on, compilations and collections count as after the warm-up."""
        self._warm = {"traces": self.traces, "compilations": self.compilations,
                      "collections": list(self.collections),
                      "pause_s": list(self.gc_pause_s)}
        self.gc_max_pause_s = 0.0  # the warm-up's own gc.collect() is not serving
        self.warm_since = time.time()

    @property
    def compilations_after_warm_up(self) -> int:
        return self.compilations - self._warm["compilations"]

    @property
    def traces_after_warm_up(self) -> int:
        return self.traces - self._warm["traces"]

    # --- event sources -----------------------------------------------------------------
    def _on_jax_duration(self, event: str, duration: float, **kwargs) -> None:
        if event == TRACE_EVENT:
            self.traces += 1
            self.note("trace", kwargs.get("fun_name", "?"), duration)
        elif event == COMPILE_EVENT:
            self.compilations += 1
            self.compile_s += duration
            self.last_compilation = {"time_utc": _utc(time.time()),
                                     "function": kwargs.get("fun_name", "?"),
                                     "seconds": duration,
                                     "thread": threading.current_thread().name}
            self.note("compilation", kwargs.get("fun_name", "?"), duration)

    def _on_gc(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._gc_started = time.perf_counter()
            return
        pause = time.perf_counter() - self._gc_started
        generation = info.get("generation", 0)
        self.collections[generation] += 1
        self.gc_pause_s[generation] += pause
        self.gc_max_pause_s = max(self.gc_max_pause_s, pause)
        if pause >= MIN_GC_EVENT_S:
            self.note("gc", f"generation {generation}, {info.get('collected', 0)} collected",
                      pause)

    def note(self, kind: str, detail: str, duration_s: float = 0.0) -> None:
        """Keep one event (a therapist change, a recorder flush, ...) for stall context."""
        self._events.append((time.perf_counter(), time.time(), kind, detail, duration_s))

    # --- stalls ----------------------------------------------------------------------------
    def stall(self, what: str, seconds: float, doing: dict) -> None:
        """Keep one stall: ``what`` (reply, push), how long, what the server was doing."""
        now = time.perf_counter()
        with self._lock:
            recent = [{"ago_ms": round((now - t) * 1e3, 3), "kind": kind, "detail": detail,
                       "ms": round(duration * 1e3, 3)}
                      for t, _, kind, detail, duration in list(self._events)
                      if now - t <= CONTEXT_S + seconds]
            longest = sorted(recent, key=lambda event: -event["ms"])[:STALL_EVENTS]
            self.stall_count += 1
            self.stalls.append({"time_utc": _utc(time.time()), "what": what,
                                "ms": seconds * 1e3, "doing": doing,
                                "recent_events": sorted(longest, key=lambda e: -e["ago_ms"]),
                                "recent_events_total": len(recent)})

    def snapshot(self) -> dict:
        """The counters, the stalls and the latest compilation (the /health body's part)."""
        warm = self._warm
        with self._lock:
            stalls = list(self.stalls)
        return {
            "warmed_up_utc": None if self.warm_since is None else _utc(self.warm_since),
            "compilations_after_warm_up": self.compilations_after_warm_up,
            "traces_after_warm_up": self.traces_after_warm_up,
            "compilations_total": self.compilations,
            "last_compilation": self.last_compilation,
            "gc": {"collections_after_warm_up": [c - w for c, w in zip(
                       self.collections, warm["collections"], strict=True)],
                   "pause_ms_after_warm_up": [(s - w) * 1e3 for s, w in zip(
                       self.gc_pause_s, warm["pause_s"], strict=True)],
                   "max_pause_ms_after_warm_up": self.gc_max_pause_s * 1e3,
                   "frozen_objects": gc.get_freeze_count()},
            "stall_thresholds_ms": {"reply": self.reply_s * 1e3,
                                    "push": self.push_s * 1e3},
            "stalls_total": self.stall_count,
            "stalls": stalls,
        }
