"""The Command Predictor Model head: 12 normalised features -> one normalised output.

Paper Sec. II-C: Gaussian noise (0.01) -> 4 dense layers of decreasing width with dropout
and an L2 kernel penalty -> dense(1) -> tanh. The rescale to the output's physical range is
the output scaler's job (``jexo.models.normalization.RangeScaler``). Written for ONE feature
vector and ONE member/output; the ensemble stacks and vmaps it.

Parameters are a plain dict (leaf shapes for one head, widths W0 > W1 > ...):

    {"dense_0": {"w": (12, W0), "b": (W0,)}, "dense_1": {"w": (W0, W1), ...}, ...,
     "out": {"w": (W_last, 1), "b": (1,)}}
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jexo.models.initializers import glorot_uniform_many
from jexo.names import FEATURES

CPMParams = dict[str, dict[str, jax.Array]]


@dataclasses.dataclass(frozen=True)
class CPMConfig:
    """CPM head architecture; the paper gives 4 decreasing dense layers, not their widths."""

    widths: tuple[int, ...] = (128, 64, 32, 16)  # hidden dense widths, ReLU
    dropout: float = 0.1  # dropout rate after each hidden layer, training only
    l2: float = 1e-4  # L2 kernel penalty coefficient (Keras l2: l2 * sum(w**2))
    noise_std: float = 0.01  # Gaussian input noise, training only (paper Sec. II-C)
    inputs: int = len(FEATURES)  # input features

    def __post_init__(self):
        if not self.widths or min(self.widths) < 1:
            raise ValueError(f"CPMConfig.widths must be positive, got {self.widths}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"CPMConfig.dropout must be in [0, 1), got {self.dropout}")
        object.__setattr__(self, "widths", tuple(int(w) for w in self.widths))



DEFAULT_CPM_CONFIG = CPMConfig()

def _layer_names(params: CPMParams) -> list[str]:
    return [f"dense_{i}" for i in range(len(params) - 1)]


def cpm_init(key: jax.Array, cfg: CPMConfig) -> CPMParams:
    """Random (Keras-default: Glorot-uniform kernels, zero biases) parameters of one head."""
    sizes = (cfg.inputs, *cfg.widths, 1)
    shapes = list(zip(sizes[:-1], sizes[1:], strict=True))
    names = [f"dense_{i}" for i in range(len(cfg.widths))] + ["out"]
    kernels = glorot_uniform_many(key, shapes)
    return {
        name: {"w": w, "b": jnp.zeros((shape[1],))}
        for name, w, shape in zip(names, kernels, shapes, strict=True)
    }


def cpm_apply(
    params: CPMParams,
    features: jax.Array,
    cfg: CPMConfig = DEFAULT_CPM_CONFIG,
    *,
    key: jax.Array | None = None,
    train: bool = False,
) -> jax.Array:
    """One head on one normalised feature vector (12,) -> scalar in [-1, 1].

    ``train`` is a Python bool; inference (``train=False``) traces no noise and no dropout.
    Only ``cfg.noise_std`` and ``cfg.dropout`` are read; shapes come from ``params``.
    """
    names = _layer_names(params)
    if train:
        if key is None:
            raise ValueError("cpm_apply(train=True) needs a PRNG key for noise and dropout")
        key, k_noise = jax.random.split(key)
        features = features + cfg.noise_std * jax.random.normal(k_noise, features.shape)
        drop_keys = jax.random.split(key, len(names))
    h = features
    for i, name in enumerate(names):
        h = jax.nn.relu(h @ params[name]["w"] + params[name]["b"])
        if train and cfg.dropout > 0.0:
            keep = jax.random.bernoulli(drop_keys[i], 1.0 - cfg.dropout, h.shape)
            h = jnp.where(keep, h / (1.0 - cfg.dropout), 0.0)  # inverted dropout, as Keras
    return jnp.tanh(h @ params["out"]["w"] + params["out"]["b"])[0]


def cpm_l2_penalty(params: CPMParams, cfg: CPMConfig = DEFAULT_CPM_CONFIG) -> jax.Array:
    """L2 penalty ``l2 * sum(w**2)`` over the hidden kernels of one head (Keras ``l2``).

    The paper regularises the 4 hidden dense layers; the output layer is left free.
    """
    return cfg.l2 * sum(jnp.sum(params[name]["w"] ** 2) for name in _layer_names(params))
