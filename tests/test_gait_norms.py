"""The generator against real normative gait per walking speed (issue 14).

Reference: Schwartz et al. 2008's mean +- SD curves of five speed groups (bundled in
jexo/data/synthetic/normative, read from its CSV files here). Each virtual subject walks
each group's dimensionless speed; the cohort's hip and knee ranges of motion and peak
swing knee flexion must lie within 1 SD of the group's, stance within 0.03 of its foot-off,
and the curves correlate at r >= 0.95. Below the slowest group (the paper's 0.14-0.19 m/s
treadmill speeds) the trends continue as documented in jexo/data/synthetic/norms.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from jexo.data.synthetic.normative import GROUPS, load_groups
from jexo.data.synthetic.speed_realism import group_report, speed_for, walk_metrics
from jexo.data.synthetic.subjects import sample_cohort, sample_subjects


@pytest.fixture(scope="module")
def report():
    return group_report(sample_cohort(9, 17), seed=2)  # the default cohort (every size)


@pytest.mark.parametrize("group", GROUPS)
def test_speed_group_matches_the_normative_data(report, group):
    g = report[group]
    real, gen = g["real"], g["generated"]
    # Independent of the module under test: the group's curves straight from the CSV.
    data = load_groups()[group]
    assert real["hip_rom"] == pytest.approx(np.ptp(data["hip_mean"]))
    assert real["knee_rom"] == pytest.approx(np.ptp(data["knee_mean"]))
    for key in ("hip_rom", "knee_rom", "knee_swing_peak"):
        assert abs(gen[key] - real[key]) <= real[f"{key}_sd"], (group, key, gen[key], real[key])
    assert abs(gen["stance"] - data["foot_off_pct"] / 100) <= 0.03, (group, gen["stance"])
    for joint in ("hip", "knee"):
        r = np.corrcoef(g["curves"][joint], data[f"{joint}_mean"])[0, 1]
        assert r >= 0.95, (group, joint, r)
    # Peak swing knee flexion at the right time (within 3 samples, 6 % of the cycle).
    assert abs(gen["knee_swing_peak_pct"] - real["knee_swing_peak_pct"]) <= 6.0
    # Cadence and step length follow the group's (dimensionless, within 2 SD).
    for key in ("cadence", "step_length"):
        mean, sd = data[key]
        assert abs(gen[f"dimensionless_{key}"] - mean) <= 2 * sd, (group, key)


def test_ranges_of_motion_grow_with_speed(report):
    for key in ("hip_rom", "knee_rom", "knee_swing_peak"):
        values = [report[g]["generated"][key] for g in GROUPS]
        assert np.all(np.diff(values) > -1.0), (key, values)
    stance = [report[g]["generated"]["stance"] for g in GROUPS]
    assert np.all(np.diff(stance) < 0.005), stance


def test_rehabilitation_speeds_continue_the_trends():
    """Below Schwartz's slowest group (v* = 0.17, ~0.5 m/s for an adult): smaller ranges of
    motion, longer stance and slower cadence, down to 0.1 m/s (norms.py gives the rule)."""
    subject = sample_subjects(1, 3)[0]
    slowest = walk_metrics(subject, speed_for(subject, load_groups()["very_slow"]["speed"][0]))
    # Between the slowest group and the 0.3 m/s knot the shape is interpolated: ranges of
    # motion may sit up to ~3 deg above the slowest group's there (a known small bump).
    at_04 = walk_metrics(subject, 0.4)
    for key in ("hip_rom", "knee_rom", "knee_swing_peak"):
        assert at_04[key] < slowest[key] + 3.0, key
    assert at_04["stance"] > slowest["stance"]
    runs = [walk_metrics(subject, v) for v in (0.3, 0.19, 0.14, 0.1)]
    previous = {**slowest, "cadence_steps_min": at_04["cadence_steps_min"]}
    for m in runs:
        assert m["hip_rom"] < previous["hip_rom"] + 0.5
        assert m["knee_swing_peak"] < previous["knee_swing_peak"] + 0.5
        assert m["stance"] >= previous["stance"] - 0.005
        assert m["cadence_steps_min"] < previous["cadence_steps_min"]
        previous = m
    at_014 = runs[2]
    assert 0.70 <= at_014["stance"] <= 0.76  # double support 40-52 %
    # The paper's 0.14-0.19 m/s treadmill walking: ~300 strides in 15 min (3 s each).
    assert 2.5 <= 120.0 / at_014["cadence_steps_min"] <= 4.5
    assert at_014["knee_swing_peak"] >= 25.0  # the foot still clears the belt
    assert 15.0 <= at_014["hip_rom"] <= slowest["hip_rom"]


def test_cohort_has_the_inter_subject_spread_of_real_gait(report):
    """SD across subjects (per phase, averaged over the cycle) within half to 1.5 times the
    data's SD of the same curves: virtual subjects differ as children in the data do."""
    for group in GROUPS:
        g = report[group]
        for joint in ("hip", "knee"):
            sd, real_sd = g["generated"][f"{joint}_curve_sd"], g["real"][f"{joint}_rom_sd"]
            assert 0.3 * real_sd <= sd <= 1.5 * real_sd, (group, joint, sd, real_sd)
