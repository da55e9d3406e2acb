"""The C++ CPU kernels of ``fused_cpu.cc``: built on first use, registered with the XLA FFI.

The library is compiled once per (source, compiler flags, jax version, CPU) with the system
C++ compiler (``$CXX`` or ``g++``, ``-O3 -march=native``) into ``$JEXO_CACHE_DIR`` (default
``~/.cache/jexo``) and reused after that. A machine without a compiler simply has no
kernels: :func:`kernels_available` says so and ``jexo.models.fused`` falls back to XLA.

Both calls keep the stacked params' own layout (leading (member, head) axes merged by a free
reshape), so nothing is re-packed per call. ``vmap`` over a call loops (``sequential``);
batches of windows have their own path in ``jexo.models.fused``.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import pathlib
import subprocess
import tempfile

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

SOURCE = pathlib.Path(__file__).with_name("fused_cpu.cc")
FLAGS = ("-O3", "-march=native", "-mprefer-vector-width=512", "-ffast-math", "-fPIC", "-shared",
         "-std=c++17")
TARGETS = {"jexo_bilstm": "JexoBiLstm", "jexo_mlp": "JexoMlp", "jexo_fem": "JexoFem",
           "jexo_mlp_bf16": "JexoMlpBf16", "jexo_conv_fem": "JexoConvFem"}


def _cpu_signature() -> str:
    """The CPU's flags line: ``-march=native`` code must not be reused on another CPU."""
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return line
    except OSError:
        pass
    return os.uname().machine


def _library_path() -> pathlib.Path:
    compiler = os.environ.get("CXX", "g++")
    digest = hashlib.sha256(
        "\n".join([SOURCE.read_text(), compiler, *FLAGS, jax.__version__, _cpu_signature()])
        .encode()
    ).hexdigest()[:16]
    cache = pathlib.Path(os.environ.get("JEXO_CACHE_DIR", pathlib.Path.home() / ".cache/jexo"))
    return cache / f"libjexo_fused_{digest}.so"


def _build(path: pathlib.Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=path.parent) as tmp:
        out = pathlib.Path(tmp) / path.name
        cmd = [os.environ.get("CXX", "g++"), *FLAGS, f"-I{jax.ffi.include_dir()}",
               str(SOURCE), "-o", str(out), "-lm"]
        subprocess.run(cmd, check=True, capture_output=True, text=True)
        os.replace(out, path)  # atomic: concurrent builders never see half a library


@functools.cache
def _load() -> ctypes.CDLL | None:
    path = _library_path()
    try:
        if not path.exists():
            _build(path)
        lib = ctypes.CDLL(str(path))
    except (OSError, subprocess.CalledProcessError):
        return None
    for name, symbol in TARGETS.items():
        jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(lib, symbol)),
                                    platform="cpu")
    return lib


def kernels_available() -> bool:
    """Whether the CPU kernels are built (building them now if needed) and registered."""
    return _load() is not None


def amx_available() -> bool:
    """Whether the ``"fast"`` CPM kernel runs on AMX here (else it falls back to f32)."""
    lib = _load()
    return bool(lib is not None and lib.jexo_has_amx())


def _require() -> None:
    if _load() is None:
        raise RuntimeError(
            f"jexo CPU kernels unavailable: could not build {SOURCE.name} with "
            f"{os.environ.get('CXX', 'g++')} (install a C++ compiler or use impl='xla')")


def bilstm(x: Array, w_in: Array, w_rec: Array, b: Array) -> Array:
    """Bidirectional LSTM layer of G nets: x (Gx, T, I), Gx in {1, G} -> (G, T, 2H).

    ``w_in`` (G, 2, I, 4H), ``w_rec`` (G, 2, H, 4H), ``b`` (G, 2, 4H): ``jexo.models.lstm``'s
    layout with the heads merged into G. Row t holds [forward, backward] states at time t.
    """
    _require()
    heads, _, hidden, _ = w_rec.shape
    out = jax.ShapeDtypeStruct((heads, x.shape[1], 2 * hidden), jnp.float32)
    return jax.ffi.ffi_call("jexo_bilstm", out, vmap_method="sequential")(
        x.astype(jnp.float32), w_in, w_rec, b)


