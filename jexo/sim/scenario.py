"""The paper's online protocol (Fig. 2) as one closed loop whose settings change mid-walk.

Transparent walking at 0.14 m/s -> the self-selected features close the loop -> 0.19 m/s
-> operator-set clearance -> operator-set step velocity -> operator-set step length (the
paper's 0.34 m). Each stage is a :class:`Stage`; the whole protocol is one rollout (the
wearer's intent changes speed with the belt, the therapist's command and the closed-loop
switch change per controller update), and :func:`run_scenario` returns metrics per stage.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jexo.propagate.command import Command


@dataclasses.dataclass(frozen=True)
class Stage:
    """One stage: ``duration_s`` at belt speed ``speed_m_s``; ``overrides`` are feature
    kinds (``step_clearance``, ``step_length``, ``step_velocity``, ``step_height``) set by
    the operator for both legs, in m or m/s."""

    name: str
    duration_s: float
    speed_m_s: float
    closed: bool = True
    overrides: dict = dataclasses.field(default_factory=dict)

    def command(self) -> Command:
        return Command({f"{k}_{side}": v for k, v in self.overrides.items()
                        for side in ("l", "r")})


def paper_protocol(stage_s: float = 8.0) -> tuple[Stage, ...]:
    """The paper's Fig. 2 sequence; operator-set values a step beyond self-selected ones."""
    return (
        Stage("transparent", stage_s, 0.14, closed=False),
        Stage("closed loop", stage_s, 0.14),
        Stage("0.19 m/s", stage_s, 0.19),
        Stage("clearance", stage_s, 0.19, overrides={"step_clearance": 0.15}),
        Stage("velocity", stage_s, 0.19, overrides={"step_velocity": 0.30}),
        Stage("step length", stage_s, 0.19, overrides={"step_length": 0.34}),
    )


def run_scenario(model, params, step_fn, stages=None, *, subject=None, config=None,
                 seed: int = 0, stairs: bool = True, strength: float = 1.0,
                 guidance: float = 0.0) -> dict:
    """Run ``stages`` (default :func:`paper_protocol`) as one loop, then stairs up and down.

    Returns ``{"stages": [{"name", "start_s", "end_s", **metrics}], "trace": Trace,
    "stairs": [...]}`` with the metrics of :func:`jexo.sim.metrics.trace_summary` per stage
    (the first second after a change is left out, the loop's transient) and, if ``stairs``,
    the same for :func:`run_stairs` (``"stairs_traces"`` holds their traces).
    """
    import jax

    from jexo.data.synthetic.subjects import make_subject
    from jexo.data.synthetic.terrain import Segment
    from jexo.sim.batch import batch_rollout
    from jexo.sim.metrics import trace_summary
    from jexo.sim.plan import intent_plan, make_condition, stack_conditions
    from jexo.sim.sweep import INTENT_PAD_S
    from jexo.sim.types import RolloutConfig

    stages = tuple(stages or paper_protocol())
    subject = subject or make_subject("scenario")
    total = float(sum(s.duration_s for s in stages))
    config = dataclasses.replace(config or RolloutConfig(), duration_s=total)
    segments = [Segment(s.duration_s, speed_m_s=s.speed_m_s) for s in stages]
    segments[-1] = dataclasses.replace(segments[-1],
                                       duration_s=segments[-1].duration_s + INTENT_PAD_S)
    body, plan, terrain = intent_plan(subject, segments, seed=seed)
    ends = np.cumsum([s.duration_s for s in stages])
    update_s = config.tick_s * config.ticks_per_update
    stage_of = np.searchsorted(ends, np.arange(config.updates) * update_s, side="right")
    stage_of = np.minimum(stage_of, len(stages) - 1)
    condition = make_condition(body, plan, terrain, config=config,
                               commands=[stages[i].command() for i in stage_of],
                               closed_loop=[float(stages[i].closed) for i in stage_of],
                               strength=strength, guidance=guidance, seed=seed)
    result = batch_rollout(model, params, stack_conditions([condition]),
                           step_fn=step_fn, config=config)
    trace = jax.tree.map(lambda x: np.asarray(x)[0], result.trace)
    out = []
    for stage, end in zip(stages, ends, strict=True):
        start = end - stage.duration_s
        out.append({"name": stage.name, "start_s": float(start), "end_s": float(end),
                    **trace_summary(trace, start + 1.0, end)})
    report = {"stages": out, "trace": trace}
    if stairs:
        report["stairs"], report["stairs_traces"] = run_stairs(
            model, params, step_fn, subject=subject, config=config, seed=seed,
            strength=strength, guidance=guidance)
    return report


