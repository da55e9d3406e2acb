"""The instructed protocol: it spans the therapist's command ranges, the walker does what it
is told, and at a fixed belt speed the gait features vary on their own (issue 15, data)."""

from __future__ import annotations

import numpy as np
import pytest

from jexo.data.synthetic.instructed import (
    STRIDE_TIME_RANGE_S,
    instructed_protocol,
    step_length_range,
)
from jexo.data.synthetic.intent import intended_gait
from jexo.data.synthetic.norms import STRIDE_OVER_STEPS
from jexo.data.synthetic.subjects import sample_subjects
from jexo.names import COMMAND_RANGES


def _segments(specs):
    return [(spec, row) for spec in specs for row in spec.segment_table()]


def test_protocol_spans_the_command_ranges():
    """Over 9 subjects x 2 conditions x 2 instructed minutes each the instructions reach the
    ends of every override range the page and jexo.Command accept. (The default cohort has 1
    minute per condition; since half the level time is at 0.1-0.25 m/s, whose 2-3 s strides
    leave fewer instructions, one minute does not always reach the shortest steps: seed 0's
    shortest is 0.173 m, seeds 1 and 2 reach 0.126 and 0.146 m.)"""
    rows = []
    for s, subject in enumerate(sample_subjects(9, 0)):
        for c in range(2):
            rows += _segments(instructed_protocol(subject, np.random.default_rng((0, s, c, 1)),
                                                  120.0))
    level = [r for spec, r in rows if r["condition"] in ("level", "ramp_up", "ramp_down")]
    length = [r["step_length_m"] for r in level if r["step_length_m"] is not None]
    lift = [r["clearance_m"] for r in level if r["clearance_m"] is not None]
    velocity = [r["speed_m_s"] / (2 * STRIDE_OVER_STEPS) for r in level]
    for values, name, slack in ((length, "step_length", 0.05), (lift, "step_clearance", 0.03),
                                (velocity, "step_velocity", 0.05)):
        lo, hi = COMMAND_RANGES[name]
        assert min(values) <= lo + slack and max(values) >= hi - slack, (name, min(values),
                                                                          max(values))
    risers = {abs(r["riser_m"]) for _, r in rows if r["riser_m"]}
    assert max(risers) == pytest.approx(COMMAND_RANGES["step_height"][1])
    # Every instruction kind occurs alone and combined, and there are stairs both ways.
    told = [r["instruction"] for _, r in rows if r["instruction"]]
    for word in ("longer steps", "shorter steps", "higher lift", "lower lift", "quicker",
                 "slower"):
        assert any(t == word for t in told), word
        assert any(word in t and "," in t for t in told), word
    conditions = {spec.trial_condition for spec, _ in rows}
    assert {"level", "ramp_up", "ramp_down", "stairs_up", "stairs_down"} <= conditions


def test_step_lengths_stay_within_walkable_cadence():
    subject = sample_subjects(1, 0)[0]
    for speed in (0.1, 0.19, 0.4, 1.0, 1.7):
        lo, hi = step_length_range(subject, speed)
        stride_time = 2 * STRIDE_OVER_STEPS * np.array([lo, hi]) / speed
        assert lo < hi
        assert STRIDE_TIME_RANGE_S[0] - 1e-9 <= stride_time.min()
        assert stride_time.max() <= STRIDE_TIME_RANGE_S[1] + 1e-9


@pytest.fixture(scope="module")
def instructed_strides():
    """Level instructed strides of 6 subjects, by the FK of their intended joint angles,
    with the segment (belt speed, instruction) each lies in."""
    out = []
    for s, subject in enumerate(sample_subjects(6, 21)):
        specs = instructed_protocol(subject, np.random.default_rng((21, s)), 150.0)
        for spec in (x for x in specs if x.trial_condition == "level"):
            gait = intended_gait(subject, list(spec.segments), 100.0, s)
            table = spec.segment_table()
            for stride in gait["strides"]:
                start = stride["start_s"]
                seg = [g for g in table if g["start_s"] <= start < g["start_s"] + g["duration_s"]]
                # Whole strides inside one segment, after its first stride (settled).
                if seg and seg[0]["start_s"] + 0.5 * seg[0]["duration_s"] / 3 < start and (
                        stride["end_s"] <= seg[0]["start_s"] + seg[0]["duration_s"]):
                    out.append({**stride, "segment": seg[0], "trial": spec.name,
                                "subject": subject.id})
    return out


def test_walker_follows_the_instruction(instructed_strides):
    told = [s for s in instructed_strides if s["segment"]["step_length_m"] is not None]
    assert len(told) > 30
    error = np.array([s["step_length_m"] - s["segment"]["step_length_m"] for s in told])
    assert np.median(np.abs(error)) < 0.02
    speed = np.array([s["segment"]["speed_m_s"] for s in instructed_strides])
    velocity = np.array([s["step_velocity_m_s"] for s in instructed_strides])
    # Steady strides: v = l / T ~ belt speed / (2 x 1.07) whatever the step length.
    assert np.median(np.abs(velocity / (speed / (2 * STRIDE_OVER_STEPS)) - 1)) < 0.1


def test_features_are_decorrelated_at_a_fixed_belt_speed(instructed_strides):
    """Centred on each (trial, belt speed) group: |r| of step length, clearance and step
    velocity bounded; self-selected walking has r(l, v) ~ 0.95 over a cohort."""
    groups = {}
    for s in instructed_strides:
        groups.setdefault((s["subject"], s["trial"], s["segment"]["speed_m_s"]), []).append(s)
    keys = ("step_length_m", "step_clearance_m", "step_velocity_m_s")
    centred = []
    for members in groups.values():
        if len(members) >= 4:
            x = np.array([[m[k] for k in keys] for m in members])
            centred.append(x - x.mean(axis=0))
    x = np.concatenate(centred)
    assert len(x) > 40
    r = np.corrcoef(x, rowvar=False)
    assert abs(r[0, 1]) < 0.3, r  # step length vs clearance
    assert abs(r[1, 2]) < 0.3, r  # clearance vs step velocity
    assert abs(r[0, 2]) < 0.5, r  # step length vs velocity (transient strides only)
    # The features do vary within a speed: step length by tens of centimetres.
    assert np.ptp(x[:, 0]) > 0.2 and np.ptp(x[:, 1]) > 0.1
