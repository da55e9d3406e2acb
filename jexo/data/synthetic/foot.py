"""The stance foot as a rocker (heel, flat foot, fore-foot) and the ankle's path over it.

A foot is a rigid body with its ankle ``ankle_height`` above the sole, the heel
``heel_back`` behind and the ball (metatarsal heads) ``ball_front`` ahead of the ankle
(Winter's ratios: ankle height 0.039 H, heel 0.19 and ball 0.51 foot lengths from the ankle).
With pitch ``p`` (relative to the ground under the foot, toes up positive) it rolls over
the heel (p > 0) or the ball (p < 0): the three rockers of stance (Perry & Burnfield 2010).
All functions are vectorised over feet.
"""

from __future__ import annotations

import numpy as np

HEEL_BACK_FOOT_LENGTHS = 0.19
BALL_FRONT_FOOT_LENGTHS = 0.51
HEEL_RISE_EXPONENT = 1.5  # the heel rises quickly once the other foot has landed


def rotate(x, z, angle):
    """Rotate vectors (x, z) counter-clockwise (toes up for a foot pointing +x)."""
    c, s = np.cos(angle), np.sin(angle)
    return c * x - s * z, s * x + c * z


def ankle_offset(pitch, slope, ankle_height, foot_length):
    """Ankle position relative to its flat-foot position, world frame, and d/d pitch.

    Returns ``(dx, dz, ddx_dpitch, ddz_dpitch)``.
    """
    heel = pitch >= 0
    pivot_x = np.where(heel, -HEEL_BACK_FOOT_LENGTHS, BALL_FRONT_FOOT_LENGTHS) * foot_length
    # ankle = pivot + R(pitch) (ankle - pivot), with the pivot on the sole.
    rx, rz = -pivot_x, ankle_height
    ax, az = rotate(rx, rz, pitch)
    dx, dz = pivot_x + ax, -ankle_height + az
    ddx, ddz = -az, ax  # d/dp of R(p) r is R(p + pi/2) r
    wx, wz = rotate(dx, dz, slope)
    vx, vz = rotate(ddx, ddz, slope)
    return wx, wz, vx, vz


def stance_pitch(phase, strike_pitch, foot_flat, heel_off, stance, toe_off_pitch):
    """Foot pitch over stance (stride fraction ``phase`` in [0, stance]) and d/d phase.

    Lands at ``strike_pitch``, rolls flat by ``foot_flat`` (ease-out), stays flat, and
    lifts the heel from ``heel_off`` to ``toe_off_pitch`` at toe-off (accelerating).
    """
    u = np.clip(phase / foot_flat, 0.0, 1.0)
    landing = strike_pitch * (1.0 - u) ** 2
    d_landing = np.where(phase < foot_flat, -2.0 * strike_pitch * (1.0 - u) / foot_flat, 0.0)
    w = np.clip((phase - heel_off) / (stance - heel_off), 0.0, 1.0)
    rise = -toe_off_pitch * w**HEEL_RISE_EXPONENT
    d_rise = np.where(phase > heel_off, -HEEL_RISE_EXPONENT * toe_off_pitch
                      * w ** (HEEL_RISE_EXPONENT - 1) / (stance - heel_off), 0.0)
    return landing + rise, d_landing + d_rise
