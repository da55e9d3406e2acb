"""Segment masses, centres of mass and inertias of the wearer plus the X2, per body.

Human segments from Winter, *Biomechanics and Motor Control of Human Movement* (4th ed.,
2009), Table 4.1: mass fractions of body mass, centre of mass as a fraction of segment length
from the proximal joint, radius of gyration about the centre of mass as a fraction of
segment length. The X2's link masses are CORC's ``x2_params.yaml`` (jexo.x2_constants); its
link centres of mass are taken at mid-link (the public yaml's CoM offsets are not in our
constants). Thigh and shank lengths scale with height so that the mean subject (1.74 m, the
paper's cohort) has the X2's 0.39 m / 0.40 m.

Each body's inertial is the exact combination (parallel-axis theorem, sagittal plane) of its
human part and its exo part; only the pitch inertia ``I_yy`` matters in this planar model, and
the other two principal moments are chosen to keep the inertia physical.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jexo import x2_constants as x2

MEAN_HEIGHT_M = 1.74  # paper: 1.74 +- 0.08 m
MEAN_MASS_KG = 70.0  # paper: 70 +- 10.6 kg

# Winter Table 4.1: (mass fraction, CoM from proximal / length, radius of gyration / length).
HAT = (0.678, 0.626, 0.496)  # head-arms-trunk; CoM measured up from the greater trochanter
THIGH = (0.100, 0.433, 0.323)
SHANK = (0.0465, 0.433, 0.302)
FOOT = (0.0145, 0.50, 0.475)
HAT_LENGTH_PER_HEIGHT = 0.288  # trochanter (0.530 H) to glenohumeral joint (0.818 H)
FOOT_LENGTH_PER_HEIGHT = 0.152
ANKLE_HEIGHT_PER_HEIGHT = 0.039
HEEL_BEHIND_ANKLE_PER_FOOT = 0.19  # heel's share of the foot length behind the ankle

# The backpack (X2 electronics and battery) behind the lower trunk, relative to the hips.
BACKPACK_POS_M = (-0.17, 0.22)  # x, z
BACKPACK_SIZE_M = (0.12, 0.35)  # depth, height (a uniform box for its inertia)


@dataclasses.dataclass(frozen=True)
class Body:
    """The anthropometric parameters a simulated wearer is built from (SI units).

    Defaults are the cohort's mean subject, for whom x2.xml is written.
    """

    height_m: float = MEAN_HEIGHT_M
    mass_kg: float = MEAN_MASS_KG
    thigh_m: float = x2.THIGH_LENGTH_M
    shank_m: float = x2.SHANK_LENGTH_M
    ankle_height_m: float = ANKLE_HEIGHT_PER_HEIGHT * MEAN_HEIGHT_M
    foot_length_m: float = FOOT_LENGTH_PER_HEIGHT * MEAN_HEIGHT_M

    @classmethod
    def from_height(cls, height_m: float, mass_kg: float) -> Body:
        """A body whose segments scale with height (X2 lengths at the mean height)."""
        scale = height_m / MEAN_HEIGHT_M
        return cls(height_m, mass_kg, x2.THIGH_LENGTH_M * scale, x2.SHANK_LENGTH_M * scale,
                   ANKLE_HEIGHT_PER_HEIGHT * height_m, FOOT_LENGTH_PER_HEIGHT * height_m)

    @classmethod
    def from_subject(cls, subject) -> Body:
        """The body of a :class:`jexo.data.synthetic.subjects.Subject`."""
        return cls(subject.height_m, subject.mass_kg, subject.thigh_length_m,
                   subject.shank_length_m, subject.ankle_height_m, subject.foot_length_m)


def _rod(mass, com_z, rho):
    """(mass, (x, z) CoM, I_yy) of a segment along -z with radius of gyration rho."""
    return mass, np.array([0.0, com_z]), mass * rho**2


def _combine(*parts):
    """Combine (mass, com, I_yy about own com) parts into one by the parallel-axis theorem."""
    mass = sum(p[0] for p in parts)
    com = sum(p[0] * p[1] for p in parts) / mass
    inertia = sum(p[2] + p[0] * float(np.sum((p[1] - com) ** 2)) for p in parts)
    return mass, com, inertia


def segment_inertials(body: Body) -> dict[str, tuple[float, np.ndarray, float]]:
    """Per body name ("pelvis", "thigh", "shank", "foot"): (mass kg, CoM (x, z) m, I_yy kg m^2).

    Positions are in the body's frame (its joint at the origin, the segment along -z; the
    pelvis's HAT points up). The thigh, shank and foot entries hold for either leg.
    """
    m, h = body.mass_kg, body.height_m
    hat_len = HAT_LENGTH_PER_HEIGHT * h
    hat = (HAT[0] * m, np.array([0.0, HAT[1] * hat_len]), HAT[0] * m * (HAT[2] * hat_len) ** 2)
    bp_mass = x2.MASS_BACKPACK_KG
    bp_inertia = bp_mass * (BACKPACK_SIZE_M[0] ** 2 + BACKPACK_SIZE_M[1] ** 2) / 12.0
    backpack = (bp_mass, np.array(BACKPACK_POS_M), bp_inertia)

    thigh_h = _rod(THIGH[0] * m, -THIGH[1] * body.thigh_m, THIGH[2] * body.thigh_m)
    thigh_x = _rod(x2.MASS_UPPER_THIGH_KG + x2.MASS_LOWER_THIGH_KG, -0.5 * body.thigh_m,
                   body.thigh_m / np.sqrt(12.0))
    shank_h = _rod(SHANK[0] * m, -SHANK[1] * body.shank_m, SHANK[2] * body.shank_m)
    shank_x = _rod(x2.MASS_UPPER_SHANK_KG + x2.MASS_LOWER_SHANK_KG, -0.5 * body.shank_m,
                   body.shank_m / np.sqrt(12.0))

    foot_len = body.foot_length_m
    foot_com = np.array([(0.5 - HEEL_BEHIND_ANKLE_PER_FOOT) * foot_len, -0.5 * body.ankle_height_m])
    foot_h = (FOOT[0] * m, foot_com, FOOT[0] * m * (FOOT[2] * foot_len) ** 2)
    foot_x = (x2.MASS_FOOT_KG, foot_com, x2.MASS_FOOT_KG * foot_len**2 / 12.0)
    return {
        "pelvis": _combine(hat, backpack),
        "thigh": _combine(thigh_h, thigh_x),
        "shank": _combine(shank_h, shank_x),
        "foot": _combine(foot_h, foot_x),
    }


def foot_contacts(body: Body, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Centres (x, z) of the heel and toe contact spheres in the foot's (ankle) frame."""
    foot_len = body.foot_length_m
    z = -(body.ankle_height_m - radius_m)
    heel = np.array([-HEEL_BEHIND_ANKLE_PER_FOOT * foot_len + radius_m, z])
    toe = np.array([(1.0 - HEEL_BEHIND_ANKLE_PER_FOOT) * foot_len - radius_m, z])
    return heel, toe
