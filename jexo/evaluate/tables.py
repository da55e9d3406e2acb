"""Plain-text tables of an evaluation: accuracy beside the paper, and the command response."""

from __future__ import annotations

from typing import Any

from jexo.evaluate.accuracy import STEP_FEATURES, STEP_KINDS
from jexo.evaluate.per_subject import both_legs
from jexo.evaluate.sweep import SWEEPS
from jexo.names import SIDES


def format_table(result: dict[str, Any]) -> str:
    """A plain-text table of the headline numbers beside the paper's."""
    lines = [f"{'metric':<34}{'jexo':>12}{'paper':>12}  unit"]
    for f in STEP_FEATURES:
        unit, scale = ("cm/s", 100.0) if "velocity" in f else ("cm", 100.0)
        lines.append(f"{'FEM MAE ' + f:<34}{result['fem_mae'][f] * scale:>12.2f}"
                     f"{result['paper']['fem_mae'][f] * scale:>12.2f}  {unit}")
    for s in SIDES:
        lines.append(f"{'phase error ' + s:<34}{result['phase_error_pct'][s]:>12.2f}"
                     f"{'-':>12}  % cycle")
    lines.append(f"{'CPM R2 overall (true features)':<34}{result['cpm_r2']['overall']:>12.3f}"
                 f"{result['paper']['cpm_r2']['overall']:>12.2f}")
    lines.append(f"{'controller R2 overall (windows)':<34}"
                 f"{result['controller_r2']['overall']:>12.3f}{'-':>12}")
    for part in ("fem", "cpm"):
        cal = result["calibration"][part]
        for name in ("coverage_1sigma", "coverage_2sigma", "nll"):
            ideal = {"coverage_1sigma": "0.683", "coverage_2sigma": "0.954", "nll": "-"}[name]
            lines.append(f"{part.upper() + ' ' + name:<34}{cal[name]:>12.3f}{ideal:>12}"
                         f"  {'(ideal)' if ideal != '-' else ''}")
    return "\n".join(lines)


def format_command_response_table(result: dict) -> str:
    """Plain-text command-response table: each sweep's change and tracking, goals."""
    lines = [f"{'override':<28}{'hip ROM':>10}{'knee ROM':>10}{'hip RMS v':>11}"
             f"{'knee RMS v':>11}{'step len':>10}{'foot lift':>10}",
             f"{'(change from -> to)':<28}{'[deg]':>10}{'[deg]':>10}{'[rad/s]':>11}"
             f"{'[rad/s]':>11}{'[cm]':>10}{'[cm]':>10}"]
    for kind in SWEEPS:
        if kind not in result:
            continue
        s = result[kind]
        label = f"{kind} {s['change_from']:g}->{s['change_to']:g} {s['unit']}"
        lines.append(f"{label:<28}{s['hip_rom_change_deg']:>+10.1f}"
                     f"{s['knee_rom_change_deg']:>+10.1f}"
                     f"{s['hip_rms_velocity_change_rad_s']:>+11.2f}"
                     f"{s['knee_rms_velocity_change_rad_s']:>+11.2f}"
                     f"{100 * s['implied_step_length_change_m']:>+10.1f}"
                     f"{100 * s['implied_foot_lift_change_m']:>+10.1f}")
    for kind in SWEEPS:
        if kind in result and "tracks" in result[kind]:
            s = result[kind]
            lo, hi = s["tracking_range"]
            lines.append(f"{kind}: {s['tracks']} vs command over {lo:g}-{hi:g}: slope "
                         f"{s['tracking_slope']:.2f}, max error {s['tracking_max_error']:.3g}; "
                         f"monotonic {s['monotonic']}")
    for name, g in result.get("goals", {}).items():
        lines.append(f"goal {name}: {g['value']:.3g} (target {g['target']}) "
                     f"{'met' if g['met'] else 'MISSED'}")
    return "\n".join(lines)


