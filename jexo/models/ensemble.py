"""Ensembles as stacked pytrees: every leaf of a head gains leading axes (member, head).

The default FEM design (``FEMConfig(arch="conv")``, ``jexo.models.fem_conv``) has one net per
member with all 12 features as outputs: its leaves gain ONE leading axis (member), and apply
is ``vmap(net)`` -> (members, 12) all the same. :func:`fem_arch` tells the designs apart
from the params' structure alone.

The FEM ensemble is one dict shaped like ``fem.py``'s single-head dict, each leaf with two
extra leading axes (M members, F = 12 features), e.g. ``lstm1.w_in`` is (M, F, 2, C, 4H);
the CPM ensemble likewise with (M, O = 8 outputs). Init is a vmap over split keys; apply is
``vmap(vmap(head))``: one call evaluates all 72 (48) nets. Member and head counts are
arguments (read back from the leaves' shapes), never constants.

Since every FEM head sees the same window, and the window enters the head only through the
first bi-LSTM's input projection, ``vmap`` with an unbatched window lowers all M x F x 2
projections to one GEMM (likewise the first dense layer of all CPMs); nothing special is
written for it here.
"""

from __future__ import annotations

from functools import partial

import jax

from jexo.models.cpm import DEFAULT_CPM_CONFIG, CPMConfig, CPMParams, cpm_apply, cpm_init
from jexo.models.fem import DEFAULT_FEM_CONFIG, FEMConfig, FEMParams, fem_apply, fem_init
from jexo.models.fem_conv import conv_fem_apply, conv_fem_init
from jexo.names import FEATURES, OUTPUTS

DEFAULT_MEMBERS = 6  # paper Sec. II-D: 6 networks per model, on 6 random user subsets


def _stacked_init(init_one, key: jax.Array, cfg, members: int, heads: int):
    keys = jax.random.split(key, (members, heads))
    return jax.vmap(jax.vmap(lambda k: init_one(k, cfg)))(keys)


@partial(jax.jit, static_argnums=(1, 2, 3))
def fem_ensemble_init(
    key: jax.Array,
    cfg: FEMConfig = DEFAULT_FEM_CONFIG,
    members: int = DEFAULT_MEMBERS,
    heads: int = len(FEATURES),
) -> FEMParams:
    """Independent random FEM heads stacked with leaves (members, heads, ...).

    For ``cfg.arch == "conv"`` one net per member with all features: leaves (members, ...)
    (``heads`` is not used). Jitted (config, members and heads static): compiled once per
    process and shape.
    """
    if cfg.arch == "conv":
        return jax.vmap(lambda k: conv_fem_init(k, cfg))(jax.random.split(key, members))
    return _stacked_init(fem_init, key, cfg, members, heads)


def fem_arch(params: FEMParams) -> str:
    """``"conv"`` or ``"bilstm"``: the FEM design of a params tree (from its keys)."""
    return "conv" if "conv_0" in params else "bilstm"


def fem_members(params: FEMParams) -> int:
    """Members of a stacked FEM ensemble of either design."""
    return int(params["out"]["b"].shape[0])


@partial(jax.jit, static_argnums=(1, 2, 3))
def cpm_ensemble_init(
    key: jax.Array,
    cfg: CPMConfig = DEFAULT_CPM_CONFIG,
    members: int = DEFAULT_MEMBERS,
    heads: int = len(OUTPUTS),
) -> CPMParams:
    """Independent random CPM heads stacked with leaves (members, heads, ...)."""
    return _stacked_init(cpm_init, key, cfg, members, heads)


def ensemble_shape(params) -> tuple[int, int]:
    """(members, heads) of a stacked ensemble, read from its leaves."""
    members, heads = jax.tree_util.tree_leaves(params)[0].shape[:2]
    return int(members), int(heads)


def ensemble_head(params, member: int, head: int):
    """The single-head parameters of one net of a stacked ensemble."""
    return jax.tree_util.tree_map(lambda leaf: leaf[member, head], params)


def _over_heads(fn, in_axes):
    """vmap ``fn`` over the (member, head) axes of its arguments."""
    return jax.vmap(jax.vmap(fn, in_axes=in_axes), in_axes=in_axes)


def fem_ensemble_apply(
    params: FEMParams,
    window: jax.Array,
    cfg: FEMConfig = DEFAULT_FEM_CONFIG,
    *,
    key: jax.Array | None = None,
    train: bool = False,
) -> jax.Array:
    """All FEM heads on one normalised window (T, C) -> (members, features) in [-1, 1].

    With ``train=True`` each net draws its own input noise from ``key``. Either design
    (:func:`fem_arch`); for ``"conv"`` params ``cfg`` gives the dilations.
    """
    if fem_arch(params) == "conv":
        if not train:
            return jax.vmap(partial(conv_fem_apply, cfg=cfg), in_axes=(0, None))(params, window)
        keys = jax.random.split(key, fem_members(params))
        return jax.vmap(lambda p, k: conv_fem_apply(p, window, cfg, key=k, train=True))(
            params, keys)
    if not train:
        return _over_heads(partial(fem_apply, cfg=cfg), (0, None))(params, window)

    def noisy_head(p, k):
        return fem_apply(p, window, cfg, key=k, train=True)

    return _over_heads(noisy_head, (0, 0))(params, jax.random.split(key, ensemble_shape(params)))


def cpm_ensemble_apply(
    params: CPMParams,
    features: jax.Array,
    cfg: CPMConfig = DEFAULT_CPM_CONFIG,
    *,
    key: jax.Array | None = None,
    train: bool = False,
) -> jax.Array:
    """All CPM heads on a batch of normalised features (N, 12) -> (members, outputs, N).

    With ``train=True`` every net and sample draws its own noise and dropout from ``key``.
    """
    if not train:
        over_batch = jax.vmap(partial(cpm_apply, cfg=cfg), in_axes=(None, 0))
        return _over_heads(over_batch, (0, None))(params, features)

    def noisy_head(p, f, k):
        return cpm_apply(p, f, cfg, key=k, train=True)

    over_batch = jax.vmap(noisy_head, in_axes=(None, 0, 0))
    keys = jax.random.split(key, (*ensemble_shape(params), features.shape[0]))
    return _over_heads(over_batch, (0, None, 0))(params, features, keys)
