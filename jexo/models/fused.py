"""Fast evaluations of the stacked FEM/CPM ensembles, drop-in for ``jexo.models.ensemble``.

Same params, same signatures, same numbers (float32 tolerance) as ``fem_ensemble_apply`` /
``cpm_ensemble_apply``; only the loop order and the layout of the work change:

- ``"kernel"`` (CPU): the C++ kernels of ``fused_cpu.cc`` (``jexo.models.cpu_kernels``).
  One work item is one FEM head (both bi-LSTM layers, dense, out) run start to end with its
  weights in L1/L2, instead of XLA's one-step-of-all-144-LSTMs order that streams 2.4 MB
  per recurrent step; the whole FEM is ONE kernel call, the CPM another. float32 throughout.
- ``"fast"`` (CPU): ``"kernel"`` with reduced-precision storage/arithmetic where it pays:
  the FEM dense layer after the flatten (80 % of the FEM's weight bytes) read as bf16
  (:func:`prepare_params` converts it once; f32 accumulation), the CPM MLPs on AMX tiles
  (bf16 operands, f32 accumulation; f32 where the CPU has no AMX). Error against float64:
  ``tests/test_fused.py`` and benchmarks/RESULTS.md.
- ``"xla"`` (any backend, the GPU path): all 144 layer-1 input projections as ONE GEMM
  (every head sees the same window), the recurrence as one batched matmul per step over a
  (nets, H, 4H) weight stack with a configurable ``unroll``, all CPM first layers as one GEMM.
- ``"pallas"`` (GPU; CPU only interpreted, for tests): ``"xla"`` with each bi-LSTM layer of
  all heads as ONE Pallas kernel launch that keeps the state on chip for all T steps
  (``jexo.models.pallas_lstm``) instead of a while loop of launches.
- ``"fast"`` on a GPU: ``"pallas"``'s FEM with the CPM GEMMs on bf16 operands and
  activations (f32 accumulation). (``fem_ensemble_apply_xla_bf16``, the XLA FEM with bf16
  GEMMs and a fused multiply-reduce matvec for few windows, measured slower on an H100.)
- ``"reference"``: ``jexo.models.ensemble`` itself (vmap of the single-net heads).
- ``"auto"``: ``"kernel"`` on a CPU backend where it builds, else ``"xla"`` (never
  ``"fast"``: reduced precision is opted into).

Batches: with ``"xla"``, ``vmap`` of the single-window FEM (as ``jax.vmap(step)`` does) is
routed by a ``custom_vmap`` rule to :func:`fem_ensemble_apply_batch`, whose layout keeps the
batch inside each matmul (recurrence = one (nets, B, H) x (nets, H, 4H) GEMM per step)
instead of transposing inside every scan step; the CPM batches through einsum batching.
With ``"kernel"``/``"fast"`` all B windows x G heads go through one FEM call and the CPM
takes all B x N rows in one call.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax import Array

from jexo.models import cpu_kernels, ensemble, pallas_lstm
from jexo.models.cpm import DEFAULT_CPM_CONFIG, CPMConfig, CPMParams
from jexo.models.fem import DEFAULT_FEM_CONFIG, FEMConfig, FEMParams

IMPLS = ("reference", "xla", "pallas", "kernel", "fast", "auto")
KERNEL_IMPLS = ("kernel", "fast")  # the C++ CPU kernels


# ---- shared pieces ---------------------------------------------------------------------
def _merge_heads(leaf: Array) -> Array:
    """(M, F, ...) -> (M * F, ...): a free reshape of a stacked leaf."""
    return leaf.reshape(-1, *leaf.shape[2:])


def _cpm_layers(params: CPMParams) -> list[tuple[Array, Array]]:
    names = [f"dense_{i}" for i in range(len(params) - 1)] + ["out"]
    return [(_merge_heads(params[n]["w"]), _merge_heads(params[n]["b"])) for n in names]


def _gates(z: Array, c: Array) -> tuple[Array, Array]:
    """LSTM cell update from fused pre-activations z (..., 4H), gates (i, f, g, o)."""
    i, f, g, o = jnp.split(z, 4, axis=-1)
    c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
    return jax.nn.sigmoid(o) * jnp.tanh(c), c


# ---- "xla": batched over windows B; the single window is B = 1 -------------------------
SMALL_BATCH = 8  # windows up to which "fast" runs the recurrent matvec as a multiply-reduce


def _bilstm_batch(proj: Array, w_rec: Array, unroll: int, dtype=None) -> Array:
    """Recurrence of L = G * 2 nets over a batch: proj (G, 2, T, B, 4H) -> (G, T, B, 2H).

    ``dtype`` (the "fast" GPU path): matmul operand type; for B <= SMALL_BATCH the matvec
    becomes an elementwise multiply-reduce, which XLA fuses with the gates into one kernel
    per step instead of a GEMM launch plus a fusion.
    """
    heads, _, steps, batch, g4 = proj.shape
    hidden = g4 // 4
    w = w_rec.reshape(heads * 2, hidden, g4)
    # Time-order each direction (backward reads reversed), nets flattened: (T, L, B, 4H).
    xs = jnp.stack([proj[:, 0], proj[:, 1, ::-1]], axis=1).reshape(heads * 2, steps, batch, g4)
    xs = jnp.moveaxis(xs, 1, 0)

    def matvec(h):
        if dtype is None:
            return jnp.einsum("lbk,lkz->lbz", h, w)
        if batch <= SMALL_BATCH:
            return jnp.sum(h[..., :, None] * w[:, None], axis=-2)
        return jnp.einsum("lbk,lkz->lbz", h.astype(dtype), w.astype(dtype),
                          preferred_element_type=jnp.float32)

    def body(carry, x):
        h, c = carry
        h, c = _gates(x + matvec(h), c)
        return (h, c), h

    zeros = jnp.zeros((heads * 2, batch, hidden), proj.dtype)
    _, hs = jax.lax.scan(body, (zeros, zeros), xs, unroll=unroll)  # (T, L, B, H)
    hs = hs.reshape(steps, heads, 2, batch, hidden)
    fwd, bwd = hs[:, :, 0], hs[::-1, :, 1]
    return jnp.moveaxis(jnp.concatenate([fwd, bwd], axis=-1), 0, 1)  # (G, T, B, 2H)


def _mm(spec: str, a: Array, b: Array, dtype=None) -> Array:
    """einsum in f32, or with ``dtype`` operands and f32 accumulation."""
    if dtype is None:
        return jnp.einsum(spec, a, b.astype(a.dtype))
    if jax.default_backend() == "cpu":  # XLA-CPU has no bf16 x bf16 -> f32 dot: same numbers
        a, b = (v.astype(dtype).astype(jnp.float32) for v in (a, b))
        return jnp.einsum(spec, a, b)
    return jnp.einsum(spec, a.astype(dtype), b.astype(dtype), preferred_element_type=jnp.float32)


def _fem_head_out(p: FEMParams, y2: Array, members: int, features: int, dtype=None) -> Array:
    """Dense ReLU + dense tanh on the last layer's states y2 (G, T, B, 2H) -> (B, M, F)."""
    heads, steps, batch, width = y2.shape
    w = p["dense"]["w"].reshape(heads, steps, width, -1)  # Keras time-major flatten
    hid = jax.nn.relu(_mm("gtbk,gtkd->gbd", y2, w, dtype) + p["dense"]["b"][:, None])
    out = jnp.tanh(jnp.einsum("gbd,gdo->gbo", hid, p["out"]["w"]) + p["out"]["b"][:, None])
    return jnp.moveaxis(out[..., 0], 1, 0).reshape(batch, members, features)


