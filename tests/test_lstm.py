"""The hoisted, gate-fused, scanned bi-LSTM against flax's textbook nnx.LSTMCell."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from jexo.models.lstm import bilstm, bilstm_init

T, I, H = 7, 5, 6


def random_layer(seed: int):
    """A layer with every weight random (biases too, so gate order mistakes show)."""
    keys = jax.random.split(jax.random.PRNGKey(seed), 3)
    params = bilstm_init(keys[0], I, H)
    params["b"] = 0.5 * jax.random.normal(keys[1], params["b"].shape)
    x = jax.random.normal(keys[2], (T, I))
    return params, x


def textbook_direction(params, direction: int, x: jax.Array) -> np.ndarray:
    """flax's nnx.LSTMCell stepped in a Python loop, with our weights copied gate by gate."""
    cell = nnx.LSTMCell(I, H, rngs=nnx.Rngs(0))
    w_in, w_rec, b = (params[k][direction] for k in ("w_in", "w_rec", "b"))
    gates = {"i": ("ii", "hi"), "f": ("if_", "hf"), "g": ("ig", "hg"), "o": ("io", "ho")}
    for k, (input_name, hidden_name) in enumerate(gates.values()):  # our order: i, f, g, o
        cols = slice(k * H, (k + 1) * H)
        getattr(cell, input_name).kernel[...] = w_in[:, cols]
        getattr(cell, hidden_name).kernel[...] = w_rec[:, cols]
        getattr(cell, hidden_name).bias[...] = b[cols]
    carry = (jnp.zeros(H), jnp.zeros(H))
    outputs = []
    for x_t in x:
        carry, h = cell(carry, x_t)
        outputs.append(np.asarray(h))
    return np.stack(outputs)


@pytest.mark.parametrize("jit", [False, True])
@pytest.mark.parametrize("unroll", [1, T])
def test_bilstm_equals_flax_lstm_cell_both_directions(jit, unroll):
    params, x = random_layer(seed=unroll)
    fn = jax.jit(bilstm, static_argnames="unroll") if jit else bilstm
    out = np.asarray(fn(params, x, unroll=unroll))
    forward = textbook_direction(params, 0, x)
    backward = textbook_direction(params, 1, x[::-1])[::-1]  # reads time reversed
    assert out.shape == (T, 2 * H)
    np.testing.assert_allclose(out[:, :H], forward, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(out[:, H:], backward, rtol=1e-5, atol=1e-6)


def test_init_is_keras_default():
    params = bilstm_init(jax.random.PRNGKey(0), I, H)
    for d in range(2):
        w_rec = np.asarray(params["w_rec"][d])  # orthogonal (H, 4H): rows orthonormal
        np.testing.assert_allclose(w_rec @ w_rec.T, np.eye(H), atol=1e-5)
    expected_bias = np.zeros(4 * H)
    expected_bias[H : 2 * H] = 1.0  # forget gate bias 1
    np.testing.assert_array_equal(np.asarray(params["b"]), np.stack([expected_bias] * 2))
    limit = np.sqrt(6 / (I + 4 * H))  # Keras glorot uniform over one direction's fused kernel
    assert 0.9 * limit < np.abs(np.asarray(params["w_in"])).max() <= limit
