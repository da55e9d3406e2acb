"""Resampling a log from any (jittery) rate onto a uniform grid (100 Hz, paper Sec. II-B).

Linear interpolation between the two neighbouring samples: the same operation a real-time
loop can do on the latest samples, so training data and online windows are built alike.
Event columns (0/1) are not interpolated; :mod:`jexo.data.events` turns them into event
times first.
"""

from __future__ import annotations

import numpy as np

from jexo.names import SAMPLE_RATE_HZ


def uniform_grid(start_s: float, end_s: float, rate_hz: float = SAMPLE_RATE_HZ) -> np.ndarray:
    """Times ``start_s + i / rate_hz`` that lie within ``[start_s, end_s]``."""
    # A small tolerance keeps the last sample when end_s - start_s is a multiple of 1/rate.
    n = int(np.floor((end_s - start_s) * rate_hz + 1e-9)) + 1
    return start_s + np.arange(n) / rate_hz


def resample(time: np.ndarray, columns: dict[str, np.ndarray],
             rate_hz: float = SAMPLE_RATE_HZ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Resample columns given at ``time`` (strictly increasing) onto a uniform grid.

    The grid starts at the first sample and ends at or before the last one.

    Returns:
        ``(grid (T,), {name: values (T,)})``.
    """
    grid = uniform_grid(float(time[0]), float(time[-1]), rate_hz)
    return grid, interpolate(grid, time, columns)


def interpolate(grid: np.ndarray, time: np.ndarray, columns: dict[str, np.ndarray]
                ) -> dict[str, np.ndarray]:
    """Columns given at ``time`` (strictly increasing), linearly interpolated at ``grid``."""
    return {name: np.interp(grid, time, values) for name, values in columns.items()}
