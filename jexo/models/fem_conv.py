"""The default FEM beyond the paper: one temporal-convolution net per member, 12 outputs.

The paper trains 12 independent bi-LSTMs per member, one per feature. All 12 features are
read off the same 300 ms window, so here one net per member computes them together: a stack
of dilated 1-D convolutions ("valid", ReLU) over the window's 30 samples, a flatten, one
dense ReLU layer and a dense layer with 12 tanh outputs (normalised features in [-1, 1]).
Convolutions are GEMMs over all time steps at once (no sequential scan), so a training step
on a CPU costs a few dense matmuls instead of 72 x 30 small recurrent steps.

Written for ONE window (T, C) and ONE member; the ensemble stacks members on a leading axis
and vmaps (``jexo.models.ensemble``). Parameters (K = kernel, W = widths, D = dense):

    {"conv_0": {"w": (K, C, W0), "b": (W0,)}, "conv_1": {"w": (K, W0, W1), "b": (W1,)}, ...
     "dense": {"w": (T_out * W_last, D), "b": (D,)},
     "out":   {"w": (D, 12), "b": (12,)}}

``T_out = T - (K - 1) * sum(dilations)``; the flatten is time-major (row t holds all
channels of time t), like the paper's head after its last recurrent layer.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jexo.models.initializers import glorot_uniform_many

ConvFEMParams = dict[str, dict[str, jax.Array]]


def conv_output_length(window_length: int, kernel: int, dilations: tuple[int, ...]) -> int:
    """Samples left after the valid dilated convolutions (raises if none are)."""
    length = window_length - (kernel - 1) * sum(dilations)
    if length < 1:
        raise ValueError(f"convolutions (kernel {kernel}, dilations {dilations}) need more "
                         f"than the window's {window_length} samples")
    return length


def conv_fem_init(key: jax.Array, cfg) -> ConvFEMParams:
    """Glorot-uniform kernels, zero biases, for a ``FEMConfig`` with ``arch="conv"``."""
    widths, kernel = cfg.conv_widths, cfg.conv_kernel
    t_out = conv_output_length(cfg.window_length, kernel, cfg.conv_dilations)
    ins = (cfg.channels, *widths[:-1])
    shapes = [(kernel, i, o) for i, o in zip(ins, widths, strict=True)]
    shapes += [(t_out * widths[-1], cfg.dense), (cfg.dense, cfg.outputs)]
    kernels = glorot_uniform_many(key, shapes)
    params = {f"conv_{i}": {"w": w, "b": jnp.zeros((w.shape[-1],))}
              for i, w in enumerate(kernels[:-2])}
    params["dense"] = {"w": kernels[-2], "b": jnp.zeros((cfg.dense,))}
    params["out"] = {"w": kernels[-1], "b": jnp.zeros((cfg.outputs,))}
    return params


def dilated_conv(x: jax.Array, w: jax.Array, b: jax.Array, dilation: int) -> jax.Array:
    """Valid 1-D convolution (T, I) -> (T - (K-1) d, O) as ONE matmul over shifted copies."""
    kernel = w.shape[0]
    length = x.shape[0] - (kernel - 1) * dilation
    taps = jnp.concatenate([x[j * dilation: j * dilation + length] for j in range(kernel)],
                           axis=-1)  # (T_out, K * I), tap-major like w.reshape
    return taps @ w.reshape(-1, w.shape[-1]) + b


def conv_fem_apply(params: ConvFEMParams, window: jax.Array, cfg, *,
                   key: jax.Array | None = None, train: bool = False) -> jax.Array:
    """One member's net on one normalised window (T, C) -> (12,) in [-1, 1].

    ``train=True`` adds the paper's Gaussian input noise (``cfg.noise_std``) from ``key``.
    The dilations come from ``cfg``; every shape comes from ``params``.
    """
    if train:
        if key is None:
            raise ValueError("conv_fem_apply(train=True) needs a PRNG key for the input noise")
        window = window + cfg.noise_std * jax.random.normal(key, window.shape, window.dtype)
    h = conv_fem_hidden(params, window, cfg)
    return jnp.tanh(h @ params["out"]["w"] + params["out"]["b"])


def conv_fem_hidden(params: ConvFEMParams, window: jax.Array, cfg) -> jax.Array:
    """The dense layer's activations (D,) that the output layer reads (no noise): what a
    per-user calibration refits the output layer on (:mod:`jexo.train.calibrate`)."""
    h = window
    for i, dilation in enumerate(cfg.conv_dilations):
        layer = params[f"conv_{i}"]
        h = jax.nn.relu(dilated_conv(h, layer["w"], layer["b"], dilation))
    return jax.nn.relu(h.reshape(-1) @ params["dense"]["w"] + params["dense"]["b"])
