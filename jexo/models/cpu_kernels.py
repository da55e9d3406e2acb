"""The C++ CPU kernels of ``fused_cpu.cc``: built on first use, registered with the XLA FFI.

One source, several code paths, chosen at run time by what the CPU offers (:data:`PATHS`,
best first): ``amx`` (AMX tiles for the CPMs, Intel Sapphire Rapids and later),
``avx512_bf16`` (AVX-512 with the bf16 dot product ``vdpbf16ps``: AMD Zen 4/5, Intel Cooper
Lake and later), ``avx512``, ``avx2`` (AVX2 + FMA), and ``generic`` (plain C++ that the
compiler vectorises for the baseline ISA; on arm64 that baseline has NEON, so the path is
named ``neon`` there). Each path is the source compiled with its own ``-march`` (the
``#ifdef``-guarded AVX-512 code is in or out) into a library of its own, whose FFI targets
carry the path's name (``jexo_fem_avx2`` ...), so that several paths can live in one
process (the tests run every path the CPU can run). :func:`choose_path` is the choice, from
the CPU's feature flags; ``$JEXO_KERNEL_PATH`` forces one (refused where the CPU lacks a
feature it needs). ``"fast"`` computes in bf16 on ``amx`` and ``avx512_bf16`` and is f32
(with the FEM dense kernel stored as bf16) on the others: :func:`fast_is_bf16`.

A library is compiled once per (source, compiler, path flags, jax version) with the system
C++ compiler (``$CXX`` or ``g++``) into ``$JEXO_CACHE_DIR`` (default ``~/.cache/jexo``) and
reused after that. A machine without a compiler simply has no kernels:
:func:`kernels_available` says so and ``jexo.models.fused`` falls back to XLA.

All calls keep the stacked params' own layout (leading (member, head) axes merged by a free
reshape), so nothing is re-packed per call. ``vmap`` over a call loops (``sequential``);
batches of windows have their own path in ``jexo.models.fused``.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import pathlib
import platform
import subprocess
import tempfile
from collections.abc import Iterable

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

SOURCE = pathlib.Path(__file__).with_name("fused_cpu.cc")
FLAGS = ("-O3", "-ffast-math", "-fPIC", "-shared", "-std=c++17")
TARGETS = {"jexo_bilstm": "JexoBiLstm", "jexo_mlp": "JexoMlp", "jexo_fem": "JexoFem",
           "jexo_mlp_bf16": "JexoMlpBf16", "jexo_conv_fem": "JexoConvFem"}
_AVX512 = frozenset({"avx512f", "avx512bw", "avx512vl", "avx512dq", "avx512cd"})
# path -> (CPU flags it needs, as /proc/cpuinfo spells them; compiler flags). Best first.
PATH_SPECS: dict[str, tuple[frozenset[str], tuple[str, ...]]] = {
    "amx": (_AVX512 | {"avx512_bf16", "amx_tile", "amx_bf16"},
            ("-march=sapphirerapids", "-mtune=generic", "-mprefer-vector-width=512")),
    "avx512_bf16": (_AVX512 | {"avx512_bf16"},
                    ("-march=x86-64-v4", "-mavx512bf16", "-mprefer-vector-width=512")),
    "avx512": (_AVX512, ("-march=x86-64-v4", "-mprefer-vector-width=512")),
    "avx2": (frozenset({"avx", "avx2", "fma", "f16c", "bmi1", "bmi2", "movbe"}),
             ("-march=x86-64-v3",)),
    "generic": (frozenset(), ("-march=x86-64",)),
}
ARM_PATH = "neon"  # arm64: the baseline ISA (armv8-a) has NEON; no -march needed
PATHS = (*PATH_SPECS, ARM_PATH)
FAST_BF16_PATHS = ("amx", "avx512_bf16")  # where "fast" computes in bf16
PATH_ENV = "JEXO_KERNEL_PATH"


def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags (``/proc/cpuinfo``; empty where there is none)."""
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return frozenset(line.partition(":")[2].split())
    except OSError:
        pass
    return frozenset()


def _is_arm(machine: str) -> bool:
    return machine.lower() in ("aarch64", "arm64")


def runnable_paths(flags: Iterable[str] | None = None,
                   machine: str | None = None) -> tuple[str, ...]:
    """The paths a CPU with these feature flags can run, best first."""
    machine = machine or platform.machine()
    if _is_arm(machine):
        return (ARM_PATH,)
    have = set(cpu_flags() if flags is None else flags)
    return tuple(name for name, (need, _) in PATH_SPECS.items() if need <= have)


