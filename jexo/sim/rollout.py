"""One closed loop of the whole controller in MJX, as a ``jax.lax.scan``; batched and sharded.

The loop, per condition::

    every update (ticks_per_update ticks, default 7 x 3 ms = 21 ms, ~48 Hz; the paper ~20 ms):
        Reference = step(params, window (30, 15), command, key)   # the controller, exactly
        every tick (3 ms, 333 Hz, the X2's rate):
            sensors (encoders, IMU, foot plates) -> impedance tau_int* (safety limits)
            exo motor = -tau_int* + friction compensation; wearer torques; harness
            physics substeps (3 x 1 ms)
            sample -> 100 Hz window (linear interpolation onto the 10 ms grid)

Before the window holds 300 ms, and whenever a Reference is not finite, the exo is
transparent (K = D = 0), as the real-time loop does; the latter counts as a controller
fallback. A *condition* (:class:`Condition`) is all the data one loop needs: the subject's model
leaves, the terrain boxes, the plan (the wearer's intended gait and the harness path), the
therapist's command schedule, K_S/D_S scales and a PRNG key. :func:`batch_rollout` vmaps
over conditions and shards them over ``jax.devices()`` with a 1-D ``Mesh`` (no pmap): the same
code runs on 1 or 8 devices, and over hosts after ``jax.distributed.initialize()``.

Why ``step`` and not ``jexo.propagate.realtime.serve_step``: the real-time loop decides per
sample whether to run the controller; under ``vmap`` such a conditional computes both
branches, i.e. a full controller step on every 3 ms tick. Nesting the tick scan inside the
update scan runs ``step`` only at the update rate, with the same 100 Hz window resampling and
the same transparent fallback.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from mujoco import mjx

from jexo import names
from jexo.data.channels import compute_channels
from jexo.propagate.command import CommandArrays
from jexo.propagate.impedance import SafetyLimits, impedance_torque
from jexo.propagate.step import Reference
from jexo.sim import metrics
from jexo.sim.human import (
    HarnessConfig,
    WearerConfig,
    adapt,
    adapted_intent,
    ankle_torque,
    harness_force,
    init_adaptation,
    wearer_torque,
)
from jexo.sim.terrain import apply_terrain
from jexo.sim.x2_model import apply_body, layout
from jexo.x2_constants import COULOMB_FRICTION_NM, VISCOUS_FRICTION_NMS_RAD

PLAN_RATE_HZ = 100.0  # rate of the plan arrays
GRID_US = 10_000  # the window's 100 Hz grid, microseconds
COULOMB_SMOOTHING_RAD_S = 0.05  # tanh width of CORC-style Coulomb friction compensation


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """Static settings of a rollout (hashable; a ``jit`` static argument)."""

    duration_s: float = 2.0
    substeps: int = 3  # physics steps (1 ms, x2.xml) per control tick: 333 Hz ticks
    ticks_per_update: int = 7  # controller step every 7 ticks (21 ms); 1 = every tick
    impl: str = "jax"  # MJX backend: "jax" (differentiable, f64-capable) or "warp" (GPU)
    wearer: WearerConfig = WearerConfig()
    harness: HarnessConfig = HarnessConfig()
    limits: SafetyLimits = SafetyLimits()
    friction_compensation: float = 1.0  # share of the X2's joint friction the exo cancels
    treadmill_cadence: bool = True  # a guided wearer's cadence follows their step length
    record: bool = True  # keep per-update traces (for plots); metrics are always kept
    timestep_s: float = 0.001  # must equal x2.xml's option timestep

    @property
    def tick_s(self) -> float:
        return self.substeps * self.timestep_s

    @property
    def updates(self) -> int:
        return int(round(self.duration_s / (self.tick_s * self.ticks_per_update)))


class Plan(NamedTuple):
    """The wearer's intent and the harness path at :data:`PLAN_RATE_HZ` (P samples)."""

    q: jax.Array  # (P, 4) intended joint angles [rad], JOINTS order
    dq: jax.Array  # (P, 4) intended joint velocities [rad/s]
    ddq: jax.Array  # (P, 4) intended joint accelerations [rad/s^2]
    harness: jax.Array  # (P, 4) trolley x [m], pelvis height [m], trunk lean [rad], belt [m/s]
    phase: jax.Array  # (P, 2) intended gait phase per leg [% of the cycle]
    phase_rate: jax.Array  # (P, 2) its rate [%/s]


