"""The real-time loop as a pure function (DESIGN.md note 5), and its jitted serving form.

The X2 streams one sensor sample every ~3 ms (333 Hz, jittery, sometimes dropped or NaN);
the controller wants the last 300 ms at 100 Hz. :func:`serve_step` ingests ONE raw sample:

1. check it (finite, within plausible bounds, time moving forward); a bad sample is not
   ingested, and the loop is transparent for that tick (``bad_sensor``);
2. linearly interpolate between the previous accepted sample and this one onto the 100 Hz
   grid (grid anchored at the first sample, as ``jexo.data.resample`` does), compute the 15
   channels of each new grid point (``jexo.data.channels.compute_channels``) and write them
   into a ring buffer; a gap longer than ``max_gap_s`` (dropped or rejected samples) is not
   bridged: the buffer restarts at this sample (``sensor_gap``, then ``window_filling``);
3. every ``step_every``-th sample, once the window is full, run the controller ``step``
   (``lax.cond``; under ``vmap`` both branches run);
4. return the latest Reference, or, in any fallback, that Reference with K = D = 0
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

import math
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jexo import names
from jexo.data.channels import compute_channels
from jexo.names import RAW_COLUMNS
from jexo.propagate.command import CommandArrays, apply_command
from jexo.propagate.step import (
    DEFAULT_STEP_CONFIG,
    Reference,
    StepConfig,
    feature_gaussian,
    reference_from_features,
)
from jexo.x2_constants import HIP_LIMIT_DEG, KNEE_LIMIT_DEG, SHANK_LENGTH_M, THIGH_LENGTH_M

# The loop's status codes are the wire's (jexo.names.STATUSES: index = code).
STATUS_NAMES = names.STATUSES
OK, WINDOW_FILLING, BAD_SENSOR, SENSOR_GAP, LATE, BAD_OUTPUT = (
    names.STATUS_CODES[name] for name in ("ok", "window_filling", "bad_sensor", "sensor_gap",
                                          "late", "bad_output"))


def _default_bounds() -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Plausible raw values: joint limits +- 20 deg, |velocity| <= 20 rad/s (the X2 stops at
    4.5), |trunk| <= 90 deg, |torque| <= 200 Nm (twice the X2's limit), FSR unbounded."""
    margin = math.radians(20.0)
    hip = (math.radians(HIP_LIMIT_DEG[0]) - margin, math.radians(HIP_LIMIT_DEG[1]) + margin)
    knee = (math.radians(KNEE_LIMIT_DEG[0]) - margin, math.radians(KNEE_LIMIT_DEG[1]) + margin)
    bounds = {"hip_l": hip, "hip_r": hip, "knee_l": knee, "knee_r": knee,
              "trunk": (-math.pi / 2, math.pi / 2)}
    bounds |= {v: (-20.0, 20.0) for v in names.JOINT_VELOCITIES}
    bounds |= {t: (-200.0, 200.0) for t in names.INTERACTION_TORQUES}
    bounds |= {f: (-math.inf, math.inf) for f in names.FOOT_LOADS}
    return tuple(bounds[c][0] for c in RAW_COLUMNS), tuple(bounds[c][1] for c in RAW_COLUMNS)


_LOWER, _UPPER = _default_bounds()


@dataclass(frozen=True)
class RealtimeConfig:
    """Static configuration of the real-time loop.

    Attributes:
        step_every: run ``step`` every k-th sample: 1 = every sensor sample (our goal at
            333 Hz), 7 = ~48 Hz (the paper's ~50 Hz, one inference per ~20 ms).
        rate_hz, window_length: the window's grid (paper: 100 Hz, 30 samples).
        max_gap_s: longest stretch without an accepted sample that is interpolated across.
        lower, upper: plausible range of each raw column (RAW_COLUMNS order).
        thigh_length_m, shank_length_m: leg geometry for the foot-position channels.
    """

    step_every: int = 1
    rate_hz: float = names.SAMPLE_RATE_HZ
    window_length: int = names.WINDOW_LENGTH
    max_gap_s: float = 0.05
    lower: tuple[float, ...] = _LOWER
    upper: tuple[float, ...] = _UPPER
    thigh_length_m: float = THIGH_LENGTH_M
    shank_length_m: float = SHANK_LENGTH_M

    @property
    def max_points(self) -> int:
        """Most grid points one sample can complete (the gap bound over the grid period)."""
        return int(math.floor(self.max_gap_s * self.rate_hz)) + 1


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

    window: Array  # (30, 15) ring buffer of 100 Hz channels
    head: Array  # () index of the next write (= the oldest point once full)
    filled: Array  # () points in the window, at most window_length
    last_raw: Array  # (15,) last accepted raw sample
    started: Array  # () bool: any sample accepted since the last restart
    to_grid: Array  # () seconds from the last accepted sample to the next grid time
    pending: Array  # () seconds since the last accepted sample (over rejected ones)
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
    i0, f0 = jnp.zeros((), jnp.int32), jnp.zeros((), jnp.float32)
    n_raw, n_channels = len(RAW_COLUMNS), len(names.CHANNELS)
    reference = Reference(*(jnp.zeros(n, jnp.float32) for n in (12, 12, 4, 4, 4, 4)))
    return RealtimeState(
        window=jnp.zeros((config.window_length, n_channels), jnp.float32), head=i0, filled=i0,
        last_raw=jnp.zeros(n_raw, jnp.float32), started=jnp.zeros((), bool), to_grid=f0,
        pending=f0, since_step=i0, reference=reference,
        status=jnp.asarray(WINDOW_FILLING, jnp.int32), held=jnp.asarray(OK, jnp.int32),
        counters=Counters(i0, i0, i0, i0, i0), self_selected=jnp.zeros(12, jnp.float32))


