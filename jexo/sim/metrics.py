"""Per-condition metrics of a closed loop, accumulated tick by tick inside the scan.

Accumulating (sums, minima, maxima) keeps the memory of a sweep independent of its length:
a 4096-condition, 60 s sweep needs no per-tick history. :func:`finalize` turns an
:class:`Accumulator` into named numbers:

- ``power_<joint>``: mean interaction power tau_int * dtheta [W] over the closed-loop ticks
  (paper: -2.05 +- 1.6 W hip, -0.6 +- 1.39 W knee; negative = the exo assists);
- ``rom_<joint>``: range of motion [rad] after the settling time;
- ``rms_velocity_<joint>``, ``peak_velocity``: joint speeds [rad/s];
- ``tracking_intent_<joint>``: RMS of (theta - the wearer's intended angle) [rad];
- ``tracking_reference_<joint>``: RMS of (theta - theta_d) over closed-loop ticks [rad];
- ``fell``: the pelvis dropped > ``FALL_DROP_M`` below the harness path or the trunk pitched
  beyond ``FALL_PITCH_RAD``; ``unstable``: non-finite state or a joint beyond the X2's
  velocity limit; ``fallback_share``: share of closed-loop-commanded ticks on which the
  controller fell back to transparency; ``closed_share``: share of ticks with K or D > 0.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from jexo.names import JOINTS
from jexo.x2_constants import VELOCITY_LIMIT_RAD_S

SETTLE_S = 0.5  # ROM and tracking ignore the first half second (start from standing)
FALL_DROP_M = 0.15
FALL_PITCH_RAD = 0.6


class TickValues(NamedTuple):
    """What one tick contributes (JOINTS-order arrays of shape (4,), scalars otherwise)."""

    t: jnp.ndarray
    q: jnp.ndarray
    dq: jnp.ndarray
    q_intent: jnp.ndarray
    theta_d: jnp.ndarray
    tau_int: jnp.ndarray
    closed_loop: jnp.ndarray  # bool: K or D > 0 on this tick
    fallback: jnp.ndarray  # bool: closed loop commanded but the controller fell back
    pelvis_drop: jnp.ndarray  # pelvis height minus the harness path [m]
    trunk: jnp.ndarray  # trunk pitch [rad]
    finite: jnp.ndarray  # bool
    foot_load: jnp.ndarray  # (2,) [N]


class Accumulator(NamedTuple):
    ticks: jnp.ndarray
    settled_ticks: jnp.ndarray
    closed_ticks: jnp.ndarray
    fallback_ticks: jnp.ndarray
    power_sum: jnp.ndarray  # (4,) over closed-loop ticks
    q_min: jnp.ndarray
    q_max: jnp.ndarray
    dq_sq_sum: jnp.ndarray
    dq_peak: jnp.ndarray
    intent_sq_sum: jnp.ndarray
    reference_sq_sum: jnp.ndarray
    foot_load_sum: jnp.ndarray  # (2,)
    fell: jnp.ndarray
    unstable: jnp.ndarray


def init_accumulator(dtype=jnp.float32) -> Accumulator:
    z4, z = jnp.zeros(4, dtype), jnp.zeros((), dtype)
    return Accumulator(z, z, z, z, z4, jnp.full(4, jnp.inf, dtype), jnp.full(4, -jnp.inf, dtype),
                       z4, z, z4, z4, jnp.zeros(2, dtype), jnp.zeros((), bool),
                       jnp.zeros((), bool))


def accumulate(acc: Accumulator, v: TickValues) -> Accumulator:
    """Add one tick (pure; runs inside the rollout's scan)."""
    settled = v.t >= SETTLE_S
    closed = v.closed_loop
    fs, fc = settled.astype(acc.ticks.dtype), closed.astype(acc.ticks.dtype)
    q_safe = jnp.where(v.finite, v.q, 0.0)
    dq_safe = jnp.where(v.finite, v.dq, 0.0)
    fell = (v.pelvis_drop < -FALL_DROP_M) | (jnp.abs(v.trunk) > FALL_PITCH_RAD)
    unstable = ~v.finite | jnp.any(jnp.abs(v.dq) > VELOCITY_LIMIT_RAD_S)
    return Accumulator(
        ticks=acc.ticks + 1,
        settled_ticks=acc.settled_ticks + fs,
        closed_ticks=acc.closed_ticks + fc,
        fallback_ticks=acc.fallback_ticks + v.fallback.astype(acc.ticks.dtype),
        power_sum=acc.power_sum + fc * v.tau_int * dq_safe,
        q_min=jnp.where(settled, jnp.minimum(acc.q_min, q_safe), acc.q_min),
        q_max=jnp.where(settled, jnp.maximum(acc.q_max, q_safe), acc.q_max),
        dq_sq_sum=acc.dq_sq_sum + fs * dq_safe**2,
        dq_peak=jnp.maximum(acc.dq_peak, fs * jnp.max(jnp.abs(dq_safe))),
        intent_sq_sum=acc.intent_sq_sum + fs * (q_safe - v.q_intent) ** 2,
        reference_sq_sum=acc.reference_sq_sum + fc * fs * (q_safe - v.theta_d) ** 2,
        foot_load_sum=acc.foot_load_sum + fs * v.foot_load,
        fell=acc.fell | (settled & fell),
        unstable=acc.unstable | unstable,
    )


def finalize(acc: Accumulator) -> dict[str, np.ndarray]:
    """Named metrics (numpy; any leading batch shape of the accumulator is kept)."""
    a = {k: np.asarray(v, np.float64) for k, v in acc._asdict().items()}
    settled = np.maximum(a["settled_ticks"], 1.0)[..., None]
    closed = np.maximum(a["closed_ticks"], 1.0)[..., None]
    per_joint = {
        "power": a["power_sum"] / closed,
        "rom": a["q_max"] - a["q_min"],
        "rms_velocity": np.sqrt(a["dq_sq_sum"] / settled),
        "tracking_intent": np.sqrt(a["intent_sq_sum"] / settled),
        "tracking_reference": np.sqrt(a["reference_sq_sum"] / closed),
    }
    out = {}
    for name, values in per_joint.items():
        for i, joint in enumerate(JOINTS):
            out[f"{name}_{joint}"] = values[..., i]
        out[f"{name}_hip"] = values[..., :2].mean(axis=-1)
        out[f"{name}_knee"] = values[..., 2:].mean(axis=-1)
    out["peak_velocity"] = a["dq_peak"]
    out["foot_load_l"] = a["foot_load_sum"][..., 0] / settled[..., 0]
    out["foot_load_r"] = a["foot_load_sum"][..., 1] / settled[..., 0]
    out["closed_share"] = a["closed_ticks"] / np.maximum(a["ticks"], 1.0)
    out["fallback_share"] = a["fallback_ticks"] / np.maximum(a["ticks"], 1.0)
    out["fell"] = a["fell"].astype(bool)
    out["unstable"] = a["unstable"].astype(bool)
    return out


def trace_summary(trace, start_s: float, end_s: float) -> dict[str, float]:
    """Metrics of one loop's trace (unbatched :class:`jexo.sim.types.Trace`) in a window.

    Used for scenarios, whose segments change settings mid-walk: per joint kind (hip, knee;
    both legs averaged) the mean interaction power [W], ROM [rad], RMS velocity [rad/s];
    the mean K, D; the mean self-selected or overridden feature means ``mu_<feature>``.
    """
    from jexo.names import FEATURES

    time = np.asarray(trace.time)
    inside = (time > start_s) & (time <= end_s)
    q, dq = np.asarray(trace.q)[inside], np.asarray(trace.dq)[inside]
    power = np.asarray(trace.power)[inside]
    out = {}
    for kind, cols in (("hip", slice(0, 2)), ("knee", slice(2, 4))):
        out[f"power_{kind}"] = float(power[:, cols].mean())
        out[f"rom_{kind}"] = float(np.ptp(q[:, cols], axis=0).mean())
        out[f"rms_velocity_{kind}"] = float(np.sqrt(np.mean(dq[:, cols] ** 2)))
        out[f"K_{kind}"] = float(np.asarray(trace.K)[inside][:, cols].mean())
        out[f"D_{kind}"] = float(np.asarray(trace.D)[inside][:, cols].mean())
    mu = np.asarray(trace.mu_f)[inside].mean(axis=0)
    out |= {f"mu_{name}": float(v) for name, v in zip(FEATURES, mu, strict=True)}
    return out
