"""CPU time per call of each C++ kernel, on one thread, for every code path this CPU runs.

    python benchmarks/kernel_cpu_time.py [--paths avx2,generic] [--json FILE]

Wall-clock latency on a shared machine measures the neighbours as much as the code; the CPU
time of a single-threaded call (``time.process_time``, kernel helpers and XLA's pool at one
thread) is what the kernel itself costs, and what a quiet 2-core machine divides by ~2.
Rows, for the bench controllers (``jexo.bench.inputs``: paper FEM h=32, 72 heads; default
conv FEM; 48 CPMs 12-128-64-32-16-1):

- ``fem``: the whole paper FEM (both bi-LSTM layers, dense, out) on one window, f32 dense
  kernel; ``fem_bf16_dense``: the same with the dense kernel stored in bf16 (``fast``'s);
- ``bilstm1``, ``bilstm2``: one bi-LSTM layer of 72 heads (inputs 15 and 64);
  ``recurrence``: layer 1 with a one-channel input (the recurrence alone);
- ``dense``: the 72 dense layers (1920 -> 64 -> 1) alone;
- ``cpm_256``, ``cpm_25``: the 48 CPMs on 256 Monte-Carlo rows / 25 sigma points;
- ``cpm_256_fast``: the same through ``fast``'s MLP (bf16 where the path has it);
- ``conv_fem``: the default design's conv FEM on one window.

Each path runs in a process of its own (one library per path, the helpers' thread count is
fixed at load). Best of 5 rounds of 20 calls. GFLOP/s per core where the FLOPs are known.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

FLOPS = {"fem": 176e6, "fem_bf16_dense": 176e6, "bilstm2": 2 * 144 * 30 * (64 + 32) * 128,
         "bilstm1": 2 * 144 * 30 * (15 + 32) * 128, "recurrence": 2 * 144 * 30 * 33 * 128,
         "dense": 2 * 72 * (1920 * 64 + 64), "cpm_256": 2 * 48 * 256 * 12304,
         "cpm_25": 2 * 48 * 25 * 12304, "cpm_256_fast": 2 * 48 * 256 * 12304}


def measure(path: str) -> dict:
    """All rows for one path, in this process (call with the thread limits already set)."""
    import time

    import jax
    import jax.numpy as jnp
    import numpy as np

    from jexo.bench.inputs import bench_inputs, fem_config
    from jexo.models import cpu_kernels, fused

    def cost(fn, *args, calls=20, rounds=5):
        jax.block_until_ready(fn(*args))
        best = float("inf")
        for _ in range(rounds):
            start = time.process_time()
            for _ in range(calls):
                jax.block_until_ready(fn(*args))
            best = min(best, (time.process_time() - start) / calls)
        return best * 1e3

    params, window, _, key = bench_inputs(32, arch="paper")
    fem = jax.tree_util.tree_map(fused._merge_heads, params.fem)
    fem_call = jax.jit(lambda x, p: cpu_kernels.fem(x, p["lstm1"], p["lstm2"], p["dense"],
                                                    p["out"], path=path))
    bf16 = {**fem, "dense": {**fem["dense"], "w": fem["dense"]["w"].astype(jnp.bfloat16)}}
    rows = jax.random.normal(key, (1, 256, 12))
    layers = fused._cpm_layers(params.cpm)
    mlp = jax.jit(lambda r, ls: cpu_kernels.mlp(r, ls, path=path))
    mlp_fast = jax.jit(lambda r, ls: cpu_kernels.mlp_bf16(r, ls, path=path))
    bilstm = jax.jit(lambda x, a, r, b: cpu_kernels.bilstm(x, a, r, b, path=path))
    rng = np.random.default_rng(0)

    def layer(inputs):
        w_in = jnp.asarray(rng.normal(0, 0.2, (72, 2, inputs, 128)), jnp.float32)
        w_rec = jnp.asarray(rng.normal(0, 0.2, (72, 2, 32, 128)), jnp.float32)
        x = jnp.asarray(rng.normal(0, 1, (72, 30, inputs)), jnp.float32)
        return cost(bilstm, x, w_in, w_rec, jnp.zeros((72, 2, 128)))

    dense = [(fem["dense"]["w"], fem["dense"]["b"]), (fem["out"]["w"], fem["out"]["b"])]
    conv_params, conv_window, _, _ = bench_inputs(32, arch="default")
    dilations = fem_config("default").conv_dilations
    conv = jax.jit(lambda x, p: cpu_kernels.conv_fem(x, p, dilations, path=path))
    ms = {
        "fem": cost(fem_call, window[None], fem),
        "fem_bf16_dense": cost(fem_call, window[None], bf16),
        "bilstm1": layer(15), "bilstm2": layer(64), "recurrence": layer(1),
        "dense": cost(mlp, jax.random.normal(key, (72, 1, 1920)), dense),
        "cpm_256": cost(mlp, rows, layers), "cpm_25": cost(mlp, rows[:, :25], layers),
        "cpm_256_fast": cost(mlp_fast, rows, layers),
        "conv_fem": cost(conv, conv_window[None], conv_params.fem),
    }
    return {"path": path, "fast_is_bf16": cpu_kernels.fast_is_bf16(path),
            "rows": [{"what": k, "cpu_ms": round(v, 4),
                      "gflops_per_core": round(FLOPS[k] / v / 1e6, 1) if k in FLOPS else None}
                     for k, v in ms.items()]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--paths", default=None, help="comma list (default: all this CPU runs)")
    parser.add_argument("--json", default=None)
    parser.add_argument("--one", default=None, help=argparse.SUPPRESS)  # the child process
    args = parser.parse_args(argv)
    if args.one:
        print(json.dumps(measure(args.one)))
        return 0
    from jexo.bench import report
    from jexo.models import cpu_kernels

    paths = args.paths.split(",") if args.paths else list(cpu_kernels.runnable_paths())
    env = {**os.environ, "JEXO_KERNEL_THREADS": "1",
           "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"}
    doc = report.new_document("kernel_cpu_time", {"paths": paths, "calls": 20, "rounds": 5})
    for path in paths:
        out = subprocess.run([sys.executable, __file__, "--one", path], env=env, check=True,
                             capture_output=True, text=True).stdout
        result = json.loads(out.strip().splitlines()[-1])
        doc["results"].append(result)
        print(f"{path} (fast in bf16: {result['fast_is_bf16']})")
        for row in result["rows"]:
            rate = f"  {row['gflops_per_core']:6.1f} GFLOP/s/core" \
                if row["gflops_per_core"] else ""
            print(f"  {row['what']:>16} {row['cpu_ms']:9.3f} ms{rate}")
    report.finish(doc)
    print(f"load {doc['machine']['load_before']} -> {doc['machine']['load_after']}")
    if args.json:
        report.write_json(doc, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
