"""The paper's deployment (TFLite through concurrent.futures; ONNX Runtime) beside jexo.

    pip install .[baseline]        # tensorflow-cpu, tf-keras, onnxruntime, tf2onnx
    python benchmarks/baseline_paper.py [--h 32] [--n 32,256] [--json FILE] [--quick]

Builds the Keras models of jexo's architecture (weights of head (0, 0) copied from jexo's
random-weight controller), converts them (cached), checks them against jexo's own heads,
then times jexo's step and both replicas in ONE process, side by side, and prints the
speed-up rows. See ``jexo.bench.baseline`` for what is replicated and how.
"""

import argparse
import sys

from jexo.bench import QUICK, Timing, baseline, format_table, run_latency, write_json


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--h", default="32")
    parser.add_argument("--n", default="32,256")
    parser.add_argument("--impl", default="kernel,xla")
    parser.add_argument("--json")
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    runtimes = baseline.installed()
    if not runtimes:
        print("no baseline runtime installed: pip install .[baseline]", file=sys.stderr)
        return 2
    hs = [int(v) for v in args.h.split(",")]
    for runtime in runtimes:
        fem_err, cpm_err = baseline.check_against_jexo(runtime, hs[0])
        print(f"{runtime}: max |replica - jexo| FEM head {fem_err:.2e}, CPM head {cpm_err:.2e}")
    doc = run_latency(args.impl.split(","), hs, [int(v) for v in args.n.split(",")],
                      timing=QUICK if args.quick else Timing(repeats=100, rounds=3),
                      modes=("mc",), stages=False, baselines=runtimes,
                      progress=lambda text: print(f"  {text} ...", flush=True))
    if args.json:
        write_json(doc, args.json)
    print(format_table(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
