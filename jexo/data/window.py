"""The one causal window: raw ~333 Hz samples in, the FEM's 100 Hz window out (optax-style).

Training-window extraction (:func:`run_log`, used by :mod:`jexo.data.pipeline`), the
real-time loop (:func:`jexo.propagate.realtime.serve_step`), replay and the MJX rollout all
push samples through :func:`push`, so the windows the FEM is trained on are the windows it
sees when serving. Per raw sample (:data:`RAW_COLUMNS` order):

1. check it: finite, within plausible bounds, time moving forward (``dt > 0``); a bad sample
   is not ingested (``info.good`` False);
2. linearly interpolate between the previous accepted sample and this one onto the 100 Hz
   grid, anchored at the first accepted sample (points at ``anchor + k / rate_hz``);
3. compute each new grid point's channels (:func:`jexo.data.channels.compute_channels`) and
   write them into a ring buffer of ``window_length`` points;
4. a stretch longer than ``max_gap_s`` without an accepted sample (dropped or rejected
   samples) is not bridged: the buffer restarts at this sample, which becomes the new anchor
   (``info.restart`` and ``info.gap``);
5. with ``cfg.memory``, update the stride memory (:mod:`jexo.data.stride_memory`: each leg's
   last completed stride, measured from the raw samples so far); :func:`fem_window` appends
   it to the window as constant channels, the FEM input of a controller trained with it.

Pure and jittable, fixed shapes, float32 or float64 (the state's dtype; :func:`init`). Time
enters only as ``dt`` (seconds since the previous sample, computed by the caller in float64)
so that a float32 state never holds a large absolute time.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jexo import names
from jexo.data import stride_memory
from jexo.data.channels import compute_channels
from jexo.data.events import EventConfig
from jexo.errors import ConfigError
from jexo.names import RAW_COLUMNS
from jexo.x2_constants import HIP_LIMIT_DEG, KNEE_LIMIT_DEG, SHANK_LENGTH_M, THIGH_LENGTH_M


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
class WindowConfig:
    """Static configuration of the window (hashable: a ``jit`` static argument).

    Attributes:
        rate_hz, window_length: the grid (paper Sec. II-B: 100 Hz, 30 points = 300 ms).
        max_gap_s: longest stretch without an accepted sample that is interpolated across.
        lower, upper: plausible range of each raw column (:data:`RAW_COLUMNS` order).
        thigh_length_m, shank_length_m: leg geometry of the foot-position channels, the
            default that :func:`init` puts into the state (``init(..., segment_lengths=)``
            sets another, traced one: one compiled ``push`` serves every wearer).
        channels: the window's channels (:data:`names.CHANNELS`, or with optional ones).
        memory: keep the stride memory (:mod:`jexo.data.stride_memory`) and append it to the
            FEM's input (:func:`fem_window`); off, its state stays "no stride yet".
        events: heel-strike thresholds and stride bounds of the memory (the labels').
    """

    rate_hz: float = names.SAMPLE_RATE_HZ
    window_length: int = names.WINDOW_LENGTH
    max_gap_s: float = 0.05
    lower: tuple[float, ...] = _LOWER
    upper: tuple[float, ...] = _UPPER
    thigh_length_m: float = THIGH_LENGTH_M
    shank_length_m: float = SHANK_LENGTH_M
    channels: tuple[str, ...] = names.CHANNELS
    memory: bool = False
    events: EventConfig = EventConfig()

    @property
    def fem_channels(self) -> tuple[str, ...]:
        """Names of the FEM input's channels: the window's, then the memory's if on."""
        return self.channels + (names.MEMORY_CHANNELS if self.memory else ())

    @property
    def max_points(self) -> int:
        """Most grid points one sample can complete (the gap bound over the grid period)."""
        return int(math.floor(self.max_gap_s * self.rate_hz)) + 1


DEFAULT_WINDOW_CONFIG = WindowConfig()


class WindowState(NamedTuple):
    """The window's whole state (a pytree of fixed shapes; dtype of ``buffer``)."""

    buffer: Array  # (window_length, C) ring buffer of grid points' channels
    head: Array  # () int32 index of the next write (= the oldest point once full)
    filled: Array  # () int32 points since the last restart, at most window_length
    last_raw: Array  # (15,) last accepted raw sample
    started: Array  # () bool: any sample accepted since init
    to_grid: Array  # () grid periods from the last accepted sample to the next grid time
    pending: Array  # () grid periods since the last accepted sample (over rejected ones)
    segment_lengths: Array  # (2,) thigh, shank [m] of the foot-position channels
    memory: stride_memory.MemoryState  # each leg's last completed stride (if cfg.memory)


class PushInfo(NamedTuple):
    """What one :func:`push` did."""

    good: Array  # () bool: the sample was accepted
    restart: Array  # () bool: the buffer restarted at this sample (first sample or a gap)
    gap: Array  # () bool: ... because of a gap longer than max_gap_s
    emitted: Array  # () int32 grid points written by this sample (0 .. max_points)


def init(cfg: WindowConfig = DEFAULT_WINDOW_CONFIG, dtype=jnp.float32,
         segment_lengths=None) -> WindowState:
    """The state before the first sample: an empty window.

    Args:
        cfg: the window's configuration.
        dtype: float dtype of the state and its arithmetic (float32 serving; float64 in
            simulations that run in float64).
        segment_lengths: ``(thigh, shank)`` [m], possibly traced; default the config's.
    """
    i0, f0 = jnp.zeros((), jnp.int32), jnp.zeros((), dtype)
    if segment_lengths is None:
        segment_lengths = (cfg.thigh_length_m, cfg.shank_length_m)
    return WindowState(
        buffer=jnp.zeros((cfg.window_length, len(cfg.channels)), dtype), head=i0, filled=i0,
        last_raw=jnp.zeros(len(RAW_COLUMNS), dtype), started=jnp.zeros((), bool),
        to_grid=f0, pending=f0, segment_lengths=jnp.asarray(segment_lengths, dtype),
        memory=stride_memory.init(dtype))


def push(state: WindowState, dt, raw, cfg: WindowConfig = DEFAULT_WINDOW_CONFIG
         ) -> tuple[WindowState, PushInfo]:
    """Ingest one raw sample (module docstring, steps 1-4).

    Args:
        state: the window's state.
        dt: seconds since the previous sample (ignored for the first accepted one).
        raw: (15,) the sample in :data:`RAW_COLUMNS` order, physical units.
        cfg: static configuration.

    Returns:
        ``(state, info)``.
    """
    dtype = state.buffer.dtype
    dt = jnp.asarray(dt, dtype)
    raw = jnp.asarray(raw, dtype)
    # Time in grid periods, where the grid step (1) is exact in binary floating point: a
    # float32 period (0.01 s rounded) would drift the grid by ~2e-10 s per point.
    elapsed = dt * cfg.rate_hz
    length = cfg.window_length
    plausible = (jnp.all(jnp.isfinite(raw)) & jnp.all(raw >= jnp.asarray(cfg.lower, dtype))
                 & jnp.all(raw <= jnp.asarray(cfg.upper, dtype)))
    good = plausible & jnp.isfinite(dt) & ((dt > 0) | ~state.started)
    gap = jnp.where(state.started, state.pending + elapsed, 0.0)
    too_long = gap > cfg.max_gap_s * cfg.rate_hz
    restart = good & (~state.started | too_long)

    # Grid points between the last accepted sample and this one, at offsets (from the last
    # sample) to_grid + i <= gap; on a restart the only point is this sample itself.
    i = jnp.arange(cfg.max_points, dtype=dtype)
    offsets = state.to_grid + i
    emit = good & jnp.where(restart, i == 0, offsets <= gap)
    weight = jnp.where(restart, 1.0, jnp.clip(offsets / jnp.where(gap > 0, gap, 1.0), 0.0, 1.0))
    points = state.last_raw + weight[:, None] * (raw - state.last_raw)  # (P, 15) raw columns
    thigh, shank = state.segment_lengths[0], state.segment_lengths[1]
    channels = compute_channels({c: points[:, j] for j, c in enumerate(RAW_COLUMNS)},
                                thigh, shank, cfg.channels)
    n_emit = jnp.sum(emit, dtype=jnp.int32)
    head0 = jnp.where(restart, 0, state.head)
    filled0 = jnp.where(restart, 0, state.filled)
    rank = jnp.cumsum(emit.astype(jnp.int32)) - 1  # write slot of each emitted point
    slots = jnp.where(emit, (head0 + rank) % length, length)  # length = out of range: dropped
    buffer = state.buffer.at[slots].set(channels.astype(dtype), mode="drop")
    to_grid = jnp.where(good, jnp.where(restart, 1.0, state.to_grid + n_emit.astype(dtype) - gap),
                        state.to_grid)
    memory = state.memory
    if cfg.memory:
        memory = stride_memory.push(memory, gap / cfg.rate_hz, raw, state.segment_lengths,
                                    good, cfg.events)
    state = state._replace(
        memory=memory, buffer=buffer, head=((head0 + n_emit) % length).astype(jnp.int32),
        filled=jnp.minimum(filled0 + n_emit, length).astype(jnp.int32),
        started=state.started | good,
        last_raw=jnp.where(good, raw, state.last_raw), to_grid=to_grid.astype(dtype),
        pending=jnp.where(good, 0.0, state.pending + jnp.where(dt > 0, elapsed, 0.0)
                          ).astype(dtype))
    return state, PushInfo(good=good, restart=restart, gap=restart & too_long,
                           emitted=n_emit)


def ordered(state: WindowState) -> Array:
    """The ring buffer in time order, oldest first: (window_length, C)."""
    return jnp.roll(state.buffer, -state.head, axis=0)


def fem_window(state: WindowState, cfg: WindowConfig = DEFAULT_WINDOW_CONFIG) -> Array:
    """The FEM's input: :func:`ordered`, with the stride memory appended as constant channels
    when ``cfg.memory`` (``(window_length, len(cfg.fem_channels))``)."""
    window = ordered(state)
    if not cfg.memory:
        return window
    memory = stride_memory.channels(state.memory).astype(window.dtype)
    return jnp.concatenate([window, jnp.broadcast_to(memory, (window.shape[0], len(memory)))],
                           axis=1)


def config_for_channels(fem_channels: tuple[str, ...],
                        cfg: WindowConfig = DEFAULT_WINDOW_CONFIG) -> WindowConfig:
    """``cfg`` with the channels and the stride memory a controller's FEM was trained on (its
    artefact's ``meta.channels``: window channels, then :data:`names.MEMORY_CHANNELS` or not).

    Raises:
        ConfigError: channels the window cannot give (unknown, or a partial memory).
    """
    fem_channels, memory_names = tuple(fem_channels), names.MEMORY_CHANNELS
    memory = fem_channels[-len(memory_names):] == memory_names
    channels = fem_channels[:-len(memory_names)] if memory else fem_channels
    known = names.CHANNELS + names.OPTIONAL_CHANNELS
    unknown = [c for c in channels if c not in known]
    if unknown or not channels:
        raise ConfigError(
            f"the controller's input channels {list(fem_channels)} are not the window's: "
            f"{unknown or 'none'} {'are' if len(unknown) > 1 else 'is'} not among "
            f"{list(known)}" + (f" (the stride memory is {list(memory_names)}, all of it, "
                                f"last)" if any(c in memory_names for c in unknown) else ""))
    return dataclasses.replace(cfg, channels=channels, memory=memory)


def is_full(state: WindowState) -> Array:
    """() bool: the window holds ``window_length`` points since the last restart."""
    return state.filled == state.buffer.shape[0]


# --- A whole log through push: what the FEM would see at each grid point -----------------

# Samples per jitted scan call; a log's tail goes in small chunks (two compiles per config
# and dtype, and little padding).
RUN_CHUNKS = (4096, 256)


class GridLog(NamedTuple):
    """A log's grid points as :func:`push` produced them, in time order (G points)."""

    time: np.ndarray  # (G,) float64 grid times [s]: anchor + k / rate_hz per segment
    channels: np.ndarray  # (G, C) the window's channels at each point (the state's dtype)
    points: np.ndarray  # (G,) int points since the last restart (0 = the restart's sample)
    sample: np.ndarray  # (G,) index of the raw sample whose push wrote the point
    rejected: np.ndarray  # (N,) bool: raw samples push did not accept
    memory: np.ndarray  # (G, M) the stride memory after sample[g] (M = 0 if cfg.memory off)


@partial(jax.jit, static_argnames=("cfg",))
def _run_chunk(state, dt, raw, cfg):
    def body(state, sample):
        state, info = push(state, sample[0], sample[1], cfg)
        newest = (state.head - cfg.max_points + jnp.arange(cfg.max_points)) % cfg.window_length
        memory = stride_memory.channels(state.memory) if cfg.memory else jnp.zeros(0)
        return state, (state.buffer[newest], info.emitted, info.restart, info.good,
                       memory.astype(state.buffer.dtype))

    return jax.lax.scan(body, state, (dt, raw))


def run_log(time: np.ndarray, raw: np.ndarray, cfg: WindowConfig = DEFAULT_WINDOW_CONFIG,
            dtype=np.float32, segment_lengths=None) -> GridLog:
    """Push every sample of a log (``time (N,)`` float64 s, ``raw (N, 15)`` in
    :data:`RAW_COLUMNS` order) through :func:`push`, as the real-time loop would.

    ``dt`` is computed in float64 and cast, as :class:`RealtimeController` does. The
    window at grid point ``g`` is ``channels[g - window_length + 1 : g + 1]`` where
    ``points[g] >= window_length - 1`` (the window is full there); it equals the real-time
    window right after sample ``sample[g]``'s push.
    """
    time = np.asarray(time, np.float64)
    raw = np.asarray(raw, dtype)
    if raw.shape != (len(time), len(RAW_COLUMNS)):
        raise ValueError(f"raw samples of shape {raw.shape}; expected ({len(time)}, "
                         f"{len(RAW_COLUMNS)}) in RAW_COLUMNS order")
    dt = np.diff(time, prepend=time[:1]).astype(dtype)
    n = len(time)
    big, small = RUN_CHUNKS
    pad = (-n) % small  # NaN samples: rejected, they change nothing
    dt = np.concatenate([dt, np.full(pad, np.nan, dtype)])
    raw = np.concatenate([raw, np.full((pad, raw.shape[1]), np.nan, dtype)])
    state = init(cfg, dtype, segment_lengths)
    outputs, start = [], 0
    while start < n + pad:
        size = big if n + pad - start >= big else small
        state, out = _run_chunk(state, dt[start:start + size], raw[start:start + size], cfg)
        outputs.append(out)
        start += size
    newest, emitted, restart, good, memory = (
        np.concatenate(x)[:n] for x in zip(*outputs, strict=True))
    # Sample i wrote its emitted[i] points into the newest rows of its window.
    rank = np.arange(cfg.max_points)
    keep = rank[None, :] >= cfg.max_points - emitted[:, None]
    channels = newest[keep]
    sample = np.broadcast_to(np.arange(n)[:, None], keep.shape)[keep]
    segment = np.cumsum(restart)[sample] - 1
    first = np.flatnonzero(np.r_[True, segment[1:] != segment[:-1]]) if len(sample) else \
        np.zeros(0, int)
    points = np.arange(len(sample)) - np.repeat(first, np.diff(np.r_[first, len(sample)]))
    anchor = time[np.flatnonzero(restart)][segment] if len(sample) else np.zeros(0)
    return GridLog(time=anchor + points / cfg.rate_hz, channels=channels, points=points,
                   sample=sample, rejected=~good, memory=memory[sample])
