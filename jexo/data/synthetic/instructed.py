"""Instructed walking: the strides a lab collects by instructing its users as a therapist would.

A controller whose Command Predictor learns E[kinematics | features] can only answer a
therapist's override if the data vary the features on their own. Self-selected walking
does not: at the norms of each speed, step length, step velocity and clearance all grow
with speed together (r ~ 0.9). So each virtual subject also walks instructed trials: on a
treadmill at belt speeds from slow rehabilitation (0.1 m/s) to brisk walking (1.7 m/s; half
of the level time at 0.1-0.25 m/s, the speeds of exoskeleton gait training),
level and inclined, and on stairs, told every few strides to take longer or shorter steps
at the same belt speed (cadence adjusts), to lift the foot higher or lower, and to walk
quicker or slower (the belt speed changes), alone and combined.

The feasible joint space (features as :mod:`jexo.data.features` defines them):

- Step velocity is v = l / T per stride (T the stride duration). In steady walking at belt
  speed u the stride length is about ``2 x 1.07 x l`` (:data:`~jexo.data.synthetic.norms.
  STRIDE_OVER_STEPS`: the foot-roll offsets), so v ~ u / 2.14 whatever the step length: v
  is set by the belt speed, and "quicker / slower" is realised as a belt speed change.
  Only transient strides (a change of instruction or speed) and left/right asymmetry move v
  off u / 2.14 at a fixed speed: with steps l_L, l_R sharing one stride time
  T = 1.07 (l_L + l_R) / u, v_L = u l_L / (1.07 (l_L + l_R)). The protocol uses the
  transients (every instruction change) and each subject's own small asymmetry (+-2 %);
  an instructed asymmetry ("a longer step with the left leg") would move v_L at a fixed
  belt speed by the same fraction as l_L, and is left for later.
- l and u are independent within the cadence a person can walk: stride time
  T = 2.14 l / u within :data:`STRIDE_TIME_RANGE_S` (0.8 s: ~150 steps/min, the fast end of
  healthy cadence; 5 s: 24 steps/min, slower than the 0.1 m/s treadmill walking of stroke
  rehabilitation, ~30-40 steps/min), and l <= :data:`MAX_STEP_LENGTH_HEIGHTS` x height (a
  0.70 m step for the cohort's mean 1.74 m). So long steps are not possible at 0.1 m/s and
  short ones not at 1.7 m/s: over a cohort l and v keep a positive correlation through the
  speed, at a fixed belt speed they are uncorrelated.
- Clearance is independent of speed over the whole range (2-25 cm): a lower lift comes
  with a flatter toe-off (less heel rise: a shuffling gait), a higher one with more hip and
  knee flexion in swing (:func:`~jexo.data.synthetic.norms.step_norms`). Its lower end rises
  with the step length (:func:`lowest_clearance`: 2 cm up to 15 cm steps, ~13 cm at 70 cm
  steps), because a long step's trailing foot is lifted off by the leg unless the hip
  crouches; instructions are drawn within that floor, so at a fixed speed l and c keep a
  small positive correlation.
- Step height is set by the ground: stairs of 12-20 cm risers (instructed trials use a
  wider set than the self-selected ones), ramps of 5-10 deg (h = l tan(incline)).

Instructed segments are recorded in the log's sidecar (``segments``, each with its
``instruction``); the realism checks use self-selected trials only.
"""

from __future__ import annotations

import numpy as np

from jexo.data.synthetic.norms import STRIDE_OVER_STEPS, step_norms
from jexo.data.synthetic.subjects import Subject
from jexo.data.synthetic.terrain import (
    LEVEL,
    RAMP_INCLINES_DEG,
    STAIR_TREAD_M,
    Segment,
    ramp,
    stairs,
)
from jexo.data.synthetic.trial import TrialSpec
from jexo.names import COMMAND_RANGES

