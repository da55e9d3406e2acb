"""Single-step latency of the controller: per implementation, h, N, mode, and per stage.

Every timing is wall-clock per call after ``block_until_ready``, taken in ``rounds`` rounds of
``repeats`` calls each (``jexo.bench.timing``); rows report percentiles over all calls plus
the best round's median (``best_median_ms``), which a busy shared machine disturbs least.
The first call of each jitted function is timed apart as ``compile_s``. Random-weight
controllers of the named architectures (``jexo.bench.inputs``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from functools import partial

import jax
import jax.numpy as jnp

from jexo.bench import report
from jexo.bench.inputs import bench_inputs, fem_config
from jexo.bench.timing import Timing, time_calls
from jexo.models import fused
from jexo.models.cpm import CPMConfig
from jexo.models.flops import model_cost
from jexo.names import FEATURES
from jexo.propagate.gaussian import fit_normal
from jexo.propagate.impedance import impedance_gains
from jexo.propagate.montecarlo import sample_features

# The module, not the function ``jexo.propagate`` re-exports under the same name.
step_module = importlib.import_module("jexo.propagate.step")
SIGMA_POINTS = 2 * len(FEATURES) + 1  # what "n" means for a sigma-point row


def step_config(impl: str, n: int, mode: str, h: int, unroll: int = 1,
                arch: str = "paper") -> step_module.StepConfig:
    """The StepConfig for one benchmark row."""
    return step_module.StepConfig(mode=mode, n_samples=n, impl=impl,
                                  fem=fem_config(arch, h, unroll))


def controller_step(impl: str, n: int, mode: str = "mc", h: int = 32,
                    unroll: int = 1, arch: str = "paper") -> Callable:
    """``step(params, window, command, key)`` jitted with the ensemble implementation impl.

    Pass it ``fused.prepare_params(params, impl)`` (what a ``Controller`` does once).
    """
    config = step_config(impl, n, mode, h, unroll, arch)
    return jax.jit(partial(step_module.step, config=config))


def _flops(arch: str, h: int, points: int):
    """The FLOP counts (``jexo.models.flops``) where known: the paper's architecture."""
    return model_cost(fem_config(arch, h), CPMConfig(), n_samples=points) if arch == "paper" \
        else None


def _row(impl: str, what: str, mode: str, h: int, n: int, rounds, first: float,
         flops: float | None = None, batch: int = 1, unroll: int = 1,
         arch: str = "paper") -> dict:
    row = {"impl": impl, "arch": arch, "what": what, "mode": mode,
           "h": h if arch == "paper" else None, "n": n, "batch": batch, "unroll": unroll,
           **report.summarize(rounds), "compile_s": first}
    if flops:
        row["gflops"] = flops / (row["median_ms"] * 1e-3) / 1e9
    return row


def measure_step(impl: str, h: int, n: int, mode: str, timing: Timing, unroll: int = 1,
                 arch: str = "paper") -> dict:
    """One full-step latency row."""
    params, window, command, key = bench_inputs(h, arch=arch)
    params = fused.prepare_params(params, impl)
    fn = controller_step(impl, n, mode, h, unroll, arch)
    rounds, first = time_calls(fn, (params, window, command, key), timing)
    points = n if mode == "mc" else SIGMA_POINTS
    cost = _flops(arch, h, points)
    return _row(impl, "step", mode, h, points, rounds, first, cost and cost.flops,
                unroll=unroll, arch=arch)


def measure_stages(impl: str, h: int, n: int, timing: Timing, unroll: int = 1,
                   arch: str = "paper") -> list[dict]:
    """FEM, sampling, CPM and impedance stages of an MC step, each jitted on its own."""
    params, window, _, key = bench_inputs(h, arch=arch)
    params = fused.prepare_params(params, impl)
    config = step_config(impl, n, "mc", h, unroll, arch)
    cost = _flops(arch, h, n)
    mu = jnp.zeros((len(FEATURES),))
    sigma = 0.1 * jnp.ones((len(FEATURES),))
    samples = sample_features(mu, sigma, key, n)
    outputs = jnp.zeros((6, 8, n))

    def impedance(params, outputs):
        mean, std = fit_normal(outputs, axis=(0, 2))
        return mean, impedance_gains(std[:4], std[4:], params.sigma_max, params.k_s, params.d_s)

    stages = [
        ("fem", partial(step_module.feature_gaussian, config=config),
         (params, window), cost and cost.fem_flops),
        ("sampling", partial(sample_features, n_samples=n), (mu, sigma, key), None),
        ("cpm", partial(step_module.cpm_ensemble_physical, config=config),
         (params, samples), cost and cost.cpm_flops),
        ("impedance", impedance, (params, outputs), None),
    ]
    rows = []
    for name, fn, args, flops in stages:
        rounds, first = time_calls(jax.jit(fn), args, timing)
        rows.append(_row(impl, f"stage:{name}", "mc", h, n, rounds, first, flops,
                         unroll=unroll, arch=arch))
    return rows


def run_latency(impls: Sequence[str], hs: Sequence[int], ns: Sequence[int], *,
                timing: Timing, modes: Sequence[str] = ("mc", "sigma"),
                stages: bool = True, baselines: Sequence[str] = (), unroll: int = 1,
                archs: Sequence[str] = ("paper",),
                progress: Callable[[str], None] = lambda _: None) -> dict:
    """The latency document: steps for every (arch, impl, h, n, mode), stages at h=32 and
    the largest N <= 256, baselines (``jexo.bench.baseline``, the paper's deployment of the
    paper architecture) at the same h, N, and ratios. ``h`` applies to ``"paper"`` only."""
    impls = [fused.resolve_impl(i) if i == "auto" else i for i in impls]
    doc = report.new_document("latency", {
        "impls": list(impls), "archs": list(archs), "h": list(hs), "n": list(ns),
        "modes": list(modes), "repeats": timing.repeats, "rounds": timing.rounds,
        "baselines": list(baselines), "unroll": unroll})
    h_stage = 32 if 32 in hs else hs[0]
    for arch in archs:
        for h in (hs if arch == "paper" else [h_stage]):
            for n in ns:
                for impl in impls:
                    progress(f"step {arch} {impl} h={h} n={n}")
                    doc["results"].append(measure_step(impl, h, n, "mc", timing, unroll, arch))
                if baselines and arch == "paper":
                    from jexo.bench import baseline

                    for name in baselines:
                        progress(f"baseline {name} h={h} n={n}")
                        doc["results"].append(baseline.measure(name, h, n, timing))
            if "sigma" in modes:
                for impl in impls:
                    progress(f"step {arch} {impl} h={h} sigma")
                    doc["results"].append(
                        measure_step(impl, h, ns[0], "sigma", timing, unroll, arch))
    if stages:
        n_stage = max([n for n in ns if n <= 256] or [min(ns)])
        for arch in archs:
            for impl in impls:
                progress(f"stages {arch} {impl} h={h_stage} n={n_stage}")
                doc["results"].extend(
                    measure_stages(impl, h_stage, n_stage, timing, unroll, arch))
    report.add_ratios(doc, baselines)
    return report.finish(doc)