def _fem_batch(params: FEMParams, windows: Array, unroll: int, dtype=None) -> Array:
    members, features = params["out"]["b"].shape[:2]
    p = jax.tree_util.tree_map(_merge_heads, params)
    l1, l2 = p["lstm1"], p["lstm2"]
    # One GEMM for all G x 2 layer-1 projections: the window is shared by every head.
    proj1 = _mm("btc,gdcz->gdtbz", windows, l1["w_in"], dtype) + l1["b"][:, :, None, None]
    y1 = _bilstm_batch(proj1, l1["w_rec"], unroll, dtype)  # (G, T, B, 2H)
    proj2 = _mm("gtbi,gdiz->gdtbz", y1, l2["w_in"], dtype) + l2["b"][:, :, None, None]
    y2 = _bilstm_batch(proj2, l2["w_rec"], unroll, dtype)
    return _fem_head_out(p, y2, members, features, dtype)


def _fem_batch_pallas(params: FEMParams, windows: Array) -> Array:
    """The bi-LSTM layers as one Pallas launch each (interpreted on a CPU backend)."""
    members, features = params["out"]["b"].shape[:2]
    p = jax.tree_util.tree_map(_merge_heads, params)
    y2 = pallas_lstm.fem_bilstm(p, windows, interpret=jax.default_backend() == "cpu")
    return _fem_head_out(p, y2, members, features)


