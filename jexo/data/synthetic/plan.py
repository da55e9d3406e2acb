"""Stride planning: the sequence of footholds a walker intends, step by step.

For each step (alternating legs) the planner picks, from the subject's style, the terrain
and the speed of the segment it falls in (:mod:`~jexo.data.synthetic.norms`), the intended
landing step length, step height, clearance and timing, with stride-to-stride variability
(a smooth AR(1) process, as real variability is correlated over strides) and a small
left/right asymmetry. It then places the footholds so that the *ankle-to-ankle* distance at
heel strike (the paper's landing step length) is the intended one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jexo.data.synthetic.foot import ankle_offset, stance_pitch
from jexo.data.synthetic.norms import step_norms
from jexo.data.synthetic.subjects import Subject
from jexo.data.synthetic.terrain import Segment

LEAD_IN_S = 4.0  # least time planned before t = 0 and after the end: every sample is mid-gait


@dataclass(frozen=True)
class Plan:
    """Per-step arrays (step i lands leg ``leg[i]`` at ``strike[i]``); see :class:`StepNorms`.

    ``x``, ``z`` are the flat-foot ankle position of each foothold (world, m), ``slope`` the
    ground's incline under it (rad), ``segment`` the index of the segment it belongs to.
    """

    leg: np.ndarray  # 0 left, 1 right
    strike: np.ndarray
    segment: np.ndarray
    x: np.ndarray
    z: np.ndarray
    slope: np.ndarray
    step_length: np.ndarray
    stance: np.ndarray
    clearance: np.ndarray
    strike_pitch: np.ndarray
    toe_off_pitch: np.ndarray
    foot_flat: np.ndarray
    heel_off: np.ndarray
    knee_contact: np.ndarray
    knee_loading: np.ndarray
    knee_midstance: np.ndarray
    knee_pre_swing: np.ndarray
    knee_late: np.ndarray
    lean: np.ndarray
    swing_peak: np.ndarray
    swing_x_lag: np.ndarray
    swing_x_lag_peak: np.ndarray
    pelvis_lead: np.ndarray
    speed_modulation: np.ndarray
    swing_allowance: np.ndarray
    landing_velocity: np.ndarray
    support_min: np.ndarray
    stride_time: np.ndarray  # strike[i + 2] - strike[i] (the stride that starts at step i)

    def __len__(self) -> int:
        return len(self.strike)


_NORM_FIELDS = ("step_length", "stance", "clearance", "strike_pitch", "toe_off_pitch",
                "foot_flat", "heel_off", "knee_contact", "knee_loading", "knee_midstance",
                "knee_pre_swing", "knee_late", "lean", "swing_peak", "swing_x_lag",
                "swing_x_lag_peak", "pelvis_lead", "speed_modulation", "swing_allowance",
                "landing_velocity", "support_min")


def segment_starts(segments: list[Segment]) -> np.ndarray:
    """Start time [s] of each segment (the trial starts at 0)."""
    return np.concatenate([[0.0], np.cumsum([s.duration_s for s in segments])[:-1]])


def plan_steps(subject: Subject, segments: list[Segment], rng: np.random.Generator) -> Plan:
    """Plan all steps of a trial made of ``segments`` (see the module docstring)."""
    starts = segment_starts(segments)
    total = starts[-1] + segments[-1].duration_s
    norms = [step_norms(subject, s) for s in segments]
    # At least one and a half strides either side: slow strides last up to 5 s.
    lead = max(LEAD_IN_S, 1.5 * max(n.stride_time for n in norms))
    rows, times, seg_index, legs = [], [], [], []
    t, leg = -lead, 0
    ar_length = ar_time = ar_clear = 0.0
    cv = subject.variability
    while t < total + lead:
        k = int(np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(segments) - 1))
        n = norms[k]
        # AR(1) stride-to-stride variability (correlation 0.5 from one step to the next).
        ar_length = 0.5 * ar_length + 0.87 * rng.normal()
        ar_time = 0.5 * ar_time + 0.87 * rng.normal()
        ar_clear = 0.5 * ar_clear + 0.87 * rng.normal()
        side = 1.0 if leg == 0 else -1.0
        row = {f: getattr(n, f) for f in _NORM_FIELDS}
        if segments[k].terrain.kind != "stairs":  # stairs fix the step length to the tread
            row["step_length"] *= (1.0 + 0.5 * subject.asymmetry * side) * (1 + cv * ar_length)
        row["clearance"] *= 1.0 + 2.5 * cv * ar_clear
        rows.append(row)
        times.append(t)
        seg_index.append(k)
        legs.append(leg)
        step_time = 0.5 * n.stride_time * (1.0 + 0.8 * cv * ar_time)
        t += step_time * (1.0 + 0.25 * subject.asymmetry * side)
        leg = 1 - leg
    cols = {f: np.array([r[f] for r in rows]) for f in _NORM_FIELDS}
    # The stance leg prepares the next step: it lowers the body for a step down (stairs
    # descent) and extends for a step up, so its late-stance knee follows the next step.
    for f in ("knee_midstance", "knee_pre_swing", "knee_late"):
        cols[f][:-1] = cols[f][1:]
    strike = np.array(times)
    segment = np.array(seg_index)
    stride_time = np.empty_like(strike)
    stride_time[:-2] = strike[2:] - strike[:-2]
    stride_time[-2:] = stride_time[-3]
    # Never a flight phase: a foot stays down until after the other one has landed, also
    # where the stride shortens at a change of speed (at least 5 % double support).
    step_time = np.r_[np.diff(strike), strike[-1] - strike[-2]]
    cols["stance"] = np.clip(np.maximum(cols["stance"], step_time / stride_time + 0.05), 0, 0.85)
    cols["heel_off"] = np.minimum(cols["heel_off"], cols["stance"] - 0.05)
    slope = np.array([segments[k].terrain.slope_rad for k in segment])
    x, z = _place_footholds(subject, segments, segment, strike, stride_time, slope, cols)
    return Plan(leg=np.array(legs), strike=strike, segment=segment, x=x, z=z, slope=slope,
                stride_time=stride_time, **cols)


def _place_footholds(subject, segments, segment, strike, stride_time, slope, cols):
    """Flat-foot ankle positions so that the ankle-to-ankle distance at landing is intended.

    On stairs the footholds sit on consecutive treads (the step length is the tread) and
    the height changes by one riser per step; on ramps by the slope.
    """
    h_a, foot = subject.ankle_height_m, subject.foot_length_m
    # The landing foot's ankle sits behind its flat position (rolling over the heel), the
    # trailing foot's ahead of it (heel rise): correct the spacing by both.
    lead_dx, lead_dz, _, _ = ankle_offset(cols["strike_pitch"], slope, h_a, foot)
    prev = np.r_[0, np.arange(len(strike) - 1)]
    trail_phase = (strike - strike[prev]) / stride_time[prev]
    trail_pitch, _ = stance_pitch(trail_phase, cols["strike_pitch"][prev],
                                  cols["foot_flat"][prev], cols["heel_off"][prev],
                                  cols["stance"][prev], cols["toe_off_pitch"][prev])
    trail_dx, trail_dz, _, _ = ankle_offset(trail_pitch, slope[prev], h_a, foot)
    kinds = np.array([segments[k].terrain.kind for k in segment])
    risers = np.array([segments[k].terrain.riser_m for k in segment])
    spacing = np.where(kinds == "stairs", cols["step_length"],
                       cols["step_length"] - lead_dx + trail_dx)
    spacing[0] = 0.0
    x = np.cumsum(spacing)
    rise = np.where(kinds == "stairs", risers, spacing * np.tan(slope))
    rise[0] = 0.0
    return x, np.cumsum(rise) + h_a

