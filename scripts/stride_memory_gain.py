"""Does the stride memory lower unseen subjects' errors, and where in the stride?

Trains one preset twice on the same synthetic cohort, without and with the stride memory
(``TrainConfig.stride_memory``: each leg's last completed stride, measured causally, as
input), and evaluates the FEM's feature means on subjects of another seed, each alone:
per-subject step length and velocity MAE, and the look-ahead floor: the step-length MAE by
position in the stride the label belongs to (the labels' gait phase of that leg: 0-20 % =
just after the previous landing of the leg, 80-100 % = just before the landing whose length
is the label). Beside them, the memory alone as an estimate (the last stride's length for the
stride in progress). Writes a JSON with the CPU model, ISA, load and the settings.

    python scripts/stride_memory_gain.py --out benchmarks/stride_memory_400_steps.json \
        --max-epochs 8 --steps-per-epoch 50   # and 20 x 150: stride_memory_3000_steps.json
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
from jexo.data.dataset import load_dataset
from jexo.data.pipeline import PipelineConfig
from jexo.data.synthetic.generate import generate_cohort
from jexo.evaluate.controller import evaluation_step_config
from jexo.evaluate.metrics import phase_percent
from jexo.evaluate.predict import predict_feature_gaussian
from jexo.train.config import preset
from jexo.train.fit import train_controller

PHASE_BINS = (0, 20, 40, 60, 80, 100)


def cpu() -> dict:
    model, flags = platform.processor(), ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and not model.strip():
                model = line.split(":", 1)[1].strip()
            if line.startswith("flags") and not flags:
                flags = line.split(":", 1)[1]
    except OSError:
        pass
    isa = [f for f in ("avx2", "avx512f", "amx_tile", "fma") if f" {f}" in f" {flags}"]
    return {"model": model, "isa": isa, "cores": os.cpu_count(),
            "load_average_1_5_15": list(os.getloadavg())}


def column(kind: str, leg: str) -> int:
    return names.FEATURES.index(f"{kind}_{leg}")


def errors(mu: np.ndarray, data) -> dict:
    """Per-subject MAE (cm, cm/s; both legs) and step-length MAE by phase bin (cm)."""
    per_subject = {}
    for s, subject in enumerate(data.subjects):
        rows = data.subject == s
        out = {}
        for kind in ("step_length", "step_velocity", "step_height", "step_clearance"):
            cols = [column(kind, leg) for leg in names.SIDES]
            out[kind] = 100.0 * float(np.mean(np.abs(mu[rows][:, cols]
                                                     - data.features[rows][:, cols])))
        per_subject[subject] = out
    by_phase = {}
    for lo, hi in zip(PHASE_BINS[:-1], PHASE_BINS[1:], strict=True):
        err = []
        for leg in names.SIDES:
            phase = phase_percent(data.features[:, column("phase_cos", leg)],
                                  data.features[:, column("phase_sin", leg)])
            rows = (phase >= lo) & (phase < hi)
            j = column("step_length", leg)
            err.append(np.abs(mu[rows, j] - data.features[rows, j]))
        by_phase[f"{lo}-{hi}%"] = 100.0 * float(np.mean(np.concatenate(err)))
    values = np.array([v["step_length"] for v in per_subject.values()])
    return {"per_subject": per_subject, "step_length_by_phase_cm": by_phase,
            "step_length_mean_cm": float(values.mean()),
            "step_length_worst_over_best": float(values.max() / values.min()),
            "step_velocity_mean_cm_s": float(np.mean([v["step_velocity"]
                                                      for v in per_subject.values()]))}


def memory_alone(data) -> dict:
    """The last completed stride's length as the estimate of the stride in progress."""
    start = len(data.channels) - len(names.MEMORY_CHANNELS)
    per_leg = len(names.MEMORY_KINDS)
    err, per_subject = [], {}
    for s, subject in enumerate(data.subjects):
        rows = data.subject == s
        e = []
        for i, leg in enumerate(names.SIDES):
            memory = data.windows[rows, -1, start + i * per_leg:start + (i + 1) * per_leg]
            valid = memory[:, 0] > 0
            e.append(np.abs(memory[valid, 2] - data.features[rows][valid,
                                                                   column("step_length", leg)]))
        per_subject[subject] = 100.0 * float(np.mean(np.concatenate(e)))
        err.extend(e)
    valid_share = float(np.mean(data.windows[:, -1, start] > 0))
    return {"step_length_cm_per_subject": per_subject,
            "step_length_mean_cm": float(np.mean(list(per_subject.values()))),
            "windows_with_a_stride_left_leg": valid_share}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmarks/stride_memory_gain.json")
    parser.add_argument("--work", default="/tmp/jexo_stride_memory")
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--train-subjects", type=int, default=8)
    parser.add_argument("--test-subjects", type=int, default=8)
    parser.add_argument("--minutes", type=float, default=1.5)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--test-seed", type=int, default=2027)
    parser.add_argument("--max-epochs", type=int, default=None)
    parser.add_argument("--steps-per-epoch", type=int, default=None)
    args = parser.parse_args()
    work = Path(args.work)
    started = time.perf_counter()
    for part, n, seed in (("train", args.train_subjects, args.seed),
                          ("test", args.test_subjects, args.test_seed)):
        if not (work / part).is_dir():
            generate_cohort(work / part, n, seed, args.minutes, workers=1)
    print(f"cohorts in {time.perf_counter() - started:.0f} s", flush=True)

    result = {"settings": vars(args), "machine": cpu(), "runs": {}}
    for memory in (False, True):
        t0 = time.perf_counter()
        pipeline = PipelineConfig(stride_memory=memory)
        train = load_dataset(work / "train", pipeline)
        test = load_dataset(work / "test", pipeline)
        config = preset(args.preset, stride_memory=memory, seed=args.seed)
        optim = {k: v for k, v in (("max_epochs", args.max_epochs),
                                   ("max_steps_per_epoch", args.steps_per_epoch)) if v}
        if optim:
            import dataclasses

            config = dataclasses.replace(config, fem_optim=dataclasses.replace(
                config.fem_optim, **optim))
        params, meta, report = train_controller(train, config, progress=False)
        trained_s = time.perf_counter() - t0
        mu = predict_feature_gaussian(params, test.windows,
                                      evaluation_step_config(meta, 2))["mu_f"]
        run = {"train_windows": len(train), "test_windows": len(test),
               "train_s": trained_s, "fem_epochs": report.get("fem", {}).get("epochs"),
               **errors(np.asarray(mu), test)}
        if memory:
            run["memory_alone"] = memory_alone(test)
        result["runs"]["with_memory" if memory else "without_memory"] = run
        print(json.dumps({k: v for k, v in run.items() if k != "per_subject"}, indent=1),
              flush=True)
    result["machine"]["load_average_1_5_15_at_end"] = list(os.getloadavg())
    result["machine"]["note"] = ("measured while other jobs shared the machine; times are "
                                 "not benchmarks")
    result["total_s"] = time.perf_counter() - started
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