def fem_ensemble_apply_batch(params: FEMParams, windows: Array,
                             cfg: FEMConfig = DEFAULT_FEM_CONFIG) -> Array:
    """All FEM heads on a batch of normalised windows (B, T, C) -> (B, members, features)."""
    return _fem_batch(params, windows, cfg.unroll)


def _cpm_xla(params: CPMParams, features: Array, dtype=None) -> Array:
    members, outputs = params["out"]["b"].shape[:2]
    layers = _cpm_layers(params)
    (w0, b0), rest = layers[0], layers[1:]
    h = jax.nn.relu(_mm("ni,giw->gnw", features, w0, dtype) + b0[:, None])
    for k, (w, b) in enumerate(rest):
        if dtype is not None:
            h = h.astype(dtype)  # bf16 activations: half the bytes between the GEMMs
        h = _mm("gnk,gkw->gnw", h, w, dtype) + b[:, None]
        h = jnp.tanh(h) if k == len(rest) - 1 else jax.nn.relu(h)
    return h[..., 0].reshape(members, outputs, -1)


def cpm_ensemble_apply_xla(params: CPMParams, features: Array,
                           cfg: CPMConfig = DEFAULT_CPM_CONFIG) -> Array:
    """All CPM heads on (N, 12) -> (members, outputs, N); first layers fused into one GEMM."""
    del cfg  # inference reads no config field
    return _cpm_xla(params, features)


def cpm_ensemble_apply_xla_bf16(params: CPMParams, features: Array,
                                cfg: CPMConfig = DEFAULT_CPM_CONFIG) -> Array:
    """:func:`cpm_ensemble_apply_xla` with bf16 operands and activations, f32 accumulation."""
    del cfg
    return _cpm_xla(params, features, jnp.bfloat16)


# ---- "kernel" / "fast": the C++ CPU kernels -------------------------------------------
def _fem_kernel(params: FEMParams, windows: Array, fast: bool) -> Array:
    """All heads on windows (B, T, C) -> (B, members, features) in one kernel call."""
    members, features = params["out"]["b"].shape[:2]
    p = jax.tree_util.tree_map(_merge_heads, params)
    dense_dtype = jnp.bfloat16 if fast else jnp.float32  # prepare_params does "fast"'s once
    if p["dense"]["w"].dtype != dense_dtype:
        p["dense"] = {**p["dense"], "w": p["dense"]["w"].astype(dense_dtype)}
    out = cpu_kernels.fem(windows, p["lstm1"], p["lstm2"], p["dense"], p["out"],
                          reduced=fast)  # (B, G, 1)
    return out.reshape(windows.shape[0], members, features)


def _cpm_kernel(params: CPMParams, features: Array, fast: bool = False) -> Array:
    members, outputs = params["out"]["b"].shape[:2]
    mlp = cpu_kernels.mlp_bf16 if fast else cpu_kernels.mlp
    out = mlp(features[None], _cpm_layers(params))  # (G, N, 1)
    return out[..., 0].reshape(members, outputs, -1)


@functools.cache
def _cpm_batchable(fast: bool) -> Callable[[CPMParams, Array], Array]:
    fn = jax.custom_batching.custom_vmap(functools.partial(_cpm_kernel, fast=fast))

    @fn.def_vmap
    def _rule(axis_size, in_batched, params, features):
        params_batched, features_batched = in_batched
        if any(jax.tree_util.tree_leaves(params_batched)) or not features_batched:
            return jax.vmap(functools.partial(_cpm_kernel, fast=fast), in_axes=(
                jax.tree_util.tree_map(lambda b: 0 if b else None, params_batched),
                0 if features_batched else None))(params, features), True
        # B batches of N samples are one batch of B * N rows for every net: one kernel call.
        batch, n = features.shape[:2]
        out = _cpm_kernel(params, features.reshape(batch * n, -1), fast)  # (M, O, B * N)
        return jnp.moveaxis(out.reshape(*out.shape[:2], batch, n), 2, 0), True

    return fn


def cpm_ensemble_apply_kernel(params: CPMParams, features: Array,
                              cfg: CPMConfig = DEFAULT_CPM_CONFIG) -> Array:
    """All CPM heads on (N, 12) -> (members, outputs, N) by the C++ kernel (CPU only).

    Under ``vmap`` over feature batches (B, N, 12) the B * N rows go through one call.
    """
    del cfg
    return _cpm_batchable(False)(params, features)


