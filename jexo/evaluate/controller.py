"""What evaluation accepts as a controller, and the step configuration it runs with."""

from __future__ import annotations

import os

from jexo.models.artefact import ArtefactMeta, ControllerParams, load_artefact
from jexo.propagate.controller import step_config
from jexo.propagate.step import StepConfig


def params_and_meta(model) -> tuple[ControllerParams, ArtefactMeta | None]:
    """``(params, meta)`` of a run directory, a ``jexo.load`` controller, a ``(params, meta)``
    pair or bare ``ControllerParams`` (meta ``None``: the default head configs)."""
    if isinstance(model, str | os.PathLike):
        return load_artefact(model)
    if isinstance(model, ControllerParams):
        return model, None
    if hasattr(model, "params") and hasattr(model, "meta"):  # a jexo.load(...) Controller
        return model.params, model.meta
    params, meta = model
    return params, meta


def evaluation_step_config(meta: ArtefactMeta | None, n_samples: int) -> StepConfig:
    """The artefact's head configs (the defaults without meta), ``n_samples`` Monte-Carlo
    samples per step."""
    return StepConfig(n_samples=n_samples) if meta is None else step_config(
        meta, n_samples=n_samples)