class Condition(NamedTuple):
    """Everything one closed loop varies over (add a leading axis to batch)."""

    body: dict  # jexo.sim.x2_model.body_leaves
    terrain: jax.Array  # (6, 5) boxes, jexo.sim.terrain
    qpos0: jax.Array  # (nq,) initial configuration
    total_mass: jax.Array  # () wearer + exo [kg]
    plan: Plan
    command: CommandArrays  # leaves with a leading (updates,) axis: the therapist's schedule
    closed_loop: jax.Array  # (updates,) 1 = impedance on, 0 = transparent
    gain_scale: jax.Array  # (2, 4) multipliers of K and D (K_S / D_S scales), JOINTS order
    wearer: jax.Array  # (2,) strength, guidance (jexo.sim.human; 1, 0 = today's wearer)
    key: jax.Array  # (2,) uint32 raw PRNG key


class Trace(NamedTuple):
    """Per-update samples of one loop (leading axis: updates)."""

    time: jax.Array  # (U,) s
    q: jax.Array  # (U, 4)
    dq: jax.Array  # (U, 4)
    q_intent: jax.Array  # (U, 4) the wearer's (adapted) intent
    q_own: jax.Array  # (U, 4) the wearer's own gait (before adaptation) at their clock
    trunk_intent: jax.Array  # (U,) planned trunk lean at the wearer's clock [rad]
    tau_int: jax.Array  # (U, 4) interaction torque set-point [Nm]
    power: jax.Array  # (U, 4) tau_int * dq [W] (negative = assistance)
    theta_d: jax.Array  # (U, 4)
    K: jax.Array  # (U, 4)
    D: jax.Array  # (U, 4)
    mu_f: jax.Array  # (U, 12)
    sigma_f: jax.Array  # (U, 12)
    phase: jax.Array  # (U, 2) the wearer's own gait phase [%]
    clock_rate: jax.Array  # (U,) rate of the wearer's gait clock (1 = their own cadence)
    root: jax.Array  # (U, 3) pelvis x, z, pitch
    foot_load: jax.Array  # (U, 2) foot-plate normal force [N]
    fallback: jax.Array  # (U,) bool


class Result(NamedTuple):
    """A rollout's outcome: metric accumulators (see :mod:`jexo.sim.metrics`) and traces."""

    acc: metrics.Accumulator
    trace: Trace | None


Controller = Callable  # (params, window (30, 15), CommandArrays, key) -> Reference


def _interp(table, t_s):
    """Linear interpolation of a (P, ...) plan table at time t (clamped at the ends)."""
    x = jnp.clip(t_s * PLAN_RATE_HZ, 0.0, table.shape[0] - 1.0)
    i0 = jnp.clip(jnp.floor(x).astype(jnp.int32), 0, table.shape[0] - 2)
    w = x - i0
    return table[i0] * (1.0 - w) + table[i0 + 1] * w


def _interp_phase(table, t_s):
    """:func:`_interp` for a gait phase in [0, 100): across a wrap (heel strike) it goes
    on from ~100 and wraps, instead of sliding back through the cycle."""
    x = jnp.clip(t_s * PLAN_RATE_HZ, 0.0, table.shape[0] - 1.0)
    i0 = jnp.clip(jnp.floor(x).astype(jnp.int32), 0, table.shape[0] - 2)
    w = x - i0
    before, after = table[i0], table[i0 + 1]
    after = jnp.where(after < before - 50.0, after + 100.0, after)
    return jnp.mod(before * (1.0 - w) + after * w, 100.0)


def _friction(dq):
    """The X2's joint friction model (viscous + smoothed Coulomb) [Nm], JOINTS order."""
    viscous = jnp.asarray(VISCOUS_FRICTION_NMS_RAD, dq.dtype)
    coulomb = jnp.asarray(COULOMB_FRICTION_NM, dq.dtype)
    return viscous * dq + coulomb * jnp.tanh(dq / COULOMB_SMOOTHING_RAD_S)


def _sample(d, lay, tau_int):
    """One sensor sample in CHANNELS order (15,) and the foot loads (2,)."""
    s = d.sensordata
    quat = s[lay.sensor_imu_quat]
    trunk = 2.0 * jnp.arctan2(quat[2], quat[0])  # pitch about +y: forward lean positive
    columns = {j: s[a] for j, a in zip(names.JOINTS, lay.sensor_angle, strict=True)}
    columns |= {j: s[a] for j, a in zip(names.JOINT_VELOCITIES, lay.sensor_velocity,
                                         strict=True)}
    columns |= dict(zip(names.INTERACTION_TORQUES, tau_int, strict=True))
    columns["trunk"] = trunk
    return compute_channels(columns), s[lay.sensor_foot_load]


