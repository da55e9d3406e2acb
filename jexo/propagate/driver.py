"""The wall-clock driver of the real-time loop: sensor time, the step's deadline, latencies.

:func:`jexo.propagate.realtime.serve_step` is pure: time enters it as ``dt``. This module is
the one owner of what a stream adds around it: the sensor clock (``dt`` from the samples'
own times, :class:`SensorClock`), the latest step's self-selected feature means, the
deadline (a step slower than it makes the loop ``late``) and the latency record. The UDP
server (:mod:`jexo.serve.udp`) and replay drive the loop through it.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import time
from typing import NamedTuple

import jax
import numpy as np

from jexo import names
from jexo.data import window
from jexo.names import RAW_COLUMNS
from jexo.propagate.command import Command, CommandArrays, as_command_arrays
from jexo.propagate.controller import Controller
from jexo.propagate.realtime import (
    DEFAULT_REALTIME_CONFIG,
    LATE,
    STATUS_NAMES,
    RealtimeConfig,
    Sample,
    init_state,
    make_serve_step,
    transparent,
)
from jexo.propagate.step import Reference

NEVER = 2**30  # a step_every no stream reaches: ingest only


class SensorClock:
    """A stream's sensor time: ``dt`` of each sample from the samples' own time stamps.

    A sample's time is accepted as the stream's time when it is finite and moves forward;
    ``dt`` is measured from the last accepted time, so one sample stamped in the past (or
    NaN) does not shift the next one's interval.
    """

    def __init__(self):
        self.last_time: float | None = None

    def advance(self, t: float) -> float:
        """Seconds from the last accepted sample time to ``t``: 0.0 for a stream's first
        sample, NaN for a non-finite ``t``, <= 0 for time not moving forward (the loop
        rejects those samples as ``bad_sensor``)."""
        t = float(t)
        if not math.isfinite(t):
            return math.nan
        last = self.last_time
        dt = 0.0 if last is None else t - last
        if last is None or dt > 0:
            self.last_time = t
        return dt

    def reset(self) -> None:
        self.last_time = None


class Tick(NamedTuple):
    """What :meth:`RealtimeController.push` returns for one sample (numpy / Python values)."""

    reference: Reference  # K = D = 0 unless status == "ok"
    status: str  # one of STATUS_NAMES
    stepped: bool  # a controller step ran for this sample
    latency_s: float  # wall time of this push's jitted call
    self_selected: np.ndarray | None = None  # (12,) FEM means before the command, last step


class RealtimeController:
    """The Python loop driver: feed samples at ~333 Hz with :meth:`push`, get Ticks back.

    Measures each call's latency; a call that ran a step and took longer than
    ``deadline_s`` makes that tick and the following ones transparent (``late``) until the
    next step. ``deadline_s=None``: ``step_every`` sensor periods (when the next step is due).
    The jitted function is compiled at construction, so the first real sample is not slow.

    It owns the stream's sensor clock (:attr:`clock`) and the latest step's self-selected
    feature means (:attr:`self_selected`, None before the first step).
    """

    def __init__(self, controller: Controller, config: RealtimeConfig = DEFAULT_REALTIME_CONFIG,
                 command: Command | CommandArrays | None = None, seed: int = 0,
                 deadline_s: float | None = None):
        self.controller = controller
        # The window gives the controller the input channels it was trained on (stride memory).
        config = dataclasses.replace(config, window=window.config_for_channels(
            controller.meta.channels, config.window))
        self.config = config
        self.deadline_s = config.step_every / names.SENSOR_RATE_HZ if deadline_s is None \
            else deadline_s
        self.command = command
        self.clock = SensorClock()
        self._key = jax.random.key(seed)
        self._serve = make_serve_step(controller.config, config)
        # The same loop that never steps: a sample ingested while a newer one waits (a
        # driver that fell behind steps on the newest sample only, not on each stale one).
        self._ingest = make_serve_step(controller.config,
                                       dataclasses.replace(config, step_every=NEVER))
        # Committed to one device from the start: the jitted call's outputs are, and a state
        # whose placement changes between calls would be compiled again.
        self._device = jax.devices()[0]
        self.reset()
        # Compile now, with the argument types push uses (numpy inputs, this state's types).
        warm = Sample(np.float32(0.0), np.zeros(len(RAW_COLUMNS), np.float32))
        for program in (self._serve, self._ingest):
            jax.block_until_ready(program(controller.run_params, self.state, warm, self.command,
                                          self._key))

    def reset(self) -> None:
        """A new stream: empty window, no previous sample time, zero reference, no stats."""
        self.clock.reset()
        self.reset_loop()

    def reset_loop(self) -> None:
        """:meth:`reset` but the sensor clock (its owner, a thread ahead of this one, has
        reset it and moved on)."""
        self.state = jax.device_put(init_state(self.config), self._device)
        self.self_selected: np.ndarray | None = None
        # Bounded: a server runs for hours; the last 100k samples (5 min at 333 Hz) suffice.
        self.latencies: collections.deque[float] = collections.deque(maxlen=100_000)
        self.deadline_misses = 0

    @property
    def command(self) -> CommandArrays:
        """The therapist command applied from the next push on (set a Command or None)."""
        return self._command_arrays

    @command.setter
    def command(self, command: Command | CommandArrays | None) -> None:
        self._command_arrays = as_command_arrays(command)

    def push(self, sample, t: float, key=None) -> Tick:
        """Feed one raw sample taken at time ``t`` [s] (the sensor clock gives its ``dt``).

        ``sample`` is a mapping of :data:`RAW_COLUMNS` names (a missing name counts as NaN,
        i.e. a bad sample) or an array (15,) in that order. ``key`` defaults to one fixed key
        (common random numbers across steps).
        """
        return self.push_after(sample, self.clock.advance(t), key)

    def push_after(self, sample, dt: float, key=None, *, step: bool = True,
                   arrived: float | None = None) -> Tick:
        """Feed one raw sample taken ``dt`` seconds after the stream's last accepted one (the
        caller advanced :attr:`clock` itself, e.g. to ramp a command by the same ``dt``).

        ``step=False``: ingest only, even where a step is due (it runs on a later sample).
        ``arrived`` (``time.perf_counter()``): when the sample arrived; the latency, and so
        the deadline, then counts from it (a sample that waited for an earlier one's step).
        """
        if isinstance(sample, dict):
            values = np.array([sample.get(c, np.nan) for c in RAW_COLUMNS], np.float32)
        else:
            values = np.asarray(sample, np.float32).reshape(len(RAW_COLUMNS))
        steps_before = int(self.state.counters.steps)
        start = time.perf_counter() if arrived is None else arrived
        program = self._serve if step else self._ingest
        state, reference = program(self.controller.run_params, self.state,
                                   Sample(np.float32(dt), values), self.command,
                                   self._key if key is None else key)
        reference, status, steps, self_selected = jax.device_get(
            (reference, state.status, state.counters.steps, state.self_selected))
        latency = time.perf_counter() - start
        stepped = int(steps) > steps_before
        if latency > self.deadline_s:
            self.deadline_misses += 1
            if stepped:
                late = jax.device_put(np.int32(LATE), self._device)
                state = state._replace(held=late, status=late)
                status, reference = LATE, jax.device_get(transparent(reference))
        if stepped:
            self.self_selected = self_selected
        self.state = state
        self.latencies.append(latency)
        return Tick(reference, STATUS_NAMES[int(status)], stepped, latency, self_selected)

    def stats(self) -> dict:
        """Latency percentiles [ms], deadline misses and the loop's counters."""
        lat = np.asarray(self.latencies) * 1e3
        pct = {f"p{p}_ms": float(np.percentile(lat, p)) for p in (50, 90, 99)} if lat.size else {}
        counters = {k: int(v) for k, v in self.state.counters._asdict().items()}
        return {**pct, "max_ms": float(lat.max()) if lat.size else None,
                "deadline_ms": self.deadline_s * 1e3,
                "deadline_misses": self.deadline_misses, **counters}
