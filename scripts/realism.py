"""How real is the synthetic gait? Prints the figures, writes docs/realism.png (and --json).

Against every real source in shared/data (bundled copies in jexo where licences allow):

1. Schwartz et al. 2008, five walking speeds (mean +- SD curves): each virtual subject
   walks each group's dimensionless speed v / sqrt(g L); hip and knee ROM, peak swing knee
   flexion and its phase, stance share, cadence and step length, curve correlation; and
   the same measures over a speed sweep from 0.1 m/s (rehabilitation treadmill speeds,
   below the data: the extrapolation rule of jexo/data/synthetic/norms.py) to 2 m/s.
2. The LocoMuJoCo recording (one adult at 1.35 m/s, < 1 stride): generated logs through
   the data pipeline, cycle correlation and ROM, stride time, toe-off, double support.
3. Stairs and ramps against published ranges (no recordings in shared/data).

Self-selected walking only (the instructed trials of the cohort are not realism targets).

    python scripts/realism.py [--subjects N] [--seed S] [--plot PNG] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from jexo.data.synthetic import realism, speed_realism
from jexo.data.synthetic.normative import GROUPS, load_groups
from jexo.data.synthetic.subjects import sample_subjects

DEFAULT_REFERENCE = (Path(__file__).resolve().parents[2]
                     / "shared/data/locomujoco_walk_1p35ms_100hz.csv")
SWEEP_M_S = (0.1, 0.14, 0.19, 0.25, 0.32, 0.4, 0.5, 0.65, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0)
# Published stair ranges the generator is held to (issue 14; Riener et al. 2002,
# Protopapadaki et al. 2007, McFadyen & Winter 1988).
STAIR_ASCENT_KNEE_PEAK_DEG = (80.0, 105.0)
STAIR_HIP_ASCENT_MINUS_DESCENT_DEG = (18.0, 38.0)
STAIR_DESCENT_STANCE_PCT = (60.0, 75.0)


def speed_sweep(subjects, seed: int) -> dict:
    """Cohort means of the gait measures at each speed of :data:`SWEEP_M_S`."""
    keys = ("hip_rom", "knee_rom", "knee_swing_peak", "stance", "double_support",
            "cadence_steps_min", "dimensionless_speed", "dimensionless_cadence",
            "dimensionless_step_length")
    out = {k: [] for k in keys}
    for v in SWEEP_M_S:
        runs = [speed_realism.walk_metrics(s, v, seed + k) for k, s in enumerate(subjects)]
        for k in keys:
            out[k].append(float(np.mean([r[k] for r in runs])))
    out["speed_m_s"] = list(SWEEP_M_S)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reference", default=str(DEFAULT_REFERENCE))
    parser.add_argument("--subjects", type=int, default=9)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--plot", default=str(Path(__file__).resolve().parents[1]
                                              / "docs/realism.png"))
    parser.add_argument("--json", default=None, metavar="FILE", help="write every number here")
    args = parser.parse_args()
    subjects = sample_subjects(args.subjects, args.seed)

    groups = speed_realism.group_report(subjects, args.seed)
    print(f"Level walking per Schwartz 2008 speed group: {args.subjects} virtual subjects "
          "(generated / real +- SD; ! = outside the goal)")
    print(speed_realism.format_group_table(groups))
    print("inter-subject SD (cycle mean of the per-phase SD) generated / real: " + ", ".join(
        f"{g} hip {groups[g]['generated']['hip_curve_sd']:.1f}/"
        f"{groups[g]['real']['hip_rom_sd']:.1f} knee "
        f"{groups[g]['generated']['knee_curve_sd']:.1f}/{groups[g]['real']['knee_rom_sd']:.1f}"
        for g in GROUPS))
    sweep = speed_sweep(subjects[:5], args.seed)
    print("\nSpeed sweep (cohort of 5; below v* 0.17 the extrapolation rule of norms.py)")
    print(f"{'v m/s':>6}{'v*':>6}{'hip ROM':>9}{'knee ROM':>9}{'knee pk':>9}{'stance':>8}"
          f"{'cadence':>9}{'stride s':>9}")
    for i, v in enumerate(sweep["speed_m_s"]):
        print(f"{v:6.2f}{sweep['dimensionless_speed'][i]:6.3f}{sweep['hip_rom'][i]:9.1f}"
              f"{sweep['knee_rom'][i]:9.1f}{sweep['knee_swing_peak'][i]:9.1f}"
              f"{sweep['stance'][i]:8.3f}{sweep['cadence_steps_min'][i]:9.1f}"
              f"{120.0 / sweep['cadence_steps_min'][i]:9.2f}")

    level = None
    if Path(args.reference).is_file():
        level = realism.level_report(args.reference, subjects, args.seed)
        print(f"\nLevel walking at 1.35 m/s vs the LocoMuJoCo recording ({args.subjects} subjects,"
              " logs through the pipeline)")
        print(f"{'joint':<8}{'vs':<10}{'r':>7}{'ROM gen':>10}{'ROM real':>10}{'ratio':>8}")
        for joint in ("hip", "knee"):
            for key, label in ((joint, "both legs"), (f"{joint}_l", "left"),
                               (f"{joint}_r", "right")):
                c = level[key]
                print(f"{joint:<8}{label:<10}{c['r']:7.3f}{c['rom_generated_deg']:9.1f}°"
                      f"{c['rom_real_deg']:9.1f}°{c['rom_ratio']:8.2f}")
        print(f"stride time {level['stride_time_s']:.3f} s "
              f"(real {level['real_stride_time_s']:.3f}), toe-off {level['toe_off_pct']:.1f} %,"
              " double support "
              f"{level['double_support_pct']:.1f} %, contralateral HS "
              f"{level['contralateral_strike_pct']:.1f} %")
    else:
        print(f"\n{args.reference} not found: the LocoMuJoCo comparison is skipped")

    rom = realism.terrain_rom(subjects[:5], args.seed)
    print("\nStairs and ramps (median of 5 subjects) [deg, stance % of the stride]")
    print(f"{'terrain':<18}{'hip':>7}{'knee':>7}{'knee pk':>9}{'stance':>8}"
          "   published hip / knee ROM")
    for name, values in rom.items():
        pub = realism.PUBLISHED_ROM_DEG.get(name)
        ref = (f"{pub['hip'][0]:.0f}-{pub['hip'][1]:.0f} / {pub['knee'][0]:.0f}-"
               f"{pub['knee'][1]:.0f}" if pub else "")
        print(f"{name:<18}{values['hip']:7.1f}{values['knee']:7.1f}{values['knee_peak']:9.1f}"
              f"{values['stance']:8.1f}   {ref}")
    stairs = {"ascent_knee_peak_deg": rom["stairs_up"]["knee_peak"],
              "hip_rom_ascent_minus_descent_deg": rom["stairs_up"]["hip"]
              - rom["stairs_down"]["hip"],
              "descent_stance_pct": rom["stairs_down"]["stance"]}
    print(f"stairs: ascent peak knee {stairs['ascent_knee_peak_deg']:.1f} deg (published "
          f"{STAIR_ASCENT_KNEE_PEAK_DEG[0]:.0f}-{STAIR_ASCENT_KNEE_PEAK_DEG[1]:.0f}), hip ROM "
          f"ascent - descent {stairs['hip_rom_ascent_minus_descent_deg']:.1f} deg "
          f"({STAIR_HIP_ASCENT_MINUS_DESCENT_DEG[0]:.0f}-"
          f"{STAIR_HIP_ASCENT_MINUS_DESCENT_DEG[1]:.0f}), descent stance "
          f"{stairs['descent_stance_pct']:.1f} % ({STAIR_DESCENT_STANCE_PCT[0]:.0f}-"
          f"{STAIR_DESCENT_STANCE_PCT[1]:.0f})")

    _plot(groups, sweep, level, args.plot)
    print(f"\nwrote {args.plot}")
    if args.json:
        summary = {"groups": {g: {k: v for k, v in r.items() if k != "curves"}
                              for g, r in groups.items()},
                   "sweep": sweep, "terrain": rom, "stairs": stairs,
                   "level_1p35": None if level is None else
                   {k: level[k] for k in ("hip", "knee", "stride_time_s", "toe_off_pct",
                                          "double_support_pct", "contralateral_strike_pct")}}
        Path(args.json).write_text(json.dumps(summary, indent=1, default=float))
        print(f"wrote {args.json}")
    return 0


def _plot(groups: dict, sweep: dict, level: dict | None, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 6, figsize=(22, 10.5))
    for col, group in enumerate(GROUPS):
        g, c = groups[group], groups[group]["curves"]
        for row, joint in enumerate(("hip", "knee")):
            ax = axes[row, col]
            mean, sd = c[f"real_{joint}_mean"], c[f"real_{joint}_sd"]
            ax.fill_between(c["phase"], mean - sd, mean + sd, color="0.85", label="real ± SD")
            ax.plot(c["phase"], mean, "k", lw=1.5, label="real mean")
            # Hip offsets differ (backpack vs pelvis reference): shown about the real mean.
            shift = np.mean(mean) - np.mean(c[joint]) if joint == "hip" else 0.0
            ax.plot(c["phase"], c[joint] + shift, "C0", lw=1.5, label="generated")
            ax.axvline(100 * g["real"]["stance"], color="k", ls=":", lw=1)
            ax.axvline(100 * g["generated"]["stance"], color="C0", ls=":", lw=1)
            ax.set_title(f"{group.replace('_', ' ')} (v* {g['real']['dimensionless_speed']:.2f})"
                         f" {joint}: r {g['r'][joint]:.3f}", fontsize=9)
            ax.grid(alpha=0.3)
            if col == 0:
                ax.set_ylabel(f"{joint} flexion [deg]")
        axes[1, col].set_xlabel("gait cycle [%] (dotted: foot-off)")
    axes[0, 0].legend(fontsize=7)
    for row, joint in enumerate(("hip", "knee")):
        ax = axes[row, 5]
        if level is not None:
            curves = level["curves"]
            for side, style in (("l", "-"), ("r", "--")):
                ax.plot(curves["phase"], np.degrees(curves["real"][f"{joint}_{side}"]),
                        "k" + style, lw=1.2, label=f"real ({side})")
                ax.plot(curves["phase"], np.degrees(curves["generated"][f"{joint}_{side}"]),
                        "C0" + style, lw=1.2, label=f"generated ({side})")
            ax.set_title(f"LocoMuJoCo adult 1.35 m/s {joint}: r {level[joint]['r']:.3f}, "
                         f"ROM {level[joint]['rom_ratio']:.2f}x", fontsize=9)
        ax.grid(alpha=0.3)
    if level is not None:
        axes[0, 5].legend(fontsize=7)
    data = load_groups()
    v_real = [data[g]["speed"][0] for g in GROUPS]
    v_gen = sweep["dimensionless_speed"]
    panels = (("hip ROM [deg]", "hip_rom", "hip_rom_sd"),
              ("knee ROM [deg]", "knee_rom", "knee_rom_sd"),
              ("peak swing knee flexion [deg]", "knee_swing_peak", "knee_swing_peak_sd"))
    for col, (title, key, sd_key) in enumerate(panels):
        ax = axes[2, col]
        ax.errorbar(v_real, [groups[g]["real"][key] for g in GROUPS],
                    [groups[g]["real"][sd_key] for g in GROUPS], fmt="ko", capsize=3,
                    label="Schwartz 2008 ± SD")
        ax.plot(v_gen, sweep[key], "C0.-", label="generated (0.1-2 m/s)")
        ax.set_title(title, fontsize=9)
    ax = axes[2, 3]
    ax.plot(v_real, [data[g]["foot_off_pct"] / 100 for g in GROUPS], "ko", label="Schwartz")
    ax.plot(v_gen, sweep["stance"], "C0.-", label="generated")
    ax.set_title("stance share (foot-off)", fontsize=9)
    ax = axes[2, 4]
    ax.errorbar(v_real, [data[g]["cadence"][0] for g in GROUPS],
                [data[g]["cadence"][1] for g in GROUPS], fmt="ko", capsize=3, label="cadence")
    ax.errorbar(v_real, [data[g]["step_length"][0] for g in GROUPS],
                [data[g]["step_length"][1] for g in GROUPS], fmt="ks", capsize=3,
                mfc="w", label="step length")
    ax.plot(v_gen, sweep["dimensionless_cadence"], "C0.-")
    ax.plot(v_gen, sweep["dimensionless_step_length"], "C1.-")
    ax.set_title("dimensionless cadence (C0) and step length (C1)", fontsize=9)
    for ax in axes[2, :5]:
        ax.axvspan(0, v_real[0] - 2 * data["very_slow"]["speed"][1], color="C3", alpha=0.08)
        ax.set_xlabel("dimensionless speed v / sqrt(g L)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[2, 5].axis("off")
    axes[2, 5].text(0.0, 0.5, "red band: below the data\n(extrapolation rule,\n"
                    "jexo/data/synthetic/norms.py)\n\nhip: thigh vs backpack (X2),\n"
                    "real: vs pelvis; hip curves\nshown about the real mean", fontsize=9,
                    va="center")
    fig.suptitle("Synthetic level walking vs real gait: Schwartz et al. 2008 (5 speeds, "
                 "mean ± SD) and LocoMuJoCo (1 adult)")
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)


if __name__ == "__main__":
    raise SystemExit(main())