# The columns of a command-response summary row: (header, unit, sweep, key, scale, format).
SUMMARY_COLUMNS = (
    ("SL hipROM", "[deg]", "step_length", "hip_rom_change_deg", 1.0, "+.1f"),
    ("SL slope", "", "step_length", "tracking_slope", 1.0, ".2f"),
    ("SL maxerr", "[cm]", "step_length", "tracking_max_error", 100.0, ".1f"),
    ("CL kneeROM", "[deg]", "step_clearance", "knee_rom_change_deg", 1.0, "+.1f"),
    ("CL lift", "[cm]", "step_clearance", "implied_foot_lift_change_m", 100.0, "+.1f"),
    ("SV hipRMS", "[rad/s]", "step_velocity", "hip_rms_velocity_change_rad_s", 1.0, "+.2f"),
    ("SV kneeRMS", "[rad/s]", "step_velocity", "knee_rms_velocity_change_rad_s", 1.0, "+.2f"),
)


def format_command_response_rows(rows: list[tuple[str, dict]]) -> str:
    """One line per (label, command-response result): windows, subjects, each sweep's change
    (SL step length 0.18->0.34 m, CL clearance 0.06->0.16 m, SV step velocity 0.12->0.32
    m/s), the step-length tracking and the goals met. Rows per speed band, or the same band
    of two controllers one under the other (side by side)."""
    width = max([30, *(len(label) + 2 for label, _ in rows)])
    head = f"{'':<{width}}{'windows':>8}{'subj':>5}"
    unit = f"{'':<{width}}{'':>8}{'':>5}"
    for header, u, *_ in SUMMARY_COLUMNS:
        head += f"{header:>11}"
        unit += f"{u:>11}"
    lines = [head + f"{'goals':>7}", unit + f"{'met':>7}"]
    for label, response in rows:
        if "skipped" in response:
            lines.append(f"{label:<{width}}  not measured: {response['skipped']}")
            continue
        settings = response.get("settings", {})
        line = f"{label:<{width}}{settings.get('windows', 0):>8d}" \
               f"{len(settings.get('subjects', [])):>5d}"
        for _, _, kind, key, scale, fmt in SUMMARY_COLUMNS:
            value = response.get(kind, {}).get(key, float("nan"))
            line += f"{format(scale * value, fmt):>11}"
        goals = response.get("goals", {})
        met = f"{sum(g['met'] for g in goals.values())}/{len(goals)}"
        lines.append(line + f"{met:>7}")
        for name, why in settings.get("left_out", {}).items():
            lines.append(f"{'':<{width}}  left out {name}: {why}")
    return "\n".join(lines)


def format_per_subject_table(per_subject: dict[str, Any]) -> str:
    """One row per subject: who (height, step ratio) and the FEM's error, bias, coverage.

    MAE and bias are the means of the left and right feature [cm or cm/s]."""
    short = {"step_height": "stepH", "step_length": "stepL", "step_clearance": "clear",
             "step_velocity": "veloc"}
    head = f"{'subject':<10}{'height':>7}{'ratio':>7}{'windows':>8}"
    unit = f"{'':<10}{'[m]':>7}{'L/S':>7}{'':>8}"
    for kind in STEP_KINDS:
        head += f"{short[kind] + ' MAE':>12}{'bias':>7}"
        unit += f"{'[cm/s]' if kind == 'step_velocity' else '[cm]':>12}{'':>7}"
    lines = [head + f"{'cov2sig':>8}", unit]
    for name, r in per_subject["subjects"].items():
        height = "-" if r["height_m"] is None else f"{r['height_m']:.2f}"
        line = f"{name:<10}{height:>7}{r['step_length_ratio']:>7.2f}{r['windows']:>8d}"
        for kind in STEP_KINDS:
            line += (f"{100 * both_legs(r['fem_mae'], kind):>12.2f}"
                     f"{100 * both_legs(r['fem_bias'], kind):>+7.2f}")
        lines.append(line + f"{r['fem_coverage_2sigma']:>8.3f}")
    for kind in ("step_length", "step_velocity"):
        s = per_subject["spread"][kind]
        lines.append(f"{kind} MAE over subjects: mean {100 * s['mean']:.2f}, best "
                     f"{100 * s['best']:.2f}, worst {100 * s['worst']:.2f} "
                     f"(worst / best {s['worst_over_best']:.2f})")
    return "\n".join(lines)
