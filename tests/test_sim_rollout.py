"""A tiny closed-loop sweep on CPU: the whole controller in the MJX loop, plausible metrics."""

from __future__ import annotations

import numpy as np
import pytest
from sim_tiny import run

from jexo.names import SAMPLE_RATE_HZ, WINDOW_LENGTH
from jexo.sim.metrics import finalize, init_accumulator
from jexo.sim.types import RolloutConfig

METRICS = set(finalize(init_accumulator()))


@pytest.fixture(scope="module")
def sweep():
    return run()


def test_every_condition_walks_without_falling(sweep):
    rows, _ = sweep
    assert len(rows) == 4
    for row in rows:
        # Tracking columns are NaN here: 1.5 s holds no complete stride after settling.
        numbers = [v for k, v in row.items() if isinstance(v, float) and k in METRICS]
        assert len(numbers) > 20 and np.all(np.isfinite(numbers)), row
        assert not row["fell"] and not row["unstable"], row
        assert row["fallback_share"] == 0.0
        # Walking at 0.14 m/s: hips and knees move a plausible range (0.1-1.5 rad).
        for joint in ("hip", "knee"):
            assert 0.1 < row[f"rom_{joint}"] < 1.5, (joint, row)
        # Both feet bear load on average, less than the wearer + exo weight (~890 N).
        assert 20.0 < row["foot_load_l"] + row["foot_load_r"] < 890.0


def test_transparent_rows_exchange_no_power_and_closed_rows_do(sweep):
    rows, _ = sweep
    config = RolloutConfig(duration_s=1.5)
    # The first step with a full window: 30 points of the 100 Hz grid, the first at the first
    # tick's sample.
    full_tick = int(np.ceil((WINDOW_LENGTH - 1) / SAMPLE_RATE_HZ / config.tick_s))
    first_update = int(np.ceil(full_tick / config.ticks_per_update))
    expected_share = 1.0 - first_update * config.ticks_per_update / (
        config.updates * config.ticks_per_update)
    for row in rows:
        if row["closed"] == 0:
            assert row["closed_share"] == 0.0
            assert row["power_hip"] == 0.0 and row["power_knee"] == 0.0
        else:
            assert row["closed_share"] == pytest.approx(expected_share, abs=1.5 / config.updates)
            assert abs(row["power_hip"]) + abs(row["power_knee"]) > 1e-3
            assert abs(row["power_hip"]) < 30 and abs(row["power_knee"]) < 30


def test_accumulated_power_equals_the_per_update_trace(sweep):
    rows, result = sweep
    trace = result.trace
    on = trace.K.sum(axis=-1) + trace.D.sum(axis=-1) > 0  # (B, U)
    for i, row in enumerate(rows):
        if row["closed"] == 0:
            continue
        from_trace = trace.power[i][on[i]].mean(axis=0)
        expect = [row[f"power_{j}"] for j in ("hip_l", "hip_r", "knee_l", "knee_r")]
        np.testing.assert_allclose(from_trace, expect, rtol=1e-3, atol=1e-4)


def test_impedance_pulls_the_joints_toward_the_reference(sweep):
    rows, result = sweep
    trace = result.trace
    late = trace.time[0] > 0.6  # closed loop engaged and settled

    def rms_to_reference(i):
        return float(np.sqrt(np.mean((trace.q[i][late] - trace.theta_d[i][late]) ** 2)))

    transparent = next(i for i, r in enumerate(rows) if r["closed"] == 0)
    stiff = next(i for i, r in enumerate(rows) if r["closed"] == 1 and r["k_scale"] == 1.0)
    assert rms_to_reference(stiff) < rms_to_reference(transparent)


def test_sweep_spec_gives_a_grid_or_a_random_design():
    from jexo.errors import ConfigError
    from jexo.sim.sweep import command_for, design, parse_spec

    rows = design(parse_spec("clearance=0.06,0.1;subjects=3;duration=2"))
    assert len(rows) == 6 and {r["subject"] for r in rows} == {0, 1, 2}
    overrides = command_for(rows[0]).overrides
    assert overrides == {"step_clearance_l": 0.06, "step_clearance_r": 0.06}
    randoms = design(parse_spec("k_scale=0.5:1.5;closed=0,1;random=50;seed=3"))
    assert len(randoms) == 50
    assert all(0.5 <= r["k_scale"] <= 1.5 and r["closed"] in (0.0, 1.0) for r in randoms)
    for bad in ("foo=1", "clearance=a", "clearance=0.1:0.2", "clearance"):
        with pytest.raises(ConfigError):
            parse_spec(bad)
