"""Shared by the propagate tests: fast random controllers and a float64 numpy reference.

``random_params`` builds a ControllerParams of the right structure from ``jax.eval_shape``
(no jitted init to compile) with numpy weights, and non-trivial normalisers so that the
normalisation inside ``step`` is exercised. The float64 numpy forward passes of whole
controllers build on ``numpy_reference``, independently of the jax code.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from numpy_reference import fem_ensemble, float64

from jexo.models import CPMConfig, FEMConfig, init_controller_params
from jexo.models.normalization import ChannelNormalizer, RangeScaler
from jexo.names import FEATURES

SMALL_FEM = FEMConfig(hidden=8, dense=8)
SMALL_CPM = CPMConfig(widths=(16, 12, 8, 8))
PHASE = np.array([f.startswith("phase_") for f in FEATURES])


def random_params(seed: int = 0, fem_cfg: FEMConfig = SMALL_FEM, cpm_cfg: CPMConfig = SMALL_CPM,
                  members: int = 2, gain: float = 1.5):
    """Random weights (N(0, gain^2 / fan_in), biases N(0, 0.3^2)) with random normalisers."""
    rng = np.random.default_rng(seed)
    shapes = jax.eval_shape(lambda: init_controller_params(jax.random.key(0), fem_cfg, cpm_cfg,
                                                           members))

    def fill(leaf):
        if leaf.ndim >= 4:  # stacked kernels (M, heads, ..., fan_in, fan_out)
            scale = gain / np.sqrt(leaf.shape[-2])
        else:
            scale = 0.3
        return jnp.asarray(rng.normal(0.0, scale, leaf.shape), jnp.float32)

    fem = jax.tree_util.tree_map(fill, shapes.fem)
    cpm = jax.tree_util.tree_map(fill, shapes.cpm)
    center = np.where(PHASE, 0.0, rng.uniform(-0.2, 0.2, 12))
    half = np.where(PHASE, 1.0, rng.uniform(0.2, 0.5, 12))
    return shapes._replace(
        fem=fem, cpm=cpm,
        channel_norm=ChannelNormalizer(jnp.asarray(rng.normal(0, 0.5, 15), jnp.float32),
                                       jnp.asarray(rng.uniform(0.5, 2.0, 15), jnp.float32)),
        feature_scale=RangeScaler(jnp.asarray(center, jnp.float32),
                                  jnp.asarray(half, jnp.float32)),
        output_scale=RangeScaler(jnp.asarray(rng.normal(0, 0.3, 8), jnp.float32),
                                 jnp.asarray(rng.uniform(0.5, 2.0, 8), jnp.float32)),
        sigma_max=jnp.full(8, 0.5, jnp.float32),
        k_s=jnp.asarray([80.0, 80.0, 60.0, 60.0], jnp.float32),
        d_s=jnp.asarray([8.0, 8.0, 6.0, 6.0], jnp.float32),
        feature_sigma_scale=jnp.ones(12, jnp.float32),
        output_sigma_scale=jnp.ones(8, jnp.float32),
    )


def random_window(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, 1.0, (30, 15)).astype(np.float32)


def np_fem_features(params, window) -> np.ndarray:
    """Physical features (M, 12) of every FEM member, float64."""
    p = float64(params)
    x = (np.asarray(window, np.float64) - p.channel_norm.mean) / p.channel_norm.std
    out = fem_ensemble(p.fem, x)
    return out * p.feature_scale.half_range + p.feature_scale.center


def np_cpm_outputs(params, features) -> np.ndarray:
    """Physical outputs (M, 8, N) of every CPM net for physical features (N, 12), float64."""
    p = float64(params)
    x = (np.asarray(features, np.float64) - p.feature_scale.center) / p.feature_scale.half_range
    layers = sorted(k for k in p.cpm if k.startswith("dense_"))
    h = np.broadcast_to(x, (*p.cpm["out"]["b"].shape[:2], *x.shape))  # (M, O, N, 12)
    for name in layers:
        h = np.maximum(h @ p.cpm[name]["w"] + p.cpm[name]["b"][:, :, None, :], 0.0)
    y = np.tanh(h @ p.cpm["out"]["w"] + p.cpm["out"]["b"][:, :, None, :])[..., 0]
    scale = p.output_scale
    return y * scale.half_range[None, :, None] + scale.center[None, :, None]
