"""Benchmark results: timing summaries, the machine they came from, tables and JSON.

A results document (what ``--json FILE`` writes) is one JSON object:

    schema       "jexo-bench/1"
    kind         "latency" | "throughput"
    created      ISO-8601 UTC time
    machine      {cpu, cores, flags (avx2, fma, avx512f, avx512_bf16, amx_bf16, asimd, ...),
                  gpu, platform, load_before, load_after (1-minute load averages; others
                  share the CPUs)}
    kernels      the C++ CPU kernels' code path ({path, forced, runnable, built, compiled_for,
                 fast_numerics}: ``jexo.models.cpu_kernels.kernel_info``)
    source       {commit, dirty}: the git commit of the jexo that ran (null outside a clone)
    versions     {python, jax, jaxlib, numpy, jexo, and tensorflow / onnxruntime if present}
    config       the run's settings (impls, h, n, repeats, rounds, quick)
    results[]    one row per measurement:
                   impl        "reference" | "xla" | "kernel" | "fast" | "tflite" |
                               "onnxruntime" | ...
                   arch        "paper" (72 bi-LSTM FEM heads) | "default" (conv FEM per member)
                   what        "step" | "stage:fem" | "stage:sampling" | "stage:cpm" |
                               "stage:impedance" | "batch"
                   mode        "mc" | "sigma"
                   h, n        LSTM units (paper arch; null otherwise), Monte-Carlo samples
                               (n = sigma points in "sigma")
                   batch       windows per call (1 for single steps)
                   unroll      lax.scan unroll of the LSTM recurrence (xla/reference impls)
                   median_ms, p50_ms, p90_ms, p99_ms, max_ms, min_ms, mean_ms  per call
                   best_median_ms  lowest median over the rounds (robust to a noisy machine)
                   samples     timed calls in all
                   compile_s   first call (trace + compile), where measured
                   gflops      GFLOP/s at the median, where the FLOPs are known
                   steps_per_s batch / median (throughput rows)
    ratios[]     {impl, arch, baseline, h, n, mode, batch, median_ratio, p99_ratio,
                 best_median_ratio}: baseline time / jexo time (latency), or
                 {..., steps_per_s_ratio}: jexo steps/s / baseline steps/s (throughput);
                 same run, same machine, same architecture (> 1: jexo is faster).
"""

from __future__ import annotations

import datetime
import json
import os
import pathlib
import platform
import subprocess
from collections.abc import Sequence
from importlib import metadata

import numpy as np

SCHEMA = "jexo-bench/1"
CPU_FLAGS = ("avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl", "avx512_bf16",
             "avx512_fp16", "amx_tile", "amx_bf16", "asimd", "sve")


def summarize(seconds_per_round: Sequence[Sequence[float]]) -> dict[str, float]:
    """Percentiles in ms over all timed calls of all rounds, plus the best round's median."""
    rounds = [np.asarray(r, dtype=np.float64) * 1e3 for r in seconds_per_round if len(r)]
    ms = np.concatenate(rounds)
    return {
        "median_ms": float(np.median(ms)),
        "p50_ms": float(np.percentile(ms, 50)),
        "p90_ms": float(np.percentile(ms, 90)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
        "min_ms": float(ms.min()),
        "mean_ms": float(ms.mean()),
        "best_median_ms": float(min(np.median(r) for r in rounds)),
        "samples": int(ms.size),
    }


def load_average() -> float | None:
    """The 1-minute load average (the benchmark shares its cores with others)."""
    try:
        return float(os.getloadavg()[0])
    except OSError:
        return None


def cpu_model_and_flags() -> tuple[str, list[str]]:
    """The CPU's name (with its family and model numbers: a VM may name only the vendor's
    line, "AMD EPYC") and the SIMD flags of CPU_FLAGS it has."""
    model, flags, ids = platform.processor() or platform.machine(), [], {}
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key = key.strip()
            if key == "model name" and model in ("", platform.machine()):
                model = value.strip()
            elif key in ("cpu family", "model") and key not in ids:
                ids[key] = value.strip()
            elif key in ("flags", "Features") and not flags:
                flags = value.split()
    except OSError:
        pass
    if len(ids) == 2:
        model = f"{model} (family {ids['cpu family']}, model {ids['model']})"
    return model, [f for f in CPU_FLAGS if f in flags]


def machine_info() -> dict:
    """CPU model, usable cores, SIMD/AMX flags, accelerator, platform."""
    import jax

    model, flags = cpu_model_and_flags()
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count()
    devices = jax.devices()
    gpu = [d.device_kind for d in devices if d.platform != "cpu"]
    return {
        "cpu": model,
        "cores": cores,
        "flags": flags,
        "gpu": gpu[0] if gpu else None,
        "gpus": len(gpu),
        "backend": jax.default_backend(),
        "platform": platform.platform(),
    }


def versions() -> dict[str, str]:
    """Versions of Python and of the packages that shape the numbers."""
    out = {"python": platform.python_version()}
    for name in ("jexo", "jax", "jaxlib", "numpy", "tensorflow", "tensorflow-cpu",
                 "onnxruntime", "tf2onnx"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def kernel_info() -> dict | None:
    """The CPU kernels' code path (None where they cannot build)."""
    from jexo.models import cpu_kernels

    try:
        return cpu_kernels.kernel_info()
    except (RuntimeError, ValueError) as err:  # a forced path this CPU cannot run
        return {"path": None, "error": str(err)}


def source_commit() -> dict:
    """The git commit of the jexo source that runs, and whether it has local changes."""
    root = pathlib.Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():  # an installed copy: git would find an enclosing repo
        return {"commit": None, "dirty": None}
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], check=True,
                                capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--", "jexo"],
                               check=True, capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit, "dirty": bool(dirty)}


