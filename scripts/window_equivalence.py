"""Training windows before and after the one causal window, on the same logs.

Before (jexo <= 40c27d4): the pipeline resampled each log onto the 100 Hz grid with
``np.interp`` in float64, derived missing velocities on that grid (``np.gradient``) and
computed the channels in float64 (cast to float32 by the dataset). After: every raw sample
goes through ``jexo.data.window.push`` in float32, as the real-time loop does. This script
rebuilds the "before" channels (the float64 reference below), compares them with
``process_trial``'s, and times both on the same logs.

    python scripts/window_equivalence.py --data DIR [DIR ...] \
        --out benchmarks/window_equivalence.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from jexo import names
from jexo.data.channels import compute_channels, derive_velocities
from jexo.data.log import read_trial
from jexo.data.pipeline import process_trial
from jexo.data.resample import resample


def channels_before(trial) -> tuple[np.ndarray, np.ndarray]:
    """The pre-window pipeline's grid and channels (float64 numpy, velocities on the grid)."""
    continuous = {k: v for k, v in trial.columns.items()
                  if k not in ("time", "heel_strike_l", "heel_strike_r")}
    grid, cols = resample(trial.time, continuous)
    cols.update(derive_velocities(grid, cols))
    return grid, compute_channels(cols, trial.meta["thigh_length_m"],
                                  trial.meta["shank_length_m"])


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def compare(paths: list[Path]) -> dict:
    logs, before_s, after_s = [], 0.0, 0.0
    worst = np.zeros(len(names.CHANNELS))
    worst_relative = 0.0
    for path in paths:
        trial = read_trial(path)
        start = time.perf_counter()
        grid, old = channels_before(trial)
        before_s += time.perf_counter() - start
        start = time.perf_counter()
        new = process_trial(trial)
        after_s += time.perf_counter() - start
        n = min(len(grid), len(new.time))
        same_grid = bool(np.array_equal(grid[:n], new.time[:n]))
        diff = np.abs(new.channels[:n].astype(np.float64) - old[:n].astype(np.float32))
        scale = np.maximum(np.abs(old[:n]).max(axis=0), 1e-12)
        per_channel = diff.max(axis=0)
        worst = np.maximum(worst, per_channel)
        relative = float((per_channel / scale).max())
        worst_relative = max(worst_relative, relative)
        logs.append({"log": str(path), "samples": len(trial.time),
                     "has_velocities": all(v in trial.columns for v in names.JOINT_VELOCITIES),
                     "grid_points_before": len(grid), "grid_points_after": len(new.time),
                     "same_grid_times": same_grid, "rejected_samples": new.rejected_samples,
                     "restarts": int(np.sum(new.since_restart == 0)),
                     "max_abs_diff": float(diff.max()),
                     "max_diff_over_channel_max": relative})
    return {"logs": logs, "max_abs_diff_per_channel": dict(zip(names.CHANNELS,
                                                                map(float, worst),
                                                                strict=True)),
            "max_diff_over_channel_max": worst_relative,
            # Logs with velocity columns and no sample the window rejects: only arithmetic.
            "clean_logs_max_diff_over_channel_max": max(
                (x["max_diff_over_channel_max"] for x in logs
                 if x["has_velocities"] and not x["rejected_samples"]), default=None),
            "rejected_samples": sum(x["rejected_samples"] for x in logs),
            "samples": sum(x["samples"] for x in logs),
            "float32_epsilon": float(np.finfo(np.float32).eps),
            "seconds_before_channels_only": before_s,
            "seconds_after_whole_process_trial": after_s}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", nargs="+", required=True, help="logs or directories")
    parser.add_argument("--out", required=True)
    parser.add_argument("--note", default="", help="how the logs were made (kept in the JSON)")
    args = parser.parse_args()
    paths = []
    for item in map(Path, args.data):
        paths.extend(sorted(item.rglob("*.csv")) if item.is_dir() else [item])
    process_trial(read_trial(paths[0]))  # compile once, outside the timing
    report = compare(paths)
    report["data"] = {"paths": args.data, "note": args.note}
    report["machine"] = {"cpu": cpu_model(), "cores": os.cpu_count(),
                         "load_1min": os.getloadavg()[0]}
    out = Path(args.out)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(report, indent=1) + "\n")
    tmp.replace(out)
    print(json.dumps({k: v for k, v in report.items() if k != "logs"}, indent=1))


if __name__ == "__main__":
    main()
