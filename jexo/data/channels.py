"""The FEM input channels (:data:`jexo.names.CHANNELS`) from log columns.

:func:`compute_channels` is written with array operations only, so the same code runs on
numpy arrays in the data pipeline and on jax arrays (single samples, under ``jit``) in the
real-time loop. Velocities that a log lacks are derived beforehand by
:func:`derive_velocities` (numpy, whole trials only).
"""

from __future__ import annotations

import numpy as np

from jexo import names
from jexo.data.kinematics import array_namespace, relative_foot_position
from jexo.x2_constants import SHANK_LENGTH_M, THIGH_LENGTH_M


def compute_channels(columns: dict, thigh_length: float = THIGH_LENGTH_M,
                     shank_length: float = SHANK_LENGTH_M,
                     channels: tuple[str, ...] = names.CHANNELS):
    """Stack the FEM input channels in ``channels`` order.

    Args:
        columns: log columns (``hip_l`` ... ``fsr_r``, with velocities), each of shape
            ``(T,)`` or ``()``; numpy or jax arrays.
        thigh_length, shank_length: segment lengths [m] for the foot position channels.
        channels: names from :data:`names.CHANNELS` and :data:`names.OPTIONAL_CHANNELS`.

    Returns:
        Array ``(T, len(channels))`` (or ``(len(channels),)`` for one sample), physical units.
    """
    xp = array_namespace(columns["hip_l"])
    derived = {}
    if "foot_dx" in channels or "foot_dz" in channels:
        derived["foot_dx"], derived["foot_dz"] = relative_foot_position(
            columns["hip_l"], columns["knee_l"], columns["hip_r"], columns["knee_r"],
            columns["trunk"], thigh_length, shank_length)
    # The wearer's segment lengths (the X2's fitting, the log's sidecar) as constant channels:
    # the FEM then knows the size of the leg it estimates steps for.
    for name, length in (("thigh_length", thigh_length), ("shank_length", shank_length)):
        if name in channels:
            derived[name] = xp.zeros_like(columns["hip_l"]) + length
    if "load_share_l" in channels:
        total = columns["fsr_l"] + columns["fsr_r"]
        loaded = total > 1e-9
        # No load on either plate (lifted, or plates off) tells nothing: an even share.
        derived["load_share_l"] = xp.where(
            loaded, columns["fsr_l"] / xp.where(loaded, total, 1.0), 0.5)
    stacked = []
    for name in channels:
        if name in derived:
            stacked.append(derived[name])
        elif name in columns:
            stacked.append(columns[name])
        elif name in names.JOINT_VELOCITIES:
            raise KeyError(f"channel {name!r} needs column {name!r}: derive velocities "
                           f"with jexo.data.channels.derive_velocities first")
        else:
            raise KeyError(f"unknown channel {name!r}; known: "
                           f"{', '.join(names.CHANNELS + names.OPTIONAL_CHANNELS)}")
    return xp.stack([xp.asarray(c) for c in stacked], axis=-1)


def derive_velocities(time: np.ndarray, columns: dict[str, np.ndarray],
                      span_s: float | None = None) -> dict[str, np.ndarray]:
    """The joint velocity columns [rad/s] that ``columns`` lacks, by central differences.

    ``span_s=None``: second-order accurate differences of neighbouring samples on their
    non-uniform times (``np.gradient``). ``span_s``: ``(x(t + span) - x(t - span)) / (2 span)``
    of the samples' linear interpolant at each sample, one-sided within ``span`` of the ends
    (on a uniform grid of step ``span`` this is ``np.gradient``: a 100 Hz grid's derivative
    evaluated at every raw sample).
    """
    missing = [joint for joint in names.JOINTS if "d" + joint not in columns]
    if span_s is None:
        return {"d" + joint: np.gradient(columns[joint], time) for joint in missing}
    after = np.minimum(time + span_s, time[-1])
    before = np.maximum(time - span_s, time[0])
    return {"d" + joint: (np.interp(after, time, columns[joint])
                          - np.interp(before, time, columns[joint])) / (after - before)
            for joint in missing}
