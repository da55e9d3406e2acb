"""Real normative gait per walking speed (Schwartz et al. 2008), bundled; see README.md.

:func:`load_groups` returns, per speed group, the mean and SD curves of hip and knee
flexion (degrees, 51 points from foot contact), the ipsilateral foot-off (% of the cycle)
and the dimensionless speed, cadence and step length (mean, SD).
"""

from __future__ import annotations

import csv
from functools import cache
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
GROUPS = ("very_slow", "slow", "free", "fast", "very_fast")
FOOT_OFF_PCT = {"very_slow": 68.0, "slow": 62.0, "free": 59.0, "fast": 58.0, "very_fast": 56.0}


@cache
def load_groups() -> dict[str, dict]:
    """``{group: {"phase", "hip_mean", "hip_sd", "knee_mean", "knee_sd", "pelvis_mean",
    "foot_off_pct", "speed", "cadence", "step_length"}}`` (curves (51,) deg; the last three
    dimensionless ``(mean, sd)``)."""
    dims: dict[tuple[str, str], tuple[float, float]] = {}
    with open(HERE / "schwartz2008_speed_groups_dimensionless.csv") as f:
        for row in csv.DictReader(f):
            key = row["variable"].replace("Dimensionless ", "").lower().replace(" ", "_")
            dims[(key, row["speed_group"])] = (float(row["mean"]), float(row["sd"]))
    out = {}
    for group in GROUPS:
        with open(HERE / f"schwartz2008_{group}.csv") as f:
            rows = list(csv.DictReader(f))
        col = {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}
        out[group] = {
            "phase": col["cycle_pct"],
            "hip_mean": col["hip_flexion_mean_deg"], "hip_sd": col["hip_flexion_sd_deg"],
            "knee_mean": col["knee_flexion_mean_deg"], "knee_sd": col["knee_flexion_sd_deg"],
            "pelvis_mean": col["pelvic_tilt_mean_deg"],
            "foot_off_pct": FOOT_OFF_PCT[group],
            "speed": dims[("speed", group)], "cadence": dims[("cadence", group)],
            "step_length": dims[("step_length", group)],
        }
    return out
