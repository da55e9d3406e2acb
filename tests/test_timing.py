"""The reference-timing measurement recovers lags built into scripted references."""

import numpy as np
import pytest

from jexo.evaluate import lag, timing
from jexo.names import FEATURES, JOINTS, SIDES
from jexo.propagate.step import hold_delay_s


def gait(t, cycle_s, offset=0.0):
    """A hip-like periodic trajectory with harmonics (rad)."""
    x = 2.0 * np.pi * (t / cycle_s + offset)
    return 0.4 * np.sin(x) + 0.12 * np.sin(2 * x + 0.7) + 0.05 * np.cos(3 * x)


@pytest.mark.parametrize("true_lag_s", [0.165, -0.06, 0.0, 0.021])
def test_signal_lag_recovers_a_built_in_lag(true_lag_s):
    rng = np.random.default_rng(0)
    cycle, dt = 3.3, 0.05
    t = np.arange(0.0, 40.0, dt)
    wearer = gait(t, cycle)
    reference = gait(t - true_lag_s, cycle) + 0.01 * rng.standard_normal(t.size)
    got = timing.signal_lag(reference, wearer, dt, cycle)
    assert got.lag_s == pytest.approx(true_lag_s, abs=0.006)
    assert got.lag_pct == pytest.approx(100 * true_lag_s / cycle, abs=0.2)
    assert got.correlation > 0.99


def test_runs_are_not_bridged():
    """Two runs whose joint would fake a lag if they were concatenated."""
    cycle, dt = 2.0, 0.01
    t = np.arange(0.0, 10.0, dt)
    a = np.r_[gait(t, cycle), gait(t, cycle, 0.37)]
    ref = np.r_[gait(t - 0.1, cycle), gait(t - 0.1, cycle, 0.37)]
    run = np.r_[np.zeros(t.size), np.ones(t.size)]
    assert timing.signal_lag(ref, a, dt, cycle, run).lag_s == pytest.approx(0.1, abs=0.002)


def test_cycle_and_phase_offset():
    t = np.arange(0.0, 20.0, 0.01)
    phase = np.mod(100 * t / 2.5, 100)
    assert timing.cycle_from_phase(t, phase) == pytest.approx(2.5, abs=0.011)
    est = np.mod(phase - 4.0 + np.random.default_rng(1).normal(0, 2, t.size), 100)
    assert timing.phase_offset(est, phase) == pytest.approx(-4.0, abs=0.2)
    # Across the wrap: 99 % vs 1 % is -2 %, not +98 %.
    assert timing.phase_offset([99.0], [1.0]) == pytest.approx(-2.0)


def test_hold_delay():
    assert hold_delay_s(0.01, 0.021, 0.002) == pytest.approx(0.005 + 0.002 + 0.0105)


def test_breakdown_recovers_each_stage_lag():
    """Scripted stage references lag the logged joints by known amounts, per stage."""
    cycle, dt = 2.8, 0.05
    t = np.arange(0.0, 60.0, dt)
    n = t.size
    stage_lags = (0.02, 0.05, 0.12, 0.15, -0.01)  # cpm_labels .. controller
    kin = np.zeros((n, 8))
    refs = np.zeros((n, len(lag.STAGES), 8))
    for j in range(len(JOINTS)):
        kin[:, j] = gait(t, cycle, 0.5 * (j % 2) + 0.2 * (j // 2))
        for k, delay in enumerate(stage_lags):
            refs[:, k, j] = gait(t - delay, cycle, 0.5 * (j % 2) + 0.2 * (j // 2))
    labels = np.zeros((n, 12))
    mu_f = np.zeros((n, 12))
    for leg, s in enumerate(SIDES):
        true = 2 * np.pi * np.mod(t / cycle + 0.5 * leg, 1.0)
        est = true - 2 * np.pi * 0.03  # the FEM's phase 3 % behind
        c, sn = FEATURES.index(f"phase_cos_{s}"), FEATURES.index(f"phase_sin_{s}")
        labels[:, c], labels[:, sn] = np.cos(true), np.sin(true)
        mu_f[:, c], mu_f[:, sn] = np.cos(est), np.sin(est)
    speed = np.full(n, 0.16)
    result = lag.breakdown(t, np.zeros(n), speed, kin, labels, refs, mu_f)
    band = result["bands"]["0.14-0.19"]
    assert band["cycle_s"] == pytest.approx(cycle, abs=dt)
    assert band["fem_phase_offset_pct"] == pytest.approx(-3.0, abs=0.05)
    assert band["fem_phase_delay_ms"] == pytest.approx(0.03 * cycle * 1e3, rel=0.03)
    for stage, delay in zip(lag.STAGES, stage_lags, strict=True):
        for kind in ("hip", "knee"):
            assert band["lag_ms"][stage][kind] == pytest.approx(delay * 1e3, abs=4.0)
    assert "0.10-0.14" not in result["bands"]


def test_closed_loop_lag_summary_per_speed_skips_missing_values():
    rows = [{"speed": 0.14, "lag_hip_ms": v} for v in (10.0, 30.0, None, 20.0)]
    rows += [{"speed": 0.19, "lag_hip_ms": float("nan"), "lag_own_knee_pct": -3.0}]
    summary = timing.summarize_closed_loop_lags(rows)
    assert summary["0.14"]["lag_hip_ms"] == {"median": 20.0, "p10": 12.0, "p90": 28.0, "n": 3}
    assert "lag_hip_ms" not in summary["0.19"]
    assert summary["0.19"]["lag_own_knee_pct"]["median"] == -3.0
    table = timing.closed_loop_lag_markdown(summary)
    assert "| 0.14 | reference vs joints | +20 [+12, +28] | - | - | - |" in table
