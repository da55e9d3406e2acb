"""How the FEM should know the wearer's size: an A/B/C on held-out subjects, each alone.

Variants, trained on the same cohort with the same preset and seed:

- ``base``: the 15 channels of :data:`jexo.names.CHANNELS` (size only through the
  foot-position channels' forward kinematics);
- ``segments``: the same plus the sidecar's thigh and shank lengths as two constant
  channels (:data:`jexo.names.SEGMENT_CHANNELS`);
- ``dimensionless``: the 15 channels, the FEM trained on step height, length and clearance
  over leg length and step velocity over sqrt(g x leg length) (Froude scaling), its
  outputs scaled back with the wearer's leg length.

Per held-out subject: MAE of step length [cm] and step velocity [cm/s] (mean of both legs)
over all of the subject's walking and over its self-selected (not instructed) walking.

    python scripts/size_inputs.py --train COHORT --test HELDOUT --json out.json [--epochs 6]

Every variant trains exactly ``--epochs`` validation checks' worth of steps at most (no
wall-clock bound), so a loaded machine changes the seconds, not the comparison.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np

from jexo import names
from jexo.bench.report import machine_info
from jexo.data.dataset import Dataset, load_dataset
from jexo.data.pipeline import PipelineConfig
from jexo.evaluate.per_subject import both_legs
from jexo.evaluate.per_subject import per_subject as per_subject_metrics
from jexo.evaluate.predict import predict_feature_gaussian
from jexo.propagate.step import StepConfig
from jexo.train.config import preset
from jexo.train.fit import train_controller

G = 9.81
LENGTH_KINDS = ("step_height", "step_length", "step_clearance")


def leg_length(dataset: Dataset) -> np.ndarray:
    """(n,) the wearer's leg length per window, from its two constant segment channels."""
    return dataset.windows[:, -1, -2] + dataset.windows[:, -1, -1]


def feature_units(leg: np.ndarray) -> np.ndarray:
    """(n, 12) factors from dimensionless to physical features (1 for the phase)."""
    factor = np.ones((len(leg), len(names.FEATURES)), np.float32)
    for j, name in enumerate(names.FEATURES):
        if name.rsplit("_", 1)[0] in LENGTH_KINDS:
            factor[:, j] = leg
        elif name.startswith("step_velocity"):
            factor[:, j] = np.sqrt(G * leg)
    return factor


def variant_data(dataset: Dataset, variant: str) -> Dataset:
    base = dataclasses.replace(dataset, windows=dataset.windows[..., :len(names.CHANNELS)],
                               channels=names.CHANNELS)
    if variant == "segments":
        return dataset
    if variant == "dimensionless":
        return dataclasses.replace(base, features=base.features / feature_units(
            leg_length(dataset)))
    return base


def per_subject(dataset: Dataset, mu: np.ndarray, instructed: np.ndarray) -> list[dict]:
    """Step length and velocity MAE [cm, cm/s] per subject, all and self-selected walking."""
    rows = {sid: {"subject": sid} for sid in dataset.subjects}
    pred = {"mu_f": mu, "sigma_f": np.ones_like(mu)}  # coverage unused here
    for scope, keep in (("all", np.ones(len(dataset), bool)), ("self_selected", ~instructed)):
        part = {k: v[keep] for k, v in pred.items()}
        for sid, result in per_subject_metrics(part, dataset.select(keep)).items():
            for kind in ("step_length", "step_velocity"):
                rows[sid][f"{kind}_mae_cm_{scope}"] = round(
                    100 * both_legs(result["fem_mae"], kind), 3)
    return list(rows.values())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train", required=True)
    parser.add_argument("--test", required=True)
    parser.add_argument("--json", required=True)
    parser.add_argument("--config", default="default")
    parser.add_argument("--epochs", type=int, default=6)
    parser.add_argument("--variants", default="base,segments,dimensionless")
    parser.add_argument("--max-windows", type=int, default=2000,
                        help="random held-out windows per subject (default 2000)")
    args = parser.parse_args()
    pipeline = PipelineConfig(channels=names.CHANNELS + names.SEGMENT_CHANNELS)
    train, test = load_dataset(args.train, pipeline), load_dataset(args.test, pipeline)
    rng = np.random.default_rng(0)
    test = test.select(np.sort(np.concatenate([
        rng.permutation(np.flatnonzero(test.subject == s))[:args.max_windows]
        for s in range(len(test.subjects))])))
    meta = {p.stem: json.loads(p.read_text()) for p in Path(args.test).rglob("*.json")}
    instructed = np.array([bool(meta[test.trials[t]].get("instructed")) for t in test.trial])
    heights = {m["subject_id"]: m["height_m"] for m in meta.values()}
    results = {"machine": machine_info(), "train": args.train, "test": args.test,
               "epochs": args.epochs, "max_windows": args.max_windows, "variants": {}}
    for variant in args.variants.split(","):
        cfg = preset(args.config)
        opt = dataclasses.replace(cfg.fem_optim, max_epochs=args.epochs, max_seconds=None)
        data = variant_data(train, variant)
        cfg = dataclasses.replace(cfg, fem_optim=opt, fem=dataclasses.replace(
            cfg.fem, channels=len(data.channels)),
            cpm_optim=dataclasses.replace(cfg.cpm_optim, max_epochs=1))
        start = time.perf_counter()
        params, _, report = train_controller(data, cfg, progress=False)
        seconds = time.perf_counter() - start
        held = variant_data(test, variant)
        mu = predict_feature_gaussian(params, held.windows, StepConfig(fem=cfg.fem,
                                                                      cpm=cfg.cpm))["mu_f"]
        if variant == "dimensionless":
            mu = mu * feature_units(leg_length(test))
        table = per_subject(test, mu, instructed)
        for row in table:
            row["height_m"] = heights[row["subject"]]
        summary = {k: round(float(np.mean([r[k] for r in table])), 3) for k in table[0]
                   if k.endswith(("all", "self_selected"))}
        summary["worst_over_best_step_length"] = round(
            max(r["step_length_mae_cm_all"] for r in table)
            / min(r["step_length_mae_cm_all"] for r in table), 3)
        results["variants"][variant] = {"per_subject": table, "mean": summary,
                                        "fem_epochs": report["fem"]["epochs"],
                                        "train_seconds": round(seconds, 1)}
        results["machine"]["load_average_1_5_15"] = [round(x, 2) for x in os.getloadavg()]
        Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
        print(variant, json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
