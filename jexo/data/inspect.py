"""A trial at a glance: summary, one row per stride and leg, and every landing.

Used by ``jexo inspect``; the summary is plain JSON-ready data so that scripts and tests
read the same numbers the table shows.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jexo import names
from jexo.data.log import read_trial
from jexo.data.pipeline import PipelineConfig, ProcessedTrial, process_trial


def inspect_log(csv_path: str | Path, config: PipelineConfig | None = None) -> dict:
    """Read, validate and process one log; return :func:`summarize` of it."""
    trial = read_trial(csv_path)
    processed = process_trial(trial, config or PipelineConfig())
    summary = summarize(processed)
    time = trial.time
    summary.update(file=str(trial.path), samples_raw=len(time),
                   measured_rate_hz=float(1.0 / np.median(np.diff(time))))
    return summary


def summarize(p: ProcessedTrial) -> dict:
    """Trial summary, strides and landings of a processed trial (seconds, metres)."""
    strides = [{"leg": s.leg, "start_s": s.start_s, "end_s": s.end_s,
                "duration_s": s.duration_s, "step_height_m": s.step_height_m,
                "step_length_m": s.step_length_m, "step_clearance_m": s.step_clearance_m,
                "step_velocity_m_s": s.step_velocity_m_s} for s in p.strides]
    landings = [{"leg": s.leg, "time_s": s.time_s, "step_height_m": s.step_height_m,
                 "step_length_m": s.step_length_m} for s in p.landings]

    def mean_of(rows, key, leg):
        values = [r[key] for r in rows if r["leg"] == leg]
        return float(np.mean(values)) if values else None

    return {
        "trial": p.name,
        "subject_id": p.meta["subject_id"],
        "trial_condition": p.meta["trial_condition"],
        "controller_condition": p.meta["controller_condition"],
        "duration_s": float(p.time[-1] - p.time[0]),
        "samples_100hz": len(p.time),
        "event_source": p.event_source,
        "heel_strikes": {s: len(p.heel_strikes[s]) for s in names.SIDES},
        "complete_strides": {s: sum(r["leg"] == s for r in strides) for s in names.SIDES},
        "valid_fraction": float(np.mean(p.valid)),
        "mean_step_length_m": {s: mean_of(strides, "step_length_m", s) for s in names.SIDES},
        "mean_landing_step_length_m": {s: mean_of(landings, "step_length_m", s)
                                       for s in names.SIDES},
        "strides": strides,
        "landings": landings,
    }


def format_table(summary: dict) -> str:
    """The summary as the text ``jexo inspect`` prints."""
    def num(value, fmt=".3f"):
        return "-" if value is None else format(value, fmt)

    lines = [
        f"trial {summary['trial']}  subject {summary['subject_id']}  "
        f"{summary['trial_condition']} / {summary['controller_condition']}",
    ]
    if "file" in summary:
        lines.append(f"file {summary['file']}: {summary['samples_raw']} samples at "
                     f"{summary['measured_rate_hz']:.1f} Hz (median)")
    lines += [
        f"duration {summary['duration_s']:.2f} s, {summary['samples_100hz']} samples at 100 Hz, "
        f"{100 * summary['valid_fraction']:.0f} % inside complete strides of both legs",
        f"heel strikes (from {summary['event_source']}): "
        + ", ".join(f"{s} {summary['heel_strikes'][s]}" for s in names.SIDES)
        + "; complete strides: "
        + ", ".join(f"{s} {summary['complete_strides'][s]}" for s in names.SIDES),
        "mean step length [m]: strides "
        + ", ".join(f"{s} {num(summary['mean_step_length_m'][s])}" for s in names.SIDES)
        + "; landings "
        + ", ".join(f"{s} {num(summary['mean_landing_step_length_m'][s])}"
                    for s in names.SIDES),
        "",
        "leg  start [s]  end [s]     h [m]     l [m]     c [m]   v [m/s]",
    ]
    for r in summary["strides"]:
        lines.append(f"{r['leg']:>3}  {r['start_s']:9.3f} {r['end_s']:8.3f}  "
                     f"{r['step_height_m']:8.3f}  {r['step_length_m']:8.3f}  "
                     f"{r['step_clearance_m']:8.3f}  {r['step_velocity_m_s']:8.3f}")
    if not summary["strides"]:
        lines.append("  (no complete stride: a stride needs two heel strikes of one leg)")
    lines += ["", "landings: leg  time [s]     h [m]     l [m]"]
    for r in summary["landings"]:
        lines.append(f"          {r['leg']:>3}  {r['time_s']:8.3f}  {r['step_height_m']:8.3f}  "
                     f"{r['step_length_m']:8.3f}")
    return "\n".join(lines)
