"""Closed-loop simulation throughput: simulated seconds per wall second vs batch size.

Every condition is one X2 + wearer in MJX with the full controller in the loop (random-weight
ensembles of --arch unless --model is given; paper: 6 members, 72 FEM bi-LSTMs of 32 units,
48 CPMs, N = 256 Monte-Carlo samples) stepping every 7 ticks of 3 ms (21 ms, ~48 Hz; the
paper's ~50 Hz), impedance at 333 Hz, physics at 1 kHz. The batch is sharded over all
visible devices. Goal (issue 9): >= 2000 simulated s per wall s on one H100.

    python benchmarks/sim_throughput.py --json sim_throughput.json \
        [--batches 256,1024,4096,8192] [--duration 2] [--impl jax,warp] [--model RUN_DIR]

Prints a table; writes JSON (device, versions, one record per impl and batch).
"""

from __future__ import annotations

import argparse
import functools
import json
import platform
import time

import numpy as np

DISTINCT = 256  # conditions built per batch, tiled to its size


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", default="256,1024,4096")
    parser.add_argument("--duration", type=float, default=2.0, help="simulated s per loop")
    parser.add_argument("--impl", default="jax", help="comma list of MJX backends")
    parser.add_argument("--controller-impl", default="auto",
                        help="ensemble impl of the controller (jexo.models.fused.IMPLS)")
    parser.add_argument("--samples", type=int, default=256, help="MC samples per step")
    parser.add_argument("--ticks-per-update", type=int, default=7)
    parser.add_argument("--model", default=None, help="artefact run dir (default: random)")
    parser.add_argument("--arch", default="paper", choices=("paper", "default"),
                        help="architecture of the random controller (jexo.bench.inputs)")
    parser.add_argument("--terrain-contacts", choices=("auto", "all"), default="auto",
                        help="auto: level batches run without the terrain's contact pairs "
                        "(what sweeps do); all: keep them (the A/B)")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--json", required=True, help="output JSON path")
    args = parser.parse_args(argv)

    import jax

    from jexo.models.artefact import ArtefactMeta, init_controller_params, load_artefact
    from jexo.propagate.controller import step_config
    from jexo.propagate.step import step
    from jexo.sim.batch import batch_rollout, device_mesh
    from jexo.sim.plan import stack_conditions
    from jexo.sim.sweep import conditions, design, parse_spec
    from jexo.sim.types import RolloutConfig, window_for
    from jexo.sim.x2_model import put_model

    if args.model:
        params, meta = load_artefact(args.model)
    else:
        from jexo.bench.inputs import fem_config

        meta = ArtefactMeta(fem=fem_config(args.arch))
        params = init_controller_params(jax.random.key(0), meta.fem, meta.cpm, meta.members)
    from jexo.models import fused

    params = fused.prepare_params(params, args.controller_impl)
    controller = functools.partial(step, config=step_config(
        meta, n_samples=args.samples, impl=args.controller_impl))
    mesh = device_mesh()
    devices = jax.devices()
    records = []

    def write() -> None:  # after every record: a run stopped by its guard keeps what finished
        from jexo.bench.report import kernel_info, machine_info, source_commit

        out = {"device": [d.device_kind for d in devices], "platform": devices[0].platform,
               "machine": machine_info(), "kernels": kernel_info(), "source": source_commit(),
               "jax": jax.__version__, "python": platform.python_version(),
               "duration_s": args.duration, "ticks_per_update": args.ticks_per_update,
               "n_samples": args.samples, "controller_impl": args.controller_impl,
               "arch": "artefact" if args.model else args.arch,
               "members": meta.members, "fem_hidden": meta.fem.hidden,
               "terrain_contacts": args.terrain_contacts,
               "records": records}
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    print(f"{len(devices)} x {devices[0].device_kind}; duration {args.duration} s; "
          f"controller every {args.ticks_per_update} ticks; N={args.samples}")
    print(f"{'impl':>5} {'batch':>6} {'compile_s':>9} {'wall_s':>8} {'sim_s/wall_s':>12}")
    for impl in args.impl.split(","):
        try:
            model = put_model(impl)
        except Exception as err:  # noqa: BLE001 - report a backend that does not install
            records.append({"impl": impl, "error": f"{type(err).__name__}: {err}"})
            print(f"{impl:>5} unavailable: {err}")
            continue
        config = RolloutConfig(duration_s=args.duration, impl=impl, record=False,
                               ticks_per_update=args.ticks_per_update, window=window_for(meta))
        for batch in (int(b) for b in args.batches.split(",")):
            # At most DISTINCT conditions built on the host (each takes tens of ms: 4096 of
            # them outlast a device call), repeated to the batch: speed does not depend on
            # which conditions run, every row still computes its own loop.
            distinct = min(batch, DISTINCT)
            spec = parse_spec(f"clearance=0.06:0.16;step_length=0.2:0.34;k_scale=0.5:1.0;"
                              f"subjects=4;random={distinct};duration={args.duration}")
            conds = stack_conditions(conditions(design(spec), spec, config))
            conds = jax.tree.map(lambda x, b=batch: np.resize(x, (b, *x.shape[1:])), conds)
            run = functools.partial(batch_rollout, model, params, conds,
                                    step_fn=controller, config=config, mesh=mesh,
                                    prune_level=args.terrain_contacts == "auto")
            try:
                start = time.perf_counter()
                jax.block_until_ready(run())
                first = time.perf_counter() - start
                walls = []
                for _ in range(args.repeats):
                    start = time.perf_counter()
                    result = jax.block_until_ready(run())
                    walls.append(time.perf_counter() - start)
            except Exception as err:  # noqa: BLE001 - e.g. out of memory at a large batch
                records.append({"impl": impl, "batch": batch,
                                "error": f"{type(err).__name__}: {err}"[:500]})
                print(f"{impl:>5} {batch:>6} failed: {type(err).__name__}")
                continue
            wall = float(np.median(walls))
            fell = float(np.mean(np.asarray(result.acc.fell)))
            rate = batch * args.duration / wall
            records.append({"impl": impl, "batch": batch, "compile_and_first_s": first,
                            "wall_s": wall, "sim_s_per_wall_s": rate,
                            "controller_steps_per_s": batch * config.updates / wall,
                            "physics_steps_per_s": batch * args.duration / 1e-3 / wall,
                            "fell_share": fell})
            print(f"{impl:>5} {batch:>6} {first:9.1f} {wall:8.2f} {rate:12.0f}", flush=True)
            write()
    write()
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
