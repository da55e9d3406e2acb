"""The Features Extractor Model: its config for every design, and the paper's bi-LSTM head.

Designs (``FEMConfig.arch``): ``"bilstm"`` is the paper's, one net per feature (below);
``"conv"`` is the default beyond the paper, one temporal-convolution net per member with all
12 features as outputs (``jexo.models.fem_conv``).

Paper Sec. II-C: Gaussian noise (std 0.01, training only) -> bi-LSTM -> bi-LSTM -> flatten
-> dense -> dense(1) -> tanh. Written for ONE window (T, C) and ONE member/feature; the
ensemble (``jexo.models.ensemble``) stacks and vmaps it.

Parameters are a plain dict (leaf shapes for one head, H = hidden, D = dense, T = window):

    {"lstm1": {"w_in": (2, C, 4H), "w_rec": (2, H, 4H), "b": (2, 4H)},
     "lstm2": {"w_in": (2, 2H, 4H), "w_rec": (2, H, 4H), "b": (2, 4H)},
     "dense": {"w": (T * 2H, D), "b": (D,)},
     "out":   {"w": (D, 1), "b": (1,)}}

See ``jexo.models.lstm`` for the LSTM layout (direction axis first, gates i, f, g, o). The
flatten is time-major over [forward, backward] states, as Keras ``Flatten`` after
``Bidirectional(..., merge_mode="concat")``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jexo.models.initializers import glorot_uniform_many, orthogonal
from jexo.models.lstm import bilstm, bilstm_params
from jexo.names import CHANNELS, FEATURES, WINDOW_LENGTH

ARCHS = ("bilstm", "conv")

FEMParams = dict[str, dict[str, jax.Array]]


@dataclasses.dataclass(frozen=True)
class FEMConfig:
    """FEM architecture (the paper gives neither the LSTM width nor the dense width).

    ``arch="bilstm"`` (the paper's design; this class's defaults): 12 heads per member, read
    ``hidden``, ``dense``, ``unroll``. ``arch="conv"``: one net per member with ``outputs``
    features, reads ``conv_widths``, ``conv_kernel``, ``conv_dilations`` and ``dense``.

    hidden=32 is the reference size of the design card and of the benchmarks (the task is a
    smooth, 300 ms sequence; 32 units per direction is plenty and keeps 72 heads cheap);
    dense=64 halves the flattened 30 x 64 = 1920 values in a single layer, like the CPM's
    decreasing widths.
    """

    hidden: int = 32  # LSTM units per direction
    dense: int = 64  # width of the dense layer after the flatten
    noise_std: float = 0.01  # Gaussian input noise, training only (paper Sec. II-C)
    unroll: int = 1  # lax.scan unroll of the recurrence (speed only)
    window_length: int = WINDOW_LENGTH  # samples per window (paper: 30 at 100 Hz)
    channels: int = len(CHANNELS)  # input channels per sample
    arch: str = "bilstm"  # one of ARCHS
    conv_widths: tuple[int, ...] = (64, 64, 64)  # "conv": channels of each conv layer
    conv_kernel: int = 5  # "conv": taps per convolution
    conv_dilations: tuple[int, ...] = (1, 2, 2)  # "conv": dilation of each conv layer
    outputs: int = len(FEATURES)  # "conv": features per net

    def __post_init__(self):
        if self.arch not in ARCHS:
            raise ValueError(f"FEMConfig.arch must be one of {ARCHS}, got {self.arch!r}")
        # Lists (from JSON) become tuples: the config is a hashable jit static argument.
        for name in ("conv_widths", "conv_dilations"):
            object.__setattr__(self, name, tuple(int(v) for v in getattr(self, name)))
        for name in ("hidden", "dense", "unroll", "window_length", "channels", "conv_kernel",
                     "outputs"):
            if getattr(self, name) < 1:
                raise ValueError(f"FEMConfig.{name} must be >= 1, got {getattr(self, name)}")
        if len(self.conv_widths) != len(self.conv_dilations) or not self.conv_widths \
                or min(self.conv_widths + self.conv_dilations) < 1:
            raise ValueError(f"FEMConfig.conv_widths {self.conv_widths} and conv_dilations "
                             f"{self.conv_dilations} must be positive and of equal length")

    @property
    def heads(self) -> int:
        """Nets per member: 12 for the paper's one-net-per-feature design, else 1."""
        return len(FEATURES) if self.arch == "bilstm" else 1


DEFAULT_FEM_CONFIG = FEMConfig()


def fem_init(key: jax.Array, cfg: FEMConfig) -> FEMParams:
    """Random (Keras-default, see ``bilstm_init``) parameters of one FEM head."""
    k_w, k_rec = jax.random.split(key)
    h, flat = cfg.hidden, cfg.window_length * 2 * cfg.hidden
    w1, w2, w_dense, w_out = glorot_uniform_many(
        k_w, [(2, cfg.channels, 4 * h), (2, 2 * h, 4 * h), (flat, cfg.dense), (cfg.dense, 1)]
    )
    w_rec = orthogonal(k_rec, 4, h, 4 * h)  # both layers in one draw: one QR to compile
    return {
        "lstm1": bilstm_params(w1, w_rec[:2]),
        "lstm2": bilstm_params(w2, w_rec[2:]),
        "dense": {"w": w_dense, "b": jnp.zeros((cfg.dense,))},
        "out": {"w": w_out, "b": jnp.zeros((1,))},
    }


def fem_apply(
    params: FEMParams,
    window: jax.Array,
    cfg: FEMConfig = DEFAULT_FEM_CONFIG,
    *,
    key: jax.Array | None = None,
    train: bool = False,
) -> jax.Array:
    """One head on one normalised window (T, C) -> scalar in [-1, 1].

    ``train`` is a Python bool: with ``train=False`` (inference) no noise is traced at all,
    so the inference graph carries nothing of training. ``train=True`` needs ``key``.
    Only ``cfg.unroll`` and ``cfg.noise_std`` are read; shapes come from ``params``.
    """
    if train:
        if key is None:
            raise ValueError("fem_apply(train=True) needs a PRNG key for the input noise")
        window = window + cfg.noise_std * jax.random.normal(key, window.shape, window.dtype)
    h = fem_hidden(params, window, cfg)
    return jnp.tanh(h @ params["out"]["w"] + params["out"]["b"])[0]


def fem_hidden(params: FEMParams, window: jax.Array,
               cfg: FEMConfig = DEFAULT_FEM_CONFIG) -> jax.Array:
    """One head's dense-layer activations (D,) that its output layer reads (no noise)."""
    h = bilstm(params["lstm1"], window, unroll=cfg.unroll)
    h = bilstm(params["lstm2"], h, unroll=cfg.unroll)
    return jax.nn.relu(h.reshape(-1) @ params["dense"]["w"] + params["dense"]["b"])