def cpm_ensemble_apply_fast(params: CPMParams, features: Array,
                            cfg: CPMConfig = DEFAULT_CPM_CONFIG) -> Array:
    """:func:`cpm_ensemble_apply_kernel` on AMX: bf16 operands, f32 accumulation."""
    del cfg
    return _cpm_batchable(True)(params, features)


def pack_lstm(lstm: dict) -> Array:
    """A bi-LSTM layer's kernels as the bf16 dot products read them: (..., 2, P, 4H, 2).

    ``w_in`` (..., 2, I, 4H) and ``w_rec`` (..., 2, H, 4H) in pairs of rows (row 2p and 2p+1
    side by side for every gate column; I padded to even), input pairs first: P = ceil(I/2)
    + H/2. The layout of ``fused_cpu.cc``'s ``LstmPairs``.
    """
    def pairs(w):
        k = w.shape[-2]
        w = jnp.pad(w, [(0, 0)] * (w.ndim - 2) + [(0, k % 2), (0, 0)])
        w = w.reshape(*w.shape[:-2], w.shape[-2] // 2, 2, w.shape[-1])
        return jnp.swapaxes(w, -1, -2)
    both = jnp.concatenate([pairs(lstm["w_in"]), pairs(lstm["w_rec"])], axis=-3)
    return both.astype(jnp.bfloat16)


def prepare_params(params, impl: str):
    """``params`` (``ControllerParams``) laid out for ``impl``: once, outside the step.

    For ``"fast"`` the FEM dense kernels become bfloat16 (half the bytes every step reads)
    and, where the CPU kernels compute in bf16, each bi-LSTM layer gets its kernels packed
    in bf16 pairs (``packed``, :func:`pack_lstm`: half the bytes, no packing per step);
    every other impl gets ``params`` back unchanged. Any impl accepts the result (the others
    widen the bf16 weights to float32 and ignore ``packed``), so this changes speed, never
    which code runs.
    """
    fem = params.fem
    if resolve_impl(impl) != "fast" or "dense" not in fem or "lstm1" not in fem:
        return params
    fem = {**fem, "dense": {**fem["dense"], "w": jnp.asarray(fem["dense"]["w"], jnp.bfloat16)}}
    if jax.default_backend() == "cpu" and cpu_kernels.kernels_available() \
            and cpu_kernels.fast_is_bf16():
        for name in ("lstm1", "lstm2"):
            fem[name] = {**fem[name], "packed": pack_lstm(fem[name])}
    return params._replace(fem=fem)


# ---- single-window FEM with a vmap rule that switches to the batched layout ------------
@functools.cache
def _fem_single(kind: str, unroll: int) -> Callable[[FEMParams, Array], Array]:
    def batch(params, windows):
        if kind in KERNEL_IMPLS:  # all (window, head) items in one kernel call
            return _fem_kernel(params, windows, kind == "fast")
        if kind == "pallas":
            return _fem_batch_pallas(params, windows)
        return _fem_batch(params, windows, unroll, jnp.bfloat16 if kind == "xla_bf16" else None)

    def single(params, window):
        return batch(params, window[None])[0]

    fn = jax.custom_batching.custom_vmap(single)

    @fn.def_vmap
    def _rule(axis_size, in_batched, params, window):
        params_batched, window_batched = in_batched
        if any(jax.tree_util.tree_leaves(params_batched)):  # vmap over params: one by one
            return jax.vmap(single, in_axes=(
                jax.tree_util.tree_map(lambda b: 0 if b else None, params_batched),
                0 if window_batched else None))(params, window), True
        if not window_batched:
            window = jnp.broadcast_to(window, (axis_size, *window.shape))
        return batch(params, window), True

    return fn


def _is_conv(params: FEMParams) -> bool:
    """The conv FEM design (``jexo.models.fem_conv``: one net per member, 12 outputs)."""
    return "conv_0" in params


@functools.cache
def _conv_single(dilations: tuple[int, ...]) -> Callable[[FEMParams, Array], Array]:
    """The conv FEM by the C++ kernel; under vmap over windows, all of them in one call."""
    def single(params, window):
        return cpu_kernels.conv_fem(window[None], params, dilations)[0]

    fn = jax.custom_batching.custom_vmap(single)

    @fn.def_vmap
    def _rule(axis_size, in_batched, params, window):
        params_batched, window_batched = in_batched
        if any(jax.tree_util.tree_leaves(params_batched)):
            return jax.vmap(single, in_axes=(
                jax.tree_util.tree_map(lambda b: 0 if b else None, params_batched),
                0 if window_batched else None))(params, window), True
        if not window_batched:
            window = jnp.broadcast_to(window, (axis_size, *window.shape))
        return cpu_kernels.conv_fem(window, params, dilations), True

    return fn


def fem_ensemble_apply_xla(params: FEMParams, window: Array,
                           cfg: FEMConfig = DEFAULT_FEM_CONFIG) -> Array:
    """All FEM heads on one normalised window (T, C) -> (members, features), XLA layout.

    The conv design is already a few dense GEMMs per member: ``jexo.models.ensemble``'s.
    """
    if _is_conv(params):
        return ensemble.fem_ensemble_apply(params, window, cfg)
    return _fem_single("xla", cfg.unroll)(params, window)


def fem_ensemble_apply_xla_bf16(params: FEMParams, window: Array,
                                cfg: FEMConfig = DEFAULT_FEM_CONFIG) -> Array:
    """:func:`fem_ensemble_apply_xla` with bf16 GEMM operands (the "fast" GPU path)."""
    if _is_conv(params):
        return ensemble.fem_ensemble_apply(params, window, cfg)
    return _fem_single("xla_bf16", cfg.unroll)(params, window)


def fem_ensemble_apply_pallas(params: FEMParams, window: Array,
                              cfg: FEMConfig = DEFAULT_FEM_CONFIG) -> Array:
    """:func:`fem_ensemble_apply_xla` with the bi-LSTM layers as Pallas kernels."""
    if _is_conv(params):
        return ensemble.fem_ensemble_apply(params, window, cfg)
    return _fem_single("pallas", 1)(params, window)


def fem_ensemble_apply_kernel(params: FEMParams, window: Array,
                              cfg: FEMConfig = DEFAULT_FEM_CONFIG) -> Array:
    """All FEM heads on one normalised window (T, C) -> (members, features), C++ kernel.

    Either design: the paper's 72 bi-LSTM heads or the conv net per member.
    """
    if _is_conv(params):
        return _conv_single(tuple(cfg.conv_dilations))(params, window)
    return _fem_single("kernel", 1)(params, window)


def fem_ensemble_apply_fast(params: FEMParams, window: Array,
                            cfg: FEMConfig = DEFAULT_FEM_CONFIG) -> Array:
    """:func:`fem_ensemble_apply_kernel` with the bi-LSTM dense layer's weights read as bf16
    (the conv design's 3 MB of weights stay float32: they fit the two L2 caches)."""
    if _is_conv(params):
        return _conv_single(tuple(cfg.conv_dilations))(params, window)
    return _fem_single("fast", 1)(params, window)


# ---- dispatch --------------------------------------------------------------------------
def resolve_impl(impl: str) -> str:
    """The concrete implementation ``impl`` means on this machine (``"auto"`` resolved)."""
    if impl not in IMPLS:
        raise ValueError(f"ensemble impl must be one of {IMPLS}, got {impl!r}")
    if impl == "auto":
        on_cpu = jax.default_backend() == "cpu"
        return "kernel" if on_cpu and cpu_kernels.kernels_available() else "xla"
    return impl


def ensemble_fns(impl: str = "auto"):
    """(fem_apply, cpm_apply) with ``jexo.models.ensemble``'s inference signatures.

    ``fem_apply(params, window (T, C), cfg) -> (M, F)``;
    ``cpm_apply(params, features (N, 12), cfg) -> (M, O, N)``.
    """
    impl = resolve_impl(impl)
    if impl == "reference":
        return ensemble.fem_ensemble_apply, ensemble.cpm_ensemble_apply
    if impl == "kernel":
        return fem_ensemble_apply_kernel, cpm_ensemble_apply_kernel
    if impl == "fast" and jax.default_backend() == "cpu":
        return fem_ensemble_apply_fast, cpm_ensemble_apply_fast
    if impl == "fast":  # GPU: the Pallas recurrence (measured fastest) + bf16 CPM GEMMs
        return fem_ensemble_apply_pallas, cpm_ensemble_apply_xla_bf16
    if impl == "pallas":
        return fem_ensemble_apply_pallas, cpm_ensemble_apply_xla
    return fem_ensemble_apply_xla, cpm_ensemble_apply_xla