def choose_path(flags: Iterable[str] | None = None, machine: str | None = None,
                forced: str | None = None) -> str:
    """The code path for a CPU: ``forced`` (``None``: ``$JEXO_KERNEL_PATH``; ``""``: none)
    if it can run it, else the best one it can. An x86 CPU without AVX2 + FMA gets
    ``generic``."""
    forced = (os.environ.get(PATH_ENV) if forced is None else forced) or None
    runnable = runnable_paths(flags, machine)
    if forced is None:
        return runnable[0]
    if forced not in PATHS:
        raise ValueError(f"{PATH_ENV}={forced!r}: unknown kernel path; known: {PATHS}")
    if forced not in runnable:
        need = sorted(PATH_SPECS[forced][0] - set(cpu_flags() if flags is None else flags)) \
            if forced in PATH_SPECS else [ARM_PATH]
        raise ValueError(f"{PATH_ENV}={forced!r}: this CPU cannot run it (lacks "
                         f"{', '.join(need)}); it can run {', '.join(runnable)}")
    return forced


@functools.cache
def selected_path() -> str:
    """The path this process's kernels use (:func:`choose_path` once per process)."""
    return choose_path()


def _compile_flags(path: str) -> tuple[str, ...]:
    arch = () if path == ARM_PATH else PATH_SPECS[path][1]
    return (*FLAGS, *arch, f'-DJEXO_PATH_NAME="{path}"')


def _library_path(path: str) -> pathlib.Path:
    compiler = os.environ.get("CXX", "g++")
    digest = hashlib.sha256(
        "\n".join([SOURCE.read_text(), compiler, *_compile_flags(path), jax.__version__,
                   platform.machine()]).encode()
    ).hexdigest()[:16]
    cache = pathlib.Path(os.environ.get("JEXO_CACHE_DIR", pathlib.Path.home() / ".cache/jexo"))
    return cache / f"libjexo_fused_{path}_{digest}.so"


def _build(path: str, lib: pathlib.Path) -> None:
    lib.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
        out = pathlib.Path(tmp) / lib.name
        cmd = [os.environ.get("CXX", "g++"), *_compile_flags(path),
               f"-I{jax.ffi.include_dir()}", str(SOURCE), "-o", str(out), "-lm"]
        subprocess.run(cmd, check=True, capture_output=True, text=True)
        os.replace(out, lib)  # atomic: concurrent builders never see half a library


def target(name: str, path: str | None = None) -> str:
    """The FFI target name of kernel ``name`` in ``path``'s library (loaded on demand)."""
    path = path or selected_path()
    if _load(path) is None:
        _require(path)
    return f"{name}_{path}"


@functools.cache
def _load(path: str) -> ctypes.CDLL | None:
    lib_path = _library_path(path)
    try:
        if not lib_path.exists():
            _build(path, lib_path)
        lib = ctypes.CDLL(str(lib_path))
    except (OSError, subprocess.CalledProcessError):
        return None
    lib.jexo_kernel_path.restype = ctypes.c_char_p
    for name, symbol in TARGETS.items():
        jax.ffi.register_ffi_target(f"{name}_{path}", jax.ffi.pycapsule(getattr(lib, symbol)),
                                    platform="cpu")
    return lib


def kernels_available(path: str | None = None) -> bool:
    """Whether the CPU kernels (of ``path``, default the selected one) are built (building
    them now if needed) and registered. A ``$JEXO_KERNEL_PATH`` this CPU cannot run is an
    error (ValueError naming what it lacks), not a silent fallback."""
    return _load(path or selected_path()) is not None  # a forced, unrunnable path: ValueError


def amx_available() -> bool:
    """Whether the ``"fast"`` CPM kernel runs on AMX here."""
    lib = _load(selected_path())
    return bool(lib is not None and selected_path() == "amx" and lib.jexo_has_amx())


def fast_is_bf16(path: str | None = None) -> bool:
    """Whether ``"fast"`` computes in bf16 on ``path`` (else f32, bf16 storage only)."""
    lib = _load(path or selected_path())
    return bool(lib is not None and lib.jexo_fast_is_bf16())


def kernel_info() -> dict:
    """The path taken and what ``"fast"`` means on it, for benchmark records."""
    path = selected_path()
    lib = _load(path)
    return {"path": path, "forced": bool(os.environ.get(PATH_ENV)),
            "runnable": list(runnable_paths()), "built": lib is not None,
            "compiled_for": lib.jexo_kernel_path().decode() if lib is not None else None,
            "fast_numerics": ("bf16 (AMX tiles for the CPMs)" if amx_available() else
                              "bf16 dot products" if fast_is_bf16(path) else
                              "f32 (FEM dense kernel stored as bf16)")}


def _require(path: str) -> None:
    raise RuntimeError(
        f"jexo CPU kernels unavailable: could not build {SOURCE.name} ({path} path) with "
        f"{os.environ.get('CXX', 'g++')} (install a C++ compiler or use impl='xla')")


def bilstm(x: Array, w_in: Array, w_rec: Array, b: Array, path: str | None = None) -> Array:
    """Bidirectional LSTM layer of G nets: x (Gx, T, I), Gx in {1, G} -> (G, T, 2H).

    ``w_in`` (G, 2, I, 4H), ``w_rec`` (G, 2, H, 4H), ``b`` (G, 2, 4H): ``jexo.models.lstm``'s
    layout with the heads merged into G. Row t holds [forward, backward] states at time t.
    ``path``: the code path (:data:`PATHS`; default :func:`selected_path`), as every call here.
    """
    heads, _, hidden, _ = w_rec.shape
    out = jax.ShapeDtypeStruct((heads, x.shape[1], 2 * hidden), jnp.float32)
    return jax.ffi.ffi_call(target("jexo_bilstm", path), out, vmap_method="sequential")(
        x.astype(jnp.float32), w_in, w_rec, b)


