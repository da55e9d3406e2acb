"""The closed loop's data: its static settings, a condition, its plan, its trace and result.

A *condition* (:class:`Condition`) is all the data one loop needs: the subject's model leaves,
the terrain boxes, the plan (the wearer's intended gait and the harness path), the therapist's
command schedule, K_S/D_S scales and a PRNG key. :mod:`jexo.sim.plan` builds them (numpy),
:mod:`jexo.sim.rollout` runs one, :mod:`jexo.sim.batch` a batch over devices and processes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax

from jexo.data.window import DEFAULT_WINDOW_CONFIG, WindowConfig, config_for_channels
from jexo.propagate.command import CommandArrays
from jexo.propagate.impedance import SafetyLimits
from jexo.propagate.step import Reference
from jexo.sim import metrics
from jexo.sim.human import HarnessConfig, WearerConfig

PLAN_RATE_HZ = 100.0  # rate of the plan arrays

StepFn = Callable[..., Reference]
"""The controller step the loop calls every update:
``(params, window (30, C), CommandArrays, key) -> Reference``
(:func:`jexo.propagate.step.step` with its config bound)."""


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
    # The controller's window (grid, gap bound, channels and stride memory: the artefact's,
    # window_for(meta)); its segment lengths are each wearer's.
    window: WindowConfig = DEFAULT_WINDOW_CONFIG

    @property
    def tick_s(self) -> float:
        return self.substeps * self.timestep_s

    @property
    def tick_us(self) -> int:
        return int(round(self.tick_s * 1e6))

    @property
    def updates(self) -> int:
        return int(round(self.duration_s / (self.tick_s * self.ticks_per_update)))


def window_for(meta) -> WindowConfig:
    """The window a controller artefact reads (its ``meta.channels``: the window's channels
    and the stride memory, :func:`jexo.data.window.config_for_channels`)."""
    return config_for_channels(meta.channels)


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
