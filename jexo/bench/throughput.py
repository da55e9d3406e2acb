"""Batched throughput: ``vmap(step)`` over B windows (commands, keys) in one jitted call.

``jexo.models.fused`` routes the vmapped FEM to its batched layout (the recurrence as one
(nets, B, H) x (nets, H, 4H) matmul per step), so B windows cost far less than B steps.
Rows report the per-call latency percentiles and ``steps_per_s`` = B / median. The
paper-deployment replicas (``jexo.bench.baseline``) have no batched mode: they step one
window at a time, so their row is their single-step latency with ``steps_per_s`` = 1 /
median, and the ratios compare jexo's batched steps/s with it (paper architecture only).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jexo.bench import report
from jexo.bench.inputs import bench_inputs, fem_config
from jexo.bench.latency import step_config, step_module
from jexo.bench.timing import Timing, time_calls
from jexo.models import fused
from jexo.models.cpm import CPMConfig
from jexo.models.flops import model_cost
from jexo.propagate.command import stack_commands


def batched_controller_step(impl: str, n: int, h: int = 32, unroll: int = 1,
                            arch: str = "paper") -> Callable:
    """``step`` vmapped over windows (B, 30, 15), commands and keys (B,), jitted."""
    config = step_config(impl, n, "mc", h, unroll, arch)
    fn = jax.vmap(partial(step_module.step, config=config), in_axes=(None, 0, 0, 0))
    return jax.jit(fn)


def batch_inputs(h: int, batch: int, impl: str = "reference", arch: str = "paper"):
    """Params, B slightly different windows, B neutral commands, B keys."""
    params, window, command, key = bench_inputs(h, arch=arch)
    params = fused.prepare_params(params, impl)
    noise = np.random.default_rng(0).normal(0.0, 0.01, (batch, *window.shape))
    windows = window[None] + jnp.asarray(noise, window.dtype)
    return params, windows, stack_commands([command] * batch), jax.random.split(key, batch)


def measure_batch(impl: str, h: int, n: int, batch: int, timing: Timing,
                  unroll: int = 1, arch: str = "paper") -> dict:
    """One throughput row: B steps per call."""
    args = batch_inputs(h, batch, impl, arch)
    rounds, first = time_calls(batched_controller_step(impl, n, h, unroll, arch), args, timing)
    row = {"impl": impl, "arch": arch, "what": "batch", "mode": "mc",
           "h": h if arch == "paper" else None, "n": n, "batch": batch, "unroll": unroll,
           **report.summarize(rounds), "compile_s": first}
    if arch == "paper":  # FLOP counts are known for the paper's architecture
        flops = batch * model_cost(fem_config(arch, h), CPMConfig(), n_samples=n).flops
        row["gflops"] = flops / (row["median_ms"] * 1e-3) / 1e9
    row["steps_per_s"] = batch / (row["median_ms"] * 1e-3)
    return row


def measure_baseline(name: str, h: int, n: int, timing: Timing) -> dict:
    """A replica's throughput row: one window per step, steps/s = 1 / median step."""
    from jexo.bench import baseline

    row = {**baseline.measure(name, h, n, timing), "what": "batch"}
    row["steps_per_s"] = 1.0 / (row["median_ms"] * 1e-3)
    return row


def run_throughput(impls: Sequence[str], batches: Sequence[int], *, h: int = 32, n: int = 256,
                   timing: Timing, unroll: int = 1, archs: Sequence[str] = ("paper",),
                   baselines: Sequence[str] = (),
                   progress: Callable[[str], None] = lambda _: None) -> dict:
    """The throughput document: one row per (arch, impl, B), the replicas' rows (paper
    architecture) and the ratios of steps per second."""
    impls = [fused.resolve_impl(i) if i == "auto" else i for i in impls]
    doc = report.new_document("throughput", {
        "impls": list(impls), "archs": list(archs), "h": h, "n": n, "batches": list(batches),
        "repeats": timing.repeats, "rounds": timing.rounds, "unroll": unroll,
        "baselines": list(baselines)})
    for arch in archs:
        for impl in impls:
            for batch in batches:
                progress(f"batch {arch} {impl} B={batch}")
                doc["results"].append(measure_batch(impl, h, n, batch, timing, unroll, arch))
    if "paper" in archs:
        for name in baselines:
            progress(f"baseline {name} (one window per step)")
            doc["results"].append(measure_baseline(name, h, n, timing))
    report.add_ratios(doc, baselines)
    return report.finish(doc)
