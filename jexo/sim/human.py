"""The virtual wearer and the body-weight-support harness, as torque laws (pure jax).

The wearer. Joint torques toward their own intended gait (the synthetic generator's hip and
knee trajectories for their intent, :mod:`jexo.sim.plan`), compliant rather than rigid:
``tau_h = s (Kp (q_int - q) + Kd (dq_int - dq)) + [M(q) a_int]_joints + g(q)``: a feedforward
of the intended motion (its joint accelerations ``a_int`` through the mass matrix, and ``g``
the gravity and Coriolis load from MuJoCo's ``qfrc_bias``), as a wearer who knows their own
legs would produce, plus a compliant feedback. The ankles (passive in the X2) are the
wearer's: they hold the foot level with the ground (world pitch zero), which lifts the toes
in swing (tibialis anterior) and lets the foot lie flat in stance. Human joints are stiffer in
stance than in swing (quasi-stiffness in stance of a few Nm/rad/kg, Shamaei et al. 2013,
against a compliant swing), so the gains of a leg rise by the factor ``s`` from 1 (unloaded)
to ``stance_gain`` (foot plate loaded with ``full_load_n``). Swing gains are of the order of the
X2's K_S = 80 / 60 Nm/rad, so the exoskeleton's impedance visibly changes the motion.

The harness. A planar biped driven by joint PD has no balance strategy, and the paper's
online test ran on a treadmill; treadmill rehabilitation supports the patient in a harness.
We choose: a constant body-weight support (default 30 % of the wearer+exo weight, the usual
clinical range is 0-40 %), a vertical spring-damper around the planned pelvis height (the
harness straps; soft enough that the stance legs carry the rest), a horizontal spring-damper
to a trolley moving with the belt speed (on a treadmill the belt keeps the walker in place),
and a pitch spring holding the trunk near the planned lean (the harness vest). All of it acts
on the planar root, as the three ``harness_*`` actuators of x2.xml.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class WearerConfig:
    """PD gains of the virtual wearer (swing; stance multiplies them) and feedforward share."""

    kp_hip: float = 100.0  # Nm/rad
    kd_hip: float = 6.0  # Nm s/rad
    kp_knee: float = 80.0  # Nm/rad
    kd_knee: float = 4.0  # Nm s/rad
    stance_gain: float = 4.0  # gain multiplier of a fully loaded leg
    full_load_n: float = 300.0  # foot-plate load at which a leg counts as fully in stance
    feedforward: float = 1.0  # share of the inverse-dynamics feedforward produced
    kp_ankle: float = 60.0  # Nm/rad toward a level foot
    kd_ankle: float = 2.0  # Nm s/rad

    def gains(self):
        """(kp (4,), kd (4,)) in JOINTS order (hip_l, hip_r, knee_l, knee_r)."""
        kp = jnp.array([self.kp_hip, self.kp_hip, self.kp_knee, self.kp_knee], jnp.float32)
        kd = jnp.array([self.kd_hip, self.kd_hip, self.kd_knee, self.kd_knee], jnp.float32)
        return kp, kd


@dataclasses.dataclass(frozen=True)
class HarnessConfig:
    """Body-weight support and the trolley springs (SI units)."""

    weight_support: float = 0.3  # share of the total weight carried by the harness
    k_z: float = 20000.0  # N/m around the planned pelvis height
    d_z: float = 1500.0  # N s/m
    k_x: float = 3000.0  # N/m to the trolley
    d_x: float = 600.0  # N s/m
    k_pitch: float = 5000.0  # Nm/rad to the planned trunk lean
    d_pitch: float = 300.0  # Nm s/rad


def wearer_torque(q, dq, q_int, dq_int, feedforward, foot_load, cfg: WearerConfig):
    """The wearer's joint torques [Nm] (4,) toward the intended angles and velocities.

    ``feedforward`` (4,) [Nm] is the inverse-dynamics torque of the intended acceleration
    (inertial + gravity + Coriolis); ``foot_load`` (2,) [N] the foot-plate loads (l, r).
    """
    kp, kd = cfg.gains()
    loaded = jnp.clip(foot_load / cfg.full_load_n, 0.0, 1.0)
    scale = 1.0 + (cfg.stance_gain - 1.0) * jnp.concatenate([loaded, loaded])  # hips, knees
    return scale * (kp * (q_int - q) + kd * (dq_int - dq)) + cfg.feedforward * feedforward


def ankle_torque(foot_pitch, ankle_velocity, cfg: WearerConfig):
    """The wearer's ankle torques [Nm] (2,) levelling each foot (pitch about +y, rad).

    The ankle axis is -y (dorsiflexion positive), so a toe-down foot (positive pitch) is
    levelled by a positive torque.
    """
    return cfg.kp_ankle * foot_pitch - cfg.kd_ankle * ankle_velocity


def harness_force(root, droot, target, total_mass, cfg: HarnessConfig, gravity=9.81):
    """Generalised forces (3,) on the root (x [N], z [N], pitch [Nm]).

    Args:
        root, droot: (3,) pelvis x, z, pitch and their rates.
        target: (4,) planned trolley x, pelvis height z, trunk lean, and belt speed (m/s).
        total_mass: wearer + exo mass [kg].
    """
    fx = cfg.k_x * (target[0] - root[0]) + cfg.d_x * (target[3] - droot[0])
    fz = (cfg.weight_support * total_mass * gravity + cfg.k_z * (target[1] - root[1])
          - cfg.d_z * droot[1])
    tp = cfg.k_pitch * (target[2] - root[2]) - cfg.d_pitch * droot[2]
    return jnp.stack([fx, fz, tp])
