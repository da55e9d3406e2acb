"""Virtual subjects: body size from the paper's cohort and a personal gait style.

Cohort (Vianello et al., Sec. II-B): height 1.74 +- 0.08 m, mass 70 +- 10.6 kg. Segment
lengths scale with height so that the mean subject has the X2's 0.39 m thigh and 0.40 m
shank; foot geometry from Winter's anthropometric ratios (ankle height 0.039 H, foot length
0.152 H; Winter, Biomechanics and Motor Control of Human Movement, 4th ed., Table 4.1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jexo.x2_constants import SHANK_LENGTH_M, THIGH_LENGTH_M

COHORT_HEIGHT_M = (1.74, 0.08)  # mean, sd (paper Sec. II-B)
COHORT_MASS_KG = (70.0, 10.6)
REFERENCE_HEIGHT_M = 1.74  # the height at which the X2's segment lengths fit
STANCE_KNEE_SD_DEG = 5.0
SWING_SCALE_SD = 0.08
TRUNK_LEAN_SD_DEG = 3.5  # with the backpack; the hip is measured against it


@dataclass(frozen=True)
class Subject:
    """One virtual walker.

    Style: ``step_length_scale`` is the preferred step length relative to the population's
    speed-dependent norm (1.0 = typical); at a given speed it also sets the cadence
    (cadence = speed / step length: a long-stepping subject steps slower).
    ``clearance_m`` is the ankle clearance at 1.35 m/s on level ground, ``asymmetry`` the
    fractional difference of left vs right step length (and, a quarter of it, step time),
    ``variability`` the stride-to-stride coefficient of variation of step length and time,
    ``trunk_lean_rad`` the habitual forward lean with the backpack. ``stance_knee_rad``
    shifts the stance knee flexion (contact, loading, mid- and late stance: a habitually
    more flexed or straighter knee), ``swing_scale`` scales the swing (foot lift, heel rise
    and late-stance knee flexion); with ``step_length_scale`` they give the cohort the
    inter-subject spread of real gait (Schwartz et al. 2008: SD ~6 deg of hip and knee).
    """

    id: str
    height_m: float
    mass_kg: float
    thigh_length_m: float
    shank_length_m: float
    ankle_height_m: float
    foot_length_m: float
    step_length_scale: float = 1.0
    clearance_m: float = 0.12
    asymmetry: float = 0.0
    variability: float = 0.02
    trunk_lean_rad: float = 0.06
    stance_knee_rad: float = 0.0
    swing_scale: float = 1.0
    sex: str = "f"
    age_years: float = 30.0

    @property
    def leg_length_m(self) -> float:
        return self.thigh_length_m + self.shank_length_m


def make_subject(subject_id: str, height_m: float = REFERENCE_HEIGHT_M, mass_kg: float = 70.0,
                 **style) -> Subject:
    """A subject of the given size; segment lengths scaled from height."""
    scale = height_m / REFERENCE_HEIGHT_M
    return Subject(id=subject_id, height_m=height_m, mass_kg=mass_kg,
                   thigh_length_m=THIGH_LENGTH_M * scale, shank_length_m=SHANK_LENGTH_M * scale,
                   ankle_height_m=0.039 * height_m, foot_length_m=0.152 * height_m, **style)


def sample_subjects(n: int, seed: int) -> list[Subject]:
    """``n`` subjects drawn from the paper's cohort, reproducibly from ``seed``."""
    rng = np.random.default_rng([seed, 0x5B])
    subjects = []
    for i in range(n):
        height = float(np.clip(rng.normal(*COHORT_HEIGHT_M), 1.55, 1.95))
        # Mass correlates with height (BMI spread around the cohort mean of ~23 kg/m^2).
        bmi = float(np.clip(rng.normal(23.1, 3.0), 17.5, 32.0))
        mass = float(np.clip(bmi * height**2, 45.0, 110.0))
        subjects.append(make_subject(
            f"S{i + 1:02d}", height, mass,
            step_length_scale=float(np.clip(rng.normal(1.0, 0.06), 0.85, 1.15)),
            clearance_m=float(np.clip(rng.normal(0.12, 0.012), 0.09, 0.15)),
            asymmetry=float(rng.normal(0.0, 0.02)),
            variability=float(np.clip(rng.normal(0.022, 0.006), 0.01, 0.04)),
            trunk_lean_rad=float(np.radians(np.clip(rng.normal(4.0, TRUNK_LEAN_SD_DEG), -2.0,
                                                    12.0))),
            sex=("m", "f")[int(rng.integers(2))],
            age_years=float(np.clip(rng.normal(29.8, 6.8), 20, 50)),  # paper Sec. II-B
            stance_knee_rad=float(np.radians(np.clip(rng.normal(0.0, STANCE_KNEE_SD_DEG),
                                                     -2.5 * STANCE_KNEE_SD_DEG,
                                                     2.5 * STANCE_KNEE_SD_DEG))),
            swing_scale=float(np.clip(rng.normal(1.0, SWING_SCALE_SD), 0.8, 1.2)),
        ))
    return subjects
