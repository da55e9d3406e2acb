"""Accuracy per subject, beside who the subject is: height and step-length asymmetry.

A cohort mean hides the users a controller serves worst (the tall, the small, the
asymmetric walker after a stroke); ``jexo evaluate --per-subject`` shows each one.
Asymmetry is the step-length ratio, the longer leg's step over the shorter's (1 is
symmetric; Patterson et al. 2010, "Gait asymmetry in community-ambulating stroke
survivors", Arch Phys Med Rehabil 91(8)), from the medians of the subject's own labelled
steps on level ground (all their walking where they have none).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from jexo.data.dataset import Dataset
from jexo.evaluate import metrics
from jexo.evaluate.accuracy import STEP_FEATURES
from jexo.evaluate.subjects import Subject
from jexo.names import FEATURES, SIDES, TRIAL_CONDITIONS

LEVEL = TRIAL_CONDITIONS.index("level")


def per_subject(pred: dict[str, np.ndarray], data: Dataset,
                subjects: dict[str, Subject] | None = None) -> dict[str, dict[str, Any]]:
    """Subject id -> its metrics (keys in :mod:`jexo.evaluate.run`) from ``predict``'s output.

    ``subjects``: the sidecar facts (:func:`jexo.evaluate.subjects.subjects_from_logs`);
    a subject missing there gets ``height_m`` None.
    """
    subjects = subjects or {}
    true_f = data.features.astype(np.float64)
    out = {}
    for index in np.unique(data.subject):
        rows = data.subject == index
        name = data.subjects[index]
        mae = metrics.mean_absolute_error(pred["mu_f"][rows], true_f[rows])
        bias = metrics.mean_error(pred["mu_f"][rows], true_f[rows])
        cov2 = metrics.coverage(pred["mu_f"][rows], pred["sigma_f"][rows], true_f[rows], 2.0)
        level = rows & (data.condition == LEVEL)
        steps = [float(np.median(true_f[level if level.any() else rows,
                                        FEATURES.index(f"step_length_{s}")])) for s in SIDES]
        info = subjects.get(name)
        out[name] = {
            "windows": int(rows.sum()),
            "height_m": None if info is None else info.height_m,
            **{f"step_length_{s}_m": v for s, v in zip(SIDES, steps, strict=True)},
            "step_length_ratio": max(steps) / max(min(steps), 1e-9),
            "fem_mae": {f: float(mae[FEATURES.index(f)]) for f in STEP_FEATURES},
            "fem_bias": {f: float(bias[FEATURES.index(f)]) for f in STEP_FEATURES},
            "fem_coverage_2sigma": float(np.mean(cov2)),
            "fem_coverage_2sigma_per_feature": dict(zip(FEATURES, cov2.tolist(), strict=True)),
        }
    return out


def both_legs(values: dict[str, float], kind: str) -> float:
    """The mean of a per-feature dict's left and right value of ``kind`` (e.g. step_length)."""
    return float(np.mean([values[f"{kind}_{s}"] for s in SIDES]))


def spread(result: dict[str, dict[str, Any]], kind: str = "step_length") -> dict[str, float]:
    """Mean, best, worst and worst / best of the subjects' ``kind`` MAE (both legs)."""
    maes = np.array([both_legs(r["fem_mae"], kind) for r in result.values()])
    return {"mean": float(maes.mean()), "best": float(maes.min()), "worst": float(maes.max()),
            "worst_over_best": float(maes.max() / max(maes.min(), 1e-12))}
