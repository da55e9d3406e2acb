"""Gait events and phase (paper Sec. II-B): heel strikes per leg, phase in [0, 100).

Heel strikes come from the foot-plate loads (a rising edge with hysteresis, relative to the
trial's own load range, so the FSR unit and offset do not matter) or from event columns a lab
marked itself. The gait phase rises linearly from 0 to 100 between consecutive heel strikes
of the same leg; samples outside a complete stride get NaN, never a made-up phase.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EventConfig:
    """Heel-strike detection and stride acceptance."""

    contact_on: float = 0.2  # load fraction of the trial's range above which a foot is loaded
    contact_off: float = 0.1  # ... and below which it is unloaded again (hysteresis)
    load_percentiles: tuple[float, float] = (2.0, 98.0)  # robust "unloaded" / "full" load
    min_stride_s: float = 0.4  # strikes closer than this to the previous one are noise
    max_stride_s: float = 6.0  # longer "strides" are pauses: no phase, no features


def heel_strikes_from_load(time: np.ndarray, load: np.ndarray,
                           config: EventConfig = EventConfig()) -> np.ndarray:
    """Heel-strike times [s] of one foot from its foot-plate load.

    A strike is the moment the load, as a fraction of the trial's load range, rises through
    ``contact_on`` after having fallen below ``contact_off``; the time is interpolated
    between samples. A trial whose load never varies has no strikes.
    """
    lo, hi = np.percentile(load, config.load_percentiles)
    if hi - lo <= 1e-9 * max(1.0, abs(hi)):
        return np.empty(0)
    fraction = (load - lo) / (hi - lo)
    # Hysteresis without a loop: the contact state is the last threshold crossed.
    mark = np.where(fraction >= config.contact_on, 1, np.where(fraction < config.contact_off,
                                                                -1, 0))
    last = np.maximum.accumulate(np.where(mark != 0, np.arange(len(mark)), 0))
    loaded = mark[last] == 1
    rising = np.flatnonzero(loaded[1:] & ~loaded[:-1]) + 1
    f0, f1 = fraction[rising - 1], fraction[rising]
    t0, t1 = time[rising - 1], time[rising]
    times = t0 + (config.contact_on - f0) / (f1 - f0) * (t1 - t0)
    return _drop_close(times, config.min_stride_s)


def heel_strikes_from_marks(time: np.ndarray, marks: np.ndarray,
                            config: EventConfig = EventConfig()) -> np.ndarray:
    """Heel-strike times [s] from a 0/1 event column: each 0 -> 1 edge is a strike.

    A column that is 1 only at the strike sample and one held at 1 through stance both
    work; a 1 in the very first sample is not a strike (what came before is unknown).
    """
    on = marks > 0.5
    return _drop_close(time[np.flatnonzero(on[1:] & ~on[:-1]) + 1], config.min_stride_s)


def stride_intervals(strikes: np.ndarray, config: EventConfig = EventConfig()) -> np.ndarray:
    """Complete strides ``(n, 2)`` [start, end) between consecutive strikes of one leg.

    Intervals longer than ``max_stride_s`` (the subject paused) are left out.
    """
    strikes = np.sort(np.asarray(strikes, dtype=np.float64))
    pairs = np.stack([strikes[:-1], strikes[1:]], axis=-1).reshape(-1, 2)
    return pairs[pairs[:, 1] - pairs[:, 0] <= config.max_stride_s]


def stride_index(time: np.ndarray, intervals: np.ndarray) -> np.ndarray:
    """Index of the stride each time lies in (start <= t < end), -1 outside all strides."""
    if len(intervals) == 0:
        return np.full(len(time), -1)
    i = np.searchsorted(intervals[:, 0], time, side="right") - 1
    inside = (i >= 0) & (time < intervals[np.clip(i, 0, None), 1])
    return np.where(inside, i, -1)


def gait_phase(time: np.ndarray, intervals: np.ndarray) -> np.ndarray:
    """Gait phase in [0, 100) of each time within its stride; NaN outside complete strides."""
    i = stride_index(time, intervals)
    inside = i >= 0
    start, end = intervals[i[inside], 0], intervals[i[inside], 1]
    phase = np.full(len(time), np.nan)
    phase[inside] = 100.0 * (time[inside] - start) / (end - start)
    return phase


def phase_polar(phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The phase on the unit circle: ``(cos 2 pi gp / 100, sin 2 pi gp / 100)``."""
    angle = 2.0 * np.pi * np.asarray(phase) / 100.0
    return np.cos(angle), np.sin(angle)


def _drop_close(times: np.ndarray, min_interval_s: float) -> np.ndarray:
    """Keep a strike only if it comes at least ``min_interval_s`` after the last kept one."""
    kept: list[float] = []
    for t in times:
        if not kept or t - kept[-1] >= min_interval_s:
            kept.append(float(t))
    return np.asarray(kept)
