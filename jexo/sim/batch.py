"""Batches of closed loops: vmapped over conditions, sharded over a mesh's devices and processes.

:func:`batch_rollout` vmaps :func:`jexo.sim.rollout.rollout` over conditions and shards them
over a 1-D ``Mesh`` ``("conditions",)`` (no pmap): the same code runs on 1 or 8 devices, and
over several processes after :func:`jexo.sim.distributed.initialize` (the mesh then spans
every process's devices). Each process places only its own rows
(:func:`local_rows`, ``jax.make_array_from_process_local_data``); the results are gathered
onto every process. Every device runs the same per-device program whatever the number of
processes, so the rows are bitwise the same for the same per-device batch.
"""

from __future__ import annotations

from functools import partial

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from mujoco import mjx

from jexo.sim.distributed import together
from jexo.sim.rollout import rollout
from jexo.sim.terrain import all_parked
from jexo.sim.types import Condition, Result, RolloutConfig, StepFn
from jexo.sim.x2_model import without_terrain


def device_mesh(devices=None) -> Mesh:
    """A 1-D mesh ``("conditions",)`` over ``devices`` (default: ``jax.devices()``, which
    after ``jax.distributed.initialize`` holds every process's devices)."""
    devices = np.asarray(jax.devices() if devices is None else devices)
    return Mesh(devices, ("conditions",))


def padded_batch(batch: int, mesh: Mesh) -> int:
    """``batch`` rounded up to a multiple of the mesh's device count."""
    return -(-batch // mesh.devices.size) * mesh.devices.size


def local_rows(mesh: Mesh, batch: int) -> np.ndarray:
    """The rows of a ``batch``-row array sharded over ``mesh`` that this process holds.

    ``batch`` must be a multiple of the device count (:func:`padded_batch`); the rows come
    out ascending and contiguous (the mesh orders each process's devices together).
    """
    if batch % mesh.devices.size:
        raise ValueError(f"a batch of {batch} does not split over {mesh.devices.size} devices")
    spread = NamedSharding(mesh, PartitionSpec("conditions"))
    slices = spread.addressable_devices_indices_map((batch,)).values()
    rows = np.unique(np.concatenate([np.arange(batch)[s[0]] for s in slices]))
    if rows.size and rows[-1] - rows[0] + 1 != rows.size:
        raise ValueError("this process's devices are not contiguous in the mesh")
    return rows


@partial(jax.jit, static_argnames=("step_fn", "config"))
def _batched(model, params, conds, *, step_fn, config):
    return jax.vmap(partial(rollout, step_fn=step_fn, config=config),
                    in_axes=(None, None, 0))(model, params, conds)


def for_terrain(model: mjx.Model, level: bool) -> mjx.Model:
    """The model a batch runs on: without terrain collisions when all of it is level."""
    return without_terrain(model) if level else model


def sharded_rollout(model: mjx.Model, params, local_conds: Condition, *, batch: int,
                    step_fn: StepFn, config: RolloutConfig, mesh: Mesh,
                    level: bool = False) -> Result:
    """Roll out ``batch`` conditions sharded over ``mesh``, of which this process holds
    ``local_conds`` (the rows :func:`local_rows` names, numpy); returns the whole batch's
    result as numpy on every process.

    Every process must call this with the same ``batch``, ``config``, ``level`` and mesh (it
    is one SPMD program); model and params are replicated. ``level``: every condition of the
    whole batch (not only this process's) is on level ground (:func:`for_terrain`).
    """
    model = for_terrain(model, level)
    spread = NamedSharding(mesh, PartitionSpec("conditions"))
    whole = NamedSharding(mesh, PartitionSpec())

    def place(x, sharding, shape):
        return jax.make_array_from_process_local_data(sharding, np.asarray(x), shape)

    conds = jax.tree.map(lambda x: place(x, spread, (batch, *np.shape(x)[1:])), local_conds)
    model = jax.tree.map(lambda x: place(x, whole, np.shape(x)), model)
    params = jax.tree.map(lambda x: place(x, whole, np.shape(x)), params)
    result = _batched(model, params, conds, step_fn=step_fn, config=config)
    if jax.process_count() == 1:
        return jax.tree.map(np.asarray, result)
    jax.block_until_ready(result)
    return together("gather the rollouts", multihost_utils.process_allgather, result, True)


def batch_rollout(model: mjx.Model, params, conds: Condition, *, step_fn: StepFn,
                  config: RolloutConfig | None = None, mesh: Mesh | None = None,
                  prune_level: bool = True) -> Result:
    """Roll out a batch of conditions (leading axis B), sharded over ``mesh``'s devices.

    The batch is padded to a multiple of the device count (repeating the last condition) and
    the padding dropped from the result (numpy); model and params are replicated. Every
    process passes the whole batch and gets the whole result. With ``mesh=None`` everything
    stays on the default device (the unsharded path; jax arrays). A batch all on level
    ground runs without terrain collisions (:func:`for_terrain`) unless ``prune_level`` is
    False (the benchmark's A/B).
    """
    config = config or RolloutConfig()
    level = prune_level and all_parked(conds.terrain)
    if mesh is None:
        return _batched(for_terrain(model, level), params, conds, step_fn=step_fn,
                        config=config)
    batch = jax.tree.leaves(conds)[0].shape[0]
    padded = padded_batch(batch, mesh)
    rows = np.minimum(local_rows(mesh, padded), batch - 1)  # padding repeats the last
    local = jax.tree.map(lambda x: np.asarray(x)[rows], conds)
    result = sharded_rollout(model, params, local, batch=padded, step_fn=step_fn,
                             config=config, mesh=mesh, level=level)
    return jax.tree.map(lambda x: x[:batch], result)
