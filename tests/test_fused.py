"""The fast ensemble evaluations equal the reference vmap path and a float64 numpy LSTM."""

from __future__ import annotations

import shutil

import jax
import jax.numpy as jnp
import ml_dtypes
import numpy as np
import pytest
from numpy_reference import bilstm, cpm_head, fem_ensemble, float64

from jexo.models import cpu_kernels, fused
from jexo.models.cpm import CPMConfig
from jexo.models.ensemble import (
    cpm_ensemble_apply,
    cpm_ensemble_init,
    ensemble_head,
    fem_ensemble_apply,
    fem_ensemble_init,
)
from jexo.models.fem import FEMConfig

ATOL = 3e-5  # float32: different summation orders and the kernels' own exp/tanh
# "fast" (bf16 storage of the FEM dense kernel; CPM on AMX with bf16 operands), against
# float64: measured 1.4e-4 (FEM, h=32) and 4.6e-3 (CPM, Glorot weights, N(0, 1) inputs).
FAST_FEM_ATOL = 1e-3
FAST_CPM_ATOL = 1e-2

needs_compiler = pytest.mark.skipif(shutil.which("g++") is None, reason="no C++ compiler")
IMPLS = ["xla", pytest.param("kernel", marks=needs_compiler)]
FAST = pytest.param("fast", marks=needs_compiler)


def _fem(hidden: int, members: int = 2, heads: int = 3):
    cfg = FEMConfig(hidden=hidden, dense=16)
    return fem_ensemble_init(jax.random.PRNGKey(hidden), cfg, members, heads), cfg


def _window(seed: int = 0, shape=(30, 15)):
    return jax.random.normal(jax.random.PRNGKey(100 + seed), shape)


def bf16_dense_float64(params):
    """FEM params in float64 with the dense kernel rounded to bf16 (what bf16 storage reads)."""
    p = float64(params)
    rounded = np.asarray(params["dense"]["w"], ml_dtypes.bfloat16).astype(np.float64)
    return {**p, "dense": {**p["dense"], "w": rounded}}


def _fns(impl):
    return fused.ensemble_fns(impl)


@needs_compiler
def test_vmapped_cpm_kernel_equals_reference():
    params = cpm_ensemble_init(jax.random.PRNGKey(5), CPMConfig(), members=2, heads=3)
    feats = jax.random.normal(jax.random.PRNGKey(6), (4, 9, 12))
    got = jax.jit(jax.vmap(lambda f: fused.cpm_ensemble_apply_kernel(params, f)))(feats)
    want = jax.jit(jax.vmap(lambda f: cpm_ensemble_apply(params, f)))(feats)
    assert got.shape == (4, 2, 3, 9)
    np.testing.assert_allclose(got, want, atol=ATOL)


@pytest.mark.parametrize("impl", IMPLS)
def test_fem_matches_reference_vmap_path_jitted_and_not(impl):
    params, cfg = _fem(16)
    fem_fn, _ = _fns(impl)
    want = np.asarray(jax.jit(fem_ensemble_apply, static_argnums=2)(params, _window(), cfg))
    got = jax.jit(fem_fn, static_argnums=2)(params, _window(), cfg)
    assert got.shape == want.shape == (2, 3)
    np.testing.assert_allclose(got, want, atol=ATOL)
    if impl == "kernel":  # un-jitted too (the xla path op by op is slow to run eagerly)
        np.testing.assert_allclose(fem_fn(params, _window(), cfg), want, atol=ATOL)


@pytest.mark.parametrize(("impl", "hidden"), [  # 8: the kernel's generic (non-AVX) recurrence
    ("xla", 8),
    pytest.param("kernel", 8, marks=needs_compiler),
    pytest.param("kernel", 32, marks=needs_compiler),
])
def test_fem_equals_float64_numpy(impl, hidden):
    params, cfg = _fem(hidden)
    fem_fn, _ = _fns(impl)
    got = jax.jit(fem_fn, static_argnums=2)(params, _window(), cfg)
    np.testing.assert_allclose(got, fem_ensemble(params, _window()), atol=ATOL)


@pytest.mark.parametrize("impl", IMPLS)
@pytest.mark.parametrize("n", [1, 13, 70])  # row tiles of 8, 4, 2, 1 and several 64-row items
def test_cpm_matches_reference(impl, n):
    cfg = CPMConfig()
    params = cpm_ensemble_init(jax.random.PRNGKey(n), cfg, members=2, heads=3)
    feats = jax.random.normal(jax.random.PRNGKey(7), (n, 12))
    _, cpm_fn = _fns(impl)
    want = np.asarray(jax.jit(cpm_ensemble_apply)(params, feats))
    got = jax.jit(cpm_fn)(params, feats)
    assert got.shape == want.shape == (2, 3, n)
    np.testing.assert_allclose(got, want, atol=ATOL)


