"""The real-time loop as a pure function (DESIGN.md note 5), and its jitted serving form.

The X2 streams one sensor sample every ~3 ms (333 Hz, jittery, sometimes dropped or NaN);
the controller wants the last 300 ms at 100 Hz. :func:`serve_step` ingests ONE raw sample:

1. push it into the one causal window (:func:`jexo.data.window.push`: validation, linear
   interpolation onto the 100 Hz grid anchored at the first sample, channels, ring buffer);
   a bad sample is not ingested and the loop is transparent for that tick (``bad_sensor``);
   a gap longer than ``max_gap_s`` is not bridged: the window restarts at this sample
   (``sensor_gap``, then ``window_filling``);
2. every ``step_every``-th sample, once the window is full, run the controller ``step``
   (``lax.cond``; under ``vmap`` both branches run);
3. return the latest Reference, or, in any fallback, that Reference with K = D = 0
   (transparent: the impedance law then asks for zero interaction torque). A step that
   returns NaN/inf is dropped (``bad_output``), and a step slower than its deadline
   (``late``, measured by the wrapper) makes the loop transparent until the next good step.

It never raises on data. The state is a pytree, so the same function runs under ``jit`` in
a Python loop (:class:`jexo.propagate.driver.RealtimeController`, the wall-clock driver), a
UDP server, or an MJX ``lax.scan`` rollout.
Time enters as ``dt`` (seconds since the previous sample, computed by the caller in float64)
so that float32 state never holds a large absolute time.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jexo import names
from jexo.data import window as window_lib
from jexo.data.window import WindowConfig, WindowState
from jexo.propagate.command import CommandArrays
from jexo.propagate.step import (
    DEFAULT_STEP_CONFIG,
    Reference,
    StepConfig,
    commanded_belief,
    reference_from_belief,
)

# The loop's status codes are the wire's (jexo.names.STATUSES: index = code).
STATUS_NAMES = names.STATUSES
OK, WINDOW_FILLING, BAD_SENSOR, SENSOR_GAP, LATE, BAD_OUTPUT = (
    names.STATUS_CODES[name] for name in ("ok", "window_filling", "bad_sensor", "sensor_gap",
                                          "late", "bad_output"))


@dataclass(frozen=True)
class RealtimeConfig:
    """Static configuration of the real-time loop.

    Attributes:
        step_every: run ``step`` every k-th sample: 1 = every sensor sample (our goal at
            333 Hz), 7 = ~48 Hz (the paper's ~50 Hz, one inference per ~20 ms).
        window: the 100 Hz window (:class:`jexo.data.window.WindowConfig`: grid, gap bound,
            plausible bounds, leg geometry).
    """

    step_every: int = 1
    window: WindowConfig = WindowConfig()


DEFAULT_REALTIME_CONFIG = RealtimeConfig()


class Sample(NamedTuple):
    """One raw sensor sample: ``dt`` [s] since the previous one (ignored for the first) and
    ``values`` (15,) in :data:`RAW_COLUMNS` order, physical units."""

    dt: Array
    values: Array


class Counters(NamedTuple):
    samples: Array  # samples seen
    rejected: Array  # bad samples (NaN, implausible, time not moving forward)
    grid_points: Array  # 100 Hz points written to the window
    steps: Array  # controller steps run
    fallbacks: Array  # ticks answered with K = D = 0


class RealtimeState(NamedTuple):
    """The loop's whole state (a pytree of fixed shapes)."""

    window: WindowState  # the 100 Hz window (jexo.data.window)
    since_step: Array  # () samples since the last step
    reference: Reference  # latest computed Reference (zeros before the first step)
    status: Array  # () int32 code into STATUS_NAMES of the last tick
    held: Array  # () int32: a fallback held until the next good step (LATE, BAD_OUTPUT) or OK
    counters: Counters
    # (12,) the FEM's own feature means of the latest step, before the therapist's command
    # (what "back to self-selected" ramps toward while a feature is overridden).
    self_selected: Array


def init_state(config: RealtimeConfig = DEFAULT_REALTIME_CONFIG) -> RealtimeState:
    """The state before the first sample: empty window, zero reference, window_filling."""
    i0 = jnp.zeros((), jnp.int32)
    reference = Reference(*(jnp.zeros(n, jnp.float32) for n in (12, 12, 4, 4, 4, 4)))
    return RealtimeState(
        window=window_lib.init(config.window), since_step=i0, reference=reference,
        status=jnp.asarray(WINDOW_FILLING, jnp.int32), held=jnp.asarray(OK, jnp.int32),
        counters=Counters(i0, i0, i0, i0, i0), self_selected=jnp.zeros(12, jnp.float32))


def ordered_window(state: RealtimeState) -> Array:
    """The window in time order, oldest first: (30, 15)."""
    return window_lib.ordered(state.window)


def transparent(reference: Reference) -> Reference:
    """The same reference with K = D = 0: the fallback."""
    return reference._replace(K=jnp.zeros_like(reference.K), D=jnp.zeros_like(reference.D))


def serve_step(state: RealtimeState, sample: Sample, command: CommandArrays, key: Array, *,
               step_fn, config: RealtimeConfig = DEFAULT_REALTIME_CONFIG
               ) -> tuple[RealtimeState, Reference]:
    """Ingest one raw sample; maybe run the controller; return the state and a Reference.

    Args:
        state: the loop's state.
        sample: one raw sample (dt, values).
        command: the therapist command's arrays.
        key: PRNG key for this tick's step (if one runs).
        step_fn: ``(window, command, key) -> Reference``, e.g. ``partial(step, params,
            config=...)``; static. ``window`` is :func:`jexo.data.window.fem_window`: the
            100 Hz window, with the stride memory if ``config.window.memory``.
        config: static loop configuration.

    Returns:
        ``(state, reference)``; ``reference`` has K = D = 0 unless ``state.status == OK``.
    """
    window, info = window_lib.push(state.window, sample.dt, sample.values, config.window)
    good, gap = info.good, info.gap
    state = state._replace(window=window, since_step=state.since_step + 1)
    full = window_lib.is_full(window)

    run = good & full & (state.since_step >= config.step_every)
    fresh, fresh_self = jax.lax.cond(
        run, lambda: _with_self_selected(step_fn(
            window_lib.fem_window(state.window, config.window), command, key)),
        lambda: (state.reference, state.self_selected))
    # A step that returns NaN/inf is not kept: fall back until the next good step.
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in fresh]))
    reference = jax.tree_util.tree_map(lambda a, b: jnp.where(finite, a, b), fresh,
                                       state.reference)
    self_selected = jnp.where(finite, fresh_self.astype(jnp.float32), state.self_selected)
    steps = state.counters.steps + run.astype(jnp.int32)
    # A good step clears a held fallback; the wrapper sets LATE if that step was late.
    held = jnp.where(run, jnp.where(finite, OK, BAD_OUTPUT), state.held)
    status = jnp.select(
        [~good, gap, ~full | (steps == 0), held != OK],
        [BAD_SENSOR, SENSOR_GAP, WINDOW_FILLING, held], OK).astype(jnp.int32)
    c = state.counters
    counters = Counters(samples=c.samples + 1, rejected=c.rejected + (~good).astype(jnp.int32),
                        grid_points=c.grid_points + info.emitted, steps=steps,
                        fallbacks=c.fallbacks + (status != OK).astype(jnp.int32))
    state = state._replace(reference=reference, status=status, held=held, counters=counters,
                           since_step=jnp.where(run, 0, state.since_step),
                           self_selected=self_selected)
    output = jax.tree_util.tree_map(lambda a, b: jnp.where(status == OK, a, b), reference,
                                    transparent(reference))
    return state, output


