"""Resampling jittery 333 Hz signals onto the 100 Hz grid, against the known signals."""

import numpy as np
import pytest
from _logs import jittery_time

from jexo.data.resample import resample, uniform_grid


def test_grid_is_uniform_and_within_the_samples():
    time = jittery_time(3.0, seed=1) + 0.123
    grid, _ = resample(time, {})
    assert grid[0] == time[0] and grid[-1] <= time[-1] < grid[-1] + 0.01
    np.testing.assert_allclose(np.diff(grid), 0.01, atol=1e-12)


def test_ramp_is_reproduced_exactly():
    time = jittery_time(2.0, seed=2)
    _, out = resample(time, {"ramp": 3.0 * time - 1.0})
    grid = uniform_grid(time[0], time[-1])
    np.testing.assert_allclose(out["ramp"], 3.0 * grid - 1.0, atol=1e-12)


@pytest.mark.parametrize("frequency_hz", [0.5, 1.0, 5.0])
def test_sines_match_within_the_linear_interpolation_bound(frequency_hz):
    time = jittery_time(4.0, seed=3)
    omega = 2 * np.pi * frequency_hz
    grid, out = resample(time, {"sine": 0.7 * np.sin(omega * time + 0.3)})
    truth = 0.7 * np.sin(omega * grid + 0.3)
    # |error| <= max|f''| h^2 / 8 for linear interpolation, h the longest sample interval.
    bound = 0.7 * omega**2 * np.diff(time).max() ** 2 / 8
    assert np.max(np.abs(out["sine"] - truth)) <= bound


def test_on_grid_input_is_unchanged():
    time = np.arange(250) / 100.0
    values = np.random.default_rng(0).normal(size=250)
    grid, out = resample(time, {"x": values})
    np.testing.assert_allclose(grid, time, atol=1e-12)
    np.testing.assert_allclose(out["x"], values, atol=1e-9)
