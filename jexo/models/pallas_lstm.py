"""The FEM's bidirectional LSTM layers as ONE Pallas (Triton) kernel launch each, for GPUs.

XLA runs a recurrence as one while-loop iteration per time step, several kernels each: 60
steps x ~3 launches dominate a single controller step on a GPU. Here one program owns one
net (a head's direction) and a tile of windows and runs all T steps inside the kernel, the
state in registers: the input projection and the recurrent matmul of each step are two
small ``dot``s (tensor cores), the gates elementwise, and nothing but the layer's input and
output touches device memory.

Layouts (G heads, L = 2 G nets ordered (head, direction), T steps, B windows):
    layer 1 input x (Tp, Bp, Ip) shared by every net; layer 2 input (G, Tp, Bp, 2H) (head g
    feeds its two nets); output (G, Tp, Bp, 2H) = [forward, backward] states, time order.
Tp, Bp, Ip are T, B, I padded to Triton-friendly sizes (powers of two, >= 16); padded time
rows of the output are never written and are sliced off by the caller.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax import Array
from jax.experimental import pallas as pl


def _pow2(n: int, least: int = 16) -> int:
    return max(least, 1 << (int(n) - 1).bit_length())


def _sigmoid(z):
    return 1.0 / (1.0 + jnp.exp(-z))


def _kernel(x_ref, w_in_ref, w_rec_ref, b_ref, o_ref, *, steps: int):
    """One net, one window tile: T LSTM steps; gates (i, f, g, o) kept as separate blocks."""
    backward = pl.program_id(0) % 2
    bt, hidden = o_ref.shape[-2], o_ref.shape[-1]

    def gate(k, x, h):
        return (jnp.dot(x, w_in_ref[k], preferred_element_type=jnp.float32)
                + jnp.dot(h, w_rec_ref[k], preferred_element_type=jnp.float32) + b_ref[k])

    def body(s, carry):
        h, c = carry
        t = jnp.where(backward == 1, steps - 1 - s, s)
        x = x_ref[t]
        i, f = _sigmoid(gate(0, x, h)), _sigmoid(gate(1, x, h))
        g, o = jnp.tanh(gate(2, x, h)), _sigmoid(gate(3, x, h))
        c = f * c + i * g
        h = o * jnp.tanh(c)
        o_ref[t] = h.astype(o_ref.dtype)
        return h.astype(x.dtype), c

    zeros = jnp.zeros((bt, hidden), jnp.float32)
    jax.lax.fori_loop(0, steps, body, (zeros.astype(x_ref.dtype), zeros))


def _gate_blocks(w: Array, pad_in: int | None = None) -> Array:
    """(G, 2, I, 4H) -> (2G, 4, I', H): nets (head, direction), gates split, I padded."""
    heads, _, inputs, g4 = w.shape
    w = w.reshape(heads * 2, inputs, 4, g4 // 4).transpose(0, 2, 1, 3)
    if pad_in is not None and pad_in > inputs:
        w = jnp.pad(w, ((0, 0), (0, 0), (0, pad_in - inputs), (0, 0)))
    return w


@functools.partial(jax.jit, static_argnames=("steps", "shared", "tile", "interpret"))
def bilstm_layer(x: Array, w_in: Array, w_rec: Array, b: Array, *, steps: int, shared: bool,
                 tile: int, interpret: bool = False) -> Array:
    """All G heads' bi-LSTM layer in one launch; shapes as in the module docstring.

    ``w_in`` (G, 2, I, 4H), ``w_rec`` (G, 2, H, 4H), ``b`` (G, 2, 4H) in ``jexo.models.lstm``'s
    layout; ``x`` already padded (``shared``: (Tp, Bp, Ip), else (G, Tp, Bp, I)).
    """
    heads, _, hidden, _ = w_rec.shape
    nets = 2 * heads
    t_pad, b_pad, i_pad = x.shape[-3], x.shape[-2], x.shape[-1]
    w_in_g = _gate_blocks(w_in, i_pad).astype(x.dtype)
    w_rec_g = _gate_blocks(w_rec).astype(x.dtype)
    b_g = b.reshape(nets, 4, 1, hidden).astype(jnp.float32)
    if shared:
        x_spec = pl.BlockSpec((t_pad, tile, i_pad), lambda n, j: (0, j, 0))
    else:
        x_spec = pl.BlockSpec((None, t_pad, tile, i_pad), lambda n, j: (n // 2, 0, j, 0))
    kwargs = {}
    if not interpret:
        from jax.experimental.pallas import triton as plt

        kwargs["compiler_params"] = plt.CompilerParams(num_warps=4, num_stages=1)
    return pl.pallas_call(
        functools.partial(_kernel, steps=steps),
        grid=(nets, b_pad // tile),
        in_specs=[
            x_spec,
            pl.BlockSpec((None, 4, i_pad, hidden), lambda n, j: (n, 0, 0, 0)),
            pl.BlockSpec((None, 4, hidden, hidden), lambda n, j: (n, 0, 0, 0)),
            pl.BlockSpec((None, 4, 1, hidden), lambda n, j: (n, 0, 0, 0)),
        ],
        out_specs=pl.BlockSpec((None, t_pad, tile, hidden), lambda n, j: (n // 2, 0, j, n % 2)),
        out_shape=jax.ShapeDtypeStruct((heads, t_pad, b_pad, 2 * hidden), x.dtype),
        interpret=interpret,
        **kwargs,
    )(x, w_in_g, w_rec_g, b_g)


def fem_bilstm(params: dict, windows: Array, *, dtype=jnp.float32,
               interpret: bool = False) -> Array:
    """The paper FEM's two bi-LSTM layers on windows (B, T, C) -> (G, T, B, 2H).

    ``params``: the stacked FEM with (member, head) merged into G. ``dtype``: the kernels'
    operand type (float32, or bfloat16 with f32 accumulation and f32 cell state).
    """
    batch, steps, channels = windows.shape
    t_pad, i_pad = _pow2(steps), _pow2(channels)
    tile = min(_pow2(batch), 64)
    b_pad = -(-batch // tile) * tile
    x = jnp.moveaxis(windows, 0, 1).astype(dtype)  # (T, B, C)
    x = jnp.pad(x, ((0, t_pad - steps), (0, b_pad - batch), (0, i_pad - channels)))
    l1, l2 = params["lstm1"], params["lstm2"]
    y1 = bilstm_layer(x, l1["w_in"], l1["w_rec"], l1["b"], steps=steps, shared=True,
                      tile=tile, interpret=interpret)
    y2 = bilstm_layer(y1, l2["w_in"], l2["w_rec"], l2["b"], steps=steps, shared=False,
                      tile=tile, interpret=interpret)
    return y2[:, :steps, :batch].astype(jnp.float32)
