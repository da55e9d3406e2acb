"""Where a trained FEM's step-length error on new users comes from (issue 17).

    python scripts/step_length_error.py --model runs/train_default --data runs/unseen \
        [--json FILE] [--plot FILE.png]

Per window of the (unseen) logs: the error of the FEM mean for step_length_l/_r, broken
down by subject, by walking speed (trial's nominal speed), by terrain, by the leg's stride
phase at the window's last sample, and by how far ahead the labelled landing lies (the
label of a sample is the landing that ENDS its stride: early in the stride it is up to a
whole stride, > 1 s at slow speeds, beyond the 300 ms window). Beside the model's error two
floors that need no model: "persistence" (predict the stride's length by the previous
stride's, which a window right after a landing can see) and the per-subject mean offset
(a systematic miss on a new user shows as a large |mean error| per subject).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import jexo
from jexo.data.dataset import trial_windows
from jexo.data.log import read_trial
from jexo.data.pipeline import process_trial
from jexo.evaluate.predict import predict_feature_gaussian
from jexo.names import FEATURES, TRIAL_CONDITIONS
from jexo.propagate.step import StepConfig

PHASE_BINS = 5
SPEED_EDGES = (0.0, 0.3, 0.6, 0.9, 2.0)  # m/s
AHEAD_EDGES = (0.0, 0.3, 0.6, 0.9, 1.2, 10.0)  # s to the labelled landing


def window_rows(data: Path):
    """Per window (load_dataset's order): windows, and per leg the stride context."""
    windows, rows = [], []
    for csv in sorted(data.rglob("*.csv")):
        p = process_trial(read_trial(csv))
        w, ends = trial_windows(p)
        windows.append(w.astype(np.float32))
        t = p.time[ends]
        speed = p.meta.get("speed_m_s") or np.nan
        cond = TRIAL_CONDITIONS.index(p.meta["trial_condition"])
        subject = str(p.meta["subject_id"])
        for k, tt in enumerate(t):
            per_leg = []
            for leg in "lr":
                strides = [s for s in p.strides if s.leg == leg]
                starts = np.array([s.start_s for s in strides])
                j = int(np.searchsorted(starts, tt, side="right") - 1)
                s = strides[j]
                prev = strides[j - 1].step_length_m if j > 0 else np.nan
                per_leg.append(((tt - s.start_s) / s.duration_s, s.end_s - tt,
                                s.step_length_m, prev))
            rows.append((subject, cond, speed, per_leg, p.features[ends[k]]))
    return np.concatenate(windows), rows


def breakdown(err: np.ndarray, groups: np.ndarray) -> dict:
    out = {}
    for g in np.unique(groups):
        e = err[groups == g]
        out[str(g)] = {"n": int(len(e)), "mae_cm": round(float(np.mean(np.abs(e))) * 100, 2),
                       "mean_error_cm": round(float(np.mean(e)) * 100, 2)}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", required=True)
    parser.add_argument("--data", required=True)
    parser.add_argument("--json", default=None)
    parser.add_argument("--plot", default=None)
    args = parser.parse_args()

    controller = jexo.load(args.model)
    windows, rows = window_rows(Path(args.data))
    cfg = StepConfig(fem=controller.meta.fem, cpm=controller.meta.cpm)
    mu = predict_feature_gaussian(controller.params, windows, cfg)["mu_f"]
    report = {}
    for leg_index, leg in enumerate("lr"):
        column = FEATURES.index(f"step_length_{leg}")
        true = np.array([r[4][column] for r in rows])
        err = mu[:, column] - true
        phase = np.array([r[3][leg_index][0] for r in rows])
        ahead = np.array([r[3][leg_index][1] for r in rows])
        prev = np.array([r[3][leg_index][3] for r in rows])
        speed = np.array([r[2] for r in rows], float)
        speed_bin = np.digitize(np.nan_to_num(speed, nan=-1.0), SPEED_EDGES)
        report[leg] = {
            "mae_cm": round(float(np.mean(np.abs(err))) * 100, 2),
            "median_ae_cm": round(float(np.median(np.abs(err))) * 100, 2),
            "persistence_mae_cm": round(float(np.nanmean(np.abs(prev - true))) * 100, 2),
            "by_subject": breakdown(err, np.array([r[0] for r in rows])),
            "by_terrain": breakdown(err, np.array([TRIAL_CONDITIONS[r[1]] for r in rows])),
            "by_speed_bin_m_s": breakdown(err, np.array(
                [f"{SPEED_EDGES[b - 1]}-{SPEED_EDGES[b]}" if b > 0 else "varied"
                 for b in speed_bin])),
            "by_stride_phase": breakdown(err, np.minimum((phase * PHASE_BINS).astype(int),
                                                         PHASE_BINS - 1)),
            "by_lookahead_s": breakdown(err, np.digitize(ahead, AHEAD_EDGES)),
        }
    text = json.dumps(report, indent=1)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
        for leg in "lr":
            ph = report[leg]["by_stride_phase"]
            axes[0].plot([int(k) for k in ph], [v["mae_cm"] for v in ph.values()], "o-",
                         label=f"step_length_{leg}")
            su = report[leg]["by_subject"]
            axes[1].bar([f"{k}{leg}" for k in su], [v["mean_error_cm"] for v in su.values()])
        axes[0].set(xlabel=f"stride phase at window end (1/{PHASE_BINS})", ylabel="MAE [cm]")
        axes[0].legend()
        axes[1].set(ylabel="mean error per subject [cm]")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)


if __name__ == "__main__":
    main()
