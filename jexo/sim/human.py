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

The range of wearers (per condition, :func:`wearer_torque` and :class:`Adaptation`): two
numbers place a wearer between today's healthy self-willed walker and a weak, guided patient.

- ``strength`` s in [0, 1]: the share of the healthy joint torque the wearer's hip and knee
  muscles produce. Weakness after stroke or spinal-cord injury is a loss of torque-generating
  capacity of the affected joints (paretic-side joint torques are commonly a fraction,
  roughly 20-60 %, of healthy values, e.g. Andrews & Bohannon 2000, Clin Rehabil 14(1); weak
  hip and ankle power limits walking after stroke, Jonkers et al. 2009, Gait Posture 29(1)
  129-137), modelled as a gain on everything the wearer
  produces, feedback and feedforward: ``tau_h = s tau_healthy``; the rest of the motion's
  torque comes from the X2's impedance or is missing (a weak leg sags onto the exo). The
  ankles (the wearer's own, the X2's are passive) keep levelling the foot at full strength.
- ``guidance`` g in [0, 1]: how fast the wearer's intent adapts to the exoskeleton. Error-
  based motor adaptation, the stride-to-stride form used for locomotion with robotic forces
  (Emken & Reinkensmeyer 2005, IEEE TNSRE 13(1) 33-39; Emken et al. 2007, J Neurophysiol 97,
  3997-4006: ``x_{n+1} = f x_n + g e_n`` per step, f the retention, g the learning rate; the
  same single-rate form as Thoroughman & Shadmehr 2000, Nature 407, and Smith et al. 2006,
  PLoS Biol 4(6) for reaching). Here the state x is an offset of the intended hip and knee
  angles over the wearer's own gait phase (:data:`ADAPT_BINS` bins per cycle), the error e
  is what the wearer can feel, the exo's torque on the joint in radians of the nominal
  stiffness (``-tau_int / K_S``: zero when the exo is transparent, small when it is unsure),
  averaged per phase bin over a leg's swing (weighted by how unloaded the foot plate is: in
  stance the leg's posture is held by the ground and the harness, an error the wearer
  cannot remove, and learning from it only winds the offset up) and applied, smoothed over
  neighbouring bins, at the leg's next heel strike. g is the learning rate (g = 0: today's
  wearer, the intent never changes; g = 1: the whole felt error is taken up every stride, so
  a strong wearer's intent converges onto the reference within a few strides, as the paper's
  users did); the retention f is 1 (no forgetting within a session; Smith et al.'s slow
  process retains ~0.99 per trial). Reported rates of
  locomotor adaptation (split-belt treadmill, Reisman et al. 2005, J Neurophysiol 94,
  2403-2415: tens of strides) correspond to g of about 0.05-0.3: g = 1 is the upper end.
  Because the stride length on a treadmill is fixed by the belt speed times the stride
  time, a wearer guided to longer steps slows their cadence: at each heel strike the own
  gait's clock rate moves half-way to ``l_own / l_exo`` (the landing step lengths of the own
  gait and of the exo's reference at that moment, by forward kinematics), within [0.5, 2];
  the longer stance then carries the trailing foot further back on the belt.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp

from jexo.data.kinematics import relative_foot_position
from jexo.x2_constants import K_S

ADAPT_BINS = 50  # phase bins of the intent offset (2 % of the cycle each, as gait norms)
LEGS = (0, 1, 0, 1)  # the leg of each joint in JOINTS order
CLOCK_LIMITS = (0.5, 2.0)  # the own gait's clock rate stays within these
MAX_LEARNING_RATE = 1.0  # per stride, at guidance 1 (module docstring)
CLOCK_RELAXATION = 0.5  # share of the step-length ratio's change taken per heel strike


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


def wearer_torque(q, dq, q_int, dq_int, feedforward, foot_load, cfg: WearerConfig,
                  strength=1.0):
    """The wearer's joint torques [Nm] (4,) toward the intended angles and velocities.

    ``feedforward`` (4,) [Nm] is the inverse-dynamics torque of the intended acceleration
    (inertial + gravity + Coriolis); ``foot_load`` (2,) [N] the foot-plate loads (l, r);
    ``strength`` the share of the healthy torque the wearer produces (module docstring).
    """
    kp, kd = cfg.gains()
    loaded = jnp.clip(foot_load / cfg.full_load_n, 0.0, 1.0)
    scale = 1.0 + (cfg.stance_gain - 1.0) * jnp.concatenate([loaded, loaded])  # hips, knees
    healthy = scale * (kp * (q_int - q) + kd * (dq_int - dq)) + cfg.feedforward * feedforward
    return strength * healthy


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


class Adaptation(NamedTuple):
    """The guided wearer's state (module docstring): intent offset and the gait clock."""

    offset: jnp.ndarray  # (4, ADAPT_BINS) intended-angle offset per own-phase bin [rad]
    error_sum: jnp.ndarray  # (4, ADAPT_BINS) felt error summed over the current stride
    error_count: jnp.ndarray  # (4, ADAPT_BINS) ticks summed
    lag: jnp.ndarray  # () own-gait time minus real time [s] (the clock runs at ``rate``)
    rate: jnp.ndarray  # () clock rate: l_own / l_intent at the last heel strike
    prev_phase: jnp.ndarray  # (2,) own phase [%] at the previous tick
    strides: jnp.ndarray  # (2,) heel strikes (updates) so far per leg


