"""``jexo demo``: the paper's whole study end to end on virtual subjects."""

from __future__ import annotations

HELP = "run the whole study end to end: cohort, training, evaluation, closed loop, report"


def add_arguments(parser) -> None:
    parser.add_argument("--out", default="demo_out", help="output directory (default demo_out)")
    parser.add_argument("--quick", action="store_true",
                        help="smaller everything, same pipeline (about 2 minutes on 2 cores)")
    parser.add_argument("--paper-size", action="store_true",
                        help="train the paper-size ensembles (meant for a GPU)")
    parser.add_argument("--rerun", action="store_true",
                        help="run every stage again instead of reusing finished ones")
    parser.add_argument("--force", action="store_true",
                        help="write into --out even if it is not a jexo demo directory")


def run(args) -> int:
    import dataclasses
    import time

    import jax

    from jexo.demo.run import DemoConfig, run_demo

    config = DemoConfig.quick() if args.quick else DemoConfig()
    if args.paper_size or (jax.default_backend() == "gpu" and not args.quick):
        config = dataclasses.replace(config, train_preset="paper")
    started = time.perf_counter()
    result = run_demo(args.out, config, force=args.force, rerun=args.rerun)
    print(f"demo finished in {time.perf_counter() - started:.0f} s; report: {result['report']}")
    return 0
