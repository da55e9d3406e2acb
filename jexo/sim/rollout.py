"""One closed loop of the whole controller in MJX, as a ``jax.lax.scan``.

The loop, per condition (:class:`jexo.sim.types.Condition`)::

    every update (ticks_per_update ticks, default 7 x 3 ms = 21 ms, ~48 Hz; the paper ~20 ms):
        Reference = step(params, window (30, 15), command, key)   # the controller, exactly
        every tick (3 ms, 333 Hz, the X2's rate): the stages of jexo.sim.stages
            sensors -> exo impedance torque -> wearer + harness -> physics substeps (3 x 1 ms)
            -> sample -> 100 Hz window -> metrics -> the wearer adapts

Before the window holds 300 ms, and whenever a Reference is not finite, the exo is
transparent (K = D = 0), as the real-time loop does; the latter counts as a controller
fallback. :mod:`jexo.sim.batch` vmaps this over conditions and shards them over devices and
processes.

Why ``step`` and not ``jexo.propagate.realtime.serve_step``: the real-time loop decides per
sample whether to run the controller; under ``vmap`` such a conditional computes both
branches, i.e. a full controller step on every 3 ms tick. Nesting the tick scan inside the
update scan runs ``step`` only at the update rate, with the same 100 Hz window resampling and
the same transparent fallback.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from mujoco import mjx

from jexo import names
from jexo.data.window import WindowState
from jexo.propagate.step import Reference
from jexo.sim import metrics, stages
from jexo.sim.human import Adaptation, init_adaptation
from jexo.sim.terrain import apply_terrain
from jexo.sim.types import Condition, Result, RolloutConfig, StepFn, Trace
from jexo.sim.x2_model import apply_body, layout


class LoopState(NamedTuple):
    """The scan's carry: everything that lives from one tick to the next."""

    data: mjx.Data  # the MJX state (X2, wearer, harness)
    window: WindowState  # the controller's 100 Hz window (jexo.data.window)
    reference: Reference  # the controller's last Reference (with the fallback applied)
    fallback: jax.Array  # () bool: the last Reference fell back to transparency
    acc: metrics.Accumulator
    tick: jax.Array  # () int32 ticks done
    wearer: Adaptation  # the guided wearer's state


class TickOutput(NamedTuple):
    """Per-tick values the update keeps for its trace."""

    tau_int: jax.Array
    power: jax.Array
    foot_load: jax.Array
    root: jax.Array
    q_intent: jax.Array
    q_own: jax.Array


def rollout(model: mjx.Model, params, cond: Condition, *, step_fn: StepFn,
            config: RolloutConfig | None = None) -> Result:
    """One closed loop of ``config.duration_s`` seconds (pure; jit/vmap it)."""
    lay = layout()
    cfg = config or RolloutConfig()
    m = apply_terrain(apply_body(model, cond.body), cond.terrain)
    dtype = m.body_mass.dtype
    d = mjx.make_data(m, impl=cfg.impl)
    # No separate mjx.forward (a second compile of the pipeline): the first tick reads zero
    # sensors (the exo is transparent then anyway) and every later tick the last substep's.
    d = d.replace(qpos=cond.qpos0.astype(dtype))
    tick_us = cfg.tick_us
    key = jax.random.wrap_key_data(cond.key)
    strength, guidance = cond.wearer[0], cond.wearer[1]

    def tick(s: LoopState, _):
        d, ref = s.data, s.reference
        t = (s.tick * tick_us).astype(jnp.float32) * 1e-6
        own_t = t + s.wearer.lag  # the wearer's gait clock (== t unless guided)
        q, dq = d.qpos[lay.joint_qpos], d.qvel[lay.joint_dof]
        sensors = stages.read_sensors(d, lay)
        tau_int, motor = stages.exo_torque(sensors, ref, dq, cfg)
        wearer = stages.wearer_torques(m, d, lay, cond.plan, s.wearer, own_t, strength,
                                       sensors.foot_load, cfg)
        harness = stages.harness_forces(d, lay, cond.plan, t, own_t, cond.total_mass, cfg)
        d = stages.physics(m, d, lay, motor, wearer, harness, cfg.substeps)
        foot_load = stages.read_sensors(d, lay).foot_load
        window = stages.push_window(s.window, stages.raw_sample(d, lay, tau_int), cfg)
        engaged = jnp.any(ref.K + ref.D > 0)
        acc = stages.tick_metrics(s.acc, t=t, q=q, dq=dq, wearer=wearer, ref=ref,
                                  tau_int=tau_int, engaged=engaged, fallback=s.fallback,
                                  harness=harness, d_after=d, foot_load=foot_load)
        adapted = stages.wearer_learns(s.wearer, tau_int, engaged, foot_load, wearer, guidance,
                                       ref.theta_d, harness.gait_path[2], cond.body, cfg)
        s = s._replace(data=d, window=window, acc=acc, tick=s.tick + 1, wearer=adapted)
        return s, TickOutput(tau_int, tau_int * dq, foot_load, harness.root, wearer.q_intent,
                             wearer.q_own)

    def update(s: LoopState, inputs):
        command, closed, index = inputs
        ref, fallback = stages.reference(step_fn, params, s.window, command, closed,
                                         jax.random.fold_in(key, index),
                                         stages.read_sensors(s.data, lay), cond.gain_scale,
                                         cfg.window)
        s = s._replace(reference=ref, fallback=fallback)
        s, ticks = jax.lax.scan(tick, s, None, length=cfg.ticks_per_update)
        if not cfg.record:
            return s, None
        return s, _trace_sample(s, ticks, ref, fallback, cond, lay, tick_us)

    zeros4 = jnp.zeros(4, dtype)
    zeros12 = jnp.zeros(len(names.FEATURES), dtype)
    start = LoopState(
        data=d, window=stages.init_window(cond.body, cfg, dtype),
        reference=Reference(zeros12, zeros12, d.qpos[lay.joint_qpos], zeros4, zeros4, zeros4),
        fallback=jnp.zeros((), bool), acc=metrics.init_accumulator(dtype),
        tick=jnp.zeros((), jnp.int32), wearer=init_adaptation(dtype))
    inputs = (cond.command, cond.closed_loop, jnp.arange(cfg.updates))
    end, trace = jax.lax.scan(update, start, inputs)
    return Result(acc=end.acc, trace=trace)


def _trace_sample(s: LoopState, ticks: TickOutput, ref: Reference, fallback, cond: Condition,
                  lay, tick_us: int) -> Trace:
    """One update's sample of the trace: the state at its end, the last tick's values."""
    t = s.tick.astype(jnp.float32) * (tick_us * 1e-6)
    own_t = t + s.wearer.lag
    return Trace(time=t, q=s.data.qpos[lay.joint_qpos], dq=s.data.qvel[lay.joint_dof],
                 q_intent=ticks.q_intent[-1], q_own=ticks.q_own[-1],
                 trunk_intent=stages.plan_at(cond.plan.harness, own_t)[2],
                 tau_int=ticks.tau_int[-1], power=jnp.mean(ticks.power, axis=0),
                 theta_d=ref.theta_d, K=ref.K, D=ref.D, mu_f=ref.mu_f, sigma_f=ref.sigma_f,
                 phase=stages.phase_at(cond.plan.phase, own_t), clock_rate=s.wearer.rate,
                 root=ticks.root[-1], foot_load=ticks.foot_load[-1], fallback=fallback)
