"""Generated level walking against real normative gait per walking speed (Schwartz 2008).

Speeds are compared dimensionlessly, v / sqrt(g L) with L the leg length (Schwartz et al.
2008; Hof 1996): a subject walks each speed group at ``v* sqrt(g L)`` of their own leg,
L = :data:`LEG_LENGTH_HEIGHTS` x height (greater trochanter height, Winter's Table 4.1).
Per group: hip and knee range of motion, peak knee flexion in swing and its phase, stance
share (ipsilateral foot-off), double support, cadence and step length, the cohort mean
curves and their correlation with the real mean curve. Noise-free: the wearer's intended
gait (:func:`~jexo.data.synthetic.intent.intended_gait`), the truth behind a log.
"""

from __future__ import annotations

import numpy as np

from jexo.data.synthetic.intent import intended_gait
from jexo.data.synthetic.normative import GROUPS, load_groups
from jexo.data.synthetic.subjects import Subject
from jexo.data.synthetic.terrain import LEVEL, Segment

GRAVITY = 9.81
LEG_LENGTH_HEIGHTS = 0.530
CURVE_POINTS = 51  # Schwartz: 0-100 % in 2 % steps
SETTLE_S = 3.0  # strides before this are not averaged


def leg_length_m(subject: Subject) -> float:
    return LEG_LENGTH_HEIGHTS * subject.height_m


def dimensionless_speed(subject: Subject, speed_m_s: float) -> float:
    return speed_m_s / np.sqrt(GRAVITY * leg_length_m(subject))


def speed_for(subject: Subject, dimensionless: float) -> float:
    """The walking speed [m/s] of ``subject`` at a dimensionless speed."""
    return float(dimensionless * np.sqrt(GRAVITY * leg_length_m(subject)))


def cycle_curve(time, signal, strikes, points: int = CURVE_POINTS) -> np.ndarray:
    """Mean of ``signal`` over the strides between consecutive ``strikes``."""
    grid = np.linspace(0, 1, points)
    return np.mean([np.interp(a + (b - a) * grid, time, signal)
                    for a, b in zip(strikes[:-1], strikes[1:], strict=True)], axis=0)


def walk_metrics(subject: Subject, speed_m_s: float, seed: int = 0,
                 duration_s: float | None = None) -> dict:
    """One subject's level walking at ``speed_m_s``: curves (deg) and gait metrics."""
    if duration_s is None:  # about 6 strides after settling, however slow
        duration_s = SETTLE_S + 1.0 + 6 * max(1.0, 2.2 * 0.3 / max(speed_m_s, 0.05))
    g = intended_gait(subject, [Segment(duration_s, LEVEL, speed_m_s)], 200.0, seed)
    out: dict = {"speed_m_s": speed_m_s,
                 "dimensionless_speed": dimensionless_speed(subject, speed_m_s)}
    curves, stance, double, steps = {}, [], [], []
    for side, other in (("l", "r"), ("r", "l")):
        hs = g["heel_strikes"][side]
        hs = hs[hs > SETTLE_S]
        to = g["toe_offs"][side]
        for joint in ("hip", "knee"):
            curves.setdefault(joint, []).append(
                np.degrees(cycle_curve(g["time"], g[f"{joint}_{side}"], hs)))
        for a, b in zip(hs[:-1], hs[1:], strict=True):
            off = to[(to > a) & (to < b)]
            if len(off):
                stance.append((off[0] - a) / (b - a))
            inside = (g["time"] >= a) & (g["time"] < b)
            double.append(np.mean(g["contact_l"][inside] & g["contact_r"][inside]))
        steps.extend(np.diff(np.sort(np.concatenate([hs, g["heel_strikes"][other]]))))
    for joint in ("hip", "knee"):
        out[f"{joint}_curve"] = np.mean(curves[joint], axis=0)
    out.update(_curve_metrics(out["hip_curve"], out["knee_curve"]))
    step_time = float(np.median([s for s in steps if s > 0.05]))
    out.update(stance=float(np.mean(stance)), double_support=float(np.mean(double)),
               cadence_steps_min=60.0 / step_time, step_length_m=speed_m_s * step_time,
               dimensionless_cadence=(1.0 / step_time) / np.sqrt(GRAVITY
                                                                   / leg_length_m(subject)),
               dimensionless_step_length=speed_m_s * step_time / leg_length_m(subject))
    return out


def _curve_metrics(hip: np.ndarray, knee: np.ndarray) -> dict:
    phase = np.linspace(0, 100, len(knee))
    swing = phase >= 50
    k = int(np.argmax(np.where(swing, knee, -np.inf)))
    return {"hip_rom": float(np.ptp(hip)), "knee_rom": float(np.ptp(knee)),
            "knee_swing_peak": float(knee[k]), "knee_swing_peak_pct": float(phase[k])}