def init_adaptation(dtype=jnp.float32) -> Adaptation:
    z = jnp.zeros((4, ADAPT_BINS), dtype)
    return Adaptation(z, z, z, jnp.zeros((), dtype), jnp.ones((), dtype),
                      jnp.zeros(2, dtype), jnp.zeros(2, dtype))


def _periodic(table, phase):
    """Linear interpolation of per-joint (4, B) periodic tables at each joint's phase (4,)."""
    bins = table.shape[-1]
    x = phase / 100.0 * bins
    i0 = jnp.floor(x).astype(jnp.int32) % bins
    w = x - jnp.floor(x)
    rows = jnp.arange(4)
    return table[rows, i0] * (1.0 - w) + table[rows, (i0 + 1) % bins] * w


def _smooth(table):
    """A [1, 2, 1] / 4 circular smoothing along the phase bins."""
    return 0.25 * jnp.roll(table, 1, -1) + 0.5 * table + 0.25 * jnp.roll(table, -1, -1)


def _derivative(table):
    """Central difference of periodic (4, B) tables per % of the cycle."""
    step = 100.0 / table.shape[-1]
    return (jnp.roll(table, -1, axis=-1) - jnp.roll(table, 1, axis=-1)) / (2.0 * step)


def adapted_intent(state: Adaptation, q_own, dq_own, ddq_own, phase, phase_rate):
    """The wearer's intent (angles, velocities, accelerations; (4,) each) at own phase.

    ``q_own`` etc. are the own gait at the clock's time (its own time derivatives);
    ``phase`` (2,) the own gait phase per leg [%], ``phase_rate`` (2,) [%/s of own time].
    """
    legs = jnp.asarray(LEGS)
    ph, rate = phase[legs], phase_rate[legs] * state.rate
    # Derivatives from a smoothed copy: the table is piecewise linear, its second
    # difference would be spikes (the feedforward would jerk).
    d1 = _derivative(_smooth(state.offset))
    d2 = _derivative(_smooth(d1))
    q = q_own + _periodic(state.offset, ph)
    dq = dq_own * state.rate + _periodic(d1, ph) * rate
    ddq = ddq_own * state.rate**2 + _periodic(d2, ph) * rate**2
    return q, dq, ddq


def adapt(state: Adaptation, tau_int, engaged, swing, phase, guidance, theta_d, q_own, trunk,
          thigh_m, shank_m, tick_s, cadence: bool = True) -> Adaptation:
    """One tick of the guided wearer: feel the exo, and at a heel strike update the intent.

    ``engaged``: the exo's impedance is on (only then is there anything to feel);
    ``swing`` (2,) in [0, 1]: how unloaded each leg is (1 = in swing; the error of a loaded
    leg is not learned from: its posture is held by the ground and the harness, and an error
    nobody can remove would only wind the offset up);
    ``phase`` (2,) is the own gait phase at this tick [%]; a leg's heel strike is its phase
    wrapping around. ``theta_d`` (the exo's reference now) and ``q_own`` (the own gait
    now), with the ``trunk`` pitch and the segment lengths ``thigh_m``, ``shank_m``, give the
    landing step length the exo asks for and the own one, for the treadmill cadence
    (``cadence=False`` keeps the own cadence: for an exo whose reference runs on a fixed
    clock).
    """
    legs = jnp.asarray(LEGS)
    bins = state.offset.shape[-1]
    k_s = jnp.asarray(K_S, tau_int.dtype)
    felt = -tau_int / k_s  # the exo's pull on each joint, in radians of nominal stiffness
    node = jnp.round(phase[legs] / 100.0 * bins).astype(jnp.int32) % bins
    weight = engaged.astype(state.error_sum.dtype) * swing[legs]
    hot = jnp.zeros_like(state.error_sum).at[jnp.arange(4), node].set(weight)
    error_sum = state.error_sum + hot * felt[:, None]
    error_count = state.error_count + hot

    strike = phase < state.prev_phase - 50.0  # (2,) the own phase wrapped: heel strike
    joint_strike = strike[legs][:, None]
    mean = error_sum / jnp.maximum(error_count, 1e-6)
    # Bins seen only at the edge of swing learn in proportion (count < one tick).
    share = jnp.clip(error_count, 0.0, 1.0)
    step = MAX_LEARNING_RATE * guidance * share * mean
    step = _smooth(step)  # a learning update must not excite what the wearer cannot follow
    offset = jnp.where(joint_strike, state.offset + step, state.offset)
    error_sum = jnp.where(joint_strike, 0.0, error_sum)
    error_count = jnp.where(joint_strike, 0.0, error_count)

    # Cadence: the landing leg's step length, own gait vs the exo's reference.
    own = relative_foot_position(*q_own[jnp.array([0, 2, 1, 3])], trunk, thigh_m, shank_m)[0]
    new = relative_foot_position(*theta_d[jnp.array([0, 2, 1, 3])], trunk, thigh_m,
                                 shank_m)[0]
    landing = jnp.where(strike[0], 1.0, -1.0)  # left lands: l = x_l - x_r
    l_own, l_new = landing * own, landing * new
    ratio = jnp.where((l_own > 0.03) & (l_new > 0.03), l_own / jnp.maximum(l_new, 1e-3), 1.0)
    target = state.rate + CLOCK_RELAXATION * (jnp.clip(ratio, *CLOCK_LIMITS) - state.rate)
    rate = jnp.where(jnp.any(strike) & engaged, target, state.rate)
    rate = jnp.where((guidance > 0) & cadence, rate, 1.0)
    return Adaptation(offset, error_sum, error_count, state.lag + (rate - 1.0) * tick_s, rate,
                      phase, state.strides + strike.astype(state.strides.dtype))