def new_document(kind: str, config: dict) -> dict:
    """An empty results document with the machine, versions and config filled in."""
    return {
        "schema": SCHEMA,
        "kind": kind,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": {**machine_info(), "load_before": load_average()},
        "kernels": kernel_info(),
        "source": source_commit(),
        "versions": versions(),
        "config": config,
        "results": [],
        "ratios": [],
    }


def add_ratios(doc: dict, baselines: Sequence[str]) -> None:
    """Append baseline/jexo ratio rows for every jexo row that has a baseline twin.

    Twins are of the SAME architecture (the replicas are the paper's deployment of the paper
    architecture, so only ``arch="paper"`` rows get a ratio) and share n, mode and h.
    Latency rows (``what="step"``, batch 1): ratios of times. Throughput rows
    (``what="batch"``): ratios of steps per second, every jexo batch size against the
    replica, which steps one window at a time.
    """
    rows = [r for r in doc["results"] if r["what"] in ("step", "batch")]
    for base in rows:
        if base["impl"] not in baselines:
            continue
        for row in rows:
            same = ("arch", "n", "mode", "h", "what") + (("batch",) if row["what"] == "step"
                                                         else ())
            if row["impl"] in baselines or not all(
                    row.get(k, "paper" if k == "arch" else None)
                    == base.get(k, "paper" if k == "arch" else None) for k in same):
                continue
            ratio = {"impl": row["impl"], "arch": row.get("arch", "paper"),
                     "baseline": base["impl"], "h": row["h"], "n": row["n"],
                     "mode": row["mode"], "batch": row["batch"]}
            if row["what"] == "batch":
                ratio["steps_per_s_ratio"] = row["steps_per_s"] / base["steps_per_s"]
            else:
                ratio.update({
                    "median_ratio": base["median_ms"] / row["median_ms"],
                    "p99_ratio": base["p99_ms"] / row["p99_ms"],
                    "best_median_ratio": base["best_median_ms"] / row["best_median_ms"],
                })
            doc["ratios"].append(ratio)


def format_table(doc: dict) -> str:
    """The document as aligned text: header (machine, versions), results, ratios."""
    m = doc["machine"]
    head = [
        f"jexo bench {doc['kind']}  {doc['created']}",
        f"machine: {m['cpu']}, {m['cores']} cores, flags {' '.join(m['flags']) or '-'}, "
        f"gpu {m['gpu'] or '-'}, backend {m['backend']}, "
        f"load {m.get('load_before')} -> {m.get('load_after')}",
        f"kernels: {_kernels_line(doc.get('kernels'))}; source {_source_line(doc.get('source'))}",
        "versions: " + ", ".join(f"{k} {v}" for k, v in doc["versions"].items()),
        "config: " + ", ".join(f"{k}={v}" for k, v in doc["config"].items()),
        "",
    ]
    cols = ("impl", "arch", "what", "mode", "h", "n", "batch", "unroll", "median_ms", "p90_ms",
            "p99_ms", "max_ms", "best_median_ms", "compile_s", "gflops", "steps_per_s")
    lines = [_row(cols, {c: c for c in cols})]
    lines += [_row(cols, r) for r in doc["results"]]
    if doc["ratios"]:
        lines += ["", "speed-up over the replica (same run, same architecture):"]
        rcols = ("impl", "arch", "baseline", "mode", "h", "n", "batch", "median_ratio",
                 "p99_ratio", "best_median_ratio", "steps_per_s_ratio")
        lines += [_row(rcols, {c: c for c in rcols})]
        lines += [_row(rcols, r) for r in doc["ratios"]]
    return "\n".join(head + lines)


def _kernels_line(k: dict | None) -> str:
    if not k or not k.get("path"):
        return "C++ CPU kernels unavailable" + (f" ({k['error']})" if k and "error" in k else "")
    forced = " (forced)" if k.get("forced") else ""
    return f"path {k['path']}{forced}, fast = {k.get('fast_numerics')}"


def _source_line(s: dict | None) -> str:
    if not s or not s.get("commit"):
        return "-"
    return s["commit"][:10] + (" + local changes" if s.get("dirty") else "")


def _row(cols: Sequence[str], row: dict) -> str:
    cells = []
    for c in cols:
        v = row.get(c)
        if v is None:
            text = "-"
        elif isinstance(v, float):
            text = f"{v:.0f}" if abs(v) >= 1e4 else f"{v:.3f}" if abs(v) < 100 else f"{v:.1f}"
        else:
            text = str(v)
        cells.append(f"{text:>{max(len(c), 8) if c not in ('impl', 'what') else 16}}")
    return " ".join(cells)


def finish(doc: dict) -> dict:
    """Stamp the load average after the run (the machine may be shared) and return doc."""
    doc["machine"]["load_after"] = load_average()
    return doc


def write_json(doc: dict, path: str | os.PathLike) -> None:
    """Write the document as indented JSON."""
    pathlib.Path(path).write_text(json.dumps(doc, indent=2) + "\n")
