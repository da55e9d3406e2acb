"""The paper's closed-loop findings, checked per virtual subject ("holds for k of n").

The paper's online test (Sec. III): two new users on a treadmill at 0.14 and 0.19 m/s, the
therapist changing one feature at a time; raising the clearance raised the hip and knee
ROM, raising the step velocity raised the joint velocities, a longer step (0.34 m) raised
the hip ROM (~+20 deg) and the knee ROM (~+40 deg). Here every subject walks every setting
at both speeds as a guided wearer (strength and guidance set by the caller; the paper's
users: healthy, following the exo: 1 and 1), in one batch of closed loops; a finding holds
for a subject at a speed when the metric is larger at the high setting than at the low one.
The knee's response to step length is reported, not asserted: slow walking with longer steps
does not need more knee ROM (at 0.1-0.25 m/s the generator's gait, and the controller's
reference open loop, take a longer step with 3 deg less knee ROM: docs/timing/open_loop.json).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jexo.evaluate import timing
from jexo.sim.sweep import FACTORS, SweepSpec, run_rows

# feature: (low, high) operator-set values (both legs), metrics that should rise, claim.
EXPERIMENTS = {
    "step_length": ((0.18, 0.34), ("rom_hip",), "a longer step length raises hip ROM"),
    "clearance": ((0.06, 0.16), ("rom_hip", "rom_knee"),
                  "raising clearance raises hip and knee ROM"),
    "step_velocity": ((0.12, 0.32), ("rms_velocity_hip", "rms_velocity_knee"),
                      "raising step velocity raises joint velocities"),
}
REPORTED = {"step_length": ("rom_knee",)}  # measured and shown, not a paper claim we test
TRACKED = {"step_length": "step_length", "clearance": "step_clearance",
           "step_velocity": "step_velocity"}


@dataclasses.dataclass(frozen=True)
class Protocol:
    """Sizes of the check (defaults: the issue's >= 20 subjects at both paper speeds)."""

    subjects: int = 20
    speeds: tuple[float, ...] = (0.14, 0.19)
    duration_s: float = 18.0  # settling (5 strides) and >= 4 measured strides at 0.14 m/s
    strength: float = 1.0
    guidance: float = 1.0
    seed: int = 0


def protocol_rows(protocol: Protocol) -> list[dict]:
    """One design row per subject x speed x (feature, low/high)."""
    rows = []
    for subject in range(protocol.subjects):
        for speed in protocol.speeds:
            for factor, (values, _, _) in EXPERIMENTS.items():
                for value in values:
                    rows.append(dict(FACTORS) | {
                        "subject": subject, "speed": speed, factor: value,
                        "strength": protocol.strength, "guidance": protocol.guidance,
                        "experiment": factor})
    return rows


def run_protocol(model, params, step_fn, protocol: Protocol = Protocol(), *,
                 config=None, chunk: int = 64, mesh=None, progress: bool = True):
    """Run the protocol; returns (rows with metrics and tracking, summary dict)."""
    spec = SweepSpec({}, protocol.duration_s, protocol.seed)
    rows, _ = run_rows(model, params, step_fn, protocol_rows(protocol), spec,
                       config=config, chunk=chunk, mesh=mesh, progress=progress)
    if rows is None:  # a process other than 0 of a distributed run: no table here
        return None, None
    return rows, summarize(rows, protocol)


def _pairs(rows, factor, speed):
    """{subject: (low row, high row)} for one experiment at one speed."""
    low, high = EXPERIMENTS[factor][0]
    pick = {(r["subject"], r[factor]): r for r in rows
            if r["experiment"] == factor and r["speed"] == speed}
    return {s: (pick[(s, low)], pick[(s, high)]) for s, v in pick if v == low
            and (s, high) in pick}


def summarize(rows: list[dict], protocol: Protocol) -> dict:
    """Findings (k of n subjects, per speed and overall), power, tracking, safety."""
    findings = []
    for factor, (values, rising, claim) in EXPERIMENTS.items():
        for metric in (*rising, *REPORTED.get(factor, ())):
            per_speed, all_deltas = {}, []
            for speed in protocol.speeds:
                deltas = [hi[metric] - lo[metric]
                          for lo, hi in _pairs(rows, factor, speed).values()]
                all_deltas += deltas
                per_speed[f"{speed:g}"] = _count(deltas, metric)
            findings.append({"claim": f"{claim} ({metric})" if metric in rising else
                             f"{factor} {values[0]} -> {values[1]}: {metric} (reported)",
                             "factor": factor, "metric": metric, "values": list(values),
                             "tested": metric in rising, **_count(all_deltas, metric),
                             "per_speed": per_speed})
    power = {}
    for speed in protocol.speeds:
        for joint in ("hip", "knee"):
            per_subject = [np.mean([r[f"power_{joint}"] for r in rows
                                    if r["speed"] == speed and r["subject"] == s])
                           for s in range(protocol.subjects)]
            power[f"{joint}@{speed:g}"] = _spread(per_subject)
    for joint in ("hip", "knee"):
        per_subject = [np.mean([r[f"power_{joint}"] for r in rows if r["subject"] == s])
                       for s in range(protocol.subjects)]
        power[joint] = _spread(per_subject) | {
            "assistive_subjects": int(np.sum(np.array(per_subject) < 0)),
            "subjects": protocol.subjects}
    tracking = []
    for factor, (values, _, _) in EXPERIMENTS.items():
        kind = TRACKED[factor]
        for speed in protocol.speeds:
            for value in values:
                group = [r for r in rows if r["experiment"] == factor and r["speed"] == speed
                         and r[factor] == value]
                errors = np.array([r[f"error_{kind}"] for r in group], float)
                moved = np.array([r[f"moved_{kind}"] for r in group], float)
                reference = np.array([r.get(f"reference_{kind}", np.nan) for r in group],
                                     float)
                realized = np.array([r[f"realized_{kind}"] for r in group], float)
                tracking.append({
                    "feature": kind, "speed": speed, "commanded": value,
                    "realized_median": _nanmedian([r[f"realized_{kind}"] for r in group]),
                    "reference_median": _nanmedian(reference),
                    "intended_median": _nanmedian([r[f"intended_{kind}"] for r in group]),
                    "abs_error_median": _nanmedian(np.abs(errors)),
                    "abs_error_p90": _nanpercentile(np.abs(errors), 90),
                    "moved_median": _nanmedian(moved),
                    # the wearer's part of the error (the rest is the controller's reference)
                    "follow_error_median": _nanmedian(np.abs(realized - reference)),
                    "conditions": len(group)})
    return {
        "protocol": dataclasses.asdict(protocol),
        "findings": findings, "power_w": power, "tracking": tracking,
        "closed_loop_lag": timing.summarize_closed_loop_lags(rows),
        "falls": int(sum(bool(r["fell"]) or bool(r["unstable"]) for r in rows)),
        "fallback_share_max": float(max(r["fallback_share"] for r in rows)),
        "conditions": len(rows)}


def _count(deltas, metric) -> dict:
    deltas = np.asarray(deltas, float)
    scale = np.degrees(1.0) if metric.startswith("rom") else 1.0  # ROM deltas in degrees
    unit = "deg" if metric.startswith("rom") else "rad/s" if "velocity" in metric else ""
    return {"holds": int(np.sum(deltas > 0)), "n": int(len(deltas)),
            "delta_median": float(np.median(deltas) * scale) if len(deltas) else float("nan"),
            "delta_p10": float(np.percentile(deltas, 10) * scale) if len(deltas) else
            float("nan"),
            "delta_p90": float(np.percentile(deltas, 90) * scale) if len(deltas) else
            float("nan"),
            "unit": unit}


def _spread(values) -> dict:
    values = np.asarray(values, float)
    return {"mean": float(values.mean()), "std": float(values.std()),
            "min": float(values.min()), "max": float(values.max())}


def _nanmedian(x) -> float:
    x = np.asarray(x, float)
    return float(np.nanmedian(x)) if np.any(np.isfinite(x)) else float("nan")


def _nanpercentile(x, q) -> float:
    x = np.asarray(x, float)
    return float(np.nanpercentile(x, q)) if np.any(np.isfinite(x)) else float("nan")


def markdown(summary: dict) -> list[str]:
    """The findings table, power and tracking as markdown lines (findings.md, the report)."""
    p = summary["protocol"]
    lines = [f"Guided wearer (strength {p['strength']:g}, guidance {p['guidance']:g}), "
             f"{p['subjects']} virtual subjects x speeds {', '.join(map(str, p['speeds']))} "
             f"m/s, {p['duration_s']:g} s per setting; falls/unstable: {summary['falls']} of "
             f"{summary['conditions']}, largest fallback share "
             f"{summary['fallback_share_max']:.3f}.", "",
             "| finding | holds (all speeds) | per speed | median change [p10, p90] |",
             "|---|---|---|---|"]
    for f in summary["findings"]:
        speeds = ", ".join(f"{k} m/s: {v['holds']}/{v['n']}" for k, v in f["per_speed"].items())
        lines.append(f"| {f['claim']} | {f['holds']} of {f['n']} | {speeds} | "
                     f"{f['delta_median']:+.2f} [{f['delta_p10']:+.2f}, {f['delta_p90']:+.2f}]"
                     f" {f['unit']} |")
    lines += ["", "| interaction power (per-subject means) | mean ± sd over subjects [W] | "
              "range [W] | assistive subjects |", "|---|---|---|---|"]
    for joint in ("hip", "knee"):
        w = summary["power_w"][joint]
        lines.append(f"| {joint} | {w['mean']:+.2f} ± {w['std']:.2f} | "
                     f"[{w['min']:+.2f}, {w['max']:+.2f}] | {w['assistive_subjects']} of "
                     f"{w['subjects']} |")
    lines += ["", "| commanded | speed [m/s] | realized (median) | exo reference | own intent "
              "| abs error median / p90 | walked vs reference | share moved |",
              "|---|---|---|---|---|---|---|---|"]
    for t in summary["tracking"]:
        lines.append(f"| {t['feature']} = {t['commanded']:g} | {t['speed']:g} | "
                     f"{t['realized_median']:.3f} | {t['reference_median']:.3f} | "
                     f"{t['intended_median']:.3f} | {t['abs_error_median']:.3f} / "
                     f"{t['abs_error_p90']:.3f} | {t['follow_error_median']:.3f} | "
                     f"{t['moved_median']:.2f} |")
    if summary.get("closed_loop_lag"):
        lines += timing.closed_loop_lag_markdown(summary["closed_loop_lag"])
    return lines
