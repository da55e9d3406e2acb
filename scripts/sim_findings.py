"""Check the paper's closed-loop findings in MJX, per virtual subject ("holds for k of n").

Every subject of the cohort walks each operator-set feature at a low and a high value (step
length 0.18 / 0.34 m, clearance 0.06 / 0.16 m, step velocity 0.12 / 0.32 m/s) at the
paper's belt speeds 0.14 and 0.19 m/s, as a guided wearer (strength 1, guidance 1: healthy
users who let the exo lead; :mod:`jexo.sim.human`), all in one batch of closed loops
(:mod:`jexo.sim.findings`). Writes the findings table (markdown and JSON), the per-condition
rows (CSV/JSON with the tracking columns of :mod:`jexo.sim.tracking`) and two figures:
commanded vs realized features, and the per-subject changes.

    python scripts/sim_findings.py --model RUN_DIR [--subjects 20] [--duration 18] \
        [--speeds 0.14,0.19] [--strength 1] [--guidance 1] [--samples 32] [--out sim_findings]

CPU cost: 6 settings x speeds x subjects closed loops of --duration simulated seconds
(20 subjects: 240 loops x 18 s = 4320 simulated s; on a GPU it is one or a few batches).
"""

from __future__ import annotations

import argparse
import functools
import json
import time
from pathlib import Path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True, help="training run directory")
    parser.add_argument("--subjects", type=int, default=20)
    parser.add_argument("--duration", type=float, default=18.0, help="seconds per setting")
    parser.add_argument("--speeds", default="0.14,0.19", help="belt speeds, m/s")
    parser.add_argument("--strength", type=float, default=1.0)
    parser.add_argument("--guidance", type=float, default=1.0)
    parser.add_argument("--samples", type=int, default=32,
                        help="Monte-Carlo samples per controller step (0: the artefact's)")
    parser.add_argument("--lookahead-ms", type=float, default=None,
                        help="StepConfig.lookahead_s in ms (default: the step's own, 17.5)")
    parser.add_argument("--chunk", type=int, default=80, help="conditions per compiled batch")
    parser.add_argument("--impl", default="jax", choices=("jax", "warp"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="sim_findings", help="output directory")
    args = parser.parse_args(argv)

    import jax

    from jexo.models.artefact import load_artefact
    from jexo.propagate.controller import step_config
    from jexo.propagate.step import step
    from jexo.sim import plots
    from jexo.sim.batch import device_mesh
    from jexo.sim.findings import Protocol, markdown, run_protocol
    from jexo.sim.sweep import write_table
    from jexo.sim.types import RolloutConfig, window_for
    from jexo.sim.x2_model import put_model

    params, meta = load_artefact(args.model)
    overrides = {"n_samples": args.samples} if args.samples else {}
    if args.lookahead_ms is not None:
        overrides["lookahead_s"] = args.lookahead_ms / 1e3
    controller = functools.partial(step, config=step_config(meta, **overrides))
    protocol = Protocol(subjects=args.subjects, duration_s=args.duration,
                        speeds=tuple(float(s) for s in args.speeds.split(",")),
                        strength=args.strength, guidance=args.guidance, seed=args.seed)
    config = RolloutConfig(duration_s=args.duration, impl=args.impl, window=window_for(meta))
    mesh = device_mesh() if len(jax.devices()) > 1 else None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    devices = jax.devices()
    print(f"sim_findings: {args.subjects} subjects x {len(protocol.speeds)} speeds x 6 "
          f"settings, {args.duration:g} s each, on {len(devices)} {devices[0].platform} "
          f"device(s)")
    start = time.perf_counter()
    rows, summary = run_protocol(put_model(args.impl), params, controller, protocol,
                                 config=config, chunk=args.chunk, mesh=mesh)
    summary["wall_s"] = round(time.perf_counter() - start, 1)
    summary["model"] = str(args.model)
    summary["lookahead_ms"] = args.lookahead_ms
    summary["device"] = f"{len(devices)} x {devices[0].device_kind}"
    write_table(rows, out)
    (out / "findings.json").write_text(json.dumps(summary, indent=1) + "\n")
    lines = markdown(summary)
    (out / "findings.md").write_text("\n".join(lines) + "\n")
    plots.plot_commanded_vs_realized(rows, out / "commanded_vs_realized.png",
                                     title=f"guided wearer, {args.model}")
    plots.plot_findings(rows, summary, out / "findings.png")
    print("\n".join(lines))
    print(f"\n{summary['wall_s']} s wall; wrote {out}/findings.md, findings.json, "
          f"results.csv, commanded_vs_realized.png, findings.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
