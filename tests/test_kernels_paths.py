"""Every CPU kernel code path this machine can run equals a float64 numpy reference, and the
run-time dispatch picks, for a CPU without a feature, a path that does not need it.

f32 paths within 3e-5. bf16 paths (AMX, AVX512-BF16) within the documented bf16 bounds and
reporting bf16 numerics; the f32 paths' "fast" (bf16 storage of the FEM dense kernel only)
equals a float64 reference whose dense kernel is rounded to bf16, within 3e-5, so neither can
pass as the other.
"""

from __future__ import annotations

import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy_reference import bilstm, fem_ensemble
from test_fused import ATOL, FAST_CPM_ATOL, FAST_FEM_ATOL, bf16_dense_float64

from jexo.models import cpu_kernels, fused
from jexo.models.ensemble import fem_ensemble_init
from jexo.models.fem import FEMConfig

pytestmark = pytest.mark.skipif(shutil.which("g++") is None, reason="no C++ compiler")
PATHS = cpu_kernels.runnable_paths()

# Flags as /proc/cpuinfo spells them: an AVX2 laptop (AMD Zen 3 / Intel Skylake client), an
# AVX-512 server without bf16 (Skylake-SP), a Zen 4 (AVX512-BF16, no AMX), Sapphire Rapids.
AVX2 = {"sse2", "avx", "avx2", "fma", "f16c", "bmi1", "bmi2", "movbe"}
AVX512 = AVX2 | {"avx512f", "avx512bw", "avx512vl", "avx512dq", "avx512cd"}
ZEN4 = AVX512 | {"avx512_bf16"}
SAPPHIRE = ZEN4 | {"amx_tile", "amx_bf16"}


@pytest.mark.parametrize(("flags", "machine", "want"), [
    (SAPPHIRE, "x86_64", "amx"),
    (ZEN4, "x86_64", "avx512_bf16"),
    (AVX512, "x86_64", "avx512"),
    (AVX2, "x86_64", "avx2"),
    (AVX2 - {"fma"}, "x86_64", "generic"),  # AVX2 without FMA (some VMs mask it): no avx2
    ({"sse2"}, "x86_64", "generic"),
    (set(), "aarch64", "neon"),
])
def test_dispatch_chooses_the_best_path_the_cpu_has(flags, machine, want):
    assert cpu_kernels.choose_path(flags, machine, forced="") == want
    for path in cpu_kernels.runnable_paths(flags, machine):  # none needs a missing flag
        assert cpu_kernels.PATH_SPECS.get(path, (frozenset(), ()))[0] <= set(flags)


def test_forced_path_is_taken_and_one_the_cpu_cannot_run_is_refused(monkeypatch):
    monkeypatch.setenv(cpu_kernels.PATH_ENV, "avx2")
    assert cpu_kernels.choose_path(ZEN4, "x86_64") == "avx2"
    assert cpu_kernels.choose_path(ZEN4, "x86_64", forced="generic") == "generic"
    with pytest.raises(ValueError, match="lacks avx512_bf16"):
        cpu_kernels.choose_path(AVX512, "x86_64", forced="avx512_bf16")
    with pytest.raises(ValueError, match="unknown kernel path"):
        cpu_kernels.choose_path(AVX2, "x86_64", forced="avx1024")
    monkeypatch.setenv(cpu_kernels.PATH_ENV, "amx")
    with pytest.raises(ValueError, match="amx_tile"):
        cpu_kernels.choose_path(ZEN4, "x86_64")


def test_this_cpu_runs_the_best_path_it_can_and_the_fallback():
    assert cpu_kernels.selected_path() in PATHS or cpu_kernels.selected_path() == PATHS[0]
    assert PATHS[-1] in ("generic", "neon")  # the path every CPU of the architecture has
    for path in PATHS:
        assert cpu_kernels.kernels_available(path)
        assert cpu_kernels._load(path).jexo_kernel_path().decode() == path


def _merged_fem(hidden: int, members: int = 2, heads: int = 3, dense: int = 16):
    cfg = FEMConfig(hidden=hidden, dense=dense)
    params = fem_ensemble_init(jax.random.PRNGKey(hidden), cfg, members, heads)
    return params, jax.tree_util.tree_map(fused._merge_heads, params)


def _windows(batch: int, seed: int = 0):
    return jax.random.normal(jax.random.PRNGKey(200 + seed), (batch, 30, 15))


