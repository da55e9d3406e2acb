"""Fit the generator's level-walking shape to real normative gait, one speed group at a time.

For each Schwartz et al. 2008 speed group, the shape parameters of
:data:`jexo.data.synthetic.norms.LEVEL_SHAPE` that the foot paths are built from (heel rise,
foot pitch, stance knee keyframes, swing timing and lift, pelvis lead) are searched
(Nelder-Mead, bounded) so that the mean subject's hip and knee curves, which still come
from the foot paths by inverse kinematics, match the group's mean curves: squared error of
the knee curve, of the hip curve about its mean (the X2 measures the hip against the
backpack, Schwartz against the pelvis: offsets are not compared), and of hip ROM, knee ROM
and peak swing knee flexion. Stance share, step length and cadence are not fitted here:
they follow the data's own fits (``own_stance``, ``own_step_length`` in norms.py).

Prints the fitted table (paste into norms.py) and writes it as JSON.

    python scripts/fit_level_norms.py [--groups free slow] [--evals 400] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from scipy.optimize import minimize

from jexo.data.synthetic import norms
from jexo.data.synthetic.normative import GROUPS, load_groups
from jexo.data.synthetic.speed_realism import real_group_metrics, speed_for, walk_metrics
from jexo.data.synthetic.subjects import make_subject

# The lab's users are adults; adult norms at self-selected speed (hip ROM ~40-45 deg, knee
# ROM ~60-65 deg; Winter 2009, Kadaba et al. 1990) sit in the upper part of Schwartz's
# knee band and the lower part of the hip band, so the ranges of motion aim there: the
# targets are the group's mean + shift x SD.
ADULT_SHIFT_SD = {"hip_rom": -0.5, "knee_rom": 0.6, "knee_swing_peak": 0.5}
FITTED = {  # name: (low, high) bounds in the table's units
    "heel_off": (0.35, 0.85),
    "toe_off_pitch": (10.0, 70.0),
    "knee_contact": (0.0, 10.0),
    "knee_loading": (2.0, 30.0),
    "knee_midstance": (0.0, 10.0),
    "knee_pre_swing": (2.0, 40.0),
    "knee_late": (5.0, 60.0),
    "swing_peak": (0.08, 0.5),
    "swing_x_lag": (-0.1, 0.45),
    "swing_x_lag_peak": (0.25, 0.85),
    "pelvis_lead": (0.3, 0.7),
    "clearance": (0.04, 0.2),
    "landing_velocity": (0.0, 1.5),
    "support_min": (0.0, 1.0),
}
FIT_STEP_SCALES = (1.0, 0.92, 1.08)
REHAB_SPEEDS_M_S = {"rehab_0.1": 0.1, "rehab_0.3": 0.3}  # knots below the data
KNOTS = (*REHAB_SPEEDS_M_S, *GROUPS)  # the names of norms.SHAPE_KNOTS


def shape_at(knot: str) -> dict[str, float]:
    """The current table's values at a knot (:data:`KNOTS` names them)."""
    return {k: v[KNOTS.index(knot)] for k, v in norms.LEVEL_SHAPE.items()}


def error(runs: list[dict], real: dict, target: dict) -> float:
    """Mean-curve error of the fitting cohort plus each subject's ROM and smoothness."""
    knee_curve = np.mean([m["knee_curve"] for m in runs], axis=0)
    hip_curve = np.mean([m["hip_curve"] for m in runs], axis=0)
    knee = np.mean((knee_curve - real["knee_mean"]) ** 2)
    hip_gen = hip_curve - hip_curve.mean()
    hip = np.mean((hip_gen - (real["hip_mean"] - real["hip_mean"].mean())) ** 2)
    rom = np.mean([sum(((m[k] - target[k] - ADULT_SHIFT_SD[k] * target[f"{k}_sd"])
                        / target[f"{k}_sd"]) ** 2
                       for k in ("hip_rom", "knee_rom", "knee_swing_peak")) for m in runs])
    timing = np.mean([((m["knee_swing_peak_pct"] - target["knee_swing_peak_pct"]) / 4.0) ** 2
                      for m in runs])
    # No kinks: the curves' steepest change per 2 % of the cycle at most the data's + 20 %.
    steep = sum(max(0.0, np.abs(np.diff(m[f"{j}_curve"])).max()
                    - 1.2 * np.abs(np.diff(real[f"{j}_mean"])).max()) ** 2
                for m in runs for j in ("hip", "knee")) / len(runs)
    return float(knee + hip + 16.0 * rom + 4.0 * timing + 4.0 * steep)


