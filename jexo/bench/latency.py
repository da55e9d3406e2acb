"""Single-step latency of the controller: per implementation, h, N, mode, and per stage.

Every timing is wall-clock per call after ``block_until_ready``, taken in ``rounds`` rounds of
``repeats`` calls each; rows report percentiles over all calls plus the best round's median
(``best_median_ms``), which a busy shared machine disturbs least. The first call of each
jitted function is timed apart as ``compile_s``. Random-weight controllers of the paper's
architecture (``init_controller_params``): speed does not depend on the weight values.
"""

from __future__ import annotations

import dataclasses
import importlib
import time
from collections.abc import Callable, Sequence
from functools import partial

import jax
import jax.numpy as jnp

from jexo.bench import report
from jexo.models import fused
from jexo.models.artefact import ControllerParams, init_controller_params
from jexo.models.cpm import CPMConfig
from jexo.models.fem import FEMConfig
from jexo.models.flops import model_cost
from jexo.names import CHANNELS, FEATURES, WINDOW_LENGTH
from jexo.propagate.command import neutral_command
from jexo.propagate.gaussian import fit_normal
from jexo.propagate.impedance import impedance_gains
from jexo.propagate.montecarlo import sample_features

# The module, not the function ``jexo.propagate`` re-exports under the same name.
step_module = importlib.import_module("jexo.propagate.step")
SIGMA_POINTS = 2 * len(FEATURES) + 1  # what "n" means for a sigma-point row


@dataclasses.dataclass(frozen=True)
class Timing:
    """How much to time: ``rounds`` x ``repeats`` calls after ``warmup`` untimed ones."""

    repeats: int = 200
    rounds: int = 5
    warmup: int = 10


QUICK = Timing(repeats=20, rounds=2, warmup=2)


def time_calls(fn: Callable, args: tuple, timing: Timing) -> tuple[list[list[float]], float]:
    """(seconds per call, per round), seconds of the first call (compile for a jitted fn)."""
    start = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - start
    for _ in range(timing.warmup):
        jax.block_until_ready(fn(*args))
    rounds = []
    for _ in range(timing.rounds):
        times = []
        for _ in range(timing.repeats):
            start = time.perf_counter()
            jax.block_until_ready(fn(*args))
            times.append(time.perf_counter() - start)
        rounds.append(times)
    return rounds, first


def bench_inputs(h: int, seed: int = 0) -> tuple[ControllerParams, jax.Array, object, jax.Array]:
    """Random controller (h LSTM units), a plausible window, the neutral command, a key."""
    key_params, key_window, key = jax.random.split(jax.random.PRNGKey(seed), 3)
    params = init_controller_params(key_params, FEMConfig(hidden=h), CPMConfig())
    window = 0.3 * jax.random.normal(key_window, (WINDOW_LENGTH, len(CHANNELS)))
    return params, window, neutral_command(), key


def step_config(impl: str, n: int, mode: str, h: int,
                unroll: int = 1) -> step_module.StepConfig:
    """The StepConfig for one benchmark row (``impl`` set where the config has the field)."""
    return step_module.StepConfig(mode=mode, n_samples=n, impl=impl,
                                  fem=FEMConfig(hidden=h, unroll=unroll))


def controller_step(impl: str, n: int, mode: str = "mc", h: int = 32,
                    unroll: int = 1) -> Callable:
    """``step(params, window, command, key)`` jitted with the ensemble implementation impl."""
    config = step_config(impl, n, mode, h, unroll)
    return jax.jit(partial(step_module.step, config=config))


def _row(impl: str, what: str, mode: str, h: int, n: int, rounds, first: float,
         flops: float | None = None, batch: int = 1, unroll: int = 1) -> dict:
    row = {"impl": impl, "what": what, "mode": mode, "h": h, "n": n, "batch": batch,
           "unroll": unroll,
           **report.summarize(rounds), "compile_s": first}
    if flops:
        row["gflops"] = flops / (row["median_ms"] * 1e-3) / 1e9
    return row


