"""The closed loop's stages, one pure function each; :mod:`jexo.sim.rollout` chains them.

Every tick (3 ms, the X2's 333 Hz), in this order::

    read_sensors       encoders, IMU, foot plates (the last substep's)
    exo_torque         impedance tau_int* (safety limits) + friction compensation
    wearer_torques     the wearer's hips, knees (toward their intent) and ankles
    harness_forces     body-weight support, trolley and vest on the root
    physics            the torques as controls, 3 x 1 ms MJX substeps
    raw_sample         the new sensor sample (RAW_COLUMNS) -> push_window (jexo.data.window)
    tick_metrics       the metric accumulators of jexo.sim.metrics
    wearer_learns      a guided wearer's intent adapts (jexo.sim.human.adapt)

Every update (7 ticks): :func:`reference`, the controller step with the transparent fallback.
Each stage reads the MJX state and the condition and returns new values; none keeps state
of its own (the loop's state is :class:`jexo.sim.rollout.LoopState`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from mujoco import mjx

from jexo import names
from jexo.data import window
from jexo.propagate.impedance import impedance_torque
from jexo.propagate.step import Reference
from jexo.sim import metrics
from jexo.sim.human import adapt, adapted_intent, ankle_torque, harness_force, wearer_torque
from jexo.sim.types import PLAN_RATE_HZ, Plan, RolloutConfig, StepFn
from jexo.x2_constants import COULOMB_FRICTION_NM, VISCOUS_FRICTION_NMS_RAD

COULOMB_SMOOTHING_RAD_S = 0.05  # tanh width of CORC-style Coulomb friction compensation


def plan_at(table, t_s):
    """Linear interpolation of a (P, ...) plan table at time t (clamped at the ends)."""
    x = jnp.clip(t_s * PLAN_RATE_HZ, 0.0, table.shape[0] - 1.0)
    i0 = jnp.clip(jnp.floor(x).astype(jnp.int32), 0, table.shape[0] - 2)
    w = x - i0
    return table[i0] * (1.0 - w) + table[i0 + 1] * w


def phase_at(table, t_s):
    """:func:`plan_at` for a gait phase in [0, 100): across a wrap (heel strike) it goes
    on from ~100 and wraps, instead of sliding back through the cycle."""
    x = jnp.clip(t_s * PLAN_RATE_HZ, 0.0, table.shape[0] - 1.0)
    i0 = jnp.clip(jnp.floor(x).astype(jnp.int32), 0, table.shape[0] - 2)
    w = x - i0
    before, after = table[i0], table[i0 + 1]
    after = jnp.where(after < before - 50.0, after + 100.0, after)
    return jnp.mod(before * (1.0 - w) + after * w, 100.0)


# -- sensors ------------------------------------------------------------------------------

class Sensors(NamedTuple):
    """What the X2's controller reads each tick (JOINTS order)."""

    angle: jax.Array  # (4,) joint encoders [rad]
    velocity: jax.Array  # (4,) [rad/s]
    foot_load: jax.Array  # (2,) foot-plate normal forces (l, r) [N]


def read_sensors(d: mjx.Data, lay) -> Sensors:
    s = d.sensordata
    return Sensors(s[lay.sensor_angle], s[lay.sensor_velocity], s[lay.sensor_foot_load])


def raw_sample(d: mjx.Data, lay, tau_int) -> jax.Array:
    """The sample the X2 logs and the window ingests, :data:`jexo.names.RAW_COLUMNS` order
    (15,): encoders, velocities, trunk pitch (IMU), interaction torques, foot plates."""
    s = d.sensordata
    quat = s[lay.sensor_imu_quat]
    columns = {"trunk": 2.0 * jnp.arctan2(quat[2], quat[0])}  # pitch about +y: forward lean +
    columns |= {j: s[a] for j, a in zip(names.JOINTS, lay.sensor_angle, strict=True)}
    columns |= {j: s[a] for j, a in zip(names.JOINT_VELOCITIES, lay.sensor_velocity,
                                         strict=True)}
    columns |= dict(zip(names.INTERACTION_TORQUES, tau_int, strict=True))
    columns |= {f: s[a] for f, a in zip(names.FOOT_LOADS, lay.sensor_foot_load, strict=True)}
    return jnp.stack([columns[c] for c in names.RAW_COLUMNS])


# -- the exoskeleton ----------------------------------------------------------------------

