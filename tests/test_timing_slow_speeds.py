"""The instructed protocol spends its slow share at the paper's speeds, every override told."""

import numpy as np

from jexo.data.synthetic.instructed import (
    SLOW_LEVEL_SHARE,
    SLOW_SPEED_RANGE_M_S,
    TRIAL_SHARE,
    instructed_protocol,
    step_length_range,
)
from jexo.data.synthetic.subjects import sample_subjects


def test_half_the_level_instructions_are_at_the_papers_speeds():
    seconds = 120.0
    for subject in sample_subjects(4, 3):
        specs = instructed_protocol(subject, np.random.default_rng(7), seconds)
        level = [seg for spec in specs if spec.trial_condition == "level" for seg in spec.segments]
        lo, hi = SLOW_SPEED_RANGE_M_S
        slow = [seg for seg in level if lo <= seg.speed_m_s <= hi]
        total = sum(seg.duration_s for seg in level)
        assert sum(seg.duration_s for seg in slow) >= 0.9 * SLOW_LEVEL_SHARE * TRIAL_SHARE[0] \
            * seconds
        assert sum(seg.duration_s for seg in slow) <= total
        # Step length and lift are each instructed there, over most of what is walkable.
        lengths = [seg.step_length_m for seg in slow if seg.step_length_m is not None]
        lifts = [seg.clearance_m for seg in slow if seg.clearance_m is not None]
        assert lengths and lifts
        for seg in slow:
            if seg.step_length_m is not None:
                a, b = step_length_range(subject, seg.speed_m_s)
                assert a - 1e-9 <= seg.step_length_m <= b + 1e-9
