"""How real is the synthetic gait? Prints the figures and writes docs/realism.png.

Generated level walking at 1.35 m/s (virtual subjects drawn from the paper's cohort, logs
through the data pipeline) against the real LocoMuJoCo recording in shared/data, over the
gait cycle: correlation and range of motion of hip and knee, stride time, contralateral
heel strike, toe-off and double support; then stairs and ramps against published ranges.

    python scripts/realism.py [--reference CSV] [--subjects N] [--seed S] [--plot PNG]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from jexo.data.synthetic import realism
from jexo.data.synthetic.subjects import sample_subjects

DEFAULT_REFERENCE = (Path(__file__).resolve().parents[2]
                     / "shared/data/locomujoco_walk_1p35ms_100hz.csv")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reference", default=str(DEFAULT_REFERENCE))
    parser.add_argument("--subjects", type=int, default=9)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--plot", default=str(Path(__file__).resolve().parents[1]
                                              / "docs/realism.png"))
    args = parser.parse_args()
    subjects = sample_subjects(args.subjects, args.seed)
    report = realism.level_report(args.reference, subjects, args.seed)

    print(f"Level walking at 1.35 m/s: {args.subjects} virtual subjects vs the real recording")
    print(f"{'joint':<8}{'vs':<10}{'r':>7}{'ROM gen':>10}{'ROM real':>10}{'ratio':>8}")
    for joint in ("hip", "knee"):
        for key, label in ((joint, "both legs"), (f"{joint}_l", "left"), (f"{joint}_r", "right")):
            c = report[key]
            print(f"{joint:<8}{label:<10}{c['r']:7.3f}{c['rom_generated_deg']:9.1f}°"
                  f"{c['rom_real_deg']:9.1f}°{c['rom_ratio']:8.2f}")
    print(f"stride time        generated {report['stride_time_s']:.3f} s, "
          f"real {report['real_stride_time_s']:.3f} s")
    print(f"contralateral HS   {report['contralateral_strike_pct']:.1f} % of the stride "
          f"(symmetric gait: 50 %)")
    print(f"toe-off            {report['toe_off_pct']:.1f} % (published "
          f"{realism.TOE_OFF_PCT[0]:.0f}-{realism.TOE_OFF_PCT[1]:.0f} %)")
    print(f"double support     {report['double_support_pct']:.1f} % (published "
          f"{realism.DOUBLE_SUPPORT_PCT[0]:.0f}-{realism.DOUBLE_SUPPORT_PCT[1]:.0f} %)")

    rom = realism.terrain_rom(subjects[:5], args.seed)
    print("\nRange of motion by terrain (median of 5 subjects) [deg]")
    print(f"{'terrain':<18}{'hip':>7}{'knee':>7}{'knee loading':>14}   published hip / knee ROM")
    for name, values in rom.items():
        pub = realism.PUBLISHED_ROM_DEG.get(name)
        ref = (f"{pub['hip'][0]:.0f}-{pub['hip'][1]:.0f} / {pub['knee'][0]:.0f}-"
               f"{pub['knee'][1]:.0f}" if pub else "")
        print(f"{name:<18}{values['hip']:7.1f}{values['knee']:7.1f}"
              f"{values['knee_loading']:14.1f}   {ref}")
    _plot(report, args.plot)
    print(f"\nwrote {args.plot}")
    return 0


def _plot(report: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = report["curves"]
    phase, real, gen = curves["phase"], curves["real"], curves["generated"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, joint in zip(axes, ("hip", "knee"), strict=True):
        for side, style in (("l", "-"), ("r", "--")):
            ax.plot(phase, np.degrees(real[f"{joint}_{side}"]), "k" + style, lw=1.5,
                    label=f"real ({side})")
            ax.plot(phase, np.degrees(gen[f"{joint}_{side}"]), "C0" + style, lw=1.5,
                    label=f"generated ({side})")
        c = report[joint]
        ax.set_title(f"{joint} flexion, r = {c['r']:.2f}, ROM ratio {c['rom_ratio']:.2f}")
        ax.set_xlabel("gait cycle [%] (0 = heel strike)")
        ax.set_ylabel("angle [deg]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Level walking at 1.35 m/s: synthetic cohort vs real recording (LocoMuJoCo)")
    fig.text(0.5, 0.005, "generated hip: thigh relative to the (forward-leaning) backpack, as the "
             "X2 measures it; real hip: relative to the pelvis. Offsets are not compared.",
             ha="center", fontsize=7, color="0.35")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    raise SystemExit(main())