def friction(dq):
    """The X2's joint friction model (viscous + smoothed Coulomb) [Nm], JOINTS order."""
    viscous = jnp.asarray(VISCOUS_FRICTION_NMS_RAD, dq.dtype)
    coulomb = jnp.asarray(COULOMB_FRICTION_NM, dq.dtype)
    return viscous * dq + coulomb * jnp.tanh(dq / COULOMB_SMOOTHING_RAD_S)


def exo_torque(sensors: Sensors, ref: Reference, dq, cfg: RolloutConfig):
    """(tau_int (4,), motor torque (4,)): the impedance set-point and what the motors apply.

    The motors apply ``-tau_int`` (the torque on the wearer is the reaction) plus the
    compensation of the X2's own joint friction, within the motors' torque limit.
    """
    tau_int = impedance_torque(sensors.angle, sensors.velocity, ref.theta_d, ref.dtheta_d,
                               ref.K, ref.D, cfg.limits)
    motor = -tau_int + cfg.friction_compensation * friction(dq)
    limit = cfg.limits.torque_limit_nm
    return tau_int, jnp.clip(motor, -limit, limit)


# -- the wearer and the harness -----------------------------------------------------------

class WearerTorques(NamedTuple):
    joints: jax.Array  # (4,) hip and knee torques [Nm], JOINTS order
    ankles: jax.Array  # (2,) ankle torques [Nm] (l, r)
    q_intent: jax.Array  # (4,) the (adapted) intended angles they pull toward
    q_own: jax.Array  # (4,) their own gait at their clock, before adaptation
    phase: jax.Array  # (2,) their own gait phase [%]


def wearer_torques(m: mjx.Model, d: mjx.Data, lay, plan: Plan, state, own_t, strength,
                   foot_load, cfg: RolloutConfig) -> WearerTorques:
    """The virtual wearer (:mod:`jexo.sim.human`) at their own gait clock ``own_t``.

    ``state`` is their :class:`jexo.sim.human.Adaptation`; ``foot_load`` (2,) sets how
    stiff each leg is; the feedforward is the intended acceleration through the mass matrix
    plus gravity and Coriolis (``qfrc_bias``).
    """
    jq, jd = lay.joint_qpos, lay.joint_dof
    q, dq = d.qpos[jq], d.qvel[jd]
    q_own = plan_at(plan.q, own_t)
    phase = phase_at(plan.phase, own_t)
    q_int, dq_int, ddq_int = adapted_intent(
        state, q_own, plan_at(plan.dq, own_t), plan_at(plan.ddq, own_t), phase,
        plan_at(plan.phase_rate, own_t))
    accel = jnp.zeros(m.nv, d.qpos.dtype).at[jd].set(ddq_int)
    feedforward = mjx.mul_m(m, d, accel)[jd] + d.qfrc_bias[jd]
    joints = wearer_torque(q, dq, q_int, dq_int, feedforward, foot_load, cfg.wearer, strength)
    ankle = d.qpos[lay.ankle_qpos]
    foot_pitch = d.qpos[lay.root_qpos[2]] - q[:2] + q[2:] - ankle
    ankles = ankle_torque(foot_pitch, d.qvel[lay.ankle_dof], cfg.wearer)
    return WearerTorques(joints, ankles, q_int, q_own, phase)


def wearer_learns(state, tau_int, engaged, foot_load, wearer: WearerTorques, guidance,
                  theta_d, trunk_intent, body, cfg: RolloutConfig):
    """A guided wearer's intent after this tick (:func:`jexo.sim.human.adapt`)."""
    swing = 1.0 - jnp.clip(foot_load / cfg.wearer.full_load_n, 0.0, 1.0)
    thigh_m, shank_m = -body["shank_pos_z"], -body["foot_pos_z"]
    return adapt(state, tau_int, engaged, swing, wearer.phase, guidance, theta_d, wearer.q_own,
                 trunk_intent, thigh_m, shank_m, cfg.tick_s, cfg.treadmill_cadence)


class Harness(NamedTuple):
    force: jax.Array  # (3,) generalised forces on the root: x [N], z [N], pitch [Nm]
    root: jax.Array  # (3,) pelvis x, z and pitch now
    target: jax.Array  # (4,) trolley x, pelvis height, trunk lean, belt speed
    gait_path: jax.Array  # (4,) the plan's harness path at the wearer's clock


