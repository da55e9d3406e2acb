"""The names and conventions every part of jexo shares, defined once.

Sign convention (sagittal plane, SI units, radians):
- ``hip``: thigh relative to the backpack/pelvis, flexion (thigh forward) positive.
- ``knee``: shank relative to thigh, flexion positive (CORC reports knee flexion as
  negative: convert at the device boundary with :data:`CORC_SIGN`).
- ``trunk``: backpack IMU pitch, forward lean positive.
- Foot positions: x forward, z up, metres.

Orders below are the orders the models use; everything (loaders, models, UI, server
messages) indexes by these tuples.
"""

from __future__ import annotations

SIDES = ("l", "r")

# Joint order of references, K, D and torques.
JOINTS = ("hip_l", "hip_r", "knee_l", "knee_r")
JOINT_VELOCITIES = tuple("d" + j for j in JOINTS)
INTERACTION_TORQUES = ("tau_hip_l", "tau_hip_r", "tau_knee_l", "tau_knee_r")
FOOT_LOADS = ("fsr_l", "fsr_r")

# CORC sign per joint (hip, hip, knee, knee): multiply to go between jexo and CORC.
CORC_SIGN = (1.0, 1.0, -1.0, -1.0)

# --- The X2 log format (one trial = CSV + JSON sidecar of the same stem) ------------------
LOG_REQUIRED_COLUMNS = ("time", *JOINTS, "trunk", *INTERACTION_TORQUES, *FOOT_LOADS)
LOG_OPTIONAL_COLUMNS = (*JOINT_VELOCITIES, "heel_strike_l", "heel_strike_r")
LOG_COLUMNS = ("time", *JOINTS, *JOINT_VELOCITIES, "trunk", *INTERACTION_TORQUES,
               *FOOT_LOADS, "heel_strike_l", "heel_strike_r")

TRIAL_CONDITIONS = ("level", "ramp_up", "ramp_down", "stairs_up", "stairs_down", "mixed")
CONTROLLER_CONDITIONS = ("transparent", "assist")

# --- One raw sensor sample: the 333 Hz stream's values, in this order ---------------------
# The real-time loop's input, the UDP wire's sensor fields and the session recording's
# columns (the X2 log's columns without time, velocities included).
RAW_COLUMNS = (*JOINTS, *JOINT_VELOCITIES, "trunk", *INTERACTION_TORQUES, *FOOT_LOADS)

# --- The status of each reply: the real-time loop's, the wire's and the page's -------------
# The index is the code (the loop's int32 state, the wire's uint16). 0 = a fresh reference;
# every other status is a safe fallback (K = D = 0, transparent). The loop never sets
# "error" (the server's own: the controller raised).
STATUSES = ("ok", "window_filling", "bad_sensor", "sensor_gap", "late", "error", "bad_output")
OTHER_STATUS_CODE = 255  # a fallback a client's protocol version has no name for
STATUS_CODES = {name: code for code, name in enumerate(STATUSES)} | {"other": OTHER_STATUS_CODE}


def status_name(code: int) -> str:
    """The name of a status code; ``"other"`` for a code without one."""
    return STATUSES[code] if 0 <= code < len(STATUSES) else "other"


# --- FEM input: 15 channels at 100 Hz ------------------------------------------------------
# The paper's q = (theta, dtheta, theta_bp, tau_int, alpha, x, z). We keep the 4 joint angles,
# 4 joint velocities, the trunk pitch, the 4 interaction torques, and the left ankle's
# position relative to the right one (x forward, z up; forward kinematics of the logged
# angles). The foot-plate load share alpha is left out of the default input: the gait-phase
# labels are derived from the foot plates, and FSRs are the sensor that drifts the most; the
# channel list is a constant that a config can replace (``load_share_l`` is available).
CHANNELS = (
    *JOINTS,
    *JOINT_VELOCITIES,
    "trunk",
    *INTERACTION_TORQUES,
    "foot_dx",
    "foot_dz",
)
OPTIONAL_CHANNELS = ("load_share_l", "thigh_length", "shank_length")
# The segment lengths the X2 is fitted with [m], constant over a log (its sidecar): the
# default preset's FEM sees them beside CHANNELS (jexo.train.config).
SEGMENT_CHANNELS = ("thigh_length", "shank_length")
# Stride memory (jexo.data.stride_memory): per leg, the last completed stride's measured
# features and whether there is one yet; appended to the window as constant channels when a
# controller is trained with it (its artefact's channels say so).
MEMORY_KINDS = ("valid", "step_height", "step_length", "step_clearance", "step_velocity")
MEMORY_CHANNELS = tuple(f"memory_{k}_{s}" for s in SIDES for k in MEMORY_KINDS)
WINDOW_LENGTH = 30  # samples, 300 ms at 100 Hz (paper Sec. II-B)
WINDOW_STEP = 5  # samples, 50 ms (paper Sec. II-B)
SAMPLE_RATE_HZ = 100.0  # paper Sec. II-B
SENSOR_RATE_HZ = 333.0  # X2 / CORC rate

# --- FEM output: 12 gait features, per leg (paper f = (c_gp, s_gp, h, l, c, v)) -----------
FEATURE_KINDS = ("phase_cos", "phase_sin", "step_height", "step_length", "step_clearance",
                 "step_velocity")
FEATURES = tuple(f"{k}_{s}" for s in SIDES for k in FEATURE_KINDS)
FEATURE_UNITS = {"phase_cos": "1", "phase_sin": "1", "step_height": "m", "step_length": "m",
                 "step_clearance": "m", "step_velocity": "m/s"}

# --- The therapist's command: the physical range of each override ------------------------
# One definition for the page's sliders, the server's refusal of out-of-range values, the
# generated cohort's coverage (its protocol spans these ranges) and the evaluation's sweeps.
# SI units (m, m/s); the page shows them in cm and cm/s. Stairs of 15-20 cm bound the step
# height; the lengths, lifts and step velocities span slow rehabilitation walking (0.1 m/s,
# short shuffling steps) to brisk adult walking (step velocity v = l / stride time ~ half the
# walking speed in steady gait).
COMMAND_RANGES = {
    "step_height": (-0.20, 0.20),
    "step_length": (0.10, 0.70),
    "step_clearance": (0.02, 0.25),
    "step_velocity": (0.05, 0.80),
}
PHASE_ADVANCE_RANGE = (-25.0, 25.0)  # % of the gait cycle

# --- CPM output: 8 joint kinematics (angle and velocity per joint) ------------------------
OUTPUTS = (*JOINTS, *JOINT_VELOCITIES)

assert len(CHANNELS) == 15 and len(FEATURES) == 12 and len(OUTPUTS) == 8
assert len(RAW_COLUMNS) == 15


def feature_index(name: str) -> int:
    """Index of a feature name in :data:`FEATURES`, with a clear error for a typo."""
    try:
        return FEATURES.index(name)
    except ValueError:
        raise KeyError(f"unknown feature {name!r}; known: {', '.join(FEATURES)}") from None
