"""How a walker's step depends on speed and terrain: the norms the stride planner uses.

Level walking, from real normative data at five speeds (Schwartz, Rozumalski & Trost 2008,
J Biomech 41:1639; bundled in :mod:`jexo.data.synthetic.normative`), as functions of the
dimensionless speed v* = v / sqrt(g L), L = 0.530 x height (trochanter height, Winter):

- Step length (speed x step time) SL* = 1.085 v*^0.4275 leg lengths (the five groups'
  means within 0.007), so cadence rises as v*^0.57; the landing step length (ankle to
  ankle at heel strike, the paper's l) is SL / :data:`STRIDE_OVER_STEPS`. Subjects scale it
  by their ``step_length_scale`` (SD 6 %, the data's SD at free speed).
- Stance share 0.5566 + 0.2953 exp(-v* / 0.1952) (the groups' foot-off, 68 % to 56 %,
  within 0.006) + 0.015 for adults (toe-off 60-62 % at 1.35 m/s, Perry & Burnfield 2010),
  softly limited to :data:`STANCE_MAX` = 0.75.
- The shape (heel rise, foot pitch, stance knee keyframes, swing lift and timing, pelvis
  lead; :data:`LEVEL_SHAPE`) fitted per group by ``scripts/fit_level_norms.py`` so that
  hip and knee, computed by inverse kinematics from the resulting foot paths, match the
  group's mean curves (r >= 0.98) with ranges of motion aimed at adults (knee ROM in the
  upper, hip ROM in the lower half of the data's band).

Below the data (v* < 0.17, ~0.5 m/s for an adult; the exoskeleton's 0.1-0.4 m/s
rehabilitation treadmill speeds): step length and cadence follow the same power law, which
Wu et al. 2019 (Sci Rep 9:18079; 8 adults, treadmill, 0.1-0.6 m/s) found still valid there;
stance keeps rising as double support lengthens (Wu et al. 2019; Smith, Lemaire & Nantel
2018, PLoS ONE 13:e0203934, 30 adults at 0.2-0.8 m/s) up to 0.75. The shape at two knots
below the data (0.1 and 0.3 m/s) is fitted to a documented rule
(``rehabilitation_target`` in scripts/fit_level_norms.py): the slowest group's mean
curves, time-warped to the longer stance and scaled to ranges of motion that continue the
trend of the two slowest groups per unit of v* at half its slope (ranges of motion keep
shrinking, as both studies report for very slow walking, but more gently than a straight
extrapolation, which would take the swing knee below what clears the foot). Result at
0.1 / 0.14 / 0.19 m/s (a 1.74 m adult): hip ROM ~25 / 27 / 28 deg, peak swing knee ~43 /
43 / 45 deg, stance 0.75, strides ~4.7 / 3.9 / 3.3 s (the paper's online test: ~300
strides in 15 min at 0.14-0.19 m/s, ~3 s).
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
    landing_velocity: float = 1.0  # swing ankle's forward speed at landing / the rolling foot's
    support_min: float = 0.0  # double support: hip from the legs' weighted mean (0) or lower (1)


# Level walking shape per dimensionless speed v* = v / sqrt(g L) (L = LEG_LENGTH_HEIGHTS x
# height): values at the knots, linear in between, held beyond the ends. The knots are
# 0.1 and 0.3 m/s of a 1.74 m adult (v* = 0.033, 0.100: below the data, by the rule in
# the module docstring) and the five speed groups of Schwartz et al. 2008; fitted by
# scripts/fit_level_norms.py.
LEG_LENGTH_HEIGHTS = 0.530  # greater trochanter height / body height (Winter, Table 4.1)
GRAVITY = 9.81
STEP_LENGTH_COEFFICIENT, STEP_LENGTH_EXPONENT = 1.085, 0.4275
STANCE_FIT = (0.5566, 0.2953, 0.1952)
STANCE_MAX = 0.75
ADULT_STANCE_OFFSET = 0.015
MIN_STANCE_KNEE = math.radians(0.5)
SHAPE_KNOTS = (0.033, 0.100, 0.172, 0.290, 0.429, 0.560, 0.694)
LEVEL_SHAPE = {  # angles in degrees, fractions of the stride or the stance, metres
    "heel_off": (0.7821, 0.7116, 0.7504, 0.7862, 0.8206, 0.8332, 0.845),  # fraction of stance
    "toe_off_pitch": (21.07, 43.21, 65.85, 67.9, 58.38, 60.33, 60.37),
    "strike_pitch": (8.233, 9.081, 10, 13, 16, 20, 22),  # foot-floor angle, not fitted
    "foot_flat": (0.108, 0.108, 0.108, 0.101, 0.091, 0.084, 0.084),
    "knee_contact": (0.5473, 1.957, 2.663, 0.2463, 1.693, 4.291, 4.274),
    "knee_loading": (7.076, 8.349, 8.14, 11.25, 20.61, 23.96, 22.26),
    "knee_midstance": (2.659, 2.545, 2.472, 3.071, 3.003, 3.005, 2.443),
    "knee_pre_swing": (10.09, 14.69, 17.66, 11.06, 12.24, 8.924, 2.072),
    "knee_late": (18.71, 22.43, 29.95, 44.04, 38.89, 35.8, 30.89),
    "lean": (0.4637, 0.6108, 0.77, 1.29, 1.91, 2.4, 2.4),
    "swing_peak": (0.4416, 0.4032, 0.3782, 0.1955, 0.231, 0.2448, 0.27),
    "swing_x_lag": (0.04651, 0.09702, 0.09726, 0.1068, 0.1173, 0.1048, 0.1131),
    "swing_x_lag_peak": (0.7536, 0.7753, 0.8346, 0.7138, 0.707, 0.7051, 0.6936),
    "pelvis_lead": (0.3514, 0.4001, 0.4232, 0.4485, 0.4562, 0.4675, 0.4721),
    "clearance": (0.05682, 0.05228, 0.06636, 0.1222, 0.1318, 0.1392, 0.1542),  # cohort 12 cm
    "speed_modulation": (0.0221, 0.02973, 0.038, 0.065, 0.096, 0.12, 0.12),
    "landing_velocity": (0.8823, 1.058, 1.039, 0.9156, 0.7736, 1.134, 1.171),
    "support_min": (0.02349, 0.07901, 0.0002521, 0.168, 0.09376, 0, 0.023),
}
_DEGREES = ("toe_off_pitch", "strike_pitch", "knee_contact", "knee_loading", "knee_midstance",
            "knee_pre_swing", "knee_late", "lean")


def leg_length_for_speed(subject: Subject) -> float:
    """The leg length L [m] that makes speeds dimensionless (v / sqrt(g L))."""
    return LEG_LENGTH_HEIGHTS * subject.height_m


def dimensionless_speed(subject: Subject, speed_m_s: float) -> float:
    return speed_m_s / math.sqrt(GRAVITY * leg_length_for_speed(subject))


def own_step_length(v_star: float) -> float:
    """Self-selected dimensionless step length (speed x step time / L) at ``v_star``.

    Schwartz et al. 2008's five groups fit SL* = 1.085 v*^0.4275 (residuals < 0.007);
    the power law (Grieve 1968) is extrapolated below their slowest group: it still holds
    at 0.1-0.6 m/s (Wu et al. 2019, Sci Rep 9:18079, treadmill, 8 adults).
    """
    return STEP_LENGTH_COEFFICIENT * max(v_star, 0.01) ** STEP_LENGTH_EXPONENT


def own_stance(v_star: float) -> float:
    """Stance share of the stride (ipsilateral foot-off) at ``v_star``.

    Schwartz's foot-off (68, 62, 59, 58, 56 % at v* = 0.17-0.69) fits
    0.5566 + 0.2953 exp(-v* / 0.1952) within 0.006; below their slowest group that rise
    would pass 0.78 at the paper's 0.14 m/s, so it is softly limited to :data:`STANCE_MAX`
    (double support 50 %): slow walking lengthens double support most (Wu et al. 2019;
    Smith et al. 2018, PLoS ONE 13:e0203934), but no normative data gives its end value.
    :data:`ADULT_STANCE_OFFSET` is added first: adults' toe-off at ~1.35 m/s is 60-62 %
    (Perry & Burnfield 2010), ~1.5 % later than the children's at the same v*.
    """
    s = STANCE_FIT[0] + STANCE_FIT[1] * math.exp(-v_star / STANCE_FIT[2]) + ADULT_STANCE_OFFSET
    k = 0.01
    return STANCE_MAX - k * math.log1p(math.exp((STANCE_MAX - s) / k))


def level_shape(v_star: float, table: dict | None = None) -> dict[str, float]:
    """The level-walking shape parameters at dimensionless speed ``v_star`` (SI units)."""
    out = {}
    for name, values in (table or LEVEL_SHAPE).items():
        value = float(np.interp(v_star, SHAPE_KNOTS, values))
        out[name] = math.radians(value) if name in _DEGREES else value
    return out


def step_norms(subject: Subject, segment: Segment) -> StepNorms:
    """The nominal step of ``subject`` on ``segment`` (its terrain, speed and overrides)."""
    terrain = segment.terrain
    if terrain.kind == "stairs":
        return _stairs(subject, segment)
    speed = segment.speed_m_s
    leg = leg_length_for_speed(subject)
    length = segment.step_length_m or (
        own_step_length(dimensionless_speed(subject, speed)) * leg / STRIDE_OVER_STEPS
        * subject.step_length_scale)
    if segment.step_velocity_m_s:
        stride_time = length / segment.step_velocity_m_s
    else:
        stride_time = 2.0 * STRIDE_OVER_STEPS * length / speed
    # Cadence-equivalent speed: what the timing says, whatever set it.
    v_star = dimensionless_speed(subject, 2.0 * STRIDE_OVER_STEPS * length / stride_time)
    shape = level_shape(v_star)
    stance = own_stance(v_star)
    incline = terrain.incline_deg if terrain.kind == "ramp" else 0.0
    up, down = max(incline, 0.0), max(-incline, 0.0)
    swing, knee = subject.swing_scale, subject.stance_knee_rad
    clearance = segment.clearance_m or (subject.clearance_m / 0.12 * shape["clearance"]
                                        * swing)
    toe_off = shape["toe_off_pitch"] * swing + math.radians(0.5 * up)
    if segment.clearance_m is not None:
        # A low foot lift is a flat toe-off (shuffling): the heel rise alone lifts the
        # ankle, so it may use at most 60 % of the instructed clearance.
        toe_off = min(toe_off, heel_rise_pitch(subject, 0.6 * segment.clearance_m))
    deg = math.radians
    return StepNorms(
        step_length=length * (1.0 - 0.01 * up - 0.008 * down),
        stride_time=stride_time,
        stance=stance,
        clearance=clearance + 0.3 * length * math.tan(deg(up)),
        strike_pitch=shape["strike_pitch"] + deg(-0.8 * down + 0.5 * up),
        toe_off_pitch=toe_off,
        foot_flat=shape["foot_flat"] + 0.004 * down,
        heel_off=(shape["heel_off"] - 0.01 * up) * stance,
        # A straighter-kneed subject still flexes (the reach is even in the knee angle).
        knee_contact=max(shape["knee_contact"] + knee, MIN_STANCE_KNEE) + deg(0.8 * up
                                                                             + 0.3 * down),
        knee_loading=max(shape["knee_loading"] + knee, MIN_STANCE_KNEE) + deg(0.5 * up
                                                                             + 1.5 * down),
        knee_midstance=max(shape["knee_midstance"] + knee, MIN_STANCE_KNEE) + deg(0.5 * up
                                                                                 + 1.0 * down),
        knee_pre_swing=max(shape["knee_pre_swing"] + knee, MIN_STANCE_KNEE) + deg(1.0 * down),
        knee_late=shape["knee_late"] * swing + deg(1.0 * down),
        lean=shape["lean"] + deg(0.5 * up - 0.2 * down),
        swing_peak=shape["swing_peak"],
        swing_x_lag=shape["swing_x_lag"],
        swing_x_lag_peak=shape["swing_x_lag_peak"],
        pelvis_lead=shape["pelvis_lead"],
        speed_modulation=shape["speed_modulation"],
        swing_allowance=0.15,
        landing_velocity=shape["landing_velocity"],
        support_min=shape["support_min"],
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
