"""How a walker's step depends on speed and terrain: the norms the stride planner uses.

Level walking (numbers for a 1.74 m adult; lengths scale with height):
- Landing step length (ankle to ankle at heel strike, the paper's l) 0.635 m at 1.35 m/s
  (the LocoMuJoCo recording in shared/data), growing with speed as ``speed ** 0.58``: step
  length and cadence share the speed increase roughly 60/40 (Grieve & Gear 1966; Kirtley et
  al. 1985). At the exoskeleton treadmill speeds of 0.14 / 0.19 m/s this gives 0.17 /
  0.20 m steps and 2.6 / 2.2 s strides (the paper's 300 strides in 15 min: ~3 s).
- Stance 62 % of the stride at 1.35 m/s, rising to ~69 % at 0.14 m/s, i.e. double
  support from ~24 % to ~38 % (Perry & Burnfield, Gait Analysis, 2010: 60-62 % stance at
  normal speed, longer double support when slow).
- Stance knee flexion (loading response) ~18 deg at 1.35 m/s, smaller when slow, and
  ~35 deg at toe-off; foot strike angle ~22 deg, heel rise from ~50 % of the stride to
  ~52 deg at toe-off at normal speed, less when slow; ankle clearance 12 cm (the
  recording: 13 cm).
Ramps (McIntosh et al. 2006, inclines 0-10 deg): uphill lands with more hip and knee
flexion, an earlier heel rise and more trunk lean; downhill with more stance knee flexion
(loading response) and a flatter foot strike.
Stairs (Riener et al. 2002; Protopapadaki et al. 2007; McFadyen & Winter 1988): stance
~64 % (ascent) / ~62 % (descent), flat or fore-foot landing, knee flexed ~55-65 deg at
contact in ascent, extended at contact and flexing through stance in descent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from jexo.data.synthetic.foot import BALL_FRONT_FOOT_LENGTHS
from jexo.data.synthetic.subjects import REFERENCE_HEIGHT_M, Subject
from jexo.data.synthetic.terrain import Segment

NORMAL_SPEED_M_S = 1.35
STEP_LENGTH_AT_NORMAL_M = 0.635  # landing step length at 1.35 m/s, 1.74 m tall
STRIDE_OVER_STEPS = 1.07  # stride length / (2 x landing step length): foot-roll offsets
STAIR_SPEED_M_S = 0.5  # horizontal speed on stairs: ~107 steps/min on 28 cm treads


@dataclass(frozen=True)
class StepNorms:
    """Nominal parameters of one step (angles in rad, lengths in m, times in s)."""

    step_length: float  # intended landing step length (ankle to ankle)
    stride_time: float
    stance: float  # stance fraction of the stride
    clearance: float  # intended ankle clearance above the stance ankle, level part
    strike_pitch: float  # foot pitch at landing, + toes up (heel strike), - fore-foot
    toe_off_pitch: float  # heel rise at toe-off (positive number)
    foot_flat: float  # stride fraction at which the foot is flat
    heel_off: float  # stride fraction at which the heel rises
    knee_contact: float  # stance knee flexion at contact, loading response, mid-stance
    knee_loading: float
    knee_midstance: float
    knee_pre_swing: float  # stance knee at 82 % of stance (~ the other foot's landing)
    knee_late: float  # stance knee at toe-off (the trailing leg)
    lean: float  # trunk lean added by speed and terrain
    swing_peak: float  # swing fraction at which the foot is highest
    swing_x_lag: float  # how much the forward motion lags a smooth path (fraction)
    swing_x_lag_peak: float  # swing fraction at which it lags most
    pelvis_lead: float  # at landing, pelvis x = trailing ankle + pelvis_lead x step length
    speed_modulation: float  # fractional forward speed fluctuation within a step
    swing_allowance: float = 0.15  # m the hip may rise above the swing leg's reach mid-swing


def step_norms(subject: Subject, segment: Segment) -> StepNorms:
    """The nominal step of ``subject`` on ``segment`` (its terrain, speed and overrides)."""
    terrain, size = segment.terrain, subject.height_m / REFERENCE_HEIGHT_M
    if terrain.kind == "stairs":
        return _stairs(subject, segment)
    speed = segment.speed_m_s
    rel = min(speed / NORMAL_SPEED_M_S, 1.2)
    length = segment.step_length_m or (STEP_LENGTH_AT_NORMAL_M * size * subject.step_length_scale
                                       * rel ** 0.58)
    if segment.step_velocity_m_s:
        stride_time = length / segment.step_velocity_m_s
    else:
        stride_time = 2.0 * STRIDE_OVER_STEPS * length / speed
    # Cadence-equivalent speed: what the timing says, whatever set it.
    rel = min(2.0 * STRIDE_OVER_STEPS * length / stride_time / NORMAL_SPEED_M_S, 1.2)
    stance = 0.615 + 0.11 * math.exp(-rel * NORMAL_SPEED_M_S / 0.4)
    incline = terrain.incline_deg if terrain.kind == "ramp" else 0.0
    up, down = max(incline, 0.0), max(-incline, 0.0)
    clearance = segment.clearance_m or subject.clearance_m * (0.45 + 0.55 * rel)
    toe_off = math.radians(15.0 + 37.0 * rel ** 0.7 + 0.5 * up)
    if segment.clearance_m is not None:
        # A low foot lift is a flat toe-off (shuffling): the heel rise alone lifts the
        # ankle, so it may use at most 60 % of the instructed clearance.
        toe_off = min(toe_off, heel_rise_pitch(subject, 0.6 * segment.clearance_m))
    return StepNorms(
        step_length=length * (1.0 - 0.01 * up - 0.008 * down),
        stride_time=stride_time,
        stance=stance,
        clearance=clearance + 0.3 * length * math.tan(math.radians(up)),
        strike_pitch=math.radians(6.0 + 16.0 * rel ** 0.7 - 0.8 * down + 0.5 * up),
        toe_off_pitch=toe_off,
        foot_flat=0.12 - 0.03 * rel + 0.004 * down,
        heel_off=(0.8 - 0.02 * up) * stance,
        knee_contact=math.radians(2.0 + 2.0 * rel + 0.8 * up + 0.3 * down),
        knee_loading=math.radians(5.0 + 13.0 * rel + 0.5 * up + 1.5 * down),
        knee_midstance=math.radians(3.0 + 0.5 * up + 1.0 * down),
        knee_pre_swing=math.radians(4.5 + 1.0 * rel + 1.0 * down),
        knee_late=math.radians(12.0 + 23.0 * rel + 1.0 * down),
        lean=math.radians(2.0 * rel + 0.5 * up - 0.2 * down),
        swing_peak=0.3,
        swing_x_lag=0.08,
        swing_x_lag_peak=0.65,
        pelvis_lead=0.48,
        speed_modulation=0.10 * rel,
        swing_allowance=0.15,
    )


def heel_rise_pitch(subject: Subject, lift_m: float) -> float:
    """The heel-rise pitch [rad] at which rolling over the ball lifts the ankle ``lift_m``."""
    ball = BALL_FRONT_FOOT_LENGTHS * subject.foot_length_m
    h = subject.ankle_height_m
    pitch = np.linspace(0.0, math.radians(60.0), 601)
    rise = ball * np.sin(pitch) - h * (1.0 - np.cos(pitch))
    return float(np.interp(lift_m, rise, pitch))


def _stairs(subject: Subject, segment: Segment) -> StepNorms:
    terrain, size = segment.terrain, subject.height_m / REFERENCE_HEIGHT_M
    riser, ascending = abs(terrain.riser_m), terrain.riser_m > 0
    speed = segment.speed_m_s
    stride_time = 2.0 * terrain.tread_m / speed
    if segment.step_velocity_m_s:
        stride_time = terrain.tread_m / segment.step_velocity_m_s
    lift = segment.clearance_m or subject.clearance_m * 0.6
    if ascending:
        return StepNorms(
            step_length=terrain.tread_m, stride_time=stride_time, stance=0.64,
            clearance=riser + lift, strike_pitch=math.radians(-2.0),
            toe_off_pitch=math.radians(28.0), foot_flat=0.06, heel_off=0.45,
            knee_contact=math.radians(50.0 + 60.0 * (riser - 0.15) / size),
            knee_loading=math.radians(53.0 + 60.0 * (riser - 0.15) / size),
            knee_midstance=math.radians(8.0), knee_pre_swing=math.radians(12.0),
            knee_late=math.radians(40.0), lean=math.radians(6.0),
            swing_peak=0.5, swing_x_lag=0.25, swing_x_lag_peak=0.4, pelvis_lead=0.30,
            speed_modulation=0.0)
    return StepNorms(
        step_length=terrain.tread_m, stride_time=stride_time, stance=0.62,
        clearance=riser + 0.5 * lift, strike_pitch=math.radians(-18.0),
        toe_off_pitch=math.radians(18.0), foot_flat=0.10, heel_off=0.45,
        knee_contact=math.radians(8.0), knee_loading=math.radians(25.0),
        knee_midstance=math.radians(50.0), knee_pre_swing=math.radians(66.0),
        knee_late=math.radians(80.0),
        lean=math.radians(1.0), swing_peak=0.15, swing_x_lag=-0.25, swing_x_lag_peak=0.4,
        pelvis_lead=0.6,
        speed_modulation=0.0)