def mlp(x: Array, layers: list[tuple[Array, Array]]) -> Array:
    """G MLPs, ReLU hidden layers and tanh output: x (Gx, N, I), Gx in {1, G} -> (G, N, out).

    ``layers``: (w (G, in, out), b (G, out)) per layer, in order.
    """
    _require()
    heads, _, width = layers[-1][0].shape
    out = jax.ShapeDtypeStruct((heads, x.shape[1], width), jnp.float32)
    flat = [a for pair in layers for a in pair]
    return jax.ffi.ffi_call("jexo_mlp", out, vmap_method="sequential")(
        x.astype(jnp.float32), *flat)


def fem(x: Array, lstm1: dict, lstm2: dict, dense: dict, out: dict) -> Array:
    """The whole paper FEM head of G nets in one call: windows x (B, T, C) -> (B, G, O).

    ``lstm1``/``lstm2``: ``w_in`` (G, 2, I, 4H), ``w_rec`` (G, 2, H, 4H), ``b`` (G, 2, 4H);
    ``dense``: ``w`` (G, T * 2H, D) in float32 or bfloat16 (bf16 storage, f32 accumulation),
    ``b`` (G, D); ``out``: ``w`` (G, D, O), ``b`` (G, O). One work item = one head on one
    window, every layer of it back to back while its weights sit in L1/L2.
    """
    _require()
    heads, _, o = out["w"].shape
    w_dense = dense["w"]
    if w_dense.dtype not in (jnp.float32, jnp.bfloat16):
        w_dense = w_dense.astype(jnp.float32)
    shape = jax.ShapeDtypeStruct((x.shape[0], heads, o), jnp.float32)
    return jax.ffi.ffi_call("jexo_fem", shape, vmap_method="sequential")(
        x.astype(jnp.float32), lstm1["w_in"], lstm1["w_rec"], lstm1["b"], lstm2["w_in"],
        lstm2["w_rec"], lstm2["b"], w_dense, dense["b"], out["w"], out["b"])


def mlp_bf16(x: Array, layers: list[tuple[Array, Array]]) -> Array:
    """:func:`mlp` with bf16 operands and f32 accumulation on AMX (f32 where there is none).

    All layers but the last run on AMX tiles (weights rounded to bf16 per call, activations
    rounded to bf16 between layers); the last (N -> 1) runs in f32.
    """
    _require()
    heads, _, width = layers[-1][0].shape
    out = jax.ShapeDtypeStruct((heads, x.shape[1], width), jnp.float32)
    flat = [a.astype(jnp.float32) for pair in layers for a in pair]
    return jax.ffi.ffi_call("jexo_mlp_bf16", out, vmap_method="sequential")(
        x.astype(jnp.float32), *flat)


def conv_fem(x: Array, params: dict, dilations: tuple[int, ...]) -> Array:
    """The conv FEM (``jexo.models.fem_conv``) of M members: windows x (B, T, C) -> (B, M, F).

    ``params``: ``conv_i`` {w (M, K, I, O), b (M, O)} for each dilation, ``dense`` and ``out``
    {w (M, in, out), b (M, out)}. One work item = one member's net on one window.
    """
    _require()
    members, features = params["out"]["b"].shape
    names = [f"conv_{i}" for i in range(len(dilations))] + ["dense", "out"]
    flat = [params[n][k].astype(jnp.float32) for n in names for k in ("w", "b")]
    shape = jax.ShapeDtypeStruct((x.shape[0], members, features), jnp.float32)
    return jax.ffi.ffi_call("jexo_conv_fem", shape, vmap_method="sequential")(
        x.astype(jnp.float32), *flat, dilations=np.asarray(dilations, np.int64))
