"""A trained controller as a reference function: a command in, the reference over a walk out.

A sweep steps the same windows under many commands; the FEM does not depend on the
command, so it runs once and only the command and the CPMs run per commanded value.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import jax
import numpy as np

from jexo.evaluate.controller import evaluation_step_config
from jexo.evaluate.metrics import phase_percent
from jexo.evaluate.predict import map_chunks, pad_to_chunks
from jexo.evaluate.walking import Walking
from jexo.models.artefact import ArtefactMeta, ControllerParams
from jexo.names import FEATURES, SIDES
from jexo.propagate.command import CommandArrays
from jexo.propagate.step import (
    StepConfig,
    command_belief_ahead,
    cpm_ensemble_physical,
    feature_belief,
)
from jexo.propagate.terrain import FeatureBelief, moments, propagate_belief_monte_carlo

SOURCES = ("controller", "cpm")  # what feeds the CPMs: the FEM's Gaussian, or the labels
# reference_fn(command) -> theta_d (n, 4), dtheta_d (n, 4) (JOINTS order) and the
# reference's own gait phase (n, 2) [0, 100) after the command.
ReferenceFn = Callable[[CommandArrays], tuple[np.ndarray, np.ndarray, np.ndarray]]


@partial(jax.jit, static_argnames="step_cfg")
def _belief_chunk(params, windows, step_cfg: StepConfig):
    """The FEM's feature belief of each window (:func:`jexo.propagate.step.feature_belief`)."""
    return tuple(jax.vmap(partial(feature_belief, config=step_cfg), in_axes=(None, 0))(
        params, windows))


@partial(jax.jit, static_argnames="step_cfg")
def _commanded_chunk(params, weights, means, sigmas, command, key, step_cfg: StepConfig):
    """The reference mean and the commanded features of each window (one key for all)."""
    ensemble = partial(cpm_ensemble_physical, params, config=step_cfg)

    def one(belief):
        belief = command_belief_ahead(belief, command, step_cfg)  # as the step does
        mean, _ = propagate_belief_monte_carlo(ensemble, belief, key, step_cfg.n_samples)
        return mean, moments(belief)[0]

    return jax.vmap(one)(FeatureBelief(weights, means, sigmas))


def controller_reference(params: ControllerParams, meta: ArtefactMeta | None,
                         walking: Walking, *, n_samples: int = 32, seed: int = 0,
                         chunk: int = 256, source: str = "controller") -> ReferenceFn:
    """``reference_fn`` of a trained controller: the FEM runs once, the CPMs per command.

    The same arithmetic as :func:`jexo.propagate.step.step` (its mean), with one Monte-Carlo
    key for every window and command (common random numbers: values differ only by the
    command). ``source="cpm"``: the CPMs alone, fed the subject's own features (labels,
    sigma 0) instead of the FEM's Gaussian.
    """
    if source not in SOURCES:
        raise ValueError(f"command response source must be one of {SOURCES}, got {source!r}")
    step_cfg = evaluation_step_config(meta, n_samples)
    n = len(walking)
    if source == "cpm":
        labels = walking.labels.astype(np.float32)
        belief = (np.ones((n, 1), np.float32), labels[:, None], np.zeros_like(labels)[:, None])
    else:
        windows = pad_to_chunks(walking.windows.astype(np.float32), chunk)
        belief = map_chunks(partial(_belief_chunk, params, step_cfg=step_cfg), (windows,),
                            chunk, n)
    belief = tuple(pad_to_chunks(a, chunk) for a in belief)
    key = jax.random.key(seed)

    def reference(command: CommandArrays):
        mean, mu = map_chunks(partial(_commanded_chunk, params, command=command, key=key,
                                      step_cfg=step_cfg), belief, chunk, n)
        mean, mu = mean.astype(np.float64), mu.astype(np.float64)
        phase = np.stack([phase_percent(mu[:, FEATURES.index(f"phase_cos_{s}")],
                                        mu[:, FEATURES.index(f"phase_sin_{s}")])
                          for s in SIDES], axis=1)
        return mean[:, :4], mean[:, 4:], phase

    return reference
