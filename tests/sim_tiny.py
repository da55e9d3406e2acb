"""A tiny closed-loop sweep shared by the rollout and sharding tests (one compiled shape).

A random-weight controller (2 members, 4 LSTM units, N = 8 samples) keeps compilation short;
the physics, the wearer and the loop are the real ones.
"""

from __future__ import annotations

import functools

import jax

from jexo.models.artefact import init_controller_params
from jexo.models.cpm import CPMConfig
from jexo.models.fem import FEMConfig
from jexo.propagate.step import StepConfig, step
from jexo.sim.sweep import parse_spec, run_sweep
from jexo.sim.types import RolloutConfig
from jexo.sim.x2_model import put_model

FEM = FEMConfig(hidden=4, dense=8)
CPM = CPMConfig(widths=(8, 4))
MEMBERS = 2
N_SAMPLES = 8
SPEC = "closed=0,1;k_scale=0.5,1.0;duration=1.5"
CHUNK = 4


@functools.cache
def controller():
    return functools.partial(step, config=StepConfig(n_samples=N_SAMPLES, fem=FEM, cpm=CPM))


def params():
    return init_controller_params(jax.random.key(0), FEM, CPM, members=MEMBERS)


def run(mesh=None, chunk=CHUNK):
    """(rows, result) of the tiny sweep; ``mesh`` shards it, ``chunk`` conditions per call."""
    spec = parse_spec(SPEC)
    return run_sweep(put_model(), params(), controller(), spec,
                     config=RolloutConfig(duration_s=spec.duration_s), chunk=chunk, mesh=mesh,
                     progress=False)
