"""Convert the LocoMuJoCo real walking recording into a jexo log (CSV + JSON sidecar).

This is also the worked example of bringing a lab's own data into jexo: map the lab's
columns to the log format's names, units and signs (:mod:`jexo.names`), fill in what the
lab did not record, write with :func:`jexo.data.log.write_trial` (which validates), and
check the result with ``jexo inspect``.

Time base: the source's ``time`` column says 100 Hz (0.00 .. 4.99 s), but its own
derivative columns are 5.0 times the numerical derivatives of the positions over that time
(pelvis: 1.35 m covered while ``dpelvis_tx`` averages 1.35 m/s), so the samples come at
500 Hz and the recording spans 1.0 s: about 92 % of one gait cycle at 1.35 m/s. The log gets
``time = index / 500 Hz``; it holds heel strikes and landings but no complete stride.

Mapping (the source is motion capture retargeted to LocoMuJoCo's ``full_humanoid`` model;
signs read off that model's joint axes and confirmed on the data, see below):
- ``hip_l/r`` = ``hip_flexion_l/r`` (thigh relative to pelvis, flexion positive);
  ``knee_l/r`` = ``knee_angle_l/r`` (flexion positive, as in jexo); velocities likewise.
- ``trunk`` = ``-pelvis_tilt``: the X2's hip joints and backpack ride on the pelvis, and the
  model's ``pelvis_tilt`` turns about the same axis as hip flexion, so a positive tilt is a
  backward (posterior) rotation. With this sign the absolute thigh angle is
  ``hip - trunk`` as jexo's kinematics assume, and the feet computed from pelvis position
  and joint angles touch the floor (lowest heel/toe height about 0 m, stance ankles nearly
  still); the opposite sign puts the feet 2-3 cm into the floor and makes stance ankles
  slide. ``lumbar_extension`` (torso relative to pelvis) is not needed.
- Segment lengths from the model: thigh 0.404 m (hip to knee), shank 0.400 m (knee to
  ankle).
- Interaction torques: 0 (no exoskeleton was worn).
- ``heel_strike_l/r``: 1 at the first sample where the heel comes within 1.5 cm of the
  floor after having been above 3 cm: the events a lab with motion capture would mark.
- ``fsr_l/r`` (the file has no foot loads): each foot is in contact from its heel strike
  until its lowest point (heel or toe, by forward kinematics including the ankle angle)
  rises above 3 cm; a contact's load ramps up over 0.1 s (loading response) and the body
  weight is shared between the feet in proportion, in units of body weight (0..1).

Usage: python scripts/convert_locomujoco.py [SOURCE.csv] [OUT.csv]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from jexo.data.log import write_trial

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SOURCE = Path("/work/shared/data/locomujoco_walk_1p35ms_100hz.csv")
DEFAULT_OUT = ROOT / "jexo" / "data" / "examples" / "real_walk_1p35ms.csv"

# LocoMuJoCo full_humanoid.xml geometry [m], in the pelvis / segment frames (x fwd, y up).
PELVIS_HEIGHT_M = 0.95  # pelvis body origin above the floor at pelvis_ty = 0
HIP_OFFSET_M = (-0.056276, -0.07849)  # hip joint in the pelvis frame
THIGH_M = 0.404
SHANK_M = 0.400
HEEL_M = (-0.04877, -0.04195)  # calcaneus origin (heel) relative to the ankle
TOE_M = (-0.04877 + 0.18, -0.04195)  # toe base, about 18 cm in front of the heel

SOURCE_RATE_HZ = 500.0  # the true sample rate (see the module docstring)
HEEL_DOWN_M, HEEL_UP_M = 0.015, 0.03  # heel-strike mark: heel below DOWN after above UP
LIFT_OFF_M = 0.03  # the foot leaves the floor when its lowest point rises above this; the
# retargeted stance foot floats up to 2-3 cm above the floor
LOADING_RESPONSE_S = 0.1  # load rise time after a heel strike


def _rotate(angle, point):
    """Rotate a 2-D point (x fwd, z up) by ``angle`` about the lateral axis (toes up +)."""
    c, s = np.cos(angle), np.sin(angle)
    return c * point[0] - s * point[1], s * point[0] + c * point[1]


def foot_points(src: dict, side: str) -> tuple[np.ndarray, np.ndarray]:
    """World heights [m] of the heel and toe of one foot."""
    tilt = src["pelvis_tilt"]
    thigh = tilt + src[f"hip_flexion_{side}"]  # absolute, forward positive
    shank = thigh - src[f"knee_angle_{side}"]
    foot = shank + src[f"ankle_angle_{side}"]
    _, hip_z = _rotate(tilt, HIP_OFFSET_M)
    ankle_z = (PELVIS_HEIGHT_M + src["pelvis_ty"] + hip_z - THIGH_M * np.cos(thigh)
               - SHANK_M * np.cos(shank))
    return ankle_z + _rotate(foot, HEEL_M)[1], ankle_z + _rotate(foot, TOE_M)[1]


def heel_strike_marks(heel_z: np.ndarray) -> np.ndarray:
    """0/1 column: 1 where the heel comes down (with hysteresis), else 0."""
    marks = np.zeros_like(heel_z)
    armed = False
    for i, z in enumerate(heel_z):
        if z > HEEL_UP_M:
            armed = True
        elif armed and z < HEEL_DOWN_M:
            marks[i] = 1.0
            armed = False
    return marks


def foot_load(time: np.ndarray, heel_z: np.ndarray, toe_z: np.ndarray,
              marks: np.ndarray) -> np.ndarray:
    """Unnormalised load of one foot: 0 off the floor, ramping to 1 after each strike."""
    load = np.zeros_like(time)
    lowest = np.minimum(heel_z, toe_z)
    in_contact = lowest[0] < LIFT_OFF_M  # already standing on it at the start
    contact_start = -np.inf
    for i, t in enumerate(time):
        if marks[i]:
            in_contact, contact_start = True, t
        elif in_contact and lowest[i] > LIFT_OFF_M:
            in_contact = False
        if in_contact:
            load[i] = min(1.0, (t - contact_start) / LOADING_RESPONSE_S)
    return load


def convert(src: dict) -> dict[str, np.ndarray]:
    """Log columns from the LocoMuJoCo columns (see the module docstring for the mapping)."""
    time = np.arange(len(src["time"])) / SOURCE_RATE_HZ
    cols = {"time": time, "trunk": -src["pelvis_tilt"]}
    loads = {}
    for side in ("l", "r"):
        cols[f"hip_{side}"] = src[f"hip_flexion_{side}"]
        cols[f"knee_{side}"] = src[f"knee_angle_{side}"]
        cols[f"dhip_{side}"] = src[f"dhip_flexion_{side}"]
        cols[f"dknee_{side}"] = src[f"dknee_angle_{side}"]
        cols[f"tau_hip_{side}"] = np.zeros_like(time)
        cols[f"tau_knee_{side}"] = np.zeros_like(time)
        heel_z, toe_z = foot_points(src, side)
        cols[f"heel_strike_{side}"] = heel_strike_marks(heel_z)
        loads[side] = foot_load(time, heel_z, toe_z, cols[f"heel_strike_{side}"])
    total = np.maximum(loads["l"] + loads["r"], 1e-9)
    for side in ("l", "r"):
        cols[f"fsr_{side}"] = loads[side] / total
    return cols


META = {
    "subject_id": "locomujoco-02",
    "trial_condition": "level",
    "controller_condition": "transparent",
    "nominal_rate_hz": SOURCE_RATE_HZ,
    "thigh_length_m": THIGH_M,
    "shank_length_m": SHANK_M,
    "speed_m_s": 1.35,
    "device": "none (motion capture retargeted to LocoMuJoCo full_humanoid)",
    "notes": "Real human level walking without exoskeleton; interaction torques are 0, foot "
             "loads (units of body weight) and heel-strike marks are synthesised from foot "
             "height, and the time base corrected from the file's 100 Hz to its true 500 Hz, by "
             "scripts/convert_locomujoco.py.",
    "source": "LocoMuJoCo loco_mujoco/datasets/humanoids/real/mini_datasets/"
              "02-constspeed_full_humanoid.npz, MIT licence (LICENSE-loco-mujoco.txt)",
}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", nargs="?", type=Path, default=DEFAULT_SOURCE)
    parser.add_argument("out", nargs="?", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    table = np.genfromtxt(args.source, delimiter=",", names=True)
    src = {name: np.asarray(table[name], dtype=np.float64) for name in table.dtype.names}
    path = write_trial(args.out, convert(src), META)
    print(f"wrote {path} and {path.with_suffix('.json').name}")


if __name__ == "__main__":
    main()
