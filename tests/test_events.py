"""Heel strikes and gait phase on strides constructed analytically."""

import numpy as np
import pytest
from _logs import jittery_time, strike_times, walk_columns

from jexo.data.events import (
    EventConfig,
    gait_phase,
    heel_strikes_from_load,
    heel_strikes_from_marks,
    phase_polar,
    stride_intervals,
)

DURATION_S, STRIDE_S = 5.0, 1.1


@pytest.fixture(scope="module")
def walk():
    time = jittery_time(DURATION_S, seed=4)
    return time, walk_columns(time, stride_s=STRIDE_S, first_strike_s=0.3)


@pytest.mark.parametrize("leg", ["l", "r"])
def test_strikes_from_load_are_the_constructed_ones(walk, leg):
    time, cols = walk
    found = heel_strikes_from_load(time, cols[f"fsr_{leg}"])
    expected = strike_times(DURATION_S, STRIDE_S, 0.3, leg)
    if leg == "r":
        # the right foot is loaded at the start: its first strike is not seen
        assert cols["fsr_r"][0] > 0
    np.testing.assert_allclose(found, expected, atol=1e-9)


def test_load_offset_scale_and_chatter_make_no_false_strikes(walk):
    time, cols = walk
    rng = np.random.default_rng(5)
    # Foot plates in raw counts with an offset, 3 % noise, and a bounce after each strike.
    load = 900.0 + 4.0 * cols["fsr_l"] + rng.normal(0, 0.03 * 800, len(time))
    expected = strike_times(DURATION_S, STRIDE_S, 0.3, "l")
    for t in expected:
        bounce = (time > t + 0.05) & (time < t + 0.07)
        load[bounce] = 900.0  # momentary unloading just after the strike
    found = heel_strikes_from_load(time, load)
    assert len(found) == len(expected)
    np.testing.assert_allclose(found, expected, atol=0.01)


def test_constant_load_has_no_strikes():
    time = np.linspace(0, 3, 1000)
    assert heel_strikes_from_load(time, np.full(1000, 5.0)).size == 0


@pytest.mark.parametrize("held", [False, True])
def test_strikes_from_marks(held):
    time = np.arange(600) / 200.0
    expected = np.array([0.5, 1.6, 2.7])
    marks = np.zeros(600)
    for t in expected:
        i = int(round(t * 200))
        marks[i:i + (80 if held else 1)] = 1.0
    marks[0] = 1.0  # a mark at the first sample is not a strike
    np.testing.assert_allclose(heel_strikes_from_marks(time, marks), expected, atol=1e-12)


def test_phase_rises_linearly_between_strikes_and_is_nan_outside():
    strikes = np.array([0.3, 1.4, 2.5, 3.6])
    time = np.arange(0, 4.0, 0.01)
    phase = gait_phase(time, stride_intervals(strikes))
    for start, end in zip(strikes[:-1], strikes[1:], strict=True):
        inside = (time >= start) & (time < end)
        np.testing.assert_allclose(phase[inside], 100 * (time[inside] - start) / (end - start),
                                   atol=1e-9)
    outside = (time < strikes[0]) | (time >= strikes[-1])
    assert np.all(np.isnan(phase[outside])) and outside.any()
    assert np.nanmin(phase) >= 0 and np.nanmax(phase) < 100


def test_a_pause_longer_than_a_stride_gets_no_phase():
    strikes = np.array([0.0, 1.0, 9.0, 10.0])
    intervals = stride_intervals(strikes, EventConfig(max_stride_s=6.0))
    np.testing.assert_allclose(intervals, [[0.0, 1.0], [9.0, 10.0]])
    assert np.isnan(gait_phase(np.array([5.0]), intervals)[0])


def test_polar_form_is_on_the_unit_circle():
    cos, sin = phase_polar(np.array([0.0, 25.0, 50.0, 75.0]))
    np.testing.assert_allclose(cos, [1, 0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(sin, [0, 1, 0, -1], atol=1e-12)
