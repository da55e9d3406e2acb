"""The virtual wearer and the body-weight-support harness, as torque laws (pure jax).

The wearer. Joint torques toward their own intended gait (the synthetic generator's hip and
knee trajectories for their intent, :mod:`jexo.sim.plan`), compliant rather than rigid:
``tau_h = Kp (q_int - q) + Kd (dq_int - dq) + g(q)``, where ``g`` is the gravity (and
Coriolis) load on each joint from the segments below it (MuJoCo's ``qfrc_bias``): the wearer
carries their own legs as a feedforward, and their PD gains are of the order of the human
joint quasi-stiffness in walking (hip ~100-200 Nm/rad, knee ~100-150 Nm/rad at 0.1-1 m/s;
e.g. Shamaei et al. 2013), comparable with the X2's K_S = 80 / 60 Nm/rad, so the
exoskeleton's impedance visibly changes the motion.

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
    """PD gains of the virtual wearer per joint kind (hip, knee) and feedforward share."""

    kp_hip: float = 150.0  # Nm/rad
    kd_hip: float = 6.0  # Nm s/rad
    kp_knee: float = 120.0  # Nm/rad
    kd_knee: float = 4.0  # Nm s/rad
    gravity_feedforward: float = 1.0  # share of the segments' gravity load carried

    def gains(self):
        """(kp (4,), kd (4,)) in JOINTS order (hip_l, hip_r, knee_l, knee_r)."""
        kp = jnp.array([self.kp_hip, self.kp_hip, self.kp_knee, self.kp_knee], jnp.float32)
        kd = jnp.array([self.kd_hip, self.kd_hip, self.kd_knee, self.kd_knee], jnp.float32)
        return kp, kd


@dataclasses.dataclass(frozen=True)
class HarnessConfig:
    """Body-weight support and the trolley springs (SI units)."""

    weight_support: float = 0.3  # share of the total weight carried by the harness
    k_z: float = 4000.0  # N/m around the planned pelvis height
    d_z: float = 600.0  # N s/m
    k_x: float = 3000.0  # N/m to the trolley
    d_x: float = 600.0  # N s/m
    k_pitch: float = 1500.0  # Nm/rad to the planned trunk lean
    d_pitch: float = 150.0  # Nm s/rad


def wearer_torque(q, dq, q_int, dq_int, bias, cfg: WearerConfig):
    """The wearer's joint torques [Nm] (4,) toward the intended angles and velocities."""
    kp, kd = cfg.gains()
    return kp * (q_int - q) + kd * (dq_int - dq) + cfg.gravity_feedforward * bias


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