def measure_step(impl: str, h: int, n: int, mode: str, timing: Timing, unroll: int = 1) -> dict:
    """One full-step latency row."""
    params, window, command, key = bench_inputs(h)
    fn = controller_step(impl, n, mode, h, unroll)
    rounds, first = time_calls(fn, (params, window, command, key), timing)
    points = n if mode == "mc" else SIGMA_POINTS
    flops = model_cost(FEMConfig(hidden=h), CPMConfig(), n_samples=points).flops
    return _row(impl, "step", mode, h, points, rounds, first, flops, unroll=unroll)


def measure_stages(impl: str, h: int, n: int, timing: Timing, unroll: int = 1) -> list[dict]:
    """FEM, sampling, CPM and impedance stages of an MC step, each jitted on its own."""
    params, window, _, key = bench_inputs(h)
    config = step_config(impl, n, "mc", h, unroll)
    cost = model_cost(FEMConfig(hidden=h), CPMConfig(), n_samples=n)
    mu = jnp.zeros((len(FEATURES),))
    sigma = 0.1 * jnp.ones((len(FEATURES),))
    samples = sample_features(mu, sigma, key, n)
    outputs = jnp.zeros((6, 8, n))

    def impedance(params, outputs):
        mean, std = fit_normal(outputs, axis=(0, 2))
        return mean, impedance_gains(std[:4], std[4:], params.sigma_max, params.k_s, params.d_s)

    stages = [
        ("fem", partial(step_module.feature_gaussian, config=config),
         (params, window), cost.fem_flops),
        ("sampling", partial(sample_features, n_samples=n), (mu, sigma, key), None),
        ("cpm", partial(step_module.cpm_ensemble_physical, config=config),
         (params, samples), cost.cpm_flops),
        ("impedance", impedance, (params, outputs), None),
    ]
    rows = []
    for name, fn, args, flops in stages:
        rounds, first = time_calls(jax.jit(fn), args, timing)
        rows.append(_row(impl, f"stage:{name}", "mc", h, n, rounds, first, flops, unroll=unroll))
    return rows


def run_latency(impls: Sequence[str], hs: Sequence[int], ns: Sequence[int], *,
                timing: Timing, modes: Sequence[str] = ("mc", "sigma"),
                stages: bool = True, baselines: Sequence[str] = (), unroll: int = 1,
                progress: Callable[[str], None] = lambda _: None) -> dict:
    """The latency document: steps for every (impl, h, n, mode), stages at h=32 and the
    largest N <= 256, baselines (``jexo.bench.baseline``) at the same h, N, and ratios."""
    impls = [fused.resolve_impl(i) if i == "auto" else i for i in impls]
    doc = report.new_document("latency", {
        "impls": list(impls), "h": list(hs), "n": list(ns), "modes": list(modes),
        "repeats": timing.repeats, "rounds": timing.rounds, "baselines": list(baselines),
        "unroll": unroll})
    for h in hs:
        for n in ns:
            for impl in impls:
                progress(f"step {impl} h={h} n={n}")
                doc["results"].append(measure_step(impl, h, n, "mc", timing, unroll))
            if baselines:
                from jexo.bench import baseline

                for name in baselines:
                    progress(f"baseline {name} h={h} n={n}")
                    doc["results"].append(baseline.measure(name, h, n, timing))
        if "sigma" in modes:
            for impl in impls:
                progress(f"step {impl} h={h} sigma")
                doc["results"].append(measure_step(impl, h, ns[0], "sigma", timing, unroll))
    if stages:
        h_stage = 32 if 32 in hs else hs[0]
        n_stage = max([n for n in ns if n <= 256] or [min(ns)])
        for impl in impls:
            progress(f"stages {impl} h={h_stage} n={n_stage}")
            doc["results"].extend(measure_stages(impl, h_stage, n_stage, timing, unroll))
    report.add_ratios(doc, baselines)
    return report.finish(doc)