def rehabilitation_target(speed_m_s: float = 0.1) -> tuple[dict, dict]:
    """The documented rule below the data, as a target like a group's (curves, metrics).

    The slowest group's mean curves, time-warped so that foot-off moves to the stance
    share of ``own_stance`` at ``speed_m_s`` (stance and swing each stretched linearly),
    and scaled about their mean to ranges of motion that continue the trend of the two
    slowest groups (per unit of v*) at half its slope: ranges of motion keep shrinking
    at very slow speeds (Wu et al. 2019; Smith et al. 2018), but the swing knee must still
    lift the foot, so not along the full straight line.
    """
    slowest, next_ = real_group_metrics("very_slow"), real_group_metrics("slow")
    curves = load_groups()["very_slow"]
    v_star = norms.dimensionless_speed(make_subject("ref"), speed_m_s)
    dv = slowest["dimensionless_speed"] - v_star
    target = dict(slowest)
    for key in ("hip_rom", "knee_rom", "knee_swing_peak"):
        slope = (next_[key] - slowest[key]) / (next_["dimensionless_speed"]
                                               - slowest["dimensionless_speed"])
        target[key] = slowest[key] - 0.5 * slope * dv
    target["dimensionless_speed"] = v_star
    phase = curves["phase"]
    foot_off, new_off = curves["foot_off_pct"], 100 * norms.own_stance(v_star)
    # Where in the slowest group's cycle each new phase comes from.
    source = np.where(phase <= new_off, phase * foot_off / new_off,
                      foot_off + (phase - new_off) * (100 - foot_off) / (100 - new_off))
    real = dict(curves)
    for joint, rom_key in (("hip", "hip_rom"), ("knee", "knee_rom")):
        warped = np.interp(source, phase, curves[f"{joint}_mean"])
        base = warped.min() if joint == "knee" else warped.mean()
        real[f"{joint}_mean"] = base + (warped - base) * target[rom_key] / np.ptp(warped)
    k = int(np.argmax(np.where(phase >= 50, real["knee_mean"], -np.inf)))
    target["knee_swing_peak_pct"] = float(phase[k])
    return real, target


def fit_group(group: str, evals: int, seed: int = 0) -> tuple[dict, float]:
    # The mean subject and two with shorter and longer steps (the cohort's +-1.3 SD), so
    # that the shape holds for every subject, not only the one it was fitted on.
    subjects = [make_subject(f"fit{k}", variability=0.0, step_length_scale=scale)
                for k, scale in enumerate(FIT_STEP_SCALES)]
    if group in REHAB_SPEEDS_M_S:
        speed = REHAB_SPEEDS_M_S[group]
        real, target = rehabilitation_target(speed)
    else:
        real, target = load_groups()[group], real_group_metrics(group)
        speed = speed_for(subjects[0], target["dimensionless_speed"])
    start = shape_at(group)
    names = list(FITTED)
    lo = np.array([FITTED[n][0] for n in names])
    hi = np.array([FITTED[n][1] for n in names])
    x0 = (np.array([start[n] for n in names]) - lo) / (hi - lo)
    original = dict(norms.LEVEL_SHAPE)

    def table_for(x):
        values = dict(start)
        values.update({n: float(lo[i] + np.clip(x[i], 0, 1) * (hi[i] - lo[i]))
                       for i, n in enumerate(names)})
        return {k: (v,) * len(norms.SHAPE_KNOTS) for k, v in values.items()}

    def objective(x):
        norms.LEVEL_SHAPE = table_for(x)
        try:
            runs = [walk_metrics(s, speed, seed) for s in subjects]
        except Exception:  # an infeasible shape: far from anything
            return 1e6
        finally:
            norms.LEVEL_SHAPE = original
        penalty = 1e3 * float(np.sum(np.clip(x - 1, 0, None) ** 2 + np.clip(-x, 0, None) ** 2))
        return error(runs, real, target) + penalty

    result = minimize(objective, np.clip(x0, 0, 1), method="Nelder-Mead",
                      options={"maxfev": evals, "xatol": 1e-3, "fatol": 1e-3,
                               "initial_simplex": _simplex(np.clip(x0, 0, 1))})
    fitted = {k: v[0] for k, v in table_for(result.x).items()}
    return fitted, float(result.fun)


def _simplex(x0, step=0.12):
    points = [x0]
    for i in range(len(x0)):
        p = x0.copy()
        p[i] = p[i] + step if p[i] + step <= 1 else p[i] - step
        points.append(p)
    return np.array(points)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--groups", nargs="+", default=list(KNOTS), choices=KNOTS)
    parser.add_argument("--evals", type=int, default=400)
    parser.add_argument("--json", default="level_shape_fit.json")
    args = parser.parse_args()
    fits = {}
    for group in args.groups:
        t0 = time.perf_counter()
        fits[group], err = fit_group(group, args.evals)
        print(f"{group}: error {err:.2f} in {time.perf_counter() - t0:.0f} s", flush=True)
        print("  " + ", ".join(f"{k} {v:.3f}" for k, v in fits[group].items()), flush=True)
    with open(args.json, "w") as f:
        json.dump(fits, f, indent=1)
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
