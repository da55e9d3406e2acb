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
from jax import Array

SOURCE = pathlib.Path(__file__).with_name("fused_cpu.cc")
FLAGS = ("-O3", "-march=native", "-mprefer-vector-width=512", "-ffast-math", "-fPIC", "-shared",
         "-std=c++17")
TARGETS = {"jexo_bilstm": "JexoBiLstm", "jexo_mlp": "JexoMlp"}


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
