"""Accuracy of each ensemble impl against a float64 evaluation of the same controller.

The reference is ``impl="reference"`` (vmap of the single-net heads) run with float64
params and inputs (``jax.enable_x64``). Monte-Carlo rows feed the very same
standard-normal draws to both sides (the float64 sampler would draw other numbers), so the
error is the impl's arithmetic alone, not sampling noise; sigma-point rows run ``step``
itself on both sides. Reported per quantity: max |impl - float64| over the windows, in
physical units (theta_d rad, dtheta_d rad/s, K Nm/rad, D Nm s/rad; mu_f, sigma_f the
features' units), beside the quantity's own scale (max |float64 value|).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jexo.bench import report
from jexo.bench.inputs import bench_inputs, fem_config
from jexo.models import fused
from jexo.models.cpm import CPMConfig
from jexo.names import FEATURES
from jexo.propagate.gaussian import fit_normal
from jexo.propagate.impedance import impedance_gains
from jexo.propagate.step import (
    StepConfig,
    command_belief_ahead,
    cpm_ensemble_physical,
    feature_belief,
    step,
)
from jexo.propagate.terrain import moments, sample_components

QUANTITIES = ("mu_f", "sigma_f", "theta_d", "dtheta_d", "K", "D")


def mc_step_from_draws(params, window, command, eps, config: StepConfig) -> dict:
    """``step`` in "mc" mode with the standard-normal draws ``eps`` (N, 12) given.

    The same composition as :func:`jexo.propagate.step.step` (FEM belief, look-ahead and
    command, samples mu_k + sigma_k eps of the belief's components through the CPMs, pooled
    fit, impedance law).
    """
    belief = command_belief_ahead(feature_belief(params, window, config), command, config)
    component = sample_components(belief.weights, eps.shape[0])
    outputs = cpm_ensemble_physical(
        params, belief.means[component] + belief.sigmas[component] * eps, config)
    mu_f, sigma_f = moments(belief)
    mean, std = fit_normal(outputs, axis=(0, 2))
    joints = params.k_s.shape[-1]
    k, d = impedance_gains(std[:joints], std[joints:], params.sigma_max, params.k_s,
                           params.d_s)
    return {"mu_f": mu_f, "sigma_f": sigma_f, "theta_d": mean[:joints],
            "dtheta_d": mean[joints:], "K": k, "D": d}


def _sigma_step(params, window, command, eps, config: StepConfig) -> dict:
    del eps
    return step(params, window, command, jax.random.key(0), config=config)._asdict()


def _x64():
    """float64 on for a block (``jax.enable_x64`` in new jax, ``jax.experimental`` before)."""
    if hasattr(jax, "enable_x64"):
        return jax.enable_x64(True)
    from jax.experimental import enable_x64

    return enable_x64()


def _evaluate(fn: Callable, params, windows, command, eps, config, float64: bool) -> dict:
    def run():
        cast = (lambda a: jnp.asarray(a, jnp.float64)) if float64 else jnp.asarray
        p = jax.tree_util.tree_map(cast, params) if float64 else params
        f = jax.jit(partial(fn, config=config))
        outs = [f(p, cast(w), jax.tree_util.tree_map(cast, command), cast(eps)) for w in windows]
        return {q: np.stack([np.asarray(o[q], np.float64) for o in outs]) for q in QUANTITIES}

    if not float64:
        return run()
    with _x64():
        return run()


def measure_accuracy(impls: Sequence[str], archs: Sequence[str] = ("paper",), *,
                     n: int = 256, windows: int = 4, h: int = 32, seed: int = 0,
                     progress: Callable[[str], None] = lambda _: None) -> dict:
    """The accuracy document: one row per (arch, impl, mode) with max abs errors."""
    doc = report.new_document("accuracy", {"impls": list(impls), "archs": list(archs),
                                           "n": n, "windows": windows, "h": h})
    for arch in archs:
        params, window, command, key = bench_inputs(h, seed, arch)
        rng = np.random.default_rng(seed)
        wins = [np.asarray(window) + rng.normal(0, 0.3, window.shape).astype(np.float32)
                for _ in range(windows)]
        eps = np.asarray(jax.random.normal(key, (n, len(FEATURES))))
        for mode, fn in (("mc", mc_step_from_draws), ("sigma", _sigma_step)):
            progress(f"float64 reference {arch} {mode}")
            ref_cfg = StepConfig(mode=mode, n_samples=n, impl="reference",
                                 fem=fem_config(arch, h), cpm=CPMConfig())
            want = _evaluate(fn, params, wins, command, eps, ref_cfg, float64=True)
            for impl in impls:
                progress(f"{impl} {arch} {mode}")
                cfg = StepConfig(mode=mode, n_samples=n, impl=impl, fem=fem_config(arch, h))
                got = _evaluate(fn, fused.prepare_params(params, impl), wins, command, eps,
                                cfg, float64=False)
                row = {"impl": impl, "arch": arch, "mode": mode, "n": n, "windows": windows}
                for q in QUANTITIES:
                    row[f"{q}_max_abs_err"] = float(np.max(np.abs(got[q] - want[q])))
                    row[f"{q}_scale"] = float(np.max(np.abs(want[q])))
                doc["results"].append(row)
    return report.finish(doc)


def format_accuracy(doc: dict) -> str:
    """The accuracy document as an aligned table (errors, then each quantity's scale)."""
    cols = ("impl", "arch", "mode") + QUANTITIES
    lines = [f"jexo bench accuracy {doc['created']}: max |impl - float64| over "
             f"{doc['config']['windows']} windows, N={doc['config']['n']} "
             "(physical units; scale = max |float64 value|)",
             " ".join(f"{c:>10}" for c in cols)]
    for row in doc["results"]:
        cells = [f"{row[c]:>10}" for c in cols[:3]]
        cells += [f"{row[f'{q}_max_abs_err']:>10.2e}" for q in QUANTITIES]
        lines.append(" ".join(cells))
        scale = [f"{'':>10}"] * 2 + [f"{'scale':>10}"]
        lines.append(" ".join(scale + [f"{row[f'{q}_scale']:>10.3g}" for q in QUANTITIES]))
    return "\n".join(lines)
