"""Stride memory: each leg's most recent completed stride, measured causally from the stream.

The FEM estimates the features of the stride in progress; the exoskeleton has measured the
ones just walked. This is the labels' own definition (:mod:`jexo.data.features`: the forward
kinematics of :func:`jexo.data.kinematics.relative_foot_position` on the raw samples, strides
between consecutive heel strikes of one leg; landing step height ``h`` and length ``l`` at
the strike, clearance ``c`` the highest point of the path, velocity ``v = l / duration``)
computed one raw sample at a time by :func:`push`. The window module
(:mod:`jexo.data.window`) calls :func:`push` on every sample it accepts and carries the state,
so training windows, the real-time loop (``serve_step``), ``jexo replay`` and the simulation
hold the same memory; the memory at a window's last sample uses no later sample.

Heel strikes, causally: the streams carry foot loads only (never a lab's marked events), so a
strike is the foot load rising through ``contact_on`` of its range after having fallen below
``contact_off`` (the thresholds and hysteresis of
:func:`jexo.data.events.heel_strikes_from_load`), the range being the running minimum and
maximum of that foot's load since the stream began (the offline detector uses the whole trial's
2nd and 98th percentiles, which a stream cannot know), once that range spans at least
:data:`MIN_SPAN_OF_PEAK` of the largest load (not in the standing noise before the first steps;
a plate whose offset is over 3x its load range gives no strides). A rise counts as a strike
only where the range was known before it: a foot that begins unloaded shows its range with its
first rise, which starts no stride (it could be a weight shift from standing), so its memory
starts one stride later than the offline labels' first stride. The strike time is interpolated
between the two samples, as offline. A strike sooner than ``min_stride_s`` after the last one
is ignored; a stride longer than ``max_stride_s`` is a pause and gives no memory. Clearance is
the highest sample of the path (with the strike points): the labels take the highest of 101
points interpolated on the same path, at most a few 1e-5 m lower.

"No stride yet": before a leg's first completed stride its memory is ``valid = 0`` and the
four features 0 (:func:`channels`), a defined input the FEM is trained on (the first strides
of every training trial). Under a therapist's override the memory holds what was walked (the
measured landings), not what was commanded: an override of step length changes the
reference, and the memory shows the steps the user then took. A window restart (a sensor
gap) keeps the memory (it describes the user) and the stride in progress (its path is
interpolated across the gap, as the labels interpolate across it).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from jexo import names
from jexo.data.events import EventConfig
from jexo.data.kinematics import relative_foot_position

_FSR = tuple(names.RAW_COLUMNS.index(f) for f in names.FOOT_LOADS)
_ANGLES = tuple(names.RAW_COLUMNS.index(c) for c in ("hip_l", "knee_l", "hip_r", "knee_r",
                                                     "trunk"))
_SIGN = (1.0, -1.0)  # leg l: left ankle minus right ankle; leg r: the mirror (features.py)
# A foot's load range counts once it spans this share of its largest load: standing still at
# the start, the loads' noise spans ~2 % of body weight, and hysteresis on that range would
# find strikes in noise (the offline detector knows the whole trial's range).
MIN_SPAN_OF_PEAK = 0.25
N_FEATURES = len(names.MEMORY_KINDS) - 1  # h, l, c, v (after the validity flag)
DEFAULT_EVENTS = EventConfig()  # the labels' thresholds (jexo.data.events)


class MemoryState(NamedTuple):
    """Per leg (leading axis 2, :data:`names.SIDES` order), fixed shapes; a pytree."""

    started: Array  # () bool: a sample has been pushed
    load: Array  # (2,) the previous sample's foot loads
    foot: Array  # (2, 2) the previous sample's swing-foot position (dz, dx) per leg [m]
    load_min: Array  # (2,) running minimum of the foot load since the stream began
    load_max: Array  # (2,) ... and maximum
    loaded: Array  # (2,) bool: contact state of the hysteresis
    in_stride: Array  # (2,) bool: a heel strike has been seen (a stride is in progress)
    stride_age: Array  # (2,) seconds since the leg's last heel strike
    stride_top: Array  # (2,) highest relative foot height of the stride in progress [m]
    features: Array  # (2, 4) last completed stride's h, l, c [m], v [m/s]; 0 before one
    valid: Array  # (2,) bool: features hold a completed stride


def init(dtype=jnp.float32) -> MemoryState:
    """No sample yet, no stride yet."""
    zeros, false = jnp.zeros(2, dtype), jnp.zeros(2, bool)
    return MemoryState(started=jnp.zeros((), bool), load=zeros, foot=jnp.zeros((2, 2), dtype),
                       load_min=zeros, load_max=zeros, loaded=false, in_stride=false,
                       stride_age=zeros, stride_top=zeros,
                       features=jnp.zeros((2, N_FEATURES), dtype), valid=false)


def swing_foot(raw: Array, segment_lengths: Array) -> Array:
    """(2, 2): per leg, its foot's ``(dz, dx)`` relative to the other foot (the labels' FK)."""
    hip_l, knee_l, hip_r, knee_r, trunk = (raw[j] for j in _ANGLES)
    dx, dz = relative_foot_position(hip_l, knee_l, hip_r, knee_r, trunk, segment_lengths[0],
                                    segment_lengths[1])
    sign = jnp.asarray(_SIGN, raw.dtype)
    return jnp.stack([sign * dz, sign * dx], axis=-1)


def _ranged(low: Array, high: Array) -> Array:
    return high - low >= MIN_SPAN_OF_PEAK * jnp.maximum(jnp.abs(high), jnp.abs(low)) + 1e-9


def push(memory: MemoryState, dt, raw, segment_lengths, accepted=True,
         events: EventConfig = DEFAULT_EVENTS) -> MemoryState:
    """One raw sample into the memory: pure, jittable, vmappable, fixed shapes.

    Args:
        memory: the state (:func:`init`).
        dt: seconds since the previous sample pushed with ``accepted`` (ignored on the first).
        raw: (15,) this sample, :data:`names.RAW_COLUMNS` order, physical units.
        segment_lengths: (2,) thigh, shank [m] of the forward kinematics (may be traced).
        accepted: () bool: the sample counts (the window's plausibility check); a sample not
            accepted changes nothing, and the next ``dt`` counts from the last accepted one.
        events: the heel-strike thresholds and stride bounds (the labels').

    Returns:
        The new state; :func:`channels` gives the FEM's input.
    """
    dtype = memory.features.dtype
    raw = jnp.asarray(raw, dtype)
    dt = jnp.asarray(dt, dtype)
    first = ~memory.started
    load = raw[jnp.asarray(_FSR)]
    foot = swing_foot(raw, jnp.asarray(segment_lengths, dtype))
    low = jnp.where(first, load, jnp.minimum(memory.load_min, load))
    high = jnp.where(first, load, jnp.maximum(memory.load_max, load))
    ranged = _ranged(low, high)
    span = jnp.where(ranged, high - low, 1.0)
    fraction, fraction_before = (load - low) / span, (memory.load - low) / span
    loaded = ranged & jnp.where(fraction >= events.contact_on, True,
                                jnp.where(fraction < events.contact_off, False, memory.loaded))
    # A rising edge counts only where the range already held before this sample: the sample
    # that first establishes the range only sets the contact state (as the offline detector,
    # which never calls the trial's first sample a strike).
    rising = loaded & ~memory.loaded & _ranged(memory.load_min, memory.load_max) & ~first

    # The strike between the two samples, where the load crosses contact_on.
    rise = fraction - fraction_before
    w = jnp.clip((events.contact_on - fraction_before) / jnp.where(rise > 0, rise, 1.0),
                 0.0, 1.0)
    at_strike = memory.foot + w[:, None] * (foot - memory.foot)  # (2, 2) dz, dx
    duration = memory.stride_age + w * dt
    strike = rising & (~memory.in_stride | (duration >= events.min_stride_s))
    completed = strike & memory.in_stride & (duration <= events.max_stride_s)
    z_strike, x_strike = at_strike[:, 0], at_strike[:, 1]
    stride = jnp.stack([z_strike, x_strike, jnp.maximum(memory.stride_top, z_strike),
                        x_strike / jnp.where(duration > 0, duration, 1.0)], axis=-1)
    z = foot[:, 0]
    new = MemoryState(
        started=jnp.ones((), bool), load=load, foot=foot, load_min=low, load_max=high,
        loaded=loaded, in_stride=memory.in_stride | strike,
        stride_age=jnp.where(first, 0.0, jnp.where(strike, (1.0 - w) * dt,
                                                    memory.stride_age + dt)),
        stride_top=jnp.where(strike, jnp.maximum(z_strike, z), jnp.maximum(memory.stride_top, z)),
        features=jnp.where(completed[:, None], stride, memory.features),
        valid=memory.valid | completed)
    accepted = jnp.asarray(accepted, bool)
    return MemoryState(*(jnp.where(accepted, a.astype(b.dtype), b)
                         for a, b in zip(new, memory, strict=True)))


def channels(memory: MemoryState) -> Array:
    """(10,) the memory as the FEM's extra input, :data:`names.MEMORY_CHANNELS` order: per
    leg the validity flag (0: no stride yet, every feature 0) and h, l, c, v."""
    per_leg = jnp.concatenate([memory.valid[:, None].astype(memory.features.dtype),
                               memory.features], axis=1)  # (2, 5)
    return per_leg.reshape(-1)