def rollout(model: mjx.Model, params, cond: Condition, *, controller: Controller,
            config: RolloutConfig = RolloutConfig()) -> Result:
    """One closed loop of ``config.duration_s`` seconds (pure; jit/vmap it)."""
    lay = layout()
    cfg = config
    m = apply_terrain(apply_body(model, cond.body), cond.terrain)
    dtype = m.body_mass.dtype
    d = mjx.make_data(m, impl=cfg.impl)
    # No separate mjx.forward (a second compile of the pipeline): the first tick reads zero
    # sensors (the exo is transparent then anyway) and every later tick the last substep's.
    d = d.replace(qpos=cond.qpos0.astype(dtype))
    jq, jd = lay.joint_qpos, lay.joint_dof
    tick_us = int(round(cfg.tick_s * 1e6))
    key = jax.random.wrap_key_data(cond.key)
    n_ch = len(names.CHANNELS)

    strength, guidance = cond.wearer[0], cond.wearer[1]
    thigh_m, shank_m = -cond.body["shank_pos_z"], -cond.body["foot_pos_z"]

    def tick(carry, _):
        d, window, filled, prev, ref, fallback, acc, tick_i, wearer = carry
        t = (tick_i * tick_us).astype(jnp.float32) * 1e-6
        own_t = t + wearer.lag  # the wearer's gait clock (== t unless guided)
        q, dq = d.qpos[jq], d.qvel[jd]
        theta = d.sensordata[lay.sensor_angle]
        dtheta = d.sensordata[lay.sensor_velocity]
        tau_int = impedance_torque(theta, dtheta, ref.theta_d, ref.dtheta_d, ref.K, ref.D,
                                   cfg.limits)
        q_own = _interp(cond.plan.q, own_t)
        phase = _interp_phase(cond.plan.phase, own_t)
        q_int, dq_int, ddq_int = adapted_intent(
            wearer, q_own, _interp(cond.plan.dq, own_t), _interp(cond.plan.ddq, own_t),
            phase, _interp(cond.plan.phase_rate, own_t))
        accel = jnp.zeros(m.nv, dtype).at[jd].set(ddq_int)
        feedforward = mjx.mul_m(m, d, accel)[jd] + d.qfrc_bias[jd]
        human = wearer_torque(q, dq, q_int, dq_int, feedforward,
                              d.sensordata[lay.sensor_foot_load], cfg.wearer, strength)
        ankle = d.qpos[lay.ankle_qpos]
        foot_pitch = d.qpos[lay.root_qpos[2]] - q[:2] + q[2:] - ankle
        ankles = ankle_torque(foot_pitch, d.qvel[lay.ankle_dof], cfg.wearer)
        exo = -tau_int + cfg.friction_compensation * _friction(dq)
        root = jnp.stack([d.xpos[lay.body["pelvis"], 0], d.xpos[lay.body["pelvis"], 2],
                          d.qpos[lay.root_qpos[2]]])
        droot = d.qvel[lay.root_dof]
        # The trolley moves with the belt (real time); height and lean belong to the gait.
        planned = _interp(cond.plan.harness, t)
        gait_path = _interp(cond.plan.harness, own_t)
        planned = planned.at[1:3].set(gait_path[1:3])
        harness = harness_force(root, droot, planned, cond.total_mass, cfg.harness)
        ctrl = jnp.zeros(m.nu, dtype)
        ctrl = ctrl.at[lay.exo_act].set(jnp.clip(exo, -cfg.limits.torque_limit_nm,
                                                 cfg.limits.torque_limit_nm))
        ctrl = ctrl.at[lay.human_act].set(human).at[lay.ankle_act].set(ankles)
        ctrl = ctrl.at[lay.harness_act].set(harness)
        d = d.replace(ctrl=ctrl)
        d = jax.lax.fori_loop(0, cfg.substeps, lambda _, dd: mjx.step(m, dd), d)

        # The 100 Hz window: push the grid point that fell inside this tick, interpolated.
        now_us, before_us = (tick_i + 1) * tick_us, tick_i * tick_us
        sample, foot_load = _sample(d, lay, tau_int)
        prev = jnp.where(tick_i == 0, sample, prev)  # no sample before the first tick
        grid_us = filled * GRID_US
        due = grid_us <= now_us
        w = ((grid_us - before_us) / tick_us).astype(dtype)
        point = prev + jnp.clip(w, 0.0, 1.0) * (sample - prev)
        window = jnp.where(due, jnp.concatenate([window[1:], point[None]]), window)
        filled = filled + due.astype(filled.dtype)

        engaged = jnp.any(ref.K + ref.D > 0)
        acc = metrics.accumulate(acc, metrics.TickValues(
            t=t, q=q, dq=dq, q_intent=q_int, theta_d=ref.theta_d, tau_int=tau_int,
            closed_loop=engaged, fallback=fallback,
            pelvis_drop=root[1] - planned[1], trunk=root[2],
            finite=jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel)),
            foot_load=foot_load))
        swing = 1.0 - jnp.clip(foot_load / cfg.wearer.full_load_n, 0.0, 1.0)
        wearer = adapt(wearer, tau_int, engaged, swing, phase, guidance, ref.theta_d, q_own,
                       gait_path[2], thigh_m, shank_m, cfg.tick_s, cfg.treadmill_cadence)
        carry = (d, window, filled, sample, ref, fallback, acc, tick_i + 1, wearer)
        return carry, (tau_int, tau_int * dq, foot_load, root, q_int, q_own)

    def update(carry, inputs):
        d, window, filled, prev, _, _, acc, tick_i, wearer = carry
        command, closed, index = inputs
        raw = controller(params, window, command, jax.random.fold_in(key, index))
        ready = filled >= window.shape[0]
        ok = ready & jnp.all(jnp.asarray([jnp.all(jnp.isfinite(x)) for x in raw]))
        on = (closed > 0) & ok
        theta = d.sensordata[lay.sensor_angle]
        ref = raw._replace(
            theta_d=jnp.where(ok, raw.theta_d, theta),
            dtheta_d=jnp.where(ok, raw.dtheta_d, 0.0),
            K=jnp.where(on, raw.K * cond.gain_scale[0], 0.0),
            D=jnp.where(on, raw.D * cond.gain_scale[1], 0.0))
        fallback = (closed > 0) & ready & ~ok  # warming up (window not full) is no fallback
        carry = (d, window, filled, prev, ref, fallback, acc, tick_i, wearer)
        carry, (tau_int, power, foot_load, root, q_int, q_own) = jax.lax.scan(
            tick, carry, None, length=cfg.ticks_per_update)
        d, wearer = carry[0], carry[-1]
        t = carry[-2].astype(jnp.float32) * (tick_us * 1e-6)
        own_t = t + wearer.lag
        q, dq = d.qpos[jq], d.qvel[jd]
        out = Trace(time=t, q=q, dq=dq, q_intent=q_int[-1], q_own=q_own[-1],
                    trunk_intent=_interp(cond.plan.harness, own_t)[2], tau_int=tau_int[-1],
                    power=jnp.mean(power, axis=0), theta_d=ref.theta_d, K=ref.K,
                    D=ref.D, mu_f=ref.mu_f, sigma_f=ref.sigma_f,
                    phase=_interp_phase(cond.plan.phase, own_t), clock_rate=wearer.rate,
                    root=root[-1], foot_load=foot_load[-1], fallback=fallback)
        return carry, out if cfg.record else None

    zeros4 = jnp.zeros(4, dtype)
    zeros12 = jnp.zeros(len(names.FEATURES), dtype)
    ref0 = Reference(zeros12, zeros12, d.qpos[jq], zeros4, zeros4, zeros4)
    window0 = jnp.zeros((names.WINDOW_LENGTH, n_ch), dtype)
    carry = (d, window0, jnp.zeros((), jnp.int32), jnp.zeros(n_ch, dtype), ref0,
             jnp.zeros((), bool), metrics.init_accumulator(dtype), jnp.zeros((), jnp.int32),
             init_adaptation(dtype))
    inputs = (cond.command, cond.closed_loop, jnp.arange(cfg.updates))
    carry, trace = jax.lax.scan(update, carry, inputs)
    return Result(acc=carry[6], trace=trace)