STRIDE_TIME_RANGE_S = (0.8, 5.0)
MAX_STEP_LENGTH_HEIGHTS = 0.40
BELT_SPEED_RANGE_M_S = (0.1, 1.7)  # v = u / 2.14 spans COMMAND_RANGES["step_velocity"]
RAMP_SPEED_RANGE_M_S = (0.1, 1.3)
# The speeds of exoskeleton gait training (the paper's users walk 0.14-0.19 m/s): a share of
# each subject's level instructed time is spent there, so every override is answered at the
# speeds the controller is used at (a log-uniform belt alone gives them few instructions:
# at 3 s strides an instruction lasts ~12 s, at 1 m/s ~4 s).
SLOW_SPEED_RANGE_M_S = (0.1, 0.25)
SLOW_LEVEL_SHARE = 0.5
STAIR_SPEED_RANGE_M_S = (0.3, 0.7)  # horizontal: stride time 0.8-1.9 s on 28 cm treads
INSTRUCTED_RISERS_M = (0.12, 0.14, 0.16, 0.18, 0.20)
STRIDES_PER_INSTRUCTION = (3, 5)
STAIR_STEPS_PER_INSTRUCTION = (4, 6)
TRIAL_KINDS = ("level", "ramp", "stairs")
TRIAL_SHARE = (0.6, 0.15, 0.25)  # of the instructed walking time
TRIAL_S = {"level": 60.0, "ramp": 30.0}
CHANGE_PROBABILITY = {"length": 0.6, "lift": 0.6, "speed": 0.25}
SELF_SELECTED_PROBABILITY = 0.15  # an instruction is lifted ("walk as you like")
SPEED_STEP_LOG = 0.8  # a belt speed change: factor up to e^0.8 = 2.2 up or down
MAX_STRIDE_TIME_CHANGE = 1.8
# Long steps cannot be taken with a low foot: the trailing foot is far behind the hip at
# toe-off, and unless the hip drops (crouch) the leg lifts it off. Measured on the
# generator (flat toe-off, requested 2-7 cm): clearance >= 2 cm + 0.2 x (l - 0.15 m), for
# the X2's 0.79 m leg; lengths scale with the leg.
CLEARANCE_FLOOR_SLOPE = 0.2
CLEARANCE_FLOOR_FROM_M = 0.15
REFERENCE_LEG_M = 0.79
_PHI3 = 1.2207440846057596  # root of x^4 = x + 1: Roberts' R3 sequence in 3-D
R3_STEPS = np.array([1 / _PHI3, 1 / _PHI3**2, 1 / _PHI3**3])


def max_belt_speed(subject: Subject) -> float:
    """The fastest belt [m/s] the subject can walk: the longest step at the quickest stride."""
    longest = min(COMMAND_RANGES["step_length"][1], MAX_STEP_LENGTH_HEIGHTS * subject.height_m)
    return longest * 2.0 * STRIDE_OVER_STEPS / STRIDE_TIME_RANGE_S[0]


def step_length_range(subject: Subject, speed_m_s: float) -> tuple[float, float]:
    """The landing step lengths [m] a subject can walk at ``speed_m_s`` (see module doc)."""
    stride_over_step = 2.0 * STRIDE_OVER_STEPS
    lo, hi = COMMAND_RANGES["step_length"]
    t_lo, t_hi = STRIDE_TIME_RANGE_S
    lo = max(lo, speed_m_s * t_lo / stride_over_step)
    hi = min(hi, MAX_STEP_LENGTH_HEIGHTS * subject.height_m, speed_m_s * t_hi / stride_over_step)
    if lo > hi:
        raise ValueError(f"no feasible step length at {speed_m_s} m/s for {subject.id}")
    return lo, hi


def lowest_clearance(subject: Subject, step_length_m: float) -> float:
    """The lowest clearance [m] the generator realises at a step length (module doc)."""
    relative = step_length_m * REFERENCE_LEG_M / subject.leg_length_m
    return COMMAND_RANGES["step_clearance"][0] + CLEARANCE_FLOOR_SLOPE * max(
        0.0, relative - CLEARANCE_FLOOR_FROM_M)


