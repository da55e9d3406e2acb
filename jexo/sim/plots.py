"""Figures like the paper's: kinematics per feature setting (Fig. 4), interaction power over
the gait cycle (Fig. 5), features over time through scenario changes (Fig. 2). Matplotlib
(Agg), PNG files; inputs are the rollout's :class:`~jexo.sim.types.Trace` arrays."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from jexo.names import FEATURES, JOINTS

PHASE_BINS = 50
SETTLE_S = 1.0  # leave the start from standing out of cycle averages


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def cycle_average(phase, values, bins: int = PHASE_BINS):
    """Mean of ``values`` (T, ...) per gait-phase bin of ``phase`` (T,) in % (NaN if empty)."""
    index = np.clip((np.asarray(phase) / 100.0 * bins).astype(int), 0, bins - 1)
    values = np.asarray(values, np.float64)
    out = np.full((bins, *values.shape[1:]), np.nan)
    for b in range(bins):
        if np.any(index == b):
            out[b] = values[index == b].mean(axis=0)
    return out


def _late(trace, i):
    return np.asarray(trace.time[i]) > SETTLE_S


def plot_kinematics_by_setting(trace, labels: list[str], path: str | Path, title: str = ""):
    """Left hip and knee angle over the left gait cycle, one line per condition (Fig. 4)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5), sharex=True)
    x = (np.arange(PHASE_BINS) + 0.5) * 100.0 / PHASE_BINS
    for i, label in enumerate(labels):
        late = _late(trace, i)
        curves = cycle_average(trace.phase[i][late, 0], trace.q[i][late][:, [0, 2]])
        for ax, column in zip(axes, (0, 1), strict=True):
            ax.plot(x, np.degrees(curves[:, column]), label=label)
    for ax, name in zip(axes, ("hip_l", "knee_l"), strict=True):
        ax.set_xlabel("gait cycle [%]")
        ax.set_ylabel(f"{name} [deg]")
    axes[1].legend(fontsize=7)
    fig.suptitle(title or "joint kinematics per setting")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_power_cycle(trace, path: str | Path, rows: list[int] | None = None):
    """Interaction power per joint over the gait cycle, mean +- sd over conditions (Fig. 5)."""
    plt = _pyplot()
    rows = list(range(trace.q.shape[0])) if rows is None else rows
    x = (np.arange(PHASE_BINS) + 0.5) * 100.0 / PHASE_BINS
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5), sharex=True)
    for ax, (kind, legs) in zip(axes, (("hip", (0, 1)), ("knee", (2, 3))), strict=True):
        curves = []
        for i in rows:
            late = _late(trace, i)
            for leg, joint in zip((0, 1), legs, strict=True):
                curves.append(cycle_average(trace.phase[i][late, leg],
                                            trace.power[i][late, joint]))
        curves = np.array(curves)
        with warnings.catch_warnings():  # phase bins no stride reached stay NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            mean, sd = np.nanmean(curves, axis=0), np.nanstd(curves, axis=0)
        ax.plot(x, mean, color="C0")
        ax.fill_between(x, mean - sd, mean + sd, color="C0", alpha=0.3)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_title(f"{kind} (negative = assistance)")
        ax.set_xlabel("gait cycle [%]")
        ax.set_ylabel("tau_int * dtheta [W]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_scenario(trace, segments: list[tuple[str, float, float]], path: str | Path):
    """Features (left leg) and stiffness over time through the scenario's segments (Fig. 2)."""
    plt = _pyplot()
    time = np.asarray(trace.time)
    kinds = ("step_length_l", "step_clearance_l", "step_velocity_l")
    fig, axes = plt.subplots(len(kinds) + 2, 1, figsize=(10, 9), sharex=True)
    for ax, name in zip(axes, kinds, strict=False):
        k = FEATURES.index(name)
        mu, sd = np.asarray(trace.mu_f)[:, k], np.asarray(trace.sigma_f)[:, k]
        ax.plot(time, mu, lw=0.8)
        ax.fill_between(time, mu - sd, mu + sd, alpha=0.3)
        ax.set_ylabel(name)
    for j, joint in enumerate(JOINTS[::2]):
        axes[-2].plot(time, np.degrees(np.asarray(trace.q)[:, 2 * j]), lw=0.8, label=joint)
    axes[-2].set_ylabel("angle [deg]")
    axes[-2].legend(fontsize=7)
    axes[-1].plot(time, np.asarray(trace.K)[:, 0], lw=0.8, label="K hip_l")
    axes[-1].plot(time, np.asarray(trace.K)[:, 2], lw=0.8, label="K knee_l")
    axes[-1].set_ylabel("K [Nm/rad]")
    axes[-1].set_xlabel("time [s]")
    axes[-1].legend(fontsize=7)
    for name, start, _ in segments:
        for ax in axes:
            ax.axvline(start, color="k", lw=0.5, ls="--")
        axes[0].annotate(name, (start, 1.0), xycoords=("data", "axes fraction"), fontsize=7,
                         va="bottom")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_commanded_vs_realized(rows: list[dict], path: str | Path, title: str = ""):
    """Realized (walked) and exo-reference features against the therapist's command.

    One panel per commanded feature kind found in ``rows`` (the sweep or findings table with
    :mod:`jexo.sim.tracking` columns); the diagonal is perfect tracking.
    """
    plt = _pyplot()
    kinds = [k for k in ("step_length", "step_clearance", "step_velocity")
             if any(np.isfinite(r.get(f"commanded_{k}", np.nan)) for r in rows)]
    if not kinds:
        kinds = ["step_length"]
    fig, axes = plt.subplots(1, len(kinds), figsize=(4.2 * len(kinds), 3.8), squeeze=False)
    for ax, kind in zip(axes[0], kinds, strict=True):
        got = [r for r in rows if np.isfinite(r.get(f"commanded_{kind}", np.nan))]
        cmd = np.array([r[f"commanded_{kind}"] for r in got])
        jitter = (np.random.default_rng(0).random(len(cmd)) - 0.5) * 0.004
        ax.plot(cmd + jitter, [r[f"realized_{kind}"] for r in got], "o", ms=3, alpha=0.6,
                label="walked")
        ax.plot(cmd - jitter, [r.get(f"reference_{kind}", np.nan) for r in got], "x", ms=3,
                alpha=0.6, label="exo reference")
        ax.plot(cmd, [r[f"intended_{kind}"] for r in got], ".", ms=2, color="0.6",
                label="own intent")
        lo = np.nanmin(np.r_[cmd, [r[f"realized_{kind}"] for r in got]]) if got else 0.0
        hi = np.nanmax(np.r_[cmd, [r[f"realized_{kind}"] for r in got]]) if got else 1.0
        ax.plot([lo, hi], [lo, hi], "k-", lw=0.6)
        ax.set_xlabel(f"commanded {kind} [m or m/s]")
        ax.set_ylabel(f"realized {kind}")
        ax.legend(fontsize=7)
    fig.suptitle(title or "command tracking (after the settling strides)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_findings(rows: list[dict], summary: dict, path: str | Path):
    """Per-subject change of each finding's metric (high minus low setting), per speed."""
    plt = _pyplot()
    findings = summary["findings"]
    fig, axes = plt.subplots(1, len(findings), figsize=(2.6 * len(findings), 3.6),
                             squeeze=False)
    speeds = summary["protocol"]["speeds"]
    for ax, f in zip(axes[0], findings, strict=True):
        low, high = f["values"]
        scale = np.degrees(1.0) if f["metric"].startswith("rom") else 1.0
        for i, speed in enumerate(speeds):
            pick = {(r["subject"], r[f["factor"]]): r[f["metric"]] for r in rows
                    if r["experiment"] == f["factor"] and r["speed"] == speed}
            deltas = [(pick[(s, high)] - pick[(s, low)]) * scale
                      for (s, v) in pick if v == low and (s, high) in pick]
            x = i + (np.random.default_rng(i).random(len(deltas)) - 0.5) * 0.3
            ax.plot(x, deltas, "o", ms=3, alpha=0.7)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_xticks(range(len(speeds)), [f"{s:g} m/s" for s in speeds])
        ax.set_title(f"{f['metric']}: {f['holds']}/{f['n']}\n{f['factor']} {low}->{high}",
                     fontsize=8)
        ax.set_ylabel(f"change [{f['unit'] or '-'}]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)
