"""Conditions for the rollout: the wearer's intent, the harness path, the therapist schedule.

Everything here is numpy, run once before a sweep: the intended joint trajectories come from
the synthetic gait generator (:func:`intent_from_synthetic`) or any (T, 4) array at 100 Hz;
the harness path follows from them by forward kinematics (the pelvis height at which the
lower foot meets the ground, the trolley at the belt speed); the command schedule gives one
therapist command per controller update, so a scenario can change settings mid-walk.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from jexo.data.kinematics import ankle_position
from jexo.propagate.command import Command, CommandArrays, as_command_arrays
from jexo.sim.anthropometry import Body
from jexo.sim.rollout import PLAN_RATE_HZ, Condition, Plan, RolloutConfig
from jexo.sim.terrain import surface_height
from jexo.sim.x2_model import body_leaves, layout, load_mj_model

ANKLE_LIMIT_RAD = 0.6  # x2.xml ankle range


def make_plan(body: Body, q: np.ndarray, phase: np.ndarray, speed_m_s: np.ndarray,
              trunk_rad: np.ndarray, terrain: np.ndarray) -> Plan:
    """A :class:`Plan` from intended joint angles at 100 Hz.

    Args:
        body: the wearer.
        q: (P, 4) intended hip/knee angles [rad], JOINTS order.
        phase: (P, 2) intended gait phase per leg [%].
        speed_m_s: (P,) belt / walking speed.
        trunk_rad: (P,) intended trunk lean.
        terrain: (6, 5) terrain boxes.
    """
    q = np.asarray(q, np.float64)
    dq = np.gradient(q, 1.0 / PLAN_RATE_HZ, axis=0)
    speed = np.broadcast_to(np.asarray(speed_m_s, np.float64), q.shape[:1])
    trunk = np.broadcast_to(np.asarray(trunk_rad, np.float64), q.shape[:1])
    trolley = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]))
                              / PLAN_RATE_HZ])
    height = pelvis_height(body, q, trunk, trolley, terrain)
    harness = np.stack([trolley, height, trunk, speed], axis=1)
    return Plan(*(np.asarray(a, np.float32) for a in (q, dq, harness, phase)))


def pelvis_height(body: Body, q, trunk, x, terrain) -> np.ndarray:
    """Hip height [m] at which the lower ankle is one ankle height above the ground."""
    xs, zs = [], []
    for hip, knee in ((q[:, 0], q[:, 2]), (q[:, 1], q[:, 3])):
        ax, az = ankle_position(hip, knee, trunk, body.thigh_m, body.shank_m)
        xs.append(ax)
        zs.append(az)
    lower = np.argmin(np.stack(zs), axis=0)
    ankle_x = np.choose(lower, xs)
    ground = surface_height(terrain, x + ankle_x)
    return ground - np.minimum(zs[0], zs[1]) + body.ankle_height_m


def initial_qpos(body: Body, plan: Plan) -> np.ndarray:
    """Configuration at t = 0: the intended pose, feet flat, the lower foot on the ground."""
    m, lay = load_mj_model(), layout()
    qpos = m.qpos0.copy()
    q0 = np.asarray(plan.q[0], np.float64)
    trunk = float(plan.harness[0, 2])
    pelvis_z0 = float(m.body_pos[lay.body["pelvis"], 2])
    qpos[lay.root_qpos] = (plan.harness[0, 0], plan.harness[0, 1] - pelvis_z0, trunk)
    qpos[lay.joint_qpos] = q0
    for side, (hip, knee) in enumerate(((q0[0], q0[2]), (q0[1], q0[3]))):
        # Foot pitch about +y is trunk - hip + knee - ankle; zero it (flat foot).
        qpos[lay.ankle_qpos[side]] = np.clip(trunk - hip + knee, -ANKLE_LIMIT_RAD,
                                             ANKLE_LIMIT_RAD)
    return qpos.astype(np.float32)


def command_schedule(commands: Sequence[Command | CommandArrays | None]) -> CommandArrays:
    """One command per controller update, stacked (numpy leaves)."""
    arrays = [as_command_arrays(c) for c in commands]
    return CommandArrays(*(np.stack([np.asarray(x) for x in leaves])
                           for leaves in zip(*arrays, strict=True)))


def make_condition(body: Body, plan: Plan, terrain: np.ndarray, *,
                   config: RolloutConfig,
                   commands: Sequence | Command | None = None,
                   closed_loop: Sequence[float] | float = 1.0,
                   k_scale: float | Sequence[float] = 1.0,
                   d_scale: float | Sequence[float] = 1.0,
                   seed: int = 0) -> Condition:
    """One condition (numpy leaves, unbatched); stack several with :func:`stack_conditions`.

    ``commands`` is one command for the whole loop or one per update; ``closed_loop`` 1
    (impedance on) or 0 (transparent), scalar or per update; ``k_scale`` / ``d_scale``
    multiply K and D (scalars or (4,) in JOINTS order).
    """
    updates = config.updates
    need = int(np.ceil(config.duration_s * PLAN_RATE_HZ)) + 2
    if plan.q.shape[0] < need:
        raise ValueError(f"plan covers {plan.q.shape[0]} samples; the rollout needs {need}")
    if commands is None or isinstance(commands, Command | CommandArrays):
        commands = [commands] * updates
    if len(commands) != updates:
        raise ValueError(f"{len(commands)} commands for {updates} controller updates")
    closed = np.broadcast_to(np.asarray(closed_loop, np.float32), (updates,))
    gains = np.stack([np.broadcast_to(np.asarray(k_scale, np.float32), (4,)),
                      np.broadcast_to(np.asarray(d_scale, np.float32), (4,))])
    leaves = body_leaves(body)
    return Condition(
        body=leaves,
        terrain=np.asarray(terrain, np.float32),
        qpos0=initial_qpos(body, plan),
        total_mass=np.float32(leaves["mass"].sum()),  # the leaves hold wearer + exo
        plan=plan,
        command=command_schedule(commands),
        closed_loop=np.array(closed, np.float32),
        gain_scale=gains,
        key=np.asarray(np.random.SeedSequence(seed).generate_state(2), np.uint32),
    )


def stack_conditions(conditions: Sequence[Condition]) -> Condition:
    """Stack conditions along a new leading axis (all plans must have the same length)."""
    import jax

    return jax.tree.map(lambda *xs: np.stack(xs), *conditions)