def instructed_protocol(subject: Subject, rng: np.random.Generator,
                        seconds: float) -> list[TrialSpec]:
    """The instructed trials of one subject in one controller condition, ~``seconds`` long."""
    specs: list[TrialSpec] = []
    if seconds <= 0:
        return specs
    for kind, share in zip(TRIAL_KINDS, TRIAL_SHARE, strict=True):
        budget, used, n = share * seconds, 0.0, 0
        up_first = int(rng.integers(2))  # ramps and stairs alternate up and down from here
        while used < budget - 5.0 or n < 1:
            n += 1
            up = (n + up_first) % 2 == 1
            if kind == "stairs":
                spec = _stairs_trial(subject, rng, f"instructed_stairs{n:02d}", up=up)
            else:
                incline = 0.0
                if kind == "ramp":
                    incline = float(rng.choice(RAMP_INCLINES_DEG)) * (1 if up else -1)
                duration = min(TRIAL_S[kind], max(budget - used, 15.0))
                speeds = None
                if kind == "level" and n == 1:  # the slow share first, its own trial
                    speeds = SLOW_SPEED_RANGE_M_S
                    duration = min(TRIAL_S[kind], max(SLOW_LEVEL_SHARE * budget, 15.0))
                spec = _treadmill_trial(subject, rng, f"instructed_{kind}{n:02d}", incline,
                                        duration, speeds)
            specs.append(spec)
            used += spec.duration_s
    return specs


def _log_uniform(rng, lo, hi) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def _stride_time(subject: Subject, segment: Segment) -> float:
    return step_norms(subject, segment).stride_time


def _treadmill_trial(subject, rng, name, incline_deg, duration_s,
                     speed_range_m_s=None) -> TrialSpec:
    """Belt walking (level or inclined): a self-selected start, then instructions, the belt
    within ``speed_range_m_s`` (None: the terrain's whole range)."""
    terrain = ramp(incline_deg) if incline_deg else LEVEL
    lo_u, hi_u = speed_range_m_s or (RAMP_SPEED_RANGE_M_S if incline_deg
                                     else BELT_SPEED_RANGE_M_S)
    hi_u = min(hi_u, max_belt_speed(subject))  # a 1.50 m user cannot step 1.7 m/s
    state = {"speed": _log_uniform(rng, lo_u, hi_u), "length": None, "lift": None,
             "told": None, "k": 0, "offset": rng.uniform(size=3)}
    segments: list[Segment] = []
    used = 0.0
    while used < duration_s:
        if segments:
            previous = _stride_time(subject, segments[-1])
            for _ in range(50):
                proposal = _instruct(subject, rng, terrain, state, (lo_u, hi_u))
                state = {**state, "k": proposal["k"]}
                ratio = _stride_time(subject, _segment(terrain, proposal, 1.0)) / previous
                # A person changes cadence by at most ~1.8x from one instruction to the next
                # (and the planner needs a stance foot through the change).
                if 1 / MAX_STRIDE_TIME_CHANGE <= ratio <= MAX_STRIDE_TIME_CHANGE:
                    state = proposal
                    break
            else:
                state = {**state, "told": None}
        strides = int(rng.integers(STRIDES_PER_INSTRUCTION[0], STRIDES_PER_INSTRUCTION[1] + 1))
        seg_s = strides * _stride_time(subject, _segment(terrain, state, 1.0))
        segments.append(_segment(terrain, state, seg_s))
        used += seg_s
    return TrialSpec(name, terrain.condition, tuple(segments), incline_deg=incline_deg or None,
                     instructed=True)


def _segment(terrain, state: dict, duration_s: float) -> Segment:
    return Segment(duration_s, terrain, state["speed"], step_length_m=state["length"],
                   clearance_m=state["lift"], instruction=state["told"])


