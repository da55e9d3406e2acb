"""The recurrent core: a bidirectional LSTM layer written for speed.

One layer's parameters (both directions stacked on a leading axis of size 2, forward first):

    {"w_in":  (2, I, 4H),   input kernel, the 4 gates fused
     "w_rec": (2, H, 4H),   recurrent kernel, the 4 gates fused
     "b":     (2, 4H)}      bias (one per gate; Keras/TF convention)

Gate order along the 4H axis is (i, f, g, o) = input, forget, cell candidate, output, the
Keras ``LSTM`` order, so Keras weights load by plain copying. Activations are the textbook
ones: sigmoid gates, tanh candidate and output.

Speed (../../shared/DESIGN.md, traps): the input projection of all T steps is ONE matmul
hoisted out of the time loop; each recurrent step is ONE fused (H, 4H) matmul; the two
directions run as one batched scan (the backward one on the time-reversed projection), and
``unroll`` of the ``lax.scan`` is a parameter. Written for one sequence; batching over heads
and members is added outside with ``vmap``. Because the projection comes first and reads the
raw input, ``vmap`` over heads with a shared (unbatched) window turns it into a single GEMM
over all heads and directions (jax's dot_general batching rule folds the weights' batch axes
into free dimensions).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jexo.models.initializers import glorot_uniform_many, orthogonal

LSTMParams = dict[str, jax.Array]


def bilstm_params(w_in: jax.Array, w_rec: jax.Array) -> LSTMParams:
    """A layer from kernels (2, I, 4H) and (2, H, 4H): zero bias but the forget gate's, 1."""
    hidden = w_rec.shape[-2]
    b = jnp.zeros((2, 4 * hidden), jnp.float32).at[:, hidden : 2 * hidden].set(1.0)
    return {"w_in": w_in, "w_rec": w_rec, "b": b}


def bilstm_init(key: jax.Array, in_features: int, hidden: int) -> LSTMParams:
    """Keras-default initialisation of one bidirectional layer.

    Glorot-uniform input kernel, orthogonal recurrent kernel (per direction, over the fused
    4H gate axis, as Keras), forget-gate bias 1 (Keras ``unit_forget_bias=True``).
    """
    k_in, k_rec = jax.random.split(key)
    (w_in,) = glorot_uniform_many(k_in, [(2, in_features, 4 * hidden)])
    return bilstm_params(w_in, orthogonal(k_rec, 2, hidden, 4 * hidden))


def input_projection(params: LSTMParams, x: jax.Array) -> jax.Array:
    """All T input projections of both directions at once: (T, I) -> (2, T, 4H), bias added."""
    return jnp.einsum("ti,dig->dtg", x, params["w_in"]) + params["b"][:, None, :]


def lstm_recurrence(projection: jax.Array, w_rec: jax.Array, *, unroll: int = 1) -> jax.Array:
    """Run one direction's recurrence over a precomputed projection.

    Args:
      projection: (T, 4H) input projection plus bias, in time order of this direction.
      w_rec: (H, 4H) fused recurrent kernel.
      unroll: ``lax.scan`` unroll factor (speed only; the result does not depend on it).

    Returns:
      (T, H) hidden states, in the same order as ``projection``.
    """
    hidden = w_rec.shape[0]

    def step(carry, z_in):
        c, h = carry
        z = z_in + h @ w_rec
        i = jax.nn.sigmoid(z[:hidden])
        f = jax.nn.sigmoid(z[hidden : 2 * hidden])
        g = jnp.tanh(z[2 * hidden : 3 * hidden])
        o = jax.nn.sigmoid(z[3 * hidden :])
        c = f * c + i * g
        h = o * jnp.tanh(c)
        return (c, h), h

    zeros = jnp.zeros((hidden,), projection.dtype)
    _, hs = jax.lax.scan(step, (zeros, zeros), projection, unroll=unroll)
    return hs


def bilstm_from_projection(
    projection: jax.Array, w_rec: jax.Array, *, unroll: int = 1
) -> jax.Array:
    """Both directions from their projections (2, T, 4H) -> (T, 2H) = [forward, backward]."""
    # The backward direction reads time reversed; flip in, run both as one batched scan,
    # flip its output back so row t holds both directions' states at time t (Keras concat).
    time_ordered = jnp.stack([projection[0], projection[1][::-1]])
    hs = jax.vmap(lambda p, w: lstm_recurrence(p, w, unroll=unroll))(time_ordered, w_rec)
    return jnp.concatenate([hs[0], hs[1][::-1]], axis=-1)


def bilstm(params: LSTMParams, x: jax.Array, *, unroll: int = 1) -> jax.Array:
    """One bidirectional LSTM layer over a sequence: (T, I) -> (T, 2H)."""
    return bilstm_from_projection(input_projection(params, x), params["w_rec"], unroll=unroll)