def _with_self_selected(output) -> tuple[Reference, Array]:
    """A step_fn's output as (Reference, self-selected means); a step_fn that returns a bare
    Reference reports its mu_f (after the command) as the self-selected means."""
    if isinstance(output, Reference):
        return output, output.mu_f
    return output


def step_with_self_selected(params, window: Array, command: CommandArrays, key: Array, *,
                            config: StepConfig = DEFAULT_STEP_CONFIG
                            ) -> tuple[Reference, Array]:
    """:func:`jexo.propagate.step.step` (same arithmetic, same result), and the FEM
    ensemble's feature means before the command (12,): a server ramping an override back to
    the self-selected gait needs them while the override hides them."""
    belief, raw_mu = commanded_belief(params, window, command, config)
    return reference_from_belief(params, belief, key, config=config), raw_mu


def make_serve_step(step_config: StepConfig = DEFAULT_STEP_CONFIG,
                    config: RealtimeConfig = DEFAULT_REALTIME_CONFIG):
    """``serve_step`` jitted with the params as an argument (not baked in as constants):
    ``(params, state, sample, command, key) -> (state, reference)``; the step also reports
    the self-selected feature means (``state.self_selected``)."""

    def serve(params, state, sample, command, key):
        step_fn = partial(step_with_self_selected, params, config=step_config)
        return serve_step(state, sample, command, key, step_fn=step_fn, config=config)

    return jax.jit(serve)
