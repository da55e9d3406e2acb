"""Check the paper's qualitative closed-loop findings in MJX over a sweep of virtual subjects.

The paper (Sec. III) observed: raising the operator-set clearance raises the hip and knee
range of motion; raising the step velocity raises the joint velocities; a longer step length
(0.34 m) raises the hip ROM. This script sweeps each operator-set feature over three values
for N cohort subjects at the paper's 0.19 m/s, prints a table of the means, says whether each
finding holds (mean rises monotonically from the lowest to the highest setting), and writes
a PNG and a JSON file.

    python scripts/sim_findings.py --model RUN_DIR [--subjects 4] [--duration 8] \
        [--out sim_findings] [--chunk 16]
"""

from __future__ import annotations

import argparse
import functools
import json
from itertools import pairwise
from pathlib import Path

import numpy as np

EXPERIMENTS = {
    # factor: (values, metrics that should rise, what the paper says)
    "clearance": ((0.06, 0.11, 0.16), ("rom_hip", "rom_knee"),
                  "raising clearance raises hip and knee ROM"),
    "step_velocity": ((0.12, 0.22, 0.32), ("rms_velocity_hip", "rms_velocity_knee"),
                      "raising step velocity raises joint velocities"),
    "step_length": ((0.18, 0.26, 0.34), ("rom_hip",),
                    "a longer step length raises hip ROM"),
}
SHOWN = ("rom_hip", "rom_knee", "rms_velocity_hip", "rms_velocity_knee", "power_hip",
         "power_knee", "reference_rom_hip", "reference_rom_knee")
SETTLE_S = 1.0  # reference ROM: leave the start out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True, help="training run directory")
    parser.add_argument("--subjects", type=int, default=4)
    parser.add_argument("--duration", type=float, default=8.0, help="seconds per condition")
    parser.add_argument("--speed", type=float, default=0.19, help="belt speed, m/s")
    parser.add_argument("--chunk", type=int, default=12, help="conditions per compiled batch")
    parser.add_argument("--out", default="sim_findings", help="output directory")
    args = parser.parse_args(argv)

    import jax

    from jexo.models.artefact import load_artefact
    from jexo.propagate.controller import step_config
    from jexo.propagate.step import step
    from jexo.sim.rollout import RolloutConfig, device_mesh
    from jexo.sim.sweep import parse_spec, run_sweep
    from jexo.sim.x2_model import put_model

    params, meta = load_artefact(args.model)
    controller = functools.partial(step, config=step_config(meta))
    config = RolloutConfig(duration_s=args.duration)
    mesh = device_mesh() if len(jax.devices()) > 1 else None
    model = put_model()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    report = {}
    for factor, (values, rising, claim) in EXPERIMENTS.items():
        spec = parse_spec(f"{factor}={','.join(map(str, values))};subjects={args.subjects};"
                          f"speed={args.speed};duration={args.duration}")
        rows, result = run_sweep(model, params, controller, spec, config=config,
                                 chunk=args.chunk, mesh=mesh)
        _add_reference_rom(rows, result.trace)
        means = {v: {k: float(np.mean([r[k] for r in rows if r[factor] == v])) for k in SHOWN}
                 for v in values}
        falls = sum(r["fell"] or r["unstable"] for r in rows)
        holds = {k: bool(all(means[a][k] < means[b][k] for a, b in pairwise(values)))
                 for k in rising}
        report[factor] = {"claim": claim, "values": list(values), "means": means,
                          "holds": holds, "falls": falls}
        print(f"\n{factor} ({claim}); falls/unstable: {falls} of {len(rows)}")
        print("  value  | " + " | ".join(f"{k:>18}" for k in SHOWN))
        for v in values:
            print(f"  {v:6.3f} | " + " | ".join(f"{means[v][k]:18.4f}" for k in SHOWN))
        for k, ok in holds.items():
            print(f"  {k} rises with {factor}: {'HOLDS' if ok else 'does not hold'}")

    _plot(report, out / "sim_findings.png")
    (out / "sim_findings.json").write_text(json.dumps(report, indent=1) + "\n")
    print(f"\nwrote {out / 'sim_findings.png'} and {out / 'sim_findings.json'}")
    return 0


def _add_reference_rom(rows, trace):
    """What the controller asked for: ROM of theta_d (hip, knee; legs averaged) per row."""
    late = np.asarray(trace.time[0]) > SETTLE_S
    rom = np.ptp(np.asarray(trace.theta_d)[:, late], axis=1)  # (B, 4)
    for row, r in zip(rows, rom, strict=True):
        row["reference_rom_hip"] = float(r[:2].mean())
        row["reference_rom_knee"] = float(r[2:].mean())


def _plot(report, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(report), figsize=(4 * len(report), 3.4))
    for ax, (factor, r) in zip(axes, report.items(), strict=True):
        metrics = EXPERIMENTS[factor][1]
        for k in metrics:
            ax.plot(r["values"], [r["means"][v][k] for v in r["values"]], "o-", label=k)
        ax.set_xlabel(f"operator-set {factor} [m or m/s]")
        ax.set_title(r["claim"], fontsize=8)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
