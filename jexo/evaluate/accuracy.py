"""Accuracy and calibration of a controller's predictions against the held-out truth.

:func:`summarize` turns :func:`jexo.evaluate.predict.predict`'s output into the metric
dict whose keys :mod:`jexo.evaluate.run` documents, with the paper's figures beside them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from jexo.data.dataset import Dataset
from jexo.evaluate import metrics
from jexo.models.artefact import ControllerParams
from jexo.names import FEATURES, OUTPUTS, SIDES, TRIAL_CONDITIONS

STEP_FEATURES = tuple(f for f in FEATURES if not f.startswith("phase_"))
STEP_KINDS = tuple(dict.fromkeys(f.rsplit("_", 1)[0] for f in STEP_FEATURES))  # step_height...
# Paper Sec. III, validation users: FEM MAE [m, m/s] per feature kind and the CPM's R².
PAPER = {
    "fem_mae": {"step_height": 0.031, "step_length": 0.026, "step_velocity": 0.016,
                "step_clearance": 0.027},
    "cpm_r2": 0.68,
}


def summarize(pred: dict[str, np.ndarray], data: Dataset,
              params: ControllerParams) -> dict[str, Any]:
    """The metric dict (see the module docstring) from :func:`predict`'s output."""
    true_f, true_k = data.features.astype(np.float64), data.kinematics.astype(np.float64)
    mae = metrics.mean_absolute_error(pred["mu_f"], true_f)
    phase = {}
    for s in SIDES:
        c, n = FEATURES.index(f"phase_cos_{s}"), FEATURES.index(f"phase_sin_{s}")
        phase[s] = float(np.mean(metrics.phase_error_percent(
            pred["mu_f"][:, c], pred["mu_f"][:, n], true_f[:, c], true_f[:, n])))

    def r2(predicted):
        values = metrics.r2_score(predicted, true_k)
        return {**dict(zip(OUTPUTS, values.tolist(), strict=True)),
                "overall": float(np.mean(values))}

    f_half = np.asarray(params.feature_scale.half_range, np.float64)
    o_half = np.asarray(params.output_scale.half_range, np.float64)
    o_scale = np.asarray(params.output_sigma_scale, np.float64)  # calibrated (fit.calibrate)
    fem_cal = metrics.calibration(pred["mu_f"] / f_half, pred["sigma_f"] / f_half, true_f / f_half)
    fem_cov2 = metrics.coverage(pred["mu_f"], pred["sigma_f"], true_f, 2.0)
    fem_cal["per_feature"] = {"coverage_2sigma": dict(zip(FEATURES, fem_cov2.tolist(),
                                                          strict=True))}
    by_condition = {}
    for c in np.unique(data.condition):
        rows = data.condition == c
        mae_c = metrics.mean_absolute_error(pred["mu_f"][rows], true_f[rows])
        by_condition[TRIAL_CONDITIONS[c]] = {f: float(mae_c[FEATURES.index(f)])
                                             for f in STEP_FEATURES}
    median = np.median(np.abs(pred["mu_f"] - true_f), axis=0)
    return {
        "fem_mae": {f: float(mae[FEATURES.index(f)]) for f in STEP_FEATURES},
        "fem_median_ae": {f: float(median[FEATURES.index(f)]) for f in STEP_FEATURES},
        "fem_mae_by_condition": by_condition,
        "phase_error_pct": phase,
        "cpm_r2": r2(pred["cpm_true"]),
        "controller_r2": r2(pred["mean"]),
        "calibration": {
            "fem": fem_cal,
            "cpm": metrics.calibration(pred["mean"] / o_half, pred["std"] * o_scale / o_half,
                                       true_k / o_half),
        },
        "paper": {"fem_mae": {f: PAPER["fem_mae"][f.rsplit("_", 1)[0]] for f in STEP_FEATURES},
                  "cpm_r2": {"overall": PAPER["cpm_r2"]}},
    }
