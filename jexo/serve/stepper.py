"""The step on its own thread: the UDP loop answers every sample at once, never after a step.

The UDP loop (:mod:`jexo.serve.udp`) hands each accepted sample to :meth:`Stepper.submit`,
which returns the reply for it immediately and queues the sample for the step thread. The
step thread pushes the queued samples through the real-time driver
(:class:`jexo.propagate.driver.RealtimeController`, in order, so the loop's state is
exactly the synchronous loop's) and publishes each result. JAX releases the GIL while XLA
runs the step, so the UDP thread keeps answering while a step computes.

What a reply carries (the rule, docs/protocol.md "Timing"): **the latest published
reference, held** (zero-order hold: theta_d, dtheta_d, K, D, mu_f, sigma_f as the latest
step computed them; not extrapolated). Its status is the loop's status after the latest
sample the step thread has processed, except:

- ``bad_sensor``: this sample is not finite, outside the loop's plausible bounds, or its
  time does not move forward (the loop's own rules, checked here so that the reply to it
  says so at once);
- ``sensor_gap``: more than ``max_gap_s`` since the previous sample (the loop restarts its
  window there);
- ``late``: the held reference is older than one step period plus the deadline (the step
  that should have replaced it is overdue), or the step that computed it finished after its
  deadline (then ``late`` holds until the next step that is on time, as in the synchronous
  loop).

Every one of these fallbacks is transparent (K = D = 0). The deadline counts from the
arrival of the sample that triggered the step, queueing included.

A step thread that falls behind (a step slower than the samples) ingests the samples that
waited without stepping on them and steps on the newest one only (``step_skipped`` in
the recording, so that replay does the same). One that falls further behind than
``max_backlog`` samples (ingest alone slower than the samples: an overloaded machine)
drops the oldest of them and goes on with the newest ``keep_after_drop``: those are
pushed with the interval from the last sample it did push (a gap over the loop's bound
restarts its window, as a gap in the stream would), the dropped ones are neither pushed
nor recorded, so a replay of the recording, which takes each interval from the recorded
sample times, does exactly the same. Without the bound the queue, the step latency and
the memory would grow for as long as the overload lasts.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from typing import NamedTuple

from jexo import names
from jexo.names import STATUS_CODES
from jexo.propagate.driver import RealtimeController, SensorClock

logger = logging.getLogger("jexo.serve")

N_OUTPUTS = 4 * len(names.JOINTS) + 2 * len(names.FEATURES)  # 40 numbers per reference
MAX_BACKLOG = 2 * names.SENSOR_RATE_HZ  # 2 s of samples waiting: drop the oldest
KEEP_AFTER_DROP = names.SENSOR_RATE_HZ // 2  # and go on with the newest 0.5 s (> the window)
_GAINS = slice(2 * len(names.JOINTS), 4 * len(names.JOINTS))  # K and D in wire order
_ZEROS = [0.0] * N_OUTPUTS


class Reply(NamedTuple):
    """What the UDP loop sends for one sample."""

    status: str
    step_index: int  # steps completed when this reference was computed
    step_latency_s: float  # arrival -> result of the step that computed this reference
    values: list  # 40 numbers in wire order: theta_d, dtheta_d, K, D, mu_f, sigma_f


class Item(NamedTuple):
    """One accepted sample on its way to the step thread."""

    generation: int  # the stream it belongs to (a restart starts a new one)
    arrived: float  # time.perf_counter() when it was received
    wall_time: float  # time.time() when it was received
    seq: int
    restart: bool
    sample_time_s: float
    values: tuple
    dt: float
    command: object  # CommandArrays the step uses
    command_fields: tuple  # the same command as plain numbers (recording)
    reply: Reply  # what the client got


class _Latest(NamedTuple):
    """The step thread's latest result, as the UDP loop reads it (one atomic reference)."""

    generation: int
    reply: Reply  # the loop's output for the latest processed sample
    transparent: list  # its values with K = D = 0
    stepped_at: float  # perf_counter arrival of the sample whose step computed it (nan: none)
    late: bool  # that step finished after its deadline


_STOP = object()


