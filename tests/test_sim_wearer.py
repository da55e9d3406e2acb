"""The guided and the weak wearer in the MJX closed loop, against a scripted exoskeleton.

The exoskeleton here plays back a known reference (the same subject's gait from the
generator with a higher clearance, in step with their own gait), at the X2's full stiffness,
so what the test sees is the wearer, not a trained controller's quality: the more guidance,
the closer the realized clearance comes to the reference's; a weaker wearer is moved by
the same impedance only where it can carry the leg (the weak leg sags and drags); the
unguided wearer (strength 1, guidance 0) is moved only part of the way.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from jexo.data.synthetic.intent import intended_gait
from jexo.data.synthetic.terrain import Segment
from jexo.names import FEATURES, JOINTS
from jexo.propagate.command import CommandArrays
from jexo.propagate.step import Reference
from jexo.sim.batch import batch_rollout
from jexo.sim.plan import stack_conditions
from jexo.sim.sweep import _cohort, add_tracking, conditions, design, parse_spec
from jexo.sim.types import RolloutConfig
from jexo.sim.x2_model import put_model
from jexo.x2_constants import D_S, K_S

# 13 s at 0.4 m/s: ~6 strides per leg (the generator's slow strides last ~2.15 s), 5 settle.
SPEED, DURATION, CLEARANCE = 0.4, 13.0, 0.14
SPEC = (f"guidance=0,0.3,1;strength=1,0.3;clearance={CLEARANCE};speed={SPEED};"
        f"duration={DURATION}")


def playback(params, window, command, key):
    """A scripted exoskeleton: the reference of update ``command.phase_advance``."""
    i = command.phase_advance.astype(jnp.int32)
    zeros = jnp.zeros(len(FEATURES), window.dtype)
    return Reference(zeros, zeros, params["theta"][i], params["dtheta"][i],
                     jnp.asarray(K_S, window.dtype), jnp.asarray(D_S, window.dtype))


# One compile of the closed loop (~30 s on 2 cores) and 3 x 13 s of simulated walking.
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def walked():
    rows, _ = run_playback(SPEC)
    return {(r["strength"], r["guidance"]): r for r in rows}


def run_playback(text: str):
    """(rows with tracking, result) of the sweep ``text`` against the scripted exo."""
    spec = parse_spec(text)
    rows = [r for r in design(spec) if not (r["strength"] < 1 and r["guidance"] > 0)]
    # The scripted reference runs on a fixed clock: the wearer keeps their own cadence.
    config = RolloutConfig(duration_s=DURATION, treadmill_cadence=False)
    update_s = config.tick_s * config.ticks_per_update
    # The reference: the same subject and seed with a higher clearance (same footholds
    # and timing: the generator's clearance override changes only the swing's lift).
    subject = _cohort(spec.seed, 8)[0]
    gait = intended_gait(subject, [Segment(DURATION + 1.0, speed_m_s=SPEED,
                                           clearance_m=CLEARANCE)], seed=spec.seed)
    t = (np.arange(config.updates) + 0.5) * update_s
    params = {"theta": np.stack([np.interp(t, gait["time"], gait[j]) for j in JOINTS], 1),
              "dtheta": np.stack([np.interp(t, gait["time"], gait["d" + j]) for j in JOINTS],
                                 1)}
    conds = conditions(rows, spec, config)
    index = np.arange(config.updates, dtype=np.float32)
    conds = [c._replace(command=CommandArrays(c.command.mask, c.command.values, index))
             for c in conds]
    result = batch_rollout(put_model(), params, stack_conditions(conds), step_fn=playback,
                           config=config)
    rows = [dict(r) for r in rows]
    add_tracking(rows, spec, result.trace)
    return rows, result


def test_nobody_falls(walked):
    for row in walked.values():
        assert row["strides_measured"] >= 4, row
        assert np.isfinite(row["realized_step_clearance"])


def test_tracking_error_falls_as_guidance_rises(walked):
    errors = [abs(walked[(1.0, g)]["error_step_clearance"]) for g in (0.0, 0.3, 1.0)]
    assert errors[0] > errors[1] > errors[2], errors
    # Guided, the wearer walks most of the way to the scripted reference.
    assert walked[(1.0, 1.0)]["moved_step_clearance"] > 0.6


def test_todays_wearer_is_moved_less_than_a_guided_one(walked):
    # Strength 1, guidance 0 (the wearer before this range existed): a stiff tracker of
    # their own gait, moved only part of the way by the X2's full stiffness (0.4-0.5 here).
    todays = walked[(1.0, 0.0)]["moved_step_clearance"]
    assert 0.0 < todays < walked[(1.0, 1.0)]["moved_step_clearance"] - 0.1


def test_the_guided_wearer_keeps_a_plausible_cadence(walked):
    # The clearance command does not ask for longer steps: the clock stays near its own.
    row = walked[(1.0, 1.0)]
    assert row["realized_step_length"] == pytest.approx(row["intended_step_length"], abs=0.05)


def test_wearer_range_is_checked():
    from jexo.errors import ConfigError
    from jexo.sim.plan import make_condition

    with pytest.raises(ConfigError):
        parse_spec("strength=1.5")
    spec = parse_spec("duration=4")
    row = design(spec)[0]
    cond = conditions([row], spec, RolloutConfig(duration_s=4.0))[0]
    assert cond.wearer.tolist() == [1.0, 0.0]  # today's wearer by default
    with pytest.raises(ValueError, match="guidance"):
        make_condition(None, cond.plan, cond.terrain, config=RolloutConfig(duration_s=4.0),
                       guidance=2.0)