def device_mesh(devices=None) -> Mesh:
    """A 1-D mesh ``("conditions",)`` over ``devices`` (default: all of ``jax.devices()``)."""
    devices = np.asarray(jax.devices() if devices is None else devices)
    return Mesh(devices, ("conditions",))


@partial(jax.jit, static_argnames=("controller", "config"))
def _batched(model, params, conds, *, controller, config):
    return jax.vmap(partial(rollout, controller=controller, config=config),
                    in_axes=(None, None, 0))(model, params, conds)


def batch_rollout(model: mjx.Model, params, conds: Condition, *, controller: Controller,
                  config: RolloutConfig = RolloutConfig(), mesh: Mesh | None = None) -> Result:
    """Roll out a batch of conditions (leading axis B), sharded over ``mesh``'s devices.

    The batch is padded to a multiple of the device count (repeating the last condition) and
    the padding dropped from the result; model and params are replicated. With ``mesh=None``
    everything stays on the default device (the unsharded path).
    """
    batch = jax.tree.leaves(conds)[0].shape[0]
    if mesh is not None:
        n_dev = mesh.devices.size
        pad = (-batch) % n_dev
        if pad:
            conds = jax.tree.map(lambda x: np.concatenate([x, np.repeat(x[-1:], pad, 0)]),
                                 conds)
        spread = NamedSharding(mesh, PartitionSpec("conditions"))
        whole = NamedSharding(mesh, PartitionSpec())
        conds = jax.device_put(conds, spread)
        model = jax.device_put(model, whole)
        params = jax.device_put(params, whole)
    result = _batched(model, params, conds, controller=controller, config=config)
    return jax.tree.map(lambda x: x[:batch], result)
