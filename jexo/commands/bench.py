"""``jexo bench latency|throughput|accuracy``: time the controller (or check its numbers
against float64), print a table, write JSON."""

from __future__ import annotations

import argparse

HELP = ("benchmark the controller step (latency vs h and N, stages, batched throughput, "
        "accuracy of each impl against float64)")


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("what", choices=("latency", "throughput", "accuracy"),
                        help="what to measure")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON here")
    parser.add_argument("--quick", action="store_true",
                        help="few repeats, h=32 and N=32,256 only (smoke test)")
    parser.add_argument("--impl", default="kernel,xla,reference",
                        help="comma list of ensemble impls: kernel, fast (bf16 where the CPU "
                        "has a bf16 instruction), "
                        "xla, pallas (GPU), reference, auto (default: %(default)s; kernel and "
                        "fast are skipped on a CPU where the C++ kernels cannot build; their "
                        "code path is the best this CPU runs, printed in the header: "
                        "JEXO_KERNEL_PATH=amx|avx512_bf16|avx512|avx2|generic|neon forces one)")
    parser.add_argument("--arch", default="paper",
                        help="comma list of controller architectures: paper (72 bi-LSTM FEM "
                        "heads), default (the default preset's conv FEM) (default: %(default)s)")
    parser.add_argument("--h", type=_ints, default=None,
                        help="LSTM units to measure (default 16,32,64)")
    parser.add_argument("--n", type=_ints, default=None,
                        help="Monte-Carlo sample counts (default 32,256,1024)")
    parser.add_argument("--batches", type=_ints, default=None,
                        help="throughput batch sizes (default 1,64,1024,4096; CPU 1,16,64,256)")
    parser.add_argument("--baselines", default="auto",
                        help="paper-deployment replicas to run side by side: 'auto' (those "
                        "installed), 'none', or a comma list of tflite, onnxruntime")
    parser.add_argument("--unroll", type=int, default=1,
                        help="lax.scan unroll of the LSTM recurrence (xla/reference impls)")
    parser.add_argument("--repeats", type=int, default=None, help="timed calls per round")
    parser.add_argument("--rounds", type=int, default=None, help="rounds of timed calls")


def _impls(text: str) -> list[str]:
    from jexo.errors import ConfigError
    from jexo.models import cpu_kernels, fused

    impls = [i for i in text.split(",") if i]
    bad = [i for i in impls if i not in fused.IMPLS]
    if bad:
        raise ConfigError(f"--impl: unknown {bad}; known: {', '.join(fused.IMPLS)}")
    import jax

    if not cpu_kernels.kernels_available():  # "fast" needs them on a CPU backend only
        needing = {"kernel", "fast"} if jax.default_backend() == "cpu" else {"kernel"}
        for name in sorted(set(impls) & needing):
            print(f"bench: the C++ CPU kernels are unavailable here (no compiler?); "
                  f"skipping {name!r}")
            impls.remove(name)
    return impls


def _archs(text: str) -> list[str]:
    from jexo.bench.inputs import ARCHS
    from jexo.errors import ConfigError

    archs = [a for a in text.split(",") if a]
    bad = [a for a in archs if a not in ARCHS]
    if bad or not archs:
        raise ConfigError(f"--arch: unknown {bad or text!r}; known: {', '.join(ARCHS)}")
    return archs


def _baselines(text: str) -> list[str]:
    from jexo.bench import baseline
    from jexo.errors import ConfigError

    if text == "none":
        return []
    if text == "auto":
        return baseline.installed()
    names = [b for b in text.split(",") if b]
    missing = [b for b in names if b not in baseline.installed()]
    if missing:
        raise ConfigError(f"--baselines: {missing} not installed (pip install .[baseline]) "
                          f"or unknown; known: {', '.join(baseline.BASELINES)}")
    return names


def run(args: argparse.Namespace) -> int:
    import jax

    from jexo.bench import QUICK, Timing, format_table, run_latency, run_throughput, write_json

    timing = QUICK if args.quick else Timing()
    timing = Timing(repeats=args.repeats or timing.repeats, rounds=args.rounds or timing.rounds,
                    warmup=timing.warmup)
    impls = _impls(args.impl)
    progress = lambda text: print(f"  {text} ...", flush=True)  # noqa: E731
    if args.what == "accuracy":
        from jexo.bench.accuracy import format_accuracy, measure_accuracy

        doc = measure_accuracy(impls, _archs(args.arch), n=(args.n or [256])[0],
                               h=(args.h or [32])[0], progress=progress)
        if args.json:
            write_json(doc, args.json)
        print(format_accuracy(doc))
        return 0
    if args.what == "latency":
        hs = args.h or ([32] if args.quick else [16, 32, 64])
        ns = args.n or ([32, 256] if args.quick else [32, 256, 1024])
        doc = run_latency(impls, hs, ns, timing=timing, baselines=_baselines(args.baselines),
                          unroll=args.unroll, archs=_archs(args.arch), progress=progress)
    else:
        on_cpu = jax.default_backend() == "cpu"
        batches = args.batches or ([1, 16] if args.quick else
                                   [1, 16, 64, 256] if on_cpu else [1, 64, 1024, 4096])
        doc = run_throughput(impls, batches, h=(args.h or [32])[0], n=(args.n or [256])[0],
                             timing=timing, unroll=args.unroll, archs=_archs(args.arch),
                             baselines=_baselines(args.baselines), progress=progress)
    if args.json:
        write_json(doc, args.json)
    print(format_table(doc))
    return 0
