"""The fast ensemble evaluations equal the reference vmap path and a float64 numpy LSTM."""

from __future__ import annotations

import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy_reference import bilstm, fem_ensemble

from jexo.models import cpu_kernels, fused
from jexo.models.cpm import CPMConfig
from jexo.models.ensemble import (
    cpm_ensemble_apply,
    cpm_ensemble_init,
    fem_ensemble_apply,
    fem_ensemble_init,
)
from jexo.models.fem import FEMConfig

ATOL = 3e-5  # float32: different summation orders and the kernels' own exp/tanh

needs_compiler = pytest.mark.skipif(shutil.which("g++") is None, reason="no C++ compiler")
IMPLS = ["xla", pytest.param("kernel", marks=needs_compiler)]


def _fem(hidden: int, members: int = 2, heads: int = 3):
    cfg = FEMConfig(hidden=hidden, dense=16)
    return fem_ensemble_init(jax.random.PRNGKey(hidden), cfg, members, heads), cfg


def _window(seed: int = 0, shape=(30, 15)):
    return jax.random.normal(jax.random.PRNGKey(100 + seed), shape)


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
