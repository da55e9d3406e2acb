"""Evaluation plots (matplotlib, Agg): features over time (like the paper's Fig. 3), joint
trajectories over the gait cycle, predicted vs true, and the command response."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jexo.data.dataset import Dataset
from jexo.evaluate.metrics import phase_percent
from jexo.evaluate.sweep import PHASE_ADVANCE
from jexo.names import FEATURES, JOINTS, TRIAL_CONDITIONS

SHOWN_FEATURES = ("step_height_l", "step_length_l", "step_clearance_l", "step_velocity_l")
SECONDS_PER_CONDITION = 20.0  # of one trial per condition in the time plot
COMMAND_RESPONSE_FILE = "command_response.png"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_features_over_time(pred: dict, data: Dataset, out_dir: Path) -> Path:
    """One trial per condition, one subject, back to back: true vs mu_f ± 2 sigma_f."""
    plt = _pyplot()
    subject = int(np.bincount(data.subject).argmax())
    segments = []
    for c in np.unique(data.condition):
        rows = np.flatnonzero((data.subject == subject) & (data.condition == c))
        if rows.size == 0:
            continue
        trial = np.bincount(data.trial[rows]).argmax()
        rows = rows[data.trial[rows] == trial]
        rows = rows[np.argsort(data.time[rows])]
        rows = rows[data.time[rows] - data.time[rows[0]] <= SECONDS_PER_CONDITION]
        segments.append((TRIAL_CONDITIONS[c], rows))
    fig, axes = plt.subplots(len(SHOWN_FEATURES), 1, figsize=(11, 8), sharex=True)
    offset = 0.0
    for name, rows in segments:
        t = data.time[rows] - data.time[rows[0]] + offset
        for ax, feature in zip(axes, SHOWN_FEATURES, strict=True):
            j = FEATURES.index(feature)
            mu, sd = pred["mu_f"][rows, j], pred["sigma_f"][rows, j]
            ax.fill_between(t, mu - 2 * sd, mu + 2 * sd, color="C0", alpha=0.25, lw=0)
            ax.plot(t, data.features[rows, j], "k.", ms=2)
            ax.plot(t, mu, "C0", lw=1)
        axes[0].text(offset, 1.02, name, transform=axes[0].get_xaxis_transform(), fontsize=8)
        for ax in axes:
            ax.axvline(offset, color="0.7", lw=0.8)
        offset = t[-1] + 1.0
    for ax, feature in zip(axes, SHOWN_FEATURES, strict=True):
        ax.set_ylabel(feature.replace("_", " "), fontsize=8)
    axes[-1].set_xlabel("time within trial, trials back to back [s]")
    fig.suptitle(f"FEM: true (dots) vs predicted mean ± 2σ, subject {data.subjects[subject]}")
    fig.tight_layout()
    path = out_dir / "features_over_time.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_joints_over_cycle(pred: dict, data: Dataset, out_dir: Path, bins: int = 50) -> Path:
    """Mean joint angle per left-leg gait-phase bin and condition: true vs controller."""
    plt = _pyplot()
    phase = phase_percent(data.features[:, FEATURES.index("phase_cos_l")],
                          data.features[:, FEATURES.index("phase_sin_l")])
    which = np.minimum((phase / 100.0 * bins).astype(int), bins - 1)
    centers = (np.arange(bins) + 0.5) * 100.0 / bins
    fig, axes = plt.subplots(1, len(JOINTS), figsize=(14, 3.6))
    for k, c in enumerate(np.unique(data.condition)):
        in_c = data.condition == c
        for j, (ax, joint) in enumerate(zip(axes, JOINTS, strict=True)):
            true = np.full(bins, np.nan)
            got = np.full(bins, np.nan)
            for b in range(bins):
                sel = in_c & (which == b)
                if sel.any():
                    true[b] = np.degrees(data.kinematics[sel, j].mean())
                    got[b] = np.degrees(pred["mean"][sel, j].mean())
            label = TRIAL_CONDITIONS[c]
            ax.plot(centers, true, color=f"C{k}", lw=1.5, label=f"{label} true")
            ax.plot(centers, got, color=f"C{k}", lw=1.2, ls="--", label=f"{label} pred")
            ax.set_title(joint)
            ax.set_xlabel("gait phase (left) [%]")
    axes[0].set_ylabel("angle [deg]")
    axes[-1].legend(fontsize=6, ncol=2)
    fig.suptitle("Joint angles over the gait cycle: true (solid) vs controller mean (dashed)")
    fig.tight_layout()
    path = out_dir / "joints_over_cycle.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_command_response(result: dict, path: str | Path) -> Path:
    """Commanded vs implied (step length, foot lift) and ROM / RMS velocity per sweep."""
    plt = _pyplot()
    panels = [("step_length", "implied_step_length_m", "implied step length [m]", True),
              ("step_clearance", "implied_foot_lift_m", "implied foot lift [m]", True),
              ("step_length", ("hip_rom_deg", "knee_rom_deg"), "reference ROM [deg]", False),
              ("step_clearance", ("hip_rom_deg", "knee_rom_deg"), "reference ROM [deg]", False),
              ("step_velocity", ("hip_rms_velocity_rad_s", "knee_rms_velocity_rad_s"),
               "RMS reference velocity [rad/s]", False),
              (PHASE_ADVANCE, "hip_lead_pct", "hip reference lead [% cycle]", True)]
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5))
    for ax, (kind, keys, ylabel, identity) in zip(axes.ravel(), panels, strict=True):
        if kind not in result:
            ax.set_visible(False)
            continue
        s = result[kind]
        x = np.asarray(s["values"])
        for key in (keys,) if isinstance(keys, str) else keys:
            ax.plot(x, s[key], "o-", label=key.split("_")[0] if not identity else "reference")
        if identity:
            ax.plot(x, x, "k--", lw=1, label="commanded")
        ax.set_xlabel(f"commanded {kind.replace('_', ' ')} [{s['unit']}]")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Command response on held-out subjects (level walking, same override on both "
                 "legs)")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