STAIR_RISE_M = 0.16
STAIR_SPEED_M_S = 0.2
APPROACH_S, STAIRS_S, LANDING_S = 2.0, 3.0, 2.0  # 0.6 m of stairs: 2-3 steps of 0.28 m


def run_stairs(model, params, step_fn, *, subject=None, config=None, seed: int = 0,
               rise_m: float = STAIR_RISE_M, strength: float = 1.0, guidance: float = 0.0):
    """Closed-loop stairs up and down (level approach, stairs, landing), in one batch.

    Returns (metrics per direction over the stairs part, traces stacked [up, down]); the
    metrics include ``stair_height_error_max`` / ``_median`` [m], realized minus planned
    landing step height at the landings on a stair
    (:func:`jexo.sim.tracking.step_height_errors`).
    """
    import jax

    from jexo.data.synthetic.subjects import make_subject
    from jexo.data.synthetic.terrain import Segment
    from jexo.data.synthetic.terrain import stairs as staircase
    from jexo.sim import tracking
    from jexo.sim.batch import batch_rollout
    from jexo.sim.metrics import trace_summary
    from jexo.sim.plan import intent_plan, make_condition, stack_conditions
    from jexo.sim.sweep import INTENT_PAD_S
    from jexo.sim.types import RolloutConfig

    subject = subject or make_subject("scenario")
    total = APPROACH_S + STAIRS_S + LANDING_S
    config = dataclasses.replace(config or RolloutConfig(), duration_s=total)
    conds, plans = [], []
    for rise in (rise_m, -rise_m):
        segments = [Segment(APPROACH_S, speed_m_s=STAIR_SPEED_M_S),
                    Segment(STAIRS_S, terrain=staircase(rise), speed_m_s=STAIR_SPEED_M_S),
                    Segment(LANDING_S + INTENT_PAD_S, speed_m_s=STAIR_SPEED_M_S)]
        body, plan, terrain = intent_plan(subject, segments, seed=seed)
        plans.append(plan)
        conds.append(make_condition(body, plan, terrain, config=config, seed=seed,
                                    strength=strength, guidance=guidance))
    result = batch_rollout(model, params, stack_conditions(conds), step_fn=step_fn,
                           config=config)
    traces = jax.tree.map(np.asarray, result.trace)
    out = []
    for i, name in enumerate(("stairs up", "stairs down")):
        trace = jax.tree.map(lambda x, i=i: x[i], traces)
        start, end = APPROACH_S, APPROACH_S + STAIRS_S
        fell = bool(np.asarray(result.acc.fell)[i])
        _, landed = tracking.realized_strides(trace.time, trace.q, trace.root[:, 2],
                                              trace.foot_load, body.thigh_m, body.shank_m)
        _, planned = tracking.intended_strides(plans[i], body.thigh_m, body.shank_m)
        errors = tracking.step_height_errors(landed, planned, 0.5 * rise_m)
        heights = {"stair_landings": len(errors),
                   "stair_height_error_max": float(np.max(np.abs(errors))) if len(errors)
                   else float("nan"),
                   "stair_height_error_median": float(np.median(errors)) if len(errors)
                   else float("nan")}
        out.append({"name": name, "start_s": start, "end_s": end, "fell": fell, **heights,
                    **trace_summary(trace, start, end)})
    return out, traces
