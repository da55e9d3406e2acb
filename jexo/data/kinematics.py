"""Sagittal-plane forward kinematics of the legs (convention in :mod:`jexo.names`).

Both hips sit at the same point (the pelvis width is out of plane). The absolute thigh
angle from the downward vertical, forward positive, is ``hip - trunk`` (leaning the trunk
forward with a vertical thigh flexes the hip); the shank's is ``thigh - knee``.
"""

from __future__ import annotations

import numpy as np

from jexo.x2_constants import SHANK_LENGTH_M, THIGH_LENGTH_M


def ankle_position(hip, knee, trunk, thigh_length=THIGH_LENGTH_M, shank_length=SHANK_LENGTH_M):
    """Ankle position (x forward, z up) relative to the hip joint, in metres.

    Works on scalars or arrays of any matching shape (numpy or jax arrays).
    """
    xp = array_namespace(hip)
    thigh = hip - trunk
    shank = thigh - knee
    x = thigh_length * xp.sin(thigh) + shank_length * xp.sin(shank)
    z = -thigh_length * xp.cos(thigh) - shank_length * xp.cos(shank)
    return x, z


def relative_foot_position(hip_l, knee_l, hip_r, knee_r, trunk,
                           thigh_length=THIGH_LENGTH_M, shank_length=SHANK_LENGTH_M):
    """Left ankle minus right ankle (x forward, z up), in metres."""
    xl, zl = ankle_position(hip_l, knee_l, trunk, thigh_length, shank_length)
    xr, zr = ankle_position(hip_r, knee_r, trunk, thigh_length, shank_length)
    return xl - xr, zl - zr


def array_namespace(x):
    """numpy or jax.numpy, whichever ``x`` belongs to."""
    if type(x).__module__.startswith("jax"):
        import jax.numpy as jnp

        return jnp
    return np
