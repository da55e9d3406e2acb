"""Stiffness and damping from uncertainty, and the impedance law (paper Sec. II-D).

Gains: ``K = K_S (1 - sigma_theta / sigma_max)``, ``D = D_S (1 - sigma_dtheta / sigma_max)``,
with ``1 - sigma / sigma_max`` clipped to [0, 1] so K stays in [0, K_S] and D in [0, D_S]:
a confident CPM ensemble pulls the joint firmly to its reference, an uncertain one lets go.

Law: ``tau = K (theta - theta_d) + D (dtheta - dtheta_d)`` (the paper's interaction-torque
set-point tau_int*), with the X2's safety limits (CORC ``x2_params.yaml``):
- torque: tau is clipped to +-100 Nm per joint;
- velocity: where a joint moves faster than 4.5 rad/s, that joint's torque is zeroed
  (transparent). CORC stops the robot beyond the limit; in an interaction-torque loop the
  closest safe action is to stop pushing, and zero torque is also the real-time loop's
  fallback, so a runaway joint is never driven harder by the damping term.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
from jax import Array

from jexo.x2_constants import TORQUE_LIMIT_NM, VELOCITY_LIMIT_RAD_S


@dataclass(frozen=True)
class SafetyLimits:
    """Per-joint safety limits of the impedance law (X2 defaults)."""

    torque_limit_nm: float = TORQUE_LIMIT_NM  # |tau| clipped to this
    velocity_limit_rad_s: float = VELOCITY_LIMIT_RAD_S  # above this |dtheta|, tau = 0


DEFAULT_SAFETY_LIMITS = SafetyLimits()


def impedance_gains(sigma_theta: Array, sigma_dtheta: Array, sigma_max: Array, k_s: Array,
                    d_s: Array) -> tuple[Array, Array]:
    """Stiffness K [Nm/rad] and damping D [Nm s/rad] per joint from the output stds.

    Args:
        sigma_theta: (4,) std of the predicted joint angles [rad].
        sigma_dtheta: (4,) std of the predicted joint velocities [rad/s].
        sigma_max: (8,) largest std over the validation set, angles then velocities.
        k_s, d_s: (4,) stiffness and damping scales.
    """
    joints = sigma_theta.shape[-1]
    k = k_s * jnp.clip(1.0 - sigma_theta / sigma_max[..., :joints], 0.0, 1.0)
    d = d_s * jnp.clip(1.0 - sigma_dtheta / sigma_max[..., joints:], 0.0, 1.0)
    return k, d


def impedance_torque(theta: Array, dtheta: Array, theta_d: Array, dtheta_d: Array, k: Array,
                     d: Array, limits: SafetyLimits = DEFAULT_SAFETY_LIMITS) -> Array:
    """Interaction-torque set-point [Nm] per joint, within the safety limits."""
    tau = k * (theta - theta_d) + d * (dtheta - dtheta_d)
    tau = jnp.clip(tau, -limits.torque_limit_nm, limits.torque_limit_nm)
    return jnp.where(jnp.abs(dtheta) > limits.velocity_limit_rad_s, 0.0, tau)
