"""The controller over many windows on the host: jitted chunks of a fixed size.

Inputs are padded to a whole number of chunks (with copies of the first row) so that one
compilation serves every call with the same architecture and step config; params are an
argument of the jitted functions, not closed over, for the same reason.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jexo.models.artefact import ControllerParams
from jexo.propagate.montecarlo import propagate_monte_carlo
from jexo.propagate.step import StepConfig, cpm_ensemble_physical, feature_gaussian

CHUNK = 128  # windows per jitted call


def pad_to_chunks(a, chunk: int):
    """``a`` with copies of its first row appended up to a multiple of ``chunk`` rows."""
    pad = (-len(a)) % chunk
    lib = np if isinstance(a, np.ndarray) else jnp
    return lib.concatenate([a, lib.repeat(a[:1], pad, axis=0)])


def map_chunks(fn: Callable, arrays: tuple, chunk: int, n: int):
    """``fn(*rows)`` over ``arrays`` (each already padded to chunks) one chunk at a time; the
    outputs (any pytree of arrays) concatenated as numpy and cut back to the first ``n``."""
    outs = [fn(*(a[i:i + chunk] for a in arrays)) for i in range(0, len(arrays[0]), chunk)]
    return jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs])[:n], *outs)


@partial(jax.jit, static_argnames="step_cfg")
def feature_gaussian_chunk(params: ControllerParams, windows, step_cfg: StepConfig):
    """``(mu_f, sigma_f)`` of each window of a chunk (the FEM ensemble's Gaussian)."""
    return jax.vmap(partial(feature_gaussian, config=step_cfg), in_axes=(None, 0))(params,
                                                                                  windows)


def _one_window(params: ControllerParams, window, true_features, key, step_cfg: StepConfig):
    mu_f, sigma_f = feature_gaussian(params, window, step_cfg)
    ensemble = partial(cpm_ensemble_physical, params, config=step_cfg)
    mean, std = propagate_monte_carlo(ensemble, mu_f, sigma_f, key, step_cfg.n_samples)
    cpm_true = jnp.mean(ensemble(true_features[None]), axis=(0, 2))
    return {"mu_f": mu_f, "sigma_f": sigma_f, "cpm_true": cpm_true, "mean": mean, "std": std}


@partial(jax.jit, static_argnames="step_cfg")
def _predict_chunk(params, windows, features, keys, step_cfg: StepConfig):
    one = partial(_one_window, step_cfg=step_cfg)
    return jax.vmap(one, in_axes=(None, 0, 0, 0))(params, windows, features, keys)


def predict_feature_gaussian(params: ControllerParams, windows: np.ndarray,
                             step_cfg: StepConfig) -> dict[str, np.ndarray]:
    """The FEM Gaussian alone per window: ``mu_f, sigma_f (n, 12)`` (physical units)."""
    def chunk_fn(w):
        mu_f, sigma_f = feature_gaussian_chunk(params, w, step_cfg=step_cfg)
        return {"mu_f": mu_f, "sigma_f": sigma_f}

    return map_chunks(chunk_fn, (pad_to_chunks(windows, CHUNK),), CHUNK, len(windows))


def predict(params: ControllerParams, windows: np.ndarray, features: np.ndarray,
            step_cfg: StepConfig, key: jax.Array) -> dict[str, np.ndarray]:
    """Everything evaluation needs, per window (physical units).

    Returns ``mu_f, sigma_f (n, 12)`` (FEM Gaussian), ``cpm_true (n, 8)`` (CPM ensemble mean
    on the true features) and ``mean, std (n, 8)`` (full chain, Monte-Carlo with
    ``step_cfg.n_samples`` samples, a key of its own per window; the std is the one that sets
    K and D).
    """
    n = len(windows)
    windows, features = pad_to_chunks(windows, CHUNK), pad_to_chunks(features, CHUNK)
    keys = jax.random.split(key, len(windows))
    return map_chunks(partial(_predict_chunk, params, step_cfg=step_cfg),
                      (windows, features, keys), CHUNK, n)