def real_group_metrics(group: str) -> dict:
    """The same metrics of a Schwartz group, with the SDs the goals use (deg)."""
    real = load_groups()[group]
    out = _curve_metrics(real["hip_mean"], real["knee_mean"])
    phase = real["phase"]
    k = int(np.argmin(np.abs(phase - out["knee_swing_peak_pct"])))
    out.update(hip_rom_sd=float(np.mean(real["hip_sd"])),
               knee_rom_sd=float(np.mean(real["knee_sd"])),
               knee_swing_peak_sd=float(real["knee_sd"][k]),
               stance=real["foot_off_pct"] / 100.0,
               dimensionless_speed=real["speed"][0],
               dimensionless_cadence=real["cadence"][0],
               dimensionless_step_length=real["step_length"][0])
    return out


def group_report(subjects: list[Subject], seed: int = 0, groups=GROUPS) -> dict:
    """Per Schwartz group: generated cohort mean metrics beside the real ones, and checks.

    Checks (issue 14's goals): hip ROM, knee ROM and peak swing knee flexion within 1 SD
    (the group's mean SD over the cycle for ROM, the SD at the peak for the peak), stance
    share within 0.03 of the foot-off, curve correlation r >= 0.95 for hip and knee.
    """
    data = load_groups()
    report = {}
    for group in groups:
        real = real_group_metrics(group)
        runs = [walk_metrics(s, speed_for(s, real["dimensionless_speed"]), seed + k)
                for k, s in enumerate(subjects)]
        gen = {key: float(np.mean([r[key] for r in runs])) for key in runs[0]
               if not key.endswith("_curve")}
        gen.update({f"{key}_subject_sd": float(np.std([r[key] for r in runs]))
                    for key in ("hip_rom", "knee_rom", "knee_swing_peak")})
        curves = {j: np.mean([r[f"{j}_curve"] for r in runs], axis=0) for j in ("hip", "knee")}
        # Inter-subject spread, as the data's: SD across subjects per phase, cycle mean.
        gen.update({f"{j}_curve_sd": float(np.mean(np.std([r[f"{j}_curve"] for r in runs],
                                                           axis=0)))
                    for j in ("hip", "knee")})
        metric = _curve_metrics(curves["hip"], curves["knee"])
        gen.update(metric)  # metrics of the cohort mean curve, as the real ones are
        r = {j: float(np.corrcoef(curves[j], data[group][f"{j}_mean"])[0, 1])
             for j in ("hip", "knee")}
        checks = {
            "hip_rom": abs(gen["hip_rom"] - real["hip_rom"]) <= real["hip_rom_sd"],
            "knee_rom": abs(gen["knee_rom"] - real["knee_rom"]) <= real["knee_rom_sd"],
            "knee_swing_peak": abs(gen["knee_swing_peak"] - real["knee_swing_peak"])
            <= real["knee_swing_peak_sd"],
            "stance": abs(gen["stance"] - real["stance"]) <= 0.03,
            "hip_r": r["hip"] >= 0.95, "knee_r": r["knee"] >= 0.95,
        }
        report[group] = {"real": real, "generated": gen, "r": r, "checks": checks,
                         "curves": {"phase": data[group]["phase"], **curves,
                                    "real_hip_mean": data[group]["hip_mean"],
                                    "real_hip_sd": data[group]["hip_sd"],
                                    "real_knee_mean": data[group]["knee_mean"],
                                    "real_knee_sd": data[group]["knee_sd"]}}
    return report


def format_group_table(report: dict) -> str:
    """A plain-text table of :func:`group_report` (generated vs real +- SD)."""
    head = (f"{'group':<10}{'v*':>5}{'hip ROM':>17}{'knee ROM':>17}{'knee peak':>17}"
            f"{'peak %':>11}{'stance':>13}{'r hip/knee':>12}")
    lines = [head]
    for group, g in report.items():
        real, gen = g["real"], g["generated"]
        cells = []
        for key, sd_key in (("hip_rom", "hip_rom_sd"), ("knee_rom", "knee_rom_sd"),
                            ("knee_swing_peak", "knee_swing_peak_sd")):
            ok = "" if g["checks"][key] else "!"
            cells.append(f"{gen[key]:6.1f}/{real[key]:4.1f}±{real[sd_key]:3.1f}{ok:1}")
        lines.append(
            f"{group:<10}{real['dimensionless_speed']:5.2f} {' '.join(cells)}"
            f"{gen['knee_swing_peak_pct']:5.0f}/{real['knee_swing_peak_pct']:3.0f}"
            f"{gen['stance']:7.3f}/{real['stance']:.2f}{'' if g['checks']['stance'] else '!'}"
            f"{g['r']['hip']:6.3f}/{g['r']['knee']:.3f}")
    return "\n".join(lines)