@pytest.mark.parametrize("impl", IMPLS)
def test_vmapped_fem_uses_batch_layout_and_equals_single_windows(impl):
    params, cfg = _fem(16)
    windows = _window(1, (5, 30, 15))
    fem_fn, _ = _fns(impl)
    got = jax.jit(jax.vmap(lambda w: fem_fn(params, w, cfg)))(windows)
    single = jax.jit(fem_ensemble_apply, static_argnums=2)
    want = np.stack([np.asarray(single(params, w, cfg)) for w in windows])
    np.testing.assert_allclose(got, want, atol=ATOL)
    direct = jax.jit(fused.fem_ensemble_apply_batch, static_argnums=2)(params, windows, cfg)
    np.testing.assert_allclose(direct, want, atol=ATOL)


@needs_compiler
@pytest.mark.parametrize("hidden", [8, 32])
@pytest.mark.parametrize("shared_input", [True, False])
def test_kernel_bilstm_equals_float64_numpy(hidden, shared_input):
    rng = np.random.default_rng(hidden)
    heads, steps, inputs = 3, 11, 5
    w_in = rng.normal(0, 0.5, (heads, 2, inputs, 4 * hidden)).astype(np.float32)
    w_rec = rng.normal(0, 0.5, (heads, 2, hidden, 4 * hidden)).astype(np.float32)
    b = rng.normal(0, 0.5, (heads, 2, 4 * hidden)).astype(np.float32)
    x = rng.normal(0, 1, (1 if shared_input else heads, steps, inputs)).astype(np.float32)
    got = np.asarray(cpu_kernels.bilstm(jnp.asarray(x), w_in, w_rec, b))
    for g in range(heads):
        want = bilstm(x[0 if shared_input else g].astype(np.float64), w_in[g], w_rec[g],
                             b[g])
        np.testing.assert_allclose(got[g], want, atol=ATOL)


