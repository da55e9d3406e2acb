"""Virtual subjects: a body size and a personal gait style, spanning every user.

The paper's cohort (Vianello et al., Sec. II-B) is height 1.74 +- 0.08 m, mass 70 +- 10.6
kg; jexo's spans 1.50-1.95 m and the styles' tails (:func:`sample_subjects`). Segment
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
# Users of every size: the cohort spans 1.50-1.95 m uniformly (stratified), not the paper's
# 1.74 +- 0.08 m, so that short and tall users are trained and tested, not extrapolated.
HEIGHT_RANGE_M = (1.50, 1.95)
# Population SDs of the personal style (inter-subject spread of real gait, Schwartz et al.
# 2008: ~6 deg of hip and knee, 6 % of step length at free speed).
STEP_LENGTH_SCALE_SD = 0.06
STANCE_KNEE_SD_DEG = 5.0
SWING_SCALE_SD = 0.08
CLEARANCE_SD_M = 0.012
STYLE_SPREAD_SD = 2.25  # styles span +-2.25 SD (stratified), beyond a 9-subject random draw
# Hemiparetic walkers: step-length ratio (long / short step) above the healthy bound 1.08
# (Patterson et al. 2010, Gait Posture 31:241, symmetry cut-off from healthy controls) up to
# 1.40, the range most asymmetric community-ambulating stroke survivors fall in (Patterson
# et al. 2008, Arch Phys Med Rehabil 89:304: step-length asymmetry in about half of them).
HEMIPARETIC_STEP_RATIO = (1.08, 1.40)
HEMIPARETIC_EVERY = 4  # subjects 4, 8, 12, ... of a cohort walk hemiparetic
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
    """``n`` subjects drawn from the paper's cohort (1.74 +- 0.08 m), reproducibly from ``seed``."""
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


def sample_cohort(n: int, seed: int) -> list[Subject]:
    """``n`` subjects spanning every size and gait, reproducibly from ``seed``.

    The default cohort and held-out sets of ``jexo generate`` (:func:`sample_subjects`
    draws the paper's cohort instead).

    Each body and style dimension is stratified (a Latin hypercube: one draw from each of
    ``n`` equal slices, shuffled independently per dimension), so that even 9 subjects cover
    the whole range instead of clustering at the mean as random draws do:

    - height uniform over :data:`HEIGHT_RANGE_M` (1.50-1.95 m; mass from a BMI draw);
    - step length scale, swing scale, stance knee and clearance uniform over
      +-:data:`STYLE_SPREAD_SD` population SDs (a random draw of 9 reaches ~+-1.3 SD);
    - every :data:`HEMIPARETIC_EVERY`-th subject walks with a hemiparetic step-length
      asymmetry: ratio long/short step uniform over :data:`HEMIPARETIC_STEP_RATIO`, the
      longer step on a random side; the others with a healthy +-2 % (SD) asymmetry.
    """
    rng = np.random.default_rng([seed, 0x5C])

    def strata() -> np.ndarray:
        """One uniform draw in each of n equal slices of [0, 1), in random order."""
        return (rng.permutation(n) + rng.uniform(size=n)) / n

    def spread(sd: float, center: float = 0.0) -> np.ndarray:
        return center + sd * STYLE_SPREAD_SD * (2.0 * strata() - 1.0)

    heights = HEIGHT_RANGE_M[0] + (HEIGHT_RANGE_M[1] - HEIGHT_RANGE_M[0]) * strata()
    step_scale = spread(STEP_LENGTH_SCALE_SD, 1.0)
    swing = spread(SWING_SCALE_SD, 1.0)
    stance_knee = np.radians(spread(STANCE_KNEE_SD_DEG))
    clearance = spread(CLEARANCE_SD_M, 0.12)
    hemiparetic = (np.arange(n) % HEMIPARETIC_EVERY) == HEMIPARETIC_EVERY - 1
    lo, hi = HEMIPARETIC_STEP_RATIO
    paretic = int(hemiparetic.sum())
    ratios = np.ones(n)
    ratios[hemiparetic] = lo + (hi - lo) * (rng.permutation(paretic)
                                            + rng.uniform(size=paretic)) / max(paretic, 1)
    subjects = []
    for i in range(n):
        height = float(heights[i])
        # Mass correlates with height (BMI spread around the cohort mean of ~23 kg/m^2).
        bmi = float(np.clip(rng.normal(23.1, 3.0), 17.5, 32.0))
        mass = float(np.clip(bmi * height**2, 40.0, 115.0))
        if hemiparetic[i]:
            asymmetry = asymmetry_for_ratio(float(ratios[i])) * float(rng.choice((-1.0, 1.0)))
        else:
            asymmetry = float(np.clip(rng.normal(0.0, 0.02), -0.06, 0.06))
        subjects.append(make_subject(
            f"S{i + 1:02d}", height, mass,
            step_length_scale=float(step_scale[i]),
            clearance_m=float(clearance[i]),
            asymmetry=asymmetry,
            variability=float(np.clip(rng.normal(0.022, 0.006), 0.01, 0.04)),
            trunk_lean_rad=float(np.radians(np.clip(rng.normal(4.0, TRUNK_LEAN_SD_DEG), -2.0,
                                                    12.0))),
            sex=("m", "f")[int(rng.integers(2))],
            age_years=float(np.clip(rng.normal(29.8, 6.8), 20, 50)),  # paper Sec. II-B
            stance_knee_rad=float(stance_knee[i]),
            swing_scale=float(swing[i]),
        ))
    return subjects


def asymmetry_for_ratio(ratio: float) -> float:
    """The ``asymmetry`` a whose long/short step-length ratio is ``ratio``.

    The plan scales the left step by ``1 + a/2`` and the right by ``1 - a/2``
    (:mod:`jexo.data.synthetic.plan`), so ratio = (1 + a/2) / (1 - a/2).
    """
    return 2.0 * (ratio - 1.0) / (ratio + 1.0)


def step_length_ratio(subject: Subject) -> float:
    """Long/short step-length ratio of a subject's style (Patterson et al.'s measure)."""
    a = abs(subject.asymmetry)
    return (1.0 + 0.5 * a) / (1.0 - 0.5 * a)
