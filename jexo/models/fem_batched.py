"""The paper's FEM (one bi-LSTM per feature) for training: all nets on per-member batches.

``vmap(vmap(net))`` over 72 nets and a batch leaves XLA one small scan per net and layer
direction and transposes inside every step. Here the same maths is laid out for a training
step: a member's B windows are shared by its F heads, so

- layer 1's input projections of all F heads and both directions are ONE GEMM per member
  (``(B T, C) x (C, F 2 4H)``),
- the recurrence of all M F 2 LSTMs is ONE scan whose step is one batched GEMM
  ``(L, B, H) x (L, H, 4H)`` (L = M F 2) and one fused gate update,
- layer 2 and the dense layers are batched GEMMs over the M F nets.

The result equals ``jexo.models.ensemble.fem_ensemble_apply`` (a test checks it); the
gradient of a sum of per-net losses is every net's own gradient, since nets share nothing.
Input noise (paper: std 0.01, training only) is drawn once per member and window and seen by
all heads of that member (independent across members and windows).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _recurrence(proj: jax.Array, w_rec: jax.Array, unroll: int) -> jax.Array:
    """proj (T, L, B, 4H) in each LSTM's own time order, w_rec (L, H, 4H) -> (T, L, B, H)."""
    steps, nets, batch, g4 = proj.shape
    hidden = g4 // 4

    def body(carry, z_in):
        c, h = carry
        z = z_in + jnp.einsum("lbk,lkz->lbz", h, w_rec)
        i, f, g, o = jnp.split(z, 4, axis=-1)
        c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
        h = jax.nn.sigmoid(o) * jnp.tanh(c)
        return (c, h), h

    zeros = jnp.zeros((nets, batch, hidden), proj.dtype)
    return jax.lax.scan(body, (zeros, zeros), proj, unroll=unroll)[1]


def _bilstm_layer(proj: jax.Array, w_rec: jax.Array, unroll: int) -> jax.Array:
    """proj (G, 2, T, B, 4H), w_rec (G, 2, H, 4H) -> states (G, T, B, 2H) = [fwd, bwd]."""
    nets, _, steps, batch, g4 = proj.shape
    ordered = jnp.stack([proj[:, 0], proj[:, 1, ::-1]], axis=1)  # backward reads reversed
    ordered = jnp.moveaxis(ordered.reshape(nets * 2, steps, batch, g4), 1, 0)
    hs = _recurrence(ordered, w_rec.reshape(nets * 2, *w_rec.shape[2:]), unroll)
    hs = hs.reshape(steps, nets, 2, batch, -1)
    both = jnp.concatenate([hs[:, :, 0], hs[::-1, :, 1]], axis=-1)  # (T, G, B, 2H)
    return jnp.moveaxis(both, 0, 1)


def fem_members_apply(params, windows: jax.Array, *, unroll: int = 1,
                      member_by_member: bool = True) -> jax.Array:
    """All paper-design FEM nets on per-member batches.

    Args:
      params: stacked FEM ensemble, leaves (M, F, ...) (``fem_ensemble_init``).
      windows: (M, B, T, C) normalised windows, member m's batch in row m.
      unroll: ``lax.scan`` unroll of the recurrences (speed only).
      member_by_member: run the members one after another (``lax.map``) so one recurrent
        step's state (F 2 LSTMs x B x 4H) stays in cache; all 144 LSTMs at once stream
        ~19 MB per step at h = 32 and B = 256 (speed only; the result is the same).

    Returns:
      (M, F, B) normalised features in [-1, 1].
    """
    if member_by_member:
        def one(args):
            p, w = args
            p = jax.tree_util.tree_map(lambda a: a[None], p)
            return _all_members(p, w[None], unroll)[0]

        return jax.lax.map(one, (params, windows))
    return _all_members(params, windows, unroll)


def _all_members(params, windows: jax.Array, unroll: int) -> jax.Array:
    members, features = params["out"]["b"].shape[:2]
    merge = lambda leaf: leaf.reshape(members * features, *leaf.shape[2:])  # noqa: E731
    l1, l2 = params["lstm1"], params["lstm2"]
    # Layer 1: one GEMM per member over its F heads and both directions.
    proj1 = jnp.einsum("mbtc,mfdcz->mfdtbz", windows, l1["w_in"]) \
        + l1["b"][:, :, :, None, None, :]
    y1 = _bilstm_layer(merge(proj1), merge(l1["w_rec"]), unroll)  # (G, T, B, 2H)
    proj2 = jnp.einsum("gtbi,gdiz->gdtbz", y1, merge(l2["w_in"])) \
        + merge(l2["b"])[:, :, None, None, :]
    y2 = _bilstm_layer(proj2, merge(l2["w_rec"]), unroll)
    nets, steps, batch, width = y2.shape
    flat = jnp.moveaxis(y2, 2, 1).reshape(nets, batch, steps * width)  # Keras time-major
    dense, out = params["dense"], params["out"]
    hid = jax.nn.relu(jnp.einsum("gbk,gkd->gbd", flat, merge(dense["w"]))
                      + merge(dense["b"])[:, None])
    y = jnp.tanh(jnp.einsum("gbd,gdo->gbo", hid, merge(out["w"])) + merge(out["b"])[:, None])
    return y[..., 0].reshape(members, features, batch)


def fem_members_apply_noisy(params, windows: jax.Array, *, key: jax.Array, noise_std: float,
                            unroll: int = 1) -> jax.Array:
    """:func:`fem_members_apply` with the paper's training input noise (one draw per member
    and window, shared by that member's heads)."""
    windows = windows + noise_std * jax.random.normal(key, windows.shape, windows.dtype)
    return fem_members_apply(params, windows, unroll=unroll)