def harness_forces(d: mjx.Data, lay, plan: Plan, t, own_t, total_mass,
                   cfg: RolloutConfig) -> Harness:
    """The harness (:func:`jexo.sim.human.harness_force`): the trolley moves with the belt
    (real time ``t``); height and lean belong to the gait (the wearer's clock ``own_t``)."""
    root = jnp.stack([d.xpos[lay.body["pelvis"], 0], d.xpos[lay.body["pelvis"], 2],
                      d.qpos[lay.root_qpos[2]]])
    droot = d.qvel[lay.root_dof]
    target = plan_at(plan.harness, t)
    gait_path = plan_at(plan.harness, own_t)
    target = target.at[1:3].set(gait_path[1:3])
    return Harness(harness_force(root, droot, target, total_mass, cfg.harness), root, target,
                   gait_path)


# -- physics ------------------------------------------------------------------------------

def physics(m: mjx.Model, d: mjx.Data, lay, motor, wearer: WearerTorques, harness: Harness,
            substeps: int) -> mjx.Data:
    """Apply the tick's torques as controls and advance ``substeps`` MJX steps."""
    ctrl = jnp.zeros(m.nu, d.qpos.dtype)
    ctrl = ctrl.at[lay.exo_act].set(motor)
    ctrl = ctrl.at[lay.human_act].set(wearer.joints).at[lay.ankle_act].set(wearer.ankles)
    ctrl = ctrl.at[lay.harness_act].set(harness.force)
    d = d.replace(ctrl=ctrl)
    return jax.lax.fori_loop(0, substeps, lambda _, dd: mjx.step(m, dd), d)


# -- the controller's window --------------------------------------------------------------

def init_window(body, cfg: RolloutConfig, dtype) -> window.WindowState:
    """The controller's empty 100 Hz window (:mod:`jexo.data.window`, as training and serving
    build it), its foot-position channels with the wearer's thigh and shank (the X2's fitting)."""
    return window.init(cfg.window, dtype, segment_lengths=segment_lengths(body))


def segment_lengths(body) -> jax.Array:
    """(thigh, shank) [m] of a condition's body leaves (knee and ankle below hip and knee)."""
    return jnp.stack([-body["shank_pos_z"], -body["foot_pos_z"]])


def push_window(state: window.WindowState, raw, cfg: RolloutConfig) -> window.WindowState:
    """This tick's raw sample into the window (:func:`jexo.data.window.push`: validated,
    interpolated onto the 100 Hz grid, a gap not bridged), one tick after the last."""
    return window.push(state, cfg.tick_s, raw, cfg.window)[0]


# -- metrics ------------------------------------------------------------------------------

def tick_metrics(acc: metrics.Accumulator, *, t, q, dq, wearer: WearerTorques, ref: Reference,
                 tau_int, engaged, fallback, harness: Harness, d_after: mjx.Data,
                 foot_load) -> metrics.Accumulator:
    """Add this tick to the accumulators (``q``, ``dq``: the state the tick started from)."""
    return metrics.accumulate(acc, metrics.TickValues(
        t=t, q=q, dq=dq, q_intent=wearer.q_intent, theta_d=ref.theta_d, tau_int=tau_int,
        closed_loop=engaged, fallback=fallback,
        pelvis_drop=harness.root[1] - harness.target[1], trunk=harness.root[2],
        finite=jnp.all(jnp.isfinite(d_after.qpos)) & jnp.all(jnp.isfinite(d_after.qvel)),
        foot_load=foot_load))


# -- the controller -----------------------------------------------------------------------

def reference(step_fn: StepFn, params, state: window.WindowState, command, closed, key,
              sensors: Sensors, gain_scale, window_cfg: window.WindowConfig
              ) -> tuple[Reference, jax.Array]:
    """The controller's Reference for the next update and whether it fell back.

    Before the window is full (also after a restart: a gap of rejected samples), and whenever
    the Reference is not finite, the exo is transparent (K = D = 0, theta_d = the joints'
    angles), as the real-time loop does; the latter counts as a fallback. ``closed`` 0 keeps
    it transparent by design; ``gain_scale`` (2, 4) multiplies K and D.
    """
    raw = step_fn(params, window.fem_window(state, window_cfg), command, key)
    ready = window.is_full(state)
    ok = ready & jnp.all(jnp.asarray([jnp.all(jnp.isfinite(x)) for x in raw]))
    on = (closed > 0) & ok
    ref = raw._replace(
        theta_d=jnp.where(ok, raw.theta_d, sensors.angle),
        dtheta_d=jnp.where(ok, raw.dtheta_d, 0.0),
        K=jnp.where(on, raw.K * gain_scale[0], 0.0),
        D=jnp.where(on, raw.D * gain_scale[1], 0.0))
    fallback = (closed > 0) & ready & ~ok  # warming up (window not full) is no fallback
    return ref, fallback