def ordered_window(state: RealtimeState) -> Array:
    """The ring buffer in time order, oldest first: (30, 15)."""
    return jnp.roll(state.window, -state.head, axis=0)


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
            config=...)``; static.
        config: static loop configuration.

    Returns:
        ``(state, reference)``; ``reference`` has K = D = 0 unless ``state.status == OK``.
    """
    dt = jnp.asarray(sample.dt, jnp.float32)
    raw = jnp.asarray(sample.values, jnp.float32)
    period = 1.0 / config.rate_hz
    length = config.window_length
    plausible = (jnp.all(jnp.isfinite(raw)) & jnp.all(raw >= jnp.asarray(config.lower))
                 & jnp.all(raw <= jnp.asarray(config.upper)))
    good = plausible & jnp.isfinite(dt) & ((dt > 0) | ~state.started)
    gap = jnp.where(state.started, state.pending + dt, 0.0)
    restart = good & (~state.started | (gap > config.max_gap_s))

    # Grid points between the last accepted sample and this one, at offsets (from the last
    # sample) to_grid + i * period <= gap; on a restart the only point is this sample itself.
    i = jnp.arange(config.max_points, dtype=jnp.float32)
    offsets = state.to_grid + i * period
    emit = good & jnp.where(restart, i == 0, offsets <= gap)
    weight = jnp.where(restart, 1.0, jnp.clip(offsets / jnp.where(gap > 0, gap, 1.0), 0.0, 1.0))
    points = state.last_raw + weight[:, None] * (raw - state.last_raw)  # (P, 15) raw columns
    channels = compute_channels({c: points[:, j] for j, c in enumerate(RAW_COLUMNS)},
                                config.thigh_length_m, config.shank_length_m)
    n_emit = jnp.sum(emit.astype(jnp.int32))
    head0 = jnp.where(restart, 0, state.head)
    filled0 = jnp.where(restart, 0, state.filled)
    rank = jnp.cumsum(emit.astype(jnp.int32)) - 1  # write slot of each emitted point
    slots = jnp.where(emit, (head0 + rank) % length, length)  # length = out of range: dropped
    window = state.window.at[slots].set(channels.astype(jnp.float32), mode="drop")
    head = (head0 + n_emit) % length
    filled = jnp.minimum(filled0 + n_emit, length)
    emitted_time = jnp.where(restart, 0.0, state.to_grid + n_emit.astype(jnp.float32) * period
                             - gap)
    to_grid = jnp.where(good, jnp.where(restart, period, emitted_time), state.to_grid)

    state = state._replace(
        window=window, head=head, filled=filled, started=state.started | good,
        last_raw=jnp.where(good, raw, state.last_raw), to_grid=to_grid,
        pending=jnp.where(good, 0.0, state.pending + jnp.where(dt > 0, dt, 0.0)),
        since_step=state.since_step + 1)

    run = good & (state.filled == length) & (state.since_step >= config.step_every)
    fresh, fresh_self = jax.lax.cond(
        run, lambda: _with_self_selected(step_fn(ordered_window(state), command, key)),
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
        [~good, restart & (gap > config.max_gap_s),
         (state.filled < length) | (steps == 0), held != OK],
        [BAD_SENSOR, SENSOR_GAP, WINDOW_FILLING, held], OK).astype(jnp.int32)
    c = state.counters
    counters = Counters(samples=c.samples + 1, rejected=c.rejected + (~good).astype(jnp.int32),
                        grid_points=c.grid_points + n_emit, steps=steps,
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
    raw_mu, raw_sigma = feature_gaussian(params, window, config)
    mu_f, sigma_f = apply_command(raw_mu, raw_sigma, command)
    return reference_from_features(params, mu_f, sigma_f, key, config=config), raw_mu


def make_serve_step(step_config: StepConfig = DEFAULT_STEP_CONFIG,
                    config: RealtimeConfig = DEFAULT_REALTIME_CONFIG):
    """``serve_step`` jitted with the params as an argument (not baked in as constants):
    ``(params, state, sample, command, key) -> (state, reference)``; the step also reports
    the self-selected feature means (``state.self_selected``)."""

    def serve(params, state, sample, command, key):
        step_fn = partial(step_with_self_selected, params, config=step_config)
        return serve_step(state, sample, command, key, step_fn=step_fn, config=config)

    return jax.jit(serve)
