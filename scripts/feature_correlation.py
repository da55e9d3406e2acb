"""How independent are the gait features in a cohort? Correlation matrices, printed and as JSON.

Reads every log of a cohort directory (``jexo generate`` output, or a lab's own logs) through
the data pipeline, takes each complete stride of each leg (the paper's landing step height
h, landing step length l, clearance c and step velocity v = l / stride duration) with the
stride's hip and knee range of motion, and reports the Pearson correlation matrix of
(l, c, v, h, hip ROM, knee ROM) over the whole cohort, per walking-speed band (the belt or
walking speed of the segment the stride lies in, from the sidecar's ``segments``; trials
without it use their ``speed_m_s``), per terrain, and for self-selected vs instructed
strides (the sidecar's ``instructed`` segments, see :mod:`jexo.data.synthetic.instructed`).

    python scripts/feature_correlation.py runs/cohort [--json FILE] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

VARIABLES = ("step_length", "step_clearance", "step_velocity", "step_height", "hip_rom",
             "knee_rom")
SPEED_BANDS_M_S = ((0.08, 0.25), (0.25, 0.4), (0.4, 0.8), (0.8, 1.2), (1.2, 2.0))


def trial_strides(path: str) -> list[dict]:
    """One row per complete stride of a log: features, ROMs, speed, terrain, instruction."""
    from jexo.data.log import read_trial
    from jexo.data.pipeline import process_trial

    trial = process_trial(read_trial(path))
    segments = trial.meta.get("segments") or []
    rows = []
    for s in trial.strides:
        inside = (trial.time >= s.start_s) & (trial.time <= s.end_s)
        j = 0 if s.leg == "l" else 1
        hip = trial.kinematics[inside, j]
        knee = trial.kinematics[inside, 2 + j]
        mid = 0.5 * (s.start_s + s.end_s)
        seg = next((g for g in segments
                    if g["start_s"] <= mid < g["start_s"] + g["duration_s"]), None)
        speed = seg["speed_m_s"] if seg else trial.meta.get("speed_m_s")
        rows.append({"step_length": s.step_length_m, "step_clearance": s.step_clearance_m,
                     "step_velocity": s.step_velocity_m_s, "step_height": s.step_height_m,
                     "hip_rom": float(np.degrees(np.ptp(hip))),
                     "knee_rom": float(np.degrees(np.ptp(knee))),
                     "speed_m_s": np.nan if speed is None else float(speed),
                     "terrain": seg["condition"] if seg else trial.meta["trial_condition"],
                     "instructed": bool(seg and seg.get("instruction")),
                     "subject": str(trial.meta["subject_id"]), "trial": trial.name})
    return rows


def correlation(rows: list[dict]) -> dict:
    """Pearson r between every pair of :data:`VARIABLES` (NaN where one is constant)."""
    if len(rows) < 3:
        return {"n": len(rows), "r": None}
    x = np.array([[r[v] for v in VARIABLES] for r in rows], dtype=np.float64)
    sd = x.std(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.corrcoef(x, rowvar=False)
    r[:, sd < 1e-9] = np.nan
    r[sd < 1e-9, :] = np.nan
    return {"n": len(rows), "r": {a: {b: _round(r[i, k]) for k, b in enumerate(VARIABLES)}
                                  for i, a in enumerate(VARIABLES)},
            "ranges": {v: [_round(x[:, i].min()), _round(x[:, i].max())]
                       for i, v in enumerate(VARIABLES)}}


def within_speed_correlation(rows: list[dict]) -> dict:
    """Correlations at a fixed belt speed: each variable centred on the mean of the strides
    that share its segment's speed (same trial, same speed), then pooled."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["trial"], round(r["speed_m_s"], 4)), []).append(r)
    centred = []
    for members in groups.values():
        if len(members) < 3:
            continue
        means = {v: np.mean([m[v] for m in members]) for v in VARIABLES}
        centred.extend({**m, **{v: m[v] - means[v] for v in VARIABLES}} for m in members)
    return correlation(centred)


def _round(value: float) -> float | None:
    return None if not np.isfinite(value) else round(float(value), 3)


def summarise(rows: list[dict]) -> dict:
    """The correlation matrices the report shows (see the module docstring)."""
    level = [r for r in rows if r["terrain"] == "level"]
    out = {"all": correlation(rows), "level": correlation(level),
           "self_selected": correlation([r for r in rows if not r["instructed"]]),
           "instructed": correlation([r for r in rows if r["instructed"]]),
           "terrain": {}, "level_speed_band": {}}
    for terrain in sorted({r["terrain"] for r in rows}):
        out["terrain"][terrain] = correlation([r for r in rows if r["terrain"] == terrain])
    instructed_level = [r for r in level if r["instructed"]]
    out["instructed_level_speed_band"] = {}
    for lo, hi in SPEED_BANDS_M_S:
        key = f"{lo:.2f}-{hi:.2f}"
        out["level_speed_band"][key] = correlation(
            [r for r in level if lo <= r["speed_m_s"] < hi])
        out["instructed_level_speed_band"][key] = correlation(
            [r for r in instructed_level if lo <= r["speed_m_s"] < hi])
    out["instructed_level_fixed_speed"] = within_speed_correlation(instructed_level)
    return out


def _print_matrix(title: str, block: dict) -> None:
    print(f"\n{title}  (n = {block['n']} strides)")
    if block["r"] is None:
        print("  too few strides")
        return
    short = {"step_length": "l", "step_clearance": "c", "step_velocity": "v",
             "step_height": "h", "hip_rom": "hipROM", "knee_rom": "kneeROM"}
    print(" " * 9 + "".join(f"{short[v]:>9}" for v in VARIABLES))
    for a in VARIABLES:
        cells = "".join("      nan" if block["r"][a][b] is None else f"{block['r'][a][b]:9.2f}"
                        for b in VARIABLES)
        print(f"{short[a]:>9}{cells}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cohort", help="directory of logs (searched recursively)")
    parser.add_argument("--json", default=None, metavar="FILE",
                        help="write the matrices here (default: COHORT/feature_correlation.json)")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    paths = sorted(str(p) for p in Path(args.cohort).rglob("*.csv"))
    if not paths:
        print(f"{args.cohort}: no .csv logs found", file=sys.stderr)
        return 2
    with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn")) as pool:
        rows = [row for part in pool.map(trial_strides, paths) for row in part]
    report = {"cohort": str(args.cohort), "trials": len(paths), **summarise(rows)}
    _print_matrix("all strides", report["all"])
    for name, block in (("all", report["all"]), ("instructed", report["instructed"])):
        if block["r"] is not None:
            print(f"ranges ({name}): " + ", ".join(f"{v} {lo}..{hi}"
                                                   for v, (lo, hi) in block["ranges"].items()))
    _print_matrix("level walking", report["level"])
    _print_matrix("self-selected strides", report["self_selected"])
    _print_matrix("instructed strides", report["instructed"])
    for band, block in report["level_speed_band"].items():
        _print_matrix(f"level walking at {band} m/s", block)
    for band, block in report["instructed_level_speed_band"].items():
        _print_matrix(f"instructed level walking at {band} m/s", block)
    _print_matrix("instructed level walking at a fixed belt speed (centred per speed)",
                  report["instructed_level_fixed_speed"])
    for terrain, block in report["terrain"].items():
        _print_matrix(f"terrain {terrain}", block)
    out = Path(args.json) if args.json else Path(args.cohort) / "feature_correlation.json"
    out.write_text(json.dumps(report, indent=1))
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