def _fem_float64(params, windows):
    return np.stack([fem_ensemble(params, w).reshape(-1) for w in windows])


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("hidden", [8, 12, 32])  # 12: 4H no multiple of 16, scalar gates
def test_every_path_fem_equals_float64(path, hidden):
    params, p = _merged_fem(hidden)
    windows = _windows(3)
    got = cpu_kernels.fem(windows, p["lstm1"], p["lstm2"], p["dense"], p["out"], path=path)
    np.testing.assert_allclose(np.asarray(got)[..., 0], _fem_float64(params, windows),
                               atol=ATOL)


@pytest.mark.parametrize("path", PATHS)
def test_every_path_fast_fem_is_bf16_or_exactly_bf16_storage(path):
    params, p = _merged_fem(32)
    windows = _windows(2, 1)
    fast = {name: {**p[name], "packed": fused.pack_lstm(p[name])} for name in ("lstm1", "lstm2")}
    dense = {**p["dense"], "w": p["dense"]["w"].astype(jnp.bfloat16)}
    got = np.asarray(cpu_kernels.fem(windows, fast["lstm1"], fast["lstm2"], dense, p["out"],
                                     reduced=True, path=path))[..., 0]
    storage_only = _fem_float64(bf16_dense_float64(params), windows)
    error = np.abs(got - storage_only).max()
    if cpu_kernels.fast_is_bf16(path):
        np.testing.assert_allclose(got, _fem_float64(params, windows), atol=FAST_FEM_ATOL)
        assert error > ATOL  # the bi-LSTMs really ran on bf16 operands
    else:
        assert error <= ATOL  # f32 arithmetic, only the dense kernel in bf16
        assert np.abs(got - _fem_float64(params, windows)).max() > ATOL  # ... and it is bf16


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("hidden", [8, 32])
def test_every_path_bilstm_equals_float64(path, hidden):
    rng = np.random.default_rng(hidden)
    w_in = rng.normal(0, 0.5, (2, 2, 5, 4 * hidden)).astype(np.float32)
    w_rec = rng.normal(0, 0.5, (2, 2, hidden, 4 * hidden)).astype(np.float32)
    b = rng.normal(0, 0.5, (2, 2, 4 * hidden)).astype(np.float32)
    x = rng.normal(0, 1, (2, 11, 5)).astype(np.float32)
    got = np.asarray(cpu_kernels.bilstm(jnp.asarray(x), w_in, w_rec, b, path=path))
    for g in range(2):
        np.testing.assert_allclose(got[g], bilstm(x[g].astype(np.float64), w_in[g], w_rec[g],
                                                  b[g]), atol=ATOL)


def _mlp_float64(x, layers, g):
    h = x.astype(np.float64)
    for k, (w, b) in enumerate(layers):
        h = h @ w[g] + b[g]
        h = np.tanh(h) if k == len(layers) - 1 else np.maximum(h, 0.0)
    return h


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize(("sizes", "rows"), [
    ((12, 128, 64, 32, 16, 1), 300),  # the CPM: several row items, a partial tile
    ((12, 40, 17, 3), 9),  # widths no multiple of the vector, an output wider than 1
])
def test_every_path_mlp_equals_float64_and_fast_within_bf16_bound(path, sizes, rows):
    rng = np.random.default_rng(rows)
    layers = [(rng.normal(0, 1 / np.sqrt(a), (3, a, b)).astype(np.float32),
               rng.normal(0, 0.1, (3, b)).astype(np.float32))
              for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
    x = rng.normal(0, 1, (1, rows, sizes[0])).astype(np.float32)
    got = np.asarray(cpu_kernels.mlp(jnp.asarray(x), layers, path=path))
    fast = np.asarray(cpu_kernels.mlp_bf16(jnp.asarray(x), layers, path=path))
    for g in range(3):
        want = _mlp_float64(x[0], layers, g)
        np.testing.assert_allclose(got[g], want, atol=ATOL)
        if cpu_kernels.fast_is_bf16(path):
            np.testing.assert_allclose(fast[g], want, atol=FAST_CPM_ATOL)
            assert np.abs(fast[g] - want).max() > ATOL  # bf16 operands really used
        else:
            np.testing.assert_allclose(fast[g], want, atol=ATOL)  # f32 on this path


@pytest.mark.parametrize("path", PATHS)
def test_every_path_conv_fem_equals_float64(path):
    from test_fused import _conv_fem_float64

    cfg = FEMConfig(arch="conv", conv_widths=(16, 24), conv_dilations=(1, 3), dense=20)
    params = fem_ensemble_init(jax.random.PRNGKey(9), cfg, 3, 12)
    windows = _windows(2, 2)
    got = np.asarray(cpu_kernels.conv_fem(windows, params, (1, 3), path=path))
    for b in range(2):
        np.testing.assert_allclose(got[b], _conv_fem_float64(params, windows[b], (1, 3)),
                                   atol=ATOL)

