"""Conditions for the rollout: the wearer's intent, the harness path, the therapist schedule.

Everything here is numpy, run once before a sweep: the intended joint trajectories come from
the synthetic gait generator (:func:`intent_plan`) or any (T, 4) array at 100 Hz;
the harness path is the intended pelvis path (the trolley moves at the belt speed); the
command schedule gives one therapist command per controller update, so a scenario can change
settings mid-walk.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from jexo.propagate.command import Command, CommandArrays, as_command_arrays
from jexo.sim.anthropometry import Body
from jexo.sim.terrain import from_footholds, ramp_from_footholds
from jexo.sim.types import PLAN_RATE_HZ, Condition, Plan, RolloutConfig
from jexo.sim.x2_model import body_leaves, layout, load_mj_model

ANKLE_LIMIT_RAD = 0.6  # x2.xml ankle range


def make_plan(q: np.ndarray, phase: np.ndarray, pelvis_x: np.ndarray, pelvis_z: np.ndarray,
              trunk_rad: np.ndarray) -> Plan:
    """A :class:`Plan` from the wearer's intended motion at 100 Hz (P samples).

    Args:
        q: (P, 4) intended hip/knee angles [rad], JOINTS order.
        phase: (P, 2) intended gait phase per leg [%] (NaN where unknown: read as 0).
        pelvis_x, pelvis_z: (P,) intended hip-joint path in the world [m]: the harness
            trolley follows x (its rate is the belt speed) and holds z.
        trunk_rad: (P,) intended trunk lean [rad].
    """
    q = np.asarray(q, np.float64)
    dt = 1.0 / PLAN_RATE_HZ
    dq = np.gradient(q, dt, axis=0)
    ddq = np.gradient(dq, dt, axis=0)
    speed = np.gradient(np.asarray(pelvis_x, np.float64), dt)
    harness = np.stack([pelvis_x, pelvis_z, trunk_rad, speed], axis=1)
    phase = np.nan_to_num(np.asarray(phase, np.float64))
    # The phase's rate through its wraps (a heel strike resets it from ~100 to 0).
    steps = np.diff(phase, axis=0)
    steps = np.where(steps < -50.0, steps + 100.0, steps)
    rate = np.clip(np.concatenate([steps[:1], steps]) / dt, 0.0, None)
    return Plan(*(np.asarray(a, np.float32) for a in (q, dq, ddq, harness, phase, rate)))


def intent_plan(subject, segments: Sequence, seed: int = 0) -> tuple[Body, Plan, np.ndarray]:
    """The wearer's body, plan and terrain for ``segments`` from the synthetic generator.

    ``subject`` is a :class:`jexo.data.synthetic.subjects.Subject`, ``segments`` a list of
    :class:`jexo.data.synthetic.terrain.Segment` (speed, terrain, and the intent's step
    length / clearance / step velocity, if set). The terrain boxes lie under the planned
    mid-stance footholds (:func:`jexo.sim.terrain.from_footholds`): level ground gives none.
    """
    from jexo.data.synthetic.intent import intended_gait
    from jexo.names import JOINTS, SIDES

    gait = intended_gait(subject, list(segments), rate_hz=PLAN_RATE_HZ, seed=seed)
    q = np.stack([gait[j] for j in JOINTS], axis=1)
    phase = np.stack([gait["phase_l"], gait["phase_r"]], axis=1)
    plan = make_plan(q, phase, gait["pelvis_x"], gait["pelvis_z"], gait["trunk"])
    xs, zs = [], []
    for side in SIDES:
        strikes, offs = gait["heel_strikes"][side], gait["toe_offs"][side]
        for hs in strikes:
            later = offs[offs > hs]
            mid = 0.5 * (hs + later[0]) if len(later) else hs
            xs.append(np.interp(mid, gait["time"], gait[f"ankle_x_{side}"]))
            zs.append(np.interp(mid, gait["time"], gait[f"ankle_z_{side}"])
                      - subject.ankle_height_m)
    # The floor plane is the lowest ground: a descent is lifted onto boxes above it.
    lift = max(0.0, -float(np.min(zs))) if zs else 0.0  # a trial shorter than one step
    plan = plan._replace(harness=plan.harness + np.float32([0.0, lift, 0.0, 0.0]))
    ramps = [s.terrain.incline_deg for s in segments if s.terrain.kind == "ramp"]
    if ramps:  # one slab (the model's boxes cannot step a slope foothold by foothold)
        if len(set(ramps)) > 1 or any(s.terrain.kind == "stairs" for s in segments):
            raise ValueError("a simulated trial holds one ramp incline and no stairs")
        boxes = ramp_from_footholds(np.array(xs), np.array(zs) + lift, ramps[0])
    else:
        boxes = from_footholds(np.array(xs), np.array(zs) + lift)
    return Body.from_subject(subject), plan, boxes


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
                   strength: float = 1.0, guidance: float = 0.0,
                   seed: int = 0) -> Condition:
    """One condition (numpy leaves, unbatched); stack several with :func:`stack_conditions`.

    ``commands`` is one command for the whole loop or one per update; ``closed_loop`` 1
    (impedance on) or 0 (transparent), scalar or per update; ``k_scale`` / ``d_scale``
    multiply K and D (scalars or (4,) in JOINTS order); ``strength`` and ``guidance`` place
    the wearer in the range of :mod:`jexo.sim.human` (1, 0: healthy, ignores the exo).
    """
    for name, value in (("strength", strength), ("guidance", guidance)):
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"wearer {name} must lie in [0, 1], got {value}")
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
        wearer=np.array([strength, guidance], np.float32),
        key=np.asarray(np.random.SeedSequence(seed).generate_state(2), np.uint32),
    )


def stack_conditions(conditions: Sequence[Condition], length: int | None = None) -> Condition:
    """Stack conditions along a new leading axis.

    Shorter plans are padded to the longest (or to ``length`` samples) by holding their last
    sample (which is what the rollout's interpolation does beyond a plan's end anyway).
    """
    import jax

    longest = max(c.plan.q.shape[0] for c in conditions)
    if length is not None:
        if length < longest:
            raise ValueError(f"plans of {longest} samples do not fit length {length}")
        longest = length

    def hold(plan):
        return Plan(*(np.concatenate([x, np.repeat(x[-1:], longest - x.shape[0], 0)])
                      for x in plan))

    conditions = [c._replace(plan=hold(c.plan)) for c in conditions]
    return jax.tree.map(lambda *xs: np.stack(xs), *conditions)
