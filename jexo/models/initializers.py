"""Keras-default initialisers that draw all of a head's random numbers in one call.

Each ``jax.random`` call inlines a threefry kernel that XLA-CPU takes ~0.3 s to compile; a
head initialised layer by layer with ``jax.nn.initializers`` took seconds to compile, a
whole controller more than ten. Drawing one flat uniform vector (and one normal block for
the orthogonal kernels) per head gives the same distributions at a fraction of the cost.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp


def glorot_uniform_many(key: jax.Array, shapes: Sequence[tuple[int, ...]]) -> list[jax.Array]:
    """Glorot-uniform kernels of the given shapes from ONE uniform draw.

    Fans are the last two axes (fan_in, fan_out); leading axes stack independent matrices
    (e.g. the two directions of a bi-LSTM), each with Keras' limit sqrt(6 / (fan_in +
    fan_out)).
    """
    sizes = [math.prod(s) for s in shapes]
    u = jax.random.uniform(key, (sum(sizes),), jnp.float32, -1.0, 1.0)
    out, start = [], 0
    for shape, size in zip(shapes, sizes, strict=True):
        fan_in, fan_out = shape[-2], shape[-1]
        limit = math.sqrt(6.0 / (fan_in + fan_out))
        out.append(limit * u[start : start + size].reshape(shape))
        start += size
    return out


def orthogonal(key: jax.Array, batch: int, rows: int, cols: int) -> jax.Array:
    """``batch`` independent (rows, cols) orthogonal matrices from ONE normal draw.

    Same construction as ``jax.nn.initializers.orthogonal``: QR of a Gaussian matrix with the
    signs of R's diagonal folded in; rows orthonormal when rows <= cols.
    """
    tall = (max(rows, cols), min(rows, cols))
    q, r = jnp.linalg.qr(jax.random.normal(key, (batch, *tall), jnp.float32))
    q = q * jnp.sign(jnp.diagonal(r, axis1=-2, axis2=-1))[..., None, :]
    return jnp.swapaxes(q, -1, -2) if rows < cols else q
