"""jexo.bench: latency and throughput benchmarks of the controller, tables and JSON.

    run_latency(impls, hs, ns, timing=Timing(), modes=("mc", "sigma"), stages=True,
                baselines=(), archs=("paper",)) -> document   (jexo.bench.latency)
    run_throughput(impls, batches, h=32, n=256, timing=Timing(), archs=("paper",),
                   baselines=()) -> document
    format_table(document) -> str;  write_json(document, path)   (jexo.bench.report)

Inputs (random controllers of the "paper" / "default" architectures) come from
``jexo.bench.inputs``, the timing loop from ``jexo.bench.timing``; baseline.py and
latency.py share them instead of importing each other. The JSON keys are documented in
``jexo.bench.report``. The paper-deployment baselines
(TFLite through concurrent.futures, ONNX Runtime) live in ``jexo.bench.baseline`` and need
the ``baseline`` extra.
"""

from jexo.bench.latency import controller_step as controller_step
from jexo.bench.latency import run_latency as run_latency
from jexo.bench.report import format_table as format_table
from jexo.bench.report import write_json as write_json
from jexo.bench.throughput import batched_controller_step as batched_controller_step
from jexo.bench.throughput import run_throughput as run_throughput
from jexo.bench.timing import QUICK as QUICK
from jexo.bench.timing import Timing as Timing

__all__ = [
    "QUICK",
    "Timing",
    "batched_controller_step",
    "controller_step",
    "format_table",
    "run_latency",
    "run_throughput",
    "write_json",
]