@needs_compiler
def test_kernel_mlp_equals_float64_numpy():
    rng = np.random.default_rng(3)
    sizes = (12, 40, 17, 1)  # widths that are no multiple of 16
    layers = [(rng.normal(0, 0.4, (4, a, b)).astype(np.float32),
               rng.normal(0, 0.4, (4, b)).astype(np.float32))
              for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
    x = rng.normal(0, 1, (1, 9, 12)).astype(np.float32)
    got = np.asarray(cpu_kernels.mlp(jnp.asarray(x), layers))
    for g in range(4):
        h = x[0].astype(np.float64)
        for k, (w, b) in enumerate(layers):
            h = h @ w[g] + b[g]
            h = np.tanh(h) if k == len(layers) - 1 else np.maximum(h, 0.0)
        np.testing.assert_allclose(got[g], h, atol=ATOL)


def test_unknown_impl_is_refused():
    with pytest.raises(ValueError, match="impl must be one of"):
        fused.ensemble_fns("fastest")


@needs_compiler
@pytest.mark.parametrize("hidden", [8, 32])
def test_fast_fem_equals_float64_numpy_within_bf16_tolerance(hidden):
    params, cfg = _fem(hidden)
    fem_fn, _ = _fns("fast")
    want = fem_ensemble(params, _window())
    got = np.asarray(jax.jit(fem_fn, static_argnums=2)(params, _window(), cfg))
    np.testing.assert_allclose(got, want, atol=FAST_FEM_ATOL)
    # What ran: on a path with a bf16 instruction the bi-LSTMs too are bf16, elsewhere only
    # the dense kernel's storage is, so the result is float64 with that kernel rounded.
    storage_only = fem_ensemble(bf16_dense_float64(params), _window())
    if cpu_kernels.fast_is_bf16():
        assert np.abs(got - storage_only).max() > ATOL
    else:
        np.testing.assert_allclose(got, storage_only, atol=ATOL)
    # Weights converted once (prepare_params' layout) give the same numbers as in-graph.
    bf16 = {**params, "dense": {**params["dense"],
                                "w": params["dense"]["w"].astype(jnp.bfloat16)}}
    again = np.asarray(jax.jit(fem_fn, static_argnums=2)(bf16, _window(), cfg))
    np.testing.assert_array_equal(again, got)
    windows = _window(2, (3, 30, 15))  # vmap: all windows x heads in one kernel call
    batched = jax.jit(jax.vmap(lambda w: fem_fn(params, w, cfg)))(windows)
    for b in range(3):
        np.testing.assert_allclose(batched[b], fem_ensemble(params, windows[b]),
                                   atol=FAST_FEM_ATOL)


@needs_compiler
@pytest.mark.parametrize("n", [1, 13, 300])  # a partial 16-row block; several 256-row items
def test_fast_cpm_equals_float64_numpy_within_bf16_tolerance(n):
    params = cpm_ensemble_init(jax.random.PRNGKey(n), CPMConfig(), members=2, heads=3)
    feats = jax.random.normal(jax.random.PRNGKey(8), (n, 12))
    _, cpm_fn = _fns("fast")
    got = np.asarray(jax.jit(cpm_fn)(params, feats))
    want = np.stack([np.stack([cpm_head(ensemble_head(params, m, o), np.asarray(feats))
                               for o in range(3)]) for m in range(2)])
    assert got.shape == (2, 3, n)
    np.testing.assert_allclose(got, want, atol=FAST_CPM_ATOL)
    batched = jax.jit(jax.vmap(lambda f: cpm_fn(params, f)))(jnp.stack([feats, -feats]))
    np.testing.assert_allclose(batched[0], got, atol=1e-6)


@needs_compiler
def test_fast_mlp_odd_widths_equals_float64_numpy():
    rng = np.random.default_rng(4)
    sizes = (12, 40, 17, 3)  # widths that are no multiple of 16, a last layer wider than 1
    layers = [(rng.normal(0, 1 / np.sqrt(a), (2, a, b)).astype(np.float32),  # Glorot-like
               rng.normal(0, 0.1, (2, b)).astype(np.float32))
              for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
    x = rng.normal(0, 1, (1, 21, 12)).astype(np.float32)
    got = np.asarray(cpu_kernels.mlp_bf16(jnp.asarray(x), layers))
    for g in range(2):
        h = x[0].astype(np.float64)
        for k, (w, b) in enumerate(layers):
            h = h @ w[g] + b[g]
            h = np.tanh(h) if k == len(layers) - 1 else np.maximum(h, 0.0)
        np.testing.assert_allclose(got[g], h, atol=FAST_CPM_ATOL)


def _conv_fem_float64(params, window, dilations):
    """Float64 loops: valid dilated convolutions, ReLU, time-major flatten, dense, tanh."""
    p = float64(params)
    out = []
    for m in range(p["out"]["b"].shape[0]):
        h = np.asarray(window, np.float64)
        for i, d in enumerate(dilations):
            w, b = p[f"conv_{i}"]["w"][m], p[f"conv_{i}"]["b"][m]
            length = h.shape[0] - (w.shape[0] - 1) * d
            h = np.maximum(np.stack([
                b + sum(h[t + j * d] @ w[j] for j in range(w.shape[0])) for t in range(length)
            ]), 0.0)
        h = np.maximum(h.reshape(-1) @ p["dense"]["w"][m] + p["dense"]["b"][m], 0.0)
        out.append(np.tanh(h @ p["out"]["w"][m] + p["out"]["b"][m]))
    return np.stack(out)


@needs_compiler
@pytest.mark.parametrize("impl", ["kernel", "fast"])
def test_conv_fem_kernel_equals_float64_numpy(impl):
    cfg = FEMConfig(arch="conv", conv_widths=(16, 24), conv_dilations=(1, 3), dense=20)
    params = fem_ensemble_init(jax.random.PRNGKey(9), cfg, 3, 12)
    fem_fn, _ = _fns(impl)
    got = np.asarray(jax.jit(fem_fn, static_argnums=2)(params, _window(3), cfg))
    assert got.shape == (3, 12)
    np.testing.assert_allclose(got, _conv_fem_float64(params, _window(3), (1, 3)), atol=ATOL)
    windows = _window(4, (4, 30, 15))
    batched = jax.jit(jax.vmap(lambda w: fem_fn(params, w, cfg)))(windows)
    want = jax.vmap(lambda w: fem_ensemble_apply(params, w, cfg))(windows)
    np.testing.assert_allclose(batched, want, atol=ATOL)


def test_pallas_fem_interpreted_equals_float64_numpy():
    params, cfg = _fem(16)
    windows = _window(5, (3, 30, 15))  # B = 3: a padded window tile
    got = jax.jit(jax.vmap(lambda w: fused.fem_ensemble_apply_pallas(params, w, cfg)))(windows)
    for b in range(3):
        np.testing.assert_allclose(got[b], fem_ensemble(params, windows[b]), atol=ATOL)


def test_gpu_bf16_xla_paths_equal_float64_numpy_within_bf16_tolerance():
    params, cfg = _fem(16)
    got = jax.jit(fused.fem_ensemble_apply_xla_bf16, static_argnums=2)(params, _window(), cfg)
    np.testing.assert_allclose(got, fem_ensemble(params, _window()), atol=FAST_CPM_ATOL)
    cpm = cpm_ensemble_init(jax.random.PRNGKey(4), CPMConfig(), members=2, heads=3)
    feats = jax.random.normal(jax.random.PRNGKey(9), (20, 12))
    got = np.asarray(jax.jit(fused.cpm_ensemble_apply_xla_bf16)(cpm, feats))
    want = np.stack([np.stack([cpm_head(ensemble_head(cpm, m, o), np.asarray(feats))
                               for o in range(3)]) for m in range(2)])
    np.testing.assert_allclose(got, want, atol=FAST_CPM_ATOL)