def mlp(x: Array, layers: list[tuple[Array, Array]], path: str | None = None) -> Array:
    """G MLPs, ReLU hidden layers and tanh output: x (Gx, N, I), Gx in {1, G} -> (G, N, out).

    ``layers``: (w (G, in, out), b (G, out)) per layer, in order.
    """
    heads, _, width = layers[-1][0].shape
    out = jax.ShapeDtypeStruct((heads, x.shape[1], width), jnp.float32)
    flat = [a for pair in layers for a in pair]
    return jax.ffi.ffi_call(target("jexo_mlp", path), out, vmap_method="sequential")(
        x.astype(jnp.float32), *flat)


def fem(x: Array, lstm1: dict, lstm2: dict, dense: dict, out: dict, reduced: bool = False,
        path: str | None = None) -> Array:
    """The whole paper FEM head of G nets in one call: windows x (B, T, C) -> (B, G, O).

    ``lstm1``/``lstm2``: ``w_in`` (G, 2, I, 4H), ``w_rec`` (G, 2, H, 4H), ``b`` (G, 2, 4H),
    and optionally ``packed`` (``jexo.models.fused.pack_lstm``: both kernels in bf16 pairs,
    what the bf16 path reads; packed per call where absent); ``dense``: ``w`` (G, T * 2H, D)
    in float32 or bfloat16 (bf16 storage, f32 accumulation), ``b`` (G, D); ``out``: ``w``
    (G, D, O), ``b`` (G, O). One work item = one head on a block of windows, every layer of
    it back to back while its weights sit in L1/L2.
    ``reduced`` (the "fast" impl): the bi-LSTMs on bf16 dot products (weights, the layer
    inputs and the recurrent states rounded to bf16; sums, gates and cell states f32) where
    the path has them (:func:`fast_is_bf16`; H in 16, 32, 64), f32 elsewhere.
    """
    heads, _, o = out["w"].shape
    w_dense = dense["w"]
    if w_dense.dtype not in (jnp.float32, jnp.bfloat16):
        w_dense = w_dense.astype(jnp.float32)
    none = jnp.zeros((0,), jnp.bfloat16)
    packed = [lstm.get("packed", none).astype(jnp.bfloat16) for lstm in (lstm1, lstm2)]
    if any(p.size == 0 for p in packed):
        packed = [none, none]
    shape = jax.ShapeDtypeStruct((x.shape[0], heads, o), jnp.float32)
    return jax.ffi.ffi_call(target("jexo_fem", path), shape, vmap_method="sequential")(
        x.astype(jnp.float32), lstm1["w_in"], lstm1["w_rec"], lstm1["b"], lstm2["w_in"],
        lstm2["w_rec"], lstm2["b"], w_dense, dense["b"], out["w"], out["b"], *packed,
        reduced=np.int64(reduced))


def mlp_bf16(x: Array, layers: list[tuple[Array, Array]], path: str | None = None) -> Array:
    """:func:`mlp` with bf16 operands and f32 accumulation where the path has a bf16
    instruction (AMX tiles, else AVX512-BF16 dot products), f32 elsewhere.

    All layers but the last run in bf16 (weights rounded to bf16 per call, the input and the
    activations between layers rounded to bf16); the last hidden layer's output and the last
    layer (N -> out, tanh) stay f32.
    """
    heads, _, width = layers[-1][0].shape
    out = jax.ShapeDtypeStruct((heads, x.shape[1], width), jnp.float32)
    flat = [a.astype(jnp.float32) for pair in layers for a in pair]
    return jax.ffi.ffi_call(target("jexo_mlp_bf16", path), out, vmap_method="sequential")(
        x.astype(jnp.float32), *flat)


def conv_fem(x: Array, params: dict, dilations: tuple[int, ...],
             path: str | None = None) -> Array:
    """The conv FEM (``jexo.models.fem_conv``) of M members: windows x (B, T, C) -> (B, M, F).

    ``params``: ``conv_i`` {w (M, K, I, O), b (M, O)} for each dilation, ``dense`` and ``out``
    {w (M, in, out), b (M, out)}. One work item = one member's net on one window.
    """
    members, features = params["out"]["b"].shape
    names = [f"conv_{i}" for i in range(len(dilations))] + ["dense", "out"]
    flat = [params[n][k].astype(jnp.float32) for n in names for k in ("w", "b")]
    shape = jax.ShapeDtypeStruct((x.shape[0], members, features), jnp.float32)
    return jax.ffi.ffi_call(target("jexo_conv_fem", path), shape, vmap_method="sequential")(
        x.astype(jnp.float32), *flat, dilations=np.asarray(dilations, np.int64))
