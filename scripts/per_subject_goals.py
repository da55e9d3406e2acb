"""Every user: each held-out subject alone, before and after calibration to them.

For every subject of a held-out cohort (a seed the controller never saw):

- **uncalibrated**: the cohort controller on all of the subject's walking (both controller
  conditions, instructed changes included), and on their assist-condition walking;
- **calibrated** with each method of :mod:`jexo.train.calibrate` (``none``: sigmas only,
  ``bias``, ``affine``, ``ridge``) on the first ``--minutes`` of the subject's transparent
  walking (their self-selected logs first, in path order, then the instructed ones: a
  clinic's first walk), tested on the subject's assist-condition walking: self-selected
  (not instructed) and all of it.

Per subject and scope: MAE of step length, velocity, clearance and height [cm, cm/s] (mean
of both legs), step-length bias, FEM 2-sigma coverage (mean over the 12 features), height
and step-length ratio (:func:`jexo.evaluate.per_subject.per_subject`), the calibration's
seconds (reading the logs included). Predictions run the shared layers once per window
and each variant's output layers on them (``served_vs_shortcut_max_abs_m``: the largest
difference from the controller's own step on 64 windows). The JSON names the CPU model,
its vector ISA and the load.

    python scripts/per_subject_goals.py --model RUN --data HELDOUT --json OUT.json
    # or in parts (--subjects S01,S02 ...), then:
    python scripts/per_subject_goals.py --merge PART.json ... --json OUT.json
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as jexo calibrate (see its run())

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from jexo.bench.report import machine_info
from jexo.data.dataset import Dataset, load_dataset
from jexo.data.pipeline import PipelineConfig
from jexo.evaluate.per_subject import both_legs, per_subject
from jexo.evaluate.predict import predict_feature_gaussian
from jexo.evaluate.subjects import subjects_from_logs
from jexo.models.artefact import load_artefact
from jexo.names import CONTROLLER_CONDITIONS
from jexo.propagate.step import StepConfig
from jexo.train.calibrate import (
    CalibrationConfig,
    calibrate_controller,
    calibration_data,
    feature_gaussian_from_hidden,
    hidden_activations,
)

KINDS = ("step_length", "step_velocity", "step_clearance", "step_height")
METHODS = ("none", "bias", "affine", "ridge")
# The goals [cm or cm/s]: uncalibrated every subject; calibrated self-selected / all.
GOALS = {
    "uncalibrated": {"step_length": 2.6, "step_velocity": 1.6, "worst_over_best": 1.5},
    "calibrated_self_selected": {"step_length": 1.3, "step_clearance": 1.35,
                                 "step_height": 1.55, "step_velocity": 0.8},
    "calibrated_all": {"step_length": 2.0, "step_velocity": 1.2},
    "coverage_2sigma": [0.85, 0.99],
    "calibration_seconds": 60.0,
}


def machine() -> dict:
    """CPU model, vector ISA, cores and the load averages now (a shared machine)."""
    return {**machine_info(), "load_average_1_5_15": [round(x, 2) for x in os.getloadavg()]}


def sidecars(directory: Path) -> dict[str, dict]:
    return {p.stem: json.loads(p.read_text()) for p in sorted(directory.rglob("*.json"))}


def row(pred: dict, data: Dataset, subjects) -> dict:
    """One subject's metrics in cm (both legs' mean), from jexo.evaluate.per_subject."""
    (name, result), = per_subject(pred, data, subjects).items()
    out = {f"{k}_mae_cm": round(100 * both_legs(result["fem_mae"], k), 3) for k in KINDS}
    out.update({f"{k}_bias_cm": round(100 * both_legs(result["fem_bias"], k), 3)
                for k in ("step_length", "step_velocity")})
    out["coverage_2sigma"] = round(result["fem_coverage_2sigma"], 3)
    out["windows"] = result["windows"]
    return out


def subsample(data: Dataset, limit: int, seed: int) -> Dataset:
    if len(data) <= limit:
        return data
    rows = np.sort(np.random.default_rng(seed).choice(len(data), limit, replace=False))
    return data.select(rows)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", help="the cohort controller (jexo train run)")
    parser.add_argument("--data", help="held-out logs, one folder per subject")
    parser.add_argument("--merge", nargs="+", metavar="PART",
                        help="combine the JSONs of runs on parts of the subjects instead")
    parser.add_argument("--json", required=True)
    parser.add_argument("--minutes", type=float, default=2.0)
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--max-windows", type=int, default=3000,
                        help="random windows per subject and test set (default 3000)")
    parser.add_argument("--subjects", default=None, help="comma-separated ids (default all)")
    args = parser.parse_args()
    if args.merge:
        return merge(args.merge, args.json)
    if not (args.model and args.data):
        parser.error("--model and --data are needed (or --merge)")
    params, meta = load_artefact(args.model, channels=None)
    step_cfg = StepConfig(fem=meta.fem, cpm=meta.cpm)
    pipeline = PipelineConfig.for_controller(tuple(meta.channels))  # its stride memory or not
    data_dir = Path(args.data)
    side = sidecars(data_dir)
    facts = subjects_from_logs(data_dir)
    names = sorted(facts) if args.subjects is None else args.subjects.split(",")
    methods = args.methods.split(",")
    results = {"model": str(Path(args.model).resolve()), "data": str(data_dir.resolve()),
               "minutes": args.minutes, "max_windows": args.max_windows, "goals": GOALS,
               "calibration_order": "the subject's transparent logs, self-selected first "
                                    "(path order), then instructed",
               "subjects": {}}
    report = Path(args.model) / "train_report.json"
    if report.exists():
        train = json.loads(report.read_text())
        results["training"] = {k: train["fem"].get(k) for k in ("epochs", "seconds",
                                                                  "stopped_by")}
        results["training"]["cpm"] = {k: train["cpm"].get(k) for k in ("epochs", "seconds",
                                                                         "stopped_by")}
        results["training"]["wall_seconds"] = train.get("wall_seconds")
    for name in names:
        index = sorted(facts).index(name)  # the subject's own subsample, however split
        logs = sorted(p for p in data_dir.rglob("*.csv") if side[p.stem]["subject_id"] == name)
        transparent = [p for p in logs if side[p.stem]["controller_condition"] == "transparent"]
        transparent.sort(key=lambda p: (bool(side[p.stem].get("instructed")), str(p)))
        data = load_dataset(logs, pipeline)
        assist_rows = data.controller == CONTROLLER_CONDITIONS.index("assist")
        everything = subsample(data, args.max_windows, index)
        test = subsample(data.select(assist_rows), args.max_windows, 100 + index)
        instructed = np.array([bool(side[test.trials[t]].get("instructed"))
                               for t in test.trial])
        self_selected = test.select(~instructed)
        # Every variant shares the layers below the output: their activations once.
        hidden_all = hidden_activations(params, everything.windows, meta.fem)
        hidden_test = hidden_activations(params, test.windows, meta.fem)
        subject = {"height_m": facts[name].height_m}
        pred_all = feature_gaussian_from_hidden(params, hidden_all, meta.fem)
        (_, info), = per_subject(pred_all, everything, facts).items()
        subject["step_length_ratio"] = round(info["step_length_ratio"], 3)
        subject["uncalibrated"] = {"all_walking": row(pred_all, everything, facts)}
        pred = feature_gaussian_from_hidden(params, hidden_test, meta.fem)
        subject["uncalibrated"]["assist_all"] = row(pred, test, facts)
        subject["uncalibrated"]["assist_self_selected"] = row(
            {k: v[~instructed] for k, v in pred.items()}, self_selected, facts)
        started = time.perf_counter()
        calib, record = calibration_data(transparent, meta.channels, args.minutes)
        load_seconds = time.perf_counter() - started
        subject["calibration_windows"] = record["windows"]
        subject["calibration_logs"] = [Path(p).stem for p in record["logs"]]
        subject["calibration_end_s"] = record["end_s"]
        for method in methods:
            started = time.perf_counter()
            new, _, rep = calibrate_controller(params, meta, calib,
                                               CalibrationConfig(method=method), record)
            fit_seconds = time.perf_counter() - started
            pred = feature_gaussian_from_hidden(new, hidden_test, meta.fem)
            subject[method] = {
                "assist_all": row(pred, test, facts),
                "assist_self_selected": row({k: v[~instructed] for k, v in pred.items()},
                                            self_selected, facts),
                "seconds": round(load_seconds + fit_seconds, 2),
                "penalty": rep.get("penalty"),
            }
            if method == methods[-1]:  # the shortcut is the controller's own step
                served = predict_feature_gaussian(new, test.windows[:64], step_cfg)
                subject["served_vs_shortcut_max_abs_m"] = float(max(
                    np.max(np.abs(served[k] - pred[k][:64])) for k in ("mu_f", "sigma_f")))
        results["subjects"][name] = subject
        results["machine"] = machine()
        Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
        print(name, json.dumps({k: v for k, v in subject.items()
                                if k in ("height_m", "step_length_ratio")}),
              "uncal", subject["uncalibrated"]["all_walking"]["step_length_mae_cm"],
              *(f"{m} {subject[m]['assist_self_selected']['step_length_mae_cm']}"
                for m in methods), flush=True)
    results["summary"] = summarize(results["subjects"], methods)
    results["machine"] = machine()
    Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
    print(json.dumps(results["summary"], indent=1))
    return 0


def merge(parts: list[str], out: str) -> int:
    """One JSON of several runs on parts of the subjects (same model, data, settings)."""
    docs = [json.loads(Path(p).read_text()) for p in parts]
    merged = {k: v for k, v in docs[0].items() if k not in ("subjects", "summary", "machine")}
    for doc in docs[1:]:
        for key in ("model", "data", "minutes", "max_windows"):
            if doc[key] != merged[key]:
                raise SystemExit(f"parts differ in {key}: {doc[key]!r} vs {merged[key]!r}")
    merged["subjects"] = {n: s for d in docs for n, s in sorted(d["subjects"].items())}
    merged["machine"] = {"parts": [d["machine"] for d in docs],
                         "note": "the parts ran at the same time, each its own process"}
    methods = [m for m in METHODS if all(m in s for s in merged["subjects"].values())]
    merged["summary"] = summarize(merged["subjects"], methods)
    Path(out).write_text(json.dumps(merged, indent=1) + "\n")
    print(json.dumps(merged["summary"], indent=1))
    return 0


def summarize(subjects: dict, methods) -> dict:
    """Mean, worst and best per scope and kind, and whether every subject meets its goal."""
    out = {}

    def stats(values):
        v = np.asarray(values, float)
        return {"mean": round(float(v.mean()), 3), "worst": round(float(v.max()), 3),
                "best": round(float(v.min()), 3),
                "worst_over_best": round(float(v.max() / max(v.min(), 1e-9)), 3)}

    scopes = [("uncalibrated", "all_walking"), ("uncalibrated", "assist_self_selected"),
              ("uncalibrated", "assist_all")]
    scopes += [(m, s) for m in methods for s in ("assist_self_selected", "assist_all")]
    for method, scope in scopes:
        rows = [s[method][scope] for s in subjects.values()]
        entry = {k: stats([r[f"{k}_mae_cm"] for r in rows]) for k in KINDS}
        cov = [r["coverage_2sigma"] for r in rows]
        entry["coverage_2sigma"] = {"min": min(cov), "max": max(cov)}
        if method != "uncalibrated":
            entry["seconds_max"] = max(s[method]["seconds"] for s in subjects.values())
        out[f"{method}/{scope}"] = entry
    return out


if __name__ == "__main__":
    raise SystemExit(main())