def transparent_values(values: list) -> list:
    out = list(values)
    out[_GAINS] = _ZEROS[_GAINS]
    return out


class Stepper:
    """Runs :class:`RealtimeController` pushes on a thread; answers samples from its latest.

    Args:
        realtime: the driver (owner of the sensor clock, the deadline, the self-selected
            means); only the step thread pushes into it.
        record: called on the step thread with each processed sample's recording row
            (:data:`jexo.serve.record.STREAM_COLUMNS`), or None.
        pushed: called on the step thread with ``(latency_s, stepped)`` per processed
            sample (the server's metrics), or None.
        watch: a :class:`jexo.serve.watch.Watch` told of each push over its threshold.
        max_backlog, keep_after_drop: more samples than ``max_backlog`` waiting: all but the
            newest ``keep_after_drop`` are dropped (module docstring).
    """

    def __init__(self, realtime: RealtimeController, record=None, pushed=None, watch=None,
                 max_backlog: int = MAX_BACKLOG, keep_after_drop: int = KEEP_AFTER_DROP):
        if not 1 <= keep_after_drop <= max_backlog:
            raise ValueError(f"keep_after_drop must be in 1..max_backlog ({max_backlog}), got "
                             f"{keep_after_drop}")
        self.max_backlog, self.keep_after_drop = max_backlog, keep_after_drop
        self.dropped = 0  # samples dropped by the step thread: it was too far behind
        self._pushed_clock = SensorClock()  # the times of the samples actually pushed
        self.realtime = realtime
        self.record = record
        self.pushed = pushed
        self.watch = watch
        config = realtime.config
        self._lower, self._upper = config.window.lower, config.window.upper
        self._max_gap_s = config.window.max_gap_s
        self._step_period_s = config.step_every / names.SENSOR_RATE_HZ
        self._generation = 0
        self._first = True  # the stream's first sample (its dt is 0 by definition)
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self.submitted = 0  # written by the UDP thread only
        self.processed = 0  # written by the step thread only
        self.skipped_steps = 0  # samples ingested without their step: a newer one waited
        self.errors = 0
        self._steps = 0  # steps of the step thread's current stream
        self._publish_initial()
        self._thread = threading.Thread(target=self._run, name="jexo-step", daemon=True)
        self._thread.start()

    # --- the UDP thread's side -------------------------------------------------------------
    @property
    def clock(self):
        return self.realtime.clock

    @property
    def self_selected(self):
        return self.realtime.self_selected

    @property
    def latest(self) -> Reply:
        """The step thread's latest result, as a reply would carry it with status ok."""
        return self._latest.reply

    @property
    def hold_s(self) -> float:
        """How long a reference may be held before the reply says ``late``."""
        return self._step_period_s + self.realtime.deadline_s

    def restart(self) -> None:
        """A new stream (seq 0): its clock restarts now, its loop once the step thread gets
        there; replies from now on never carry the old stream's references."""
        self.realtime.clock.reset()
        self._generation += 1
        self._first = True
        self._queue.put(self._generation)
        self._publish_initial()

    def submit(self, seq: int, restart: bool, sample_time_s: float, values: tuple, dt: float,
               command, command_fields: tuple, arrived: float) -> Reply:
        """The reply for one accepted sample (at once), and the sample queued for the step."""
        latest = self._latest
        if latest.generation != self._generation:  # the step thread is still on the old one
            latest = self._initial
        first, self._first = self._first, False
        status = latest.reply.status
        if not (all(lo <= v <= hi for v, lo, hi in zip(values, self._lower, self._upper,
                                                       strict=True))
                and math.isfinite(dt) and (dt > 0 or first)):
            status = "bad_sensor"
        elif dt > self._max_gap_s:
            status = "sensor_gap"
        elif status == "ok" and (latest.late or arrived - latest.stepped_at > self.hold_s):
            status = "late"
        if status == latest.reply.status:
            reply = latest.reply
        else:
            reply = latest.reply._replace(status=status, values=latest.transparent)
        self.submitted += 1
        self._queue.put(Item(self._generation, arrived, time.time(), seq, restart,
                             sample_time_s, values, dt, command, command_fields, reply))
        return reply

    @property
    def backlog(self) -> int:
        """Samples submitted and not yet processed."""
        return self.submitted - self.processed

    def wait_idle(self, timeout_s: float = 10.0) -> bool:
        """Wait until every submitted sample is processed (tests, shutdown)."""
        deadline = time.monotonic() + timeout_s
        while self.processed < self.submitted:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.001)
        return True

    def stop(self) -> None:
        self._queue.put(_STOP)
        self._thread.join(timeout=10)

    # --- the step thread -------------------------------------------------------------------
    def _publish_initial(self) -> None:
        self._initial = _Latest(self._generation, Reply("window_filling", 0, 0.0, _ZEROS),
                                _ZEROS, math.nan, False)
        self._latest = self._initial

    def _run(self) -> None:
        while True:
            batch = [self._queue.get()]
            while True:  # everything that waited: the newest sample is the one to step on
                try:
                    batch.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            n_items = sum(isinstance(item, Item) for item in batch)
            if n_items > self.max_backlog:
                batch = self._drop_oldest(batch, n_items - self.keep_after_drop)
            newest = max((i for i, item in enumerate(batch) if isinstance(item, Item)),
                         default=-1)
            for i, item in enumerate(batch):
                if item is _STOP:
                    return
                if isinstance(item, int):  # a restart: the loop starts a new stream
                    self._steps = 0
                    self._pushed_clock.reset()
                    self.realtime.reset_loop()
                    continue
                self._process(item, step=i == newest)
            self.processed += n_items

    def _drop_oldest(self, batch: list, n: int) -> list:
        """``batch`` without its ``n`` oldest samples (restarts and the stop kept)."""
        kept, dropped = [], 0
        for item in batch:
            if isinstance(item, Item) and dropped < n:
                dropped += 1
                continue
            kept.append(item)
        self.dropped += dropped
        if self.watch is not None:
            self.watch.note("step_backlog_dropped", f"{dropped} samples", 0.0)
        logger.warning("step thread fell %d samples behind: dropped the oldest %d",
                       dropped + sum(isinstance(i, Item) for i in kept), dropped)
        return kept

    def _process(self, item: Item, step: bool) -> None:
        realtime = self.realtime
        # The interval from the last sample pushed, by the UDP thread's clock rules: the
        # sample's own dt (the same clock over the same times), unless samples between
        # were dropped (then as replay measures it from the recorded times).
        dt = self._pushed_clock.advance(item.sample_time_s)
        try:
            realtime.command = item.command
            tick = realtime.push_after(item.values, dt, step=step, arrived=item.arrived)
            ref = tick.reference
            values = (ref.theta_d.tolist() + ref.dtheta_d.tolist() + ref.K.tolist()
                      + ref.D.tolist() + ref.mu_f.tolist() + ref.sigma_f.tolist())
            status, stepped, latency = tick.status, bool(tick.stepped), tick.latency_s
        except Exception:  # the step thread must survive anything; replies go transparent
            logger.exception("controller failed on sample seq %d", item.seq)
            self.errors += 1
            values, status, stepped, latency = _ZEROS, "error", False, 0.0
        self.skipped_steps += not step
        self._steps += stepped
        step_index = self._steps % 2**32
        latest = self._latest
        if item.generation == self._generation == latest.generation:
            self._latest = _Latest(
                item.generation, Reply(status, step_index, latency if stepped
                                       else latest.reply.step_latency_s, values),
                transparent_values(values),
                item.arrived if stepped else latest.stepped_at,
                status == "late")
        if self.pushed is not None:
            self.pushed(latency, stepped)
        if self.watch is not None and latency > self.watch.push_s:
            self.watch.stall("push", latency, {"seq": item.seq, "stepped": stepped,
                                               "step_skipped": not step,
                                               "step_queue": self.backlog})
        if self.record is not None:
            code = STATUS_CODES.get(status, STATUS_CODES["other"])
            self.record((item.wall_time, item.seq, int(item.restart), item.sample_time_s,
                         *item.values, *item.command_fields, code, int(stepped),
                         step_index, *values, latency,
                         STATUS_CODES.get(item.reply.status, STATUS_CODES["other"]),
                         item.reply.step_index, int(not step)))
