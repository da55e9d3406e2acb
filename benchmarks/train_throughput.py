"""Training throughput of the FEM ensemble: jexo's designs and trainers vs the paper's Keras way.

    python benchmarks/train_throughput.py [--h 8 32] [--batch 256] [--quick] [--json FILE]

Unit: training windows per second THROUGH ALL NETS of the ensemble (one optimiser step on a
batch of B windows per net counts B): for the paper's design 72 nets (6 members x 12
features), for the default design 6 nets (one per member, 12 outputs each); also per core.
Rows, all in this one run on this machine:

- ``keras``: the paper's way, the 72 bi-LSTM models (``jexo.bench.baseline.build_fem``, plus
  the paper's GaussianNoise) trained one after another with tf-keras ``train_on_batch``
  (Adam, MSE). The 72 models are the same model 72 times, so the time of one model's step
  is measured (on 3 distinct models) and the 72 run one after another: windows/s = B / (72 t).
- ``jexo-vmap``: the paper's design, ``vmap(vmap(per-net step))`` (the trainer before
  issue 17).
- ``jexo-batched``: the paper's design, all 72 nets in the batched layout of
  ``jexo.models.fem_batched`` (what ``jexo train --config paper`` uses now).
- ``jexo-conv``: the default design (``preset("default").fem``).

Each jexo row times the full jitted ``update`` of ``jexo.train.ensemble_trainer`` (forward,
backward, Adam, early-stopping masks) on a fixed batch. Median and max of the step time (a
p99 only from P99_MIN_STEPS timed steps on: a handful of steps has no 99th percentile),
machine, versions and 1-minute load average before and after go into the table / JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from functools import partial

import numpy as np

CORES = len(os.sched_getaffinity(0))
P99_MIN_STEPS = 100  # fewer timed steps than this: no p99 (it would be the max in disguise)


def _time(fn, steps: int, warmup: int = 1) -> tuple[list[float], float]:
    start = time.perf_counter()
    for _ in range(warmup):
        fn()
    compile_s = time.perf_counter() - start
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return times, compile_s


def jexo_row(design: str, h: int, batch: int, steps: int) -> dict:
    import jax
    import jax.numpy as jnp
    import optax

    from jexo.models.ensemble import fem_ensemble_init
    from jexo.models.fem import FEMConfig, fem_apply
    from jexo.models.fem_batched import fem_members_apply_noisy
    from jexo.models.fem_conv import conv_fem_apply
    from jexo.names import CHANNELS, FEATURES, WINDOW_LENGTH
    from jexo.train.config import preset
    from jexo.train.ensemble_trainer import make_ensemble_trainer

    members, features = 6, len(FEATURES)
    if design == "conv":
        cfg = preset("default").fem
        trainer = make_ensemble_trainer(partial(conv_fem_apply, cfg=cfg), optax.adam(1e-3),
                                        patience=3, multi_output=True, targets=features)
        nets = members
    else:
        cfg = FEMConfig(hidden=h)
        members_apply = None if design == "vmap" else partial(
            fem_members_apply_noisy, noise_std=cfg.noise_std, unroll=cfg.unroll)
        trainer = make_ensemble_trainer(partial(fem_apply, cfg=cfg), optax.adam(1e-3),
                                        patience=3, members_apply=members_apply)
        nets = members * features
    state = trainer.init(fem_ensemble_init(jax.random.key(0), cfg, members, features))
    k = jax.random.split(jax.random.key(1), 3)
    x = jax.random.normal(k[0], (members, batch, WINDOW_LENGTH, len(CHANNELS)))
    y = jnp.tanh(jax.random.normal(k[1], (members, batch, features)))
    w = jnp.ones((members, batch))
    holder = {"state": state}

    def one():
        holder["state"], loss = trainer.update(holder["state"], x, y, w, k[2])
        loss.block_until_ready()

    times, compile_s = _time(one, steps)
    return _row(f"jexo-{design}", "conv" if design == "conv" else "bilstm", h if design != "conv"
                else None, nets, batch, times, compile_s, windows_per_step=batch)


def keras_row(h: int, batch: int, steps: int, models: int = 3) -> dict:
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    import tensorflow as tf

    from jexo.bench.baseline import _keras, build_fem
    from jexo.names import CHANNELS, WINDOW_LENGTH

    keras = _keras()
    rng = np.random.default_rng(0)
    x = rng.normal(size=(batch, WINDOW_LENGTH, len(CHANNELS))).astype(np.float32)
    y = np.tanh(rng.normal(size=(batch, 1))).astype(np.float32)
    per_model, compile_s = [], 0.0
    for m in range(models):
        tf.random.set_seed(m)
        model = build_fem(h, 64, batch_size=None, noise_std=0.01)
        model.compile(optimizer=keras.optimizers.Adam(1e-3), loss="mse")
        times, c = _time(lambda model=model: model.train_on_batch(x, y), steps)
        per_model += times
        compile_s += c
    # the 72 nets trained one after another: 72 model steps per batch through all nets
    return _row("keras", "bilstm", h, 72, batch, [72 * t for t in per_model], compile_s,
                windows_per_step=batch)


def _row(impl, design, h, nets, batch, step_times, compile_s, windows_per_step) -> dict:
    t = np.asarray(step_times)
    median = float(np.median(t))
    return {"impl": impl, "design": design, "h": h, "nets": nets, "batch": batch,
            "median_step_ms": median * 1e3, "max_step_ms": float(t.max()) * 1e3,
            "p99_step_ms": float(np.percentile(t, 99)) * 1e3 if len(t) >= P99_MIN_STEPS
            else None,
            "steps": len(t), "compile_s": round(compile_s, 2),
            "windows_per_s": windows_per_step / median,
            "windows_per_s_per_core": windows_per_step / median / CORES}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--h", type=int, nargs="+", default=[8, 32])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--steps", type=int, default=5, help="timed steps per row")
    parser.add_argument("--impls", nargs="+",
                        default=["keras", "jexo-vmap", "jexo-batched", "jexo-conv"])
    parser.add_argument("--quick", action="store_true", help="h=8 only, 2 steps")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    if args.quick:
        args.h, args.steps = [8], 2

    from jexo.bench import report

    doc = report.new_document("train_throughput", {"h": args.h, "batch": args.batch,
                                                   "steps": args.steps, "impls": args.impls})
    rows = doc["results"]
    for impl in args.impls:
        for h in ([None] if impl == "jexo-conv" else args.h):
            try:
                if impl == "keras":
                    row = keras_row(h, args.batch, args.steps)
                else:
                    row = jexo_row(impl.removeprefix("jexo-"), h or 32, args.batch, args.steps)
            except ImportError as err:
                print(f"skipping {impl}: {err} (pip install '.[baseline]')", file=sys.stderr)
                continue
            rows.append(row)
            print(f"{row['impl']:>13} {row['design']:>6} h={row['h']!s:>4} nets={row['nets']:>2} "
                  f"B={row['batch']}: step median {row['median_step_ms']:9.1f} ms, max "
                  f"{row['max_step_ms']:9.1f} ms ({row['steps']} steps) -> "
                  f"{row['windows_per_s']:8.1f} windows/s "
                  f"({row['windows_per_s_per_core']:.1f} per core)  load "
                  f"{report.load_average()}", flush=True)
    keras = {r["h"]: r for r in rows if r["impl"] == "keras"}
    for r in rows:
        base = keras.get(r["h"]) or keras.get(32)
        if r["impl"] != "keras" and base is not None:
            doc["ratios"].append({"impl": r["impl"], "h": r["h"], "keras_h": base["h"],
                                  "speedup_vs_keras": r["windows_per_s"] / base["windows_per_s"]})
    report.finish(doc)
    print(f"\nmachine: {doc['machine']['cpu']}, {doc['machine']['cores']} cores, load "
          f"{doc['machine']['load_before']} -> {doc['machine']['load_after']}")
    for r in doc["ratios"]:
        print(f"{r['impl']:>13} h={r['h']!s:>4}: {r['speedup_vs_keras']:6.2f} x keras "
              f"(h={r['keras_h']})")
    if args.json:
        report.write_json(doc, args.json)
    else:
        print(json.dumps(doc["versions"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
