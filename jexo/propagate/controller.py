"""A loaded controller: the jitted ``step`` with an artefact's parameters bound.

    controller = jexo.load("runs/demo")          # or load(run_dir, mode="sigma")
    ref = controller.step(window)                # window (30, 15), physical units
    ref = controller.step(window, jexo.Command({"step_length_l": 0.34}), key)
    refs = controller.step_batch(windows)        # (B, 30, 15) -> Reference of (B, ...)

``key=None`` uses one fixed key on every call (common random numbers: successive
references differ only because the window does, not because of fresh sampling noise);
pass keys for independent draws.
"""

from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp
from jax import Array

from jexo.errors import ConfigError
from jexo.models import fused
from jexo.models.artefact import ArtefactMeta, ControllerParams, load_artefact
from jexo.propagate.command import Command, CommandArrays, as_command_arrays, stack_commands
from jexo.propagate.step import Reference, StepConfig, batched_step, jit_step

DEFAULT_SEED = 0  # the fixed key of key=None


class Controller:
    """An artefact's parameters and metadata with the jitted ``step`` bound to them."""

    def __init__(self, params: ControllerParams, meta: ArtefactMeta, config: StepConfig):
        self.params = params
        self.meta = meta
        self.config = config
        # What the jitted step is called with: the impl's own layout (e.g. bf16 FEM dense
        # weights for "fast"), made once; `params` stays the artefact's float32 arrays.
        self.run_params = fused.prepare_params(params, config.impl)
        self._step = jit_step(config)
        self._step_batch = batched_step(config)
        self._default_key = jax.random.key(DEFAULT_SEED)

    @classmethod
    def from_params(cls, params: ControllerParams, meta: ArtefactMeta | None = None,
                    **config) -> Controller:
        """A controller from in-memory parameters (tests, freshly trained models)."""
        meta = ArtefactMeta() if meta is None else meta
        return cls(params, meta, step_config(meta, **config))

    def step(self, window, command: Command | CommandArrays | None = None,
             key: Array | None = None) -> Reference:
        """One step on a physical window (30, 15); see :func:`jexo.propagate.step.step`."""
        key = self._default_key if key is None else key
        return self._step(self.run_params, jnp.asarray(window, jnp.float32),
                          as_command_arrays(command), key)

    def step_batch(self, windows, commands=None, keys: Array | None = None) -> Reference:
        """B steps in one call: windows (B, 30, 15); commands one for all, a sequence of B,
        or CommandArrays with a leading B axis; keys (B,) or None (the fixed key for all)."""
        windows = jnp.asarray(windows, jnp.float32)
        batch = windows.shape[0]
        if commands is None or isinstance(commands, Command) or (
                isinstance(commands, CommandArrays) and commands.mask.ndim == 1):
            commands = stack_commands([commands] * batch)
        elif not isinstance(commands, CommandArrays):
            commands = stack_commands(commands)
        if keys is None:
            keys = jnp.broadcast_to(self._default_key, (batch,))
        return self._step_batch(self.run_params, windows, commands, keys)

    def __repr__(self) -> str:
        c = self.config
        return (f"Controller(members={self.meta.members}, hidden={self.meta.fem.hidden}, "
                f"mode={c.mode!r}, n_samples={c.n_samples})")


def step_config(meta: ArtefactMeta, **config) -> StepConfig:
    """The StepConfig for an artefact: its head configs plus ``config`` overrides."""
    known = {f.name for f in dataclasses.fields(StepConfig)}
    unknown = sorted(set(config) - known)
    if unknown:
        raise ConfigError(f"unknown controller option(s) {', '.join(unknown)}; "
                          f"known: {', '.join(sorted(known))}")
    return StepConfig(**{"fem": meta.fem, "cpm": meta.cpm, **config})


def load(run_dir: str | os.PathLike, **config) -> Controller:
    """Load the artefact in ``run_dir`` as a :class:`Controller`.

    Args:
        run_dir: a training run directory (or its ``controller/`` artefact directory).
        **config: :class:`StepConfig` fields, e.g. ``mode="sigma"`` or ``n_samples=64``.
    """
    params, meta = load_artefact(run_dir)
    return Controller.from_params(params, meta, **config)
