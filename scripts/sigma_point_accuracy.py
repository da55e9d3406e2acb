"""Sigma-point vs Monte-Carlo propagation accuracy, against a large Monte-Carlo reference.

For W windows, the FEM ensemble gives (mu_f, sigma_f); each mode propagates that Gaussian
through the CPM ensemble; errors are measured against Monte-Carlo with N = 10^4 samples x R
independent keys (pooled, N_ref = R x 10^4). Errors per output, in units of the reference
std: mean error |mu - mu_ref| / sigma_ref and std error |sigma - sigma_ref| / sigma_ref, as
RMS over windows, outputs and (for MC) keys. ``--sigma-scale`` widens sigma_f as a stress
test of the nonlinearity. Prints a Markdown table; ``--json FILE`` writes the rows.

    python scripts/sigma_point_accuracy.py [--model RUN_DIR] [--windows 8] [--json out.json]

Without ``--model`` a random controller (paper counts: 6 members, 12 features, 8 outputs,
default head sizes) is used.
"""

from __future__ import annotations

import argparse
import json
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jexo.models import init_controller_params, load_artefact
from jexo.propagate.gaussian import combine_members
from jexo.propagate.montecarlo import propagate_monte_carlo, sample_features
from jexo.propagate.step import StepConfig, cpm_ensemble_physical, feature_gaussian
from jexo.propagate.unscented import UnscentedConfig, propagate_unscented

REF_CHUNK = 10_000


def reference(ensemble, mu_f, sigma_f, key, chunks):
    """Pooled MC over ``chunks`` x 10^4 samples: per-member mean/var per chunk, combined."""
    means, variances = [], []
    for k in jax.random.split(key, chunks):
        out = ensemble(sample_features(mu_f, sigma_f, k, REF_CHUNK))  # (M, 8, N)
        means.append(out.mean(-1))
        variances.append(out.var(-1))
    m, v = jnp.stack(means, 1), jnp.stack(variances, 1)  # (M, R, 8)
    per_member_mean, per_member_var = m.mean(1), v.mean(1) + m.var(1)
    return combine_members(per_member_mean, per_member_var, axis=0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", help="artefact run directory (default: random controller)")
    parser.add_argument("--windows", type=int, default=8)
    parser.add_argument("--keys", type=int, default=16, help="MC repeats per window and N")
    parser.add_argument("--ref-chunks", type=int, default=10, help="R: reference = R x 10^4")
    parser.add_argument("--sigma-scale", type=float, nargs="+", default=[1.0, 3.0])
    parser.add_argument("--n", type=int, nargs="+", default=[16, 32, 64, 256, 1024])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="write the rows here")
    args = parser.parse_args()

    if args.model:
        params, meta = load_artefact(args.model)
        source = args.model
    else:
        params = init_controller_params(jax.random.key(args.seed))
        source = "random weights (init_controller_params, paper counts)"
    config = StepConfig()
    ensemble = jax.jit(partial(cpm_ensemble_physical, params, config=config))
    rng = np.random.default_rng(args.seed)
    windows = rng.normal(0.0, 1.0, (args.windows, 30, 15)).astype(np.float32)
    windows = windows * np.asarray(params.channel_norm.std) + np.asarray(params.channel_norm.mean)
    gaussian = jax.jit(partial(feature_gaussian, params, config=config))
    mc = {n: jax.jit(partial(propagate_monte_carlo, ensemble, n_samples=n)) for n in args.n}
    modes = {"sigma, kappa = 0 (cubature, default)": UnscentedConfig(),
             "sigma, kappa = 3 - n": UnscentedConfig(kappa=-9.0)}
    sp = {name: jax.jit(partial(propagate_unscented, ensemble, config=c))
          for name, c in modes.items()}

    rows = []
    for scale in args.sigma_scale:
        errors = {}  # row name -> (list of mean errors, list of std errors)
        key = jax.random.key(args.seed + 1)
        for window in windows:
            mu_f, sigma_f = gaussian(jnp.asarray(window))
            sigma_f = sigma_f * scale
            key, k_ref, k_mc = jax.random.split(key, 3)
            ref_mean, ref_std = reference(ensemble, mu_f, sigma_f, k_ref, args.ref_chunks)

            def record(name, mean, std, ref_mean=ref_mean, ref_std=ref_std, errors=errors):
                e = errors.setdefault(name, ([], []))
                e[0].append(np.asarray(jnp.abs(mean - ref_mean) / ref_std))
                e[1].append(np.asarray(jnp.abs(std - ref_std) / ref_std))

            for n, fn in mc.items():
                for k in jax.random.split(k_mc, args.keys):
                    record(f"MC, N = {n}", *fn(mu_f, sigma_f, k))
            for name, fn in sp.items():
                record(name, *fn(mu_f, sigma_f))
        for name, (mean_err, std_err) in errors.items():
            points = 25 if name.startswith("sigma") else int(name.split("= ")[1])
            rows.append({"sigma_scale": scale, "mode": name, "points": points,
                         "mean_err_rms": float(np.sqrt(np.mean(np.square(mean_err)))),
                         "std_err_rms": float(np.sqrt(np.mean(np.square(std_err))))})

    timing = {}
    mu_f, sigma_f = gaussian(jnp.asarray(windows[0]))
    for name, fn in [("MC, N = 256", partial(mc.get(256, mc[args.n[-1]]),
                                             key=jax.random.key(0))), *sp.items()]:
        jax.block_until_ready(fn(mu_f, sigma_f))
        start = time.perf_counter()
        for _ in range(20):
            jax.block_until_ready(fn(mu_f, sigma_f))
        timing[name] = (time.perf_counter() - start) / 20 * 1e3

    print(f"Model: {source}; {args.windows} windows; reference MC N = "
          f"{args.ref_chunks} x 10^4; MC rows RMS over {args.keys} keys per window; "
          f"{jax.devices()[0].platform}, jax {jax.__version__}\n")
    print("| sigma_f scale | mode | CPM points | mean error (% of sigma) | std error (%) |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['sigma_scale']:g} | {r['mode']} | {r['points']} | "
              f"{100 * r['mean_err_rms']:.2f} | {100 * r['std_err_rms']:.2f} |")
    print("\nPropagation time per call (CPM ensemble only):",
          ", ".join(f"{k}: {v:.2f} ms" for k, v in timing.items()))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"source": source, "rows": rows, "timing_ms": timing}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