def _instruct(subject, rng, terrain, state: dict, speed_range) -> dict:
    """The next instruction: change speed, step length and/or lift (at least one)."""
    change = {k: rng.uniform() < p for k, p in CHANGE_PROBABILITY.items()}
    if not any(change.values()):
        change[str(rng.choice(list(CHANGE_PROBABILITY)))] = True
    speed, length, lift, told = state["speed"], state["length"], state["lift"], []
    # A designed protocol, not a random one: the new values come from a low-discrepancy
    # sequence (Roberts' R3), so that a few dozen instructions already fill the
    # (speed, step length, lift) box evenly, without chance correlations.
    k = state["k"] + 1
    q = (state["offset"] + k * R3_STEPS) % 1.0
    own = step_norms(subject, Segment(1.0, terrain, speed))  # what the walker would do
    if change["speed"]:
        factor = float(np.exp(SPEED_STEP_LOG * (2.0 * q[0] - 1.0)))
        new = float(np.clip(speed * factor, *speed_range))
        told.append("quicker" if new > speed else "slower")
        speed = new
        own = step_norms(subject, Segment(1.0, terrain, speed))
    if change["length"]:
        if length is not None and rng.uniform() < SELF_SELECTED_PROBABILITY:
            length = None
            told.append("own step length")
        else:
            lo, hi = step_length_range(subject, speed)
            new = float(lo + q[1] * (hi - lo))
            told.append("longer steps" if new > (length or own.step_length) else "shorter steps")
            length = new
    if length is not None:  # a held step length the new speed cannot carry is adapted
        length = float(np.clip(length, *step_length_range(subject, speed)))
    floor = lowest_clearance(subject, length or own.step_length)
    if change["lift"]:
        if lift is not None and rng.uniform() < SELF_SELECTED_PROBABILITY:
            lift = None
            told.append("own foot lift")
        else:
            new = float(floor + q[2] * (COMMAND_RANGES["step_clearance"][1] - floor))
            told.append("higher lift" if new > (lift or own.clearance) else "lower lift")
            lift = new
    if lift is not None:
        lift = max(lift, floor)
    return {**state, "speed": speed, "length": length, "lift": lift, "told": ", ".join(told),
            "k": k}


def _stairs_trial(subject, rng, name, up: bool) -> TrialSpec:
    """A level approach, a flight with changing instructions (lift, pace), a level landing."""
    riser = float(rng.choice(INSTRUCTED_RISERS_M)) * (1 if up else -1)
    approach = float(rng.uniform(0.6, 1.0))
    segments = [Segment(float(rng.uniform(3, 4)), LEVEL, approach)]
    lift = None
    speed = float(rng.uniform(*STAIR_SPEED_RANGE_M_S))
    for k in range(int(rng.integers(2, 4))):
        told = []
        if k > 0 or rng.uniform() < 0.5:
            if rng.uniform() < 0.7:
                # Lift above the riser: the stair's clearance is riser + lift (going up).
                new = float(rng.uniform(0.02, 0.15))
                told.append("higher lift" if lift is None or new > lift else "lower lift")
                lift = new
            if rng.uniform() < 0.5 or not told:
                new = float(rng.uniform(*STAIR_SPEED_RANGE_M_S))
                told.append("quicker" if new > speed else "slower")
                speed = new
        steps = int(rng.integers(STAIR_STEPS_PER_INSTRUCTION[0],
                                 STAIR_STEPS_PER_INSTRUCTION[1] + 1))
        segments.append(Segment(steps * STAIR_TREAD_M / speed, stairs(riser), speed,
                                clearance_m=lift, instruction=", ".join(told) if told else None))
    segments.append(Segment(float(rng.uniform(3, 4)), LEVEL, approach))
    return TrialSpec(name, "stairs_up" if up else "stairs_down", tuple(segments),
                     stair_riser_m=riser, instructed=True)
