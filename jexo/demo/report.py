"""The demo's report: ``report.md`` with the figures and one table, paper beside ours."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

# Paper Sec. III (validation users; online test with 2 new users).
PAPER_FEM_MAE_CM = {"step_height": (3.1, 5.0), "step_length": (2.6, 2.0),
                    "step_velocity": (1.6, 1.1), "step_clearance": (2.7, 1.9)}
PAPER_CPM_R2 = 0.68
PAPER_POWER_W = {"hip": (-2.05, 1.6), "knee": (-0.6, 1.39)}
PAPER_LATENCY_MS = 20.0  # full inference, TFLite + concurrent.futures (about 50 Hz)
UNIT = {"step_height": "cm", "step_length": "cm", "step_clearance": "cm",
        "step_velocity": "cm/s"}


def headline(eval_summary: dict, loop_summary: dict) -> list[dict]:
    """Rows of the paper-vs-ours table: metric, unit, paper, ours (validation / external)."""
    rows = []
    val, ext = eval_summary.get("validation", {}), eval_summary.get("external", {})
    for kind, (mean, std) in PAPER_FEM_MAE_CM.items():
        ours = [_mean_sides(d.get("fem_mae", {}), kind) * 100 for d in (val, ext)]
        rows.append({"metric": f"FEM MAE {kind.replace('_', ' ')}", "unit": UNIT[kind],
                     "paper": f"{mean} ± {std}", "validation": ours[0], "external": ours[1]})
    rows.append({"metric": "gait phase error", "unit": "% cycle", "paper": "–",
                 "validation": _mean_dict(val.get("phase_error_pct", {})),
                 "external": _mean_dict(ext.get("phase_error_pct", {}))})
    rows.append({"metric": "CPM R²", "unit": "", "paper": f"{PAPER_CPM_R2}",
                 "validation": val.get("cpm_r2", {}).get("overall", math.nan),
                 "external": ext.get("cpm_r2", {}).get("overall", math.nan)})
    for part in ("fem", "cpm"):
        rows.append({"metric": f"{part.upper()} 2σ coverage", "unit": "", "paper": "–",
                     "validation": _get(val, "calibration", part, "coverage_2sigma"),
                     "external": _get(ext, "calibration", part, "coverage_2sigma")})
    power = loop_summary.get("power_w", {})
    for joint, (mean, std) in PAPER_POWER_W.items():
        ours = power.get(joint, {})
        rows.append({"metric": f"interaction power {joint} (closed loop)", "unit": "W",
                     "paper": f"{mean} ± {std}",
                     "validation": "–",
                     "external": f"{ours.get('mean', math.nan):.2f} ± "
                                 f"{ours.get('std', math.nan):.2f}"})
    latency = eval_summary.get("latency_ms")
    if latency is not None:
        rows.append({"metric": "full inference latency (median, this machine)", "unit": "ms",
                     "paper": f"≈ {PAPER_LATENCY_MS:.0f}", "validation": "–",
                     "external": latency})
    return rows


def write_report(out: Path, train: dict, eval_summary: dict, loop_summary: dict) -> Path:
    """Write ``out/report.md`` (+ ``report.json``) and return its path."""
    out = Path(out)
    rows = headline(eval_summary, loop_summary)
    lines = [
        "# jexo demo report",
        "",
        "The paper's study (Vianello et al.) replayed on **synthetic** virtual subjects: the",
        "numbers below are ours on generated data, beside the paper's on 9 real users.",
        "They show that the pipeline works end to end, not how it would do on patients.",
        "",
        f"- training windows: {train.get('windows')}, validation subjects: "
        f"{', '.join(train.get('validation_subjects', []))}, training time "
        f"{train.get('seconds', math.nan):.0f} s (FEM {train.get('fem_epochs')} epochs, "
        f"CPM {train.get('cpm_epochs')} epochs)",
        "- *validation*: the 2 held-out subjects of the 9; *external*: 2 more subjects "
        "generated with another seed (the paper's online-test users), closed loop in MJX.",
        "",
        "| metric | unit | paper | ours, validation | ours, external (synthetic) |",
        "|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(f"| {row['metric']} | {row['unit']} | {row['paper']} | "
                     f"{_fmt(row['validation'])} | {_fmt(row['external'])} |")
    segments = loop_summary.get("segments", [])
    if segments:
        lines += ["", "## Closed loop (paper Fig. 2 protocol, MJX)", "",
                  "| segment | hip power [W] | knee power [W] | hip ROM [deg] | knee ROM [deg] "
                  "| falls |", "|---|---|---|---|---|---|"]
        for seg in segments:
            lines.append(f"| {seg['name']} | {_fmt(seg['power_hip_w'])} | "
                         f"{_fmt(seg['power_knee_w'])} | {_fmt(seg['rom_hip_deg'])} | "
                         f"{_fmt(seg['rom_knee_deg'])} | {_fmt(seg.get('falls'))} |")
    lines += command_response_section(eval_summary.get("external", {}).get("command_response"))
    if loop_summary.get("findings_md"):
        lines += ["", "## The paper's findings per virtual subject (closed loop, MJX)", "",
                  *loop_summary["findings_md"]]
    figures = [*eval_summary.get("validation", {}).get("plots", []),
               *loop_summary.get("plots", [])]
    if figures:
        lines += ["", "## Figures", ""]
        for fig in figures:
            rel = os.path.relpath(fig, out)
            lines += [f"![{Path(fig).stem}]({rel})", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    (out / "report.json").write_text(json.dumps({"rows": rows, "train": train,
                                                 "evaluate": eval_summary,
                                                 "closed_loop": loop_summary},
                                                indent=1, default=float) + "\n")
    return path


def command_response_section(response: dict | None) -> list[str]:
    """Markdown lines: how the reference answers each override (jexo.evaluate.sweep)."""
    if not response:
        return []
    lines = ["", "## Command response (external subjects, level walking, same override on "
             "both legs)", ""]
    if "skipped" in response:
        return [*lines, f"Not measured: {response['skipped']}"]
    lines += ["| override | hip ROM [deg] | knee ROM [deg] | hip RMS velocity [rad/s] | "
              "knee RMS velocity [rad/s] | implied step length [cm] | implied foot lift [cm] |",
              "|---|---|---|---|---|---|---|"]
    for kind in ("step_length", "step_clearance", "step_velocity", "step_height",
                 "phase_advance"):
        s = response.get(kind)
        if not s:
            continue
        lines.append(
            f"| {kind.replace('_', ' ')} {s['change_from']:g} → {s['change_to']:g} {s['unit']} "
            f"| {s['hip_rom_change_deg']:+.1f} | {s['knee_rom_change_deg']:+.1f} "
            f"| {s['hip_rms_velocity_change_rad_s']:+.2f} "
            f"| {s['knee_rms_velocity_change_rad_s']:+.2f} "
            f"| {100 * s['implied_step_length_change_m']:+.1f} "
            f"| {100 * s['implied_foot_lift_change_m']:+.1f} |")
    lines.append("")
    for kind in ("step_length", "step_clearance", "phase_advance"):
        s = response.get(kind, {})
        if "tracks" in s:
            lo, hi = s["tracking_range"]
            rising = ", ".join(f"{q} {'monotonic' if ok else 'NOT monotonic'}"
                               for q, ok in s["monotonic"].items())
            lines.append(f"- {kind.replace('_', ' ')}: {s['tracks']} against the command over "
                         f"{lo:g}–{hi:g} {s['unit']}: slope {s['tracking_slope']:.2f}, largest "
                         f"error {s['tracking_max_error']:.3g} {s['unit']}; over the whole "
                         f"range: {rising}")
    goals = response.get("goals", {})
    if goals:
        met = sum(g["met"] for g in goals.values())
        lines.append(f"- command-response goals met (jexo/evaluate/goals.py): {met} of "
                     f"{len(goals)} ("
                     + "; ".join(f"{name} {g['value']:.3g} {g['target']}"
                                 f"{'' if g['met'] else ' MISSED'}"
                                 for name, g in goals.items()) + ")")
    return lines


def _mean_sides(mae: dict, kind: str) -> float:
    values = [mae[k] for k in (f"{kind}_l", f"{kind}_r") if k in mae]
    return sum(values) / len(values) if values else math.nan


def _mean_dict(d: dict) -> float:
    return sum(d.values()) / len(d) if d else math.nan


def _get(d: dict, *keys) -> float:
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return math.nan
        d = d[k]
    return d


def _fmt(value) -> str:
    if isinstance(value, float):
        return "–" if math.isnan(value) else f"{value:.3g}"
    return "–" if value is None else str(value)
