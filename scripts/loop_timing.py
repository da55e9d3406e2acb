"""The reference's timing on logs and what the terrain mixture changes, in one JSON.

    python scripts/loop_timing.py --model RUN_DIR --data HELD_OUT_LOGS --json OUT.json

1. Open-loop timing (:mod:`jexo.evaluate.lag`): per speed band and joint, the lag of each
   stage's reference behind the logged joints (CPM on the labels, on the FEM's step
   features, on the FEM's phase, the paper's Monte-Carlo, the controller as it runs), the
   FEM's phase offset, and the hold's mean age (:func:`jexo.propagate.step.hold_delay_s`).
2. Per propagation (``terrain``, ``gaussian``): the command response of step length and
   clearance on level walking at the paper's speeds (<= 0.25 m/s) and overall (<= 0.7 m/s),
   the mean K and D per joint on level and on stair windows, and the share of windows whose
   members disagree on the terrain.

The machine (CPU model, ISA, load) is recorded: on a shared machine timings of the run
itself are not the point; the numbers are.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np


def machine() -> dict:
    model, flags = "", ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and not model:
                model = line.split(":", 1)[1].strip()
            if line.startswith("flags") and not flags:
                flags = line.split(":", 1)[1]
    except OSError:
        model = platform.processor()
    isa = [f for f in ("avx512f", "avx2", "fma", "sse4_2") if f" {f}" in f" {flags}"]
    return {"cpu": model, "isa": isa, "cores": os.cpu_count(),
            "load_1_5_15": [round(x, 2) for x in os.getloadavg()],
            "note": "shared 2-core machine, other jobs running"}


def gains(params, meta, dataset, condition: str, propagation: str, n_windows: int,
          n_samples: int) -> dict:
    """Mean K, D per joint and the share of split-terrain windows on one trial condition."""
    import jax

    from jexo.names import JOINTS, TRIAL_CONDITIONS
    from jexo.propagate.command import neutral_command, stack_commands
    from jexo.propagate.controller import step_config
    from jexo.propagate.step import batched_step, feature_belief
    from jexo.propagate.terrain import HEIGHTS

    rows = np.flatnonzero(dataset.condition == TRIAL_CONDITIONS.index(condition))
    if len(rows) == 0:
        return {}
    rows = rows[np.linspace(0, len(rows) - 1, min(n_windows, len(rows))).astype(int)]
    cfg = step_config(meta, n_samples=n_samples, propagation=propagation)
    windows = jax.numpy.asarray(dataset.windows[rows], jax.numpy.float32)
    commands = stack_commands([neutral_command()] * len(rows))
    keys = jax.random.split(jax.random.key(0), len(rows))
    ref = batched_step(cfg)(params, windows, commands, keys)
    beliefs = jax.jit(jax.vmap(lambda w: feature_belief(params, w, cfg)))(windows)
    split = float(np.mean(np.max(np.asarray(beliefs.weights), axis=1) < 1.0))
    return {"windows": int(len(rows)), "split_terrain_share": split,
            "K": dict(zip(JOINTS, np.asarray(ref.K).mean(0).round(3).tolist(), strict=True)),
            "D": dict(zip(JOINTS, np.asarray(ref.D).mean(0).round(4).tolist(), strict=True)),
            "sigma_step_height_m": float(np.asarray(ref.sigma_f)[:, HEIGHTS].mean())}


def command_response(params, meta, dataset, subjects, propagation: str, max_speed: float,
                     n_samples: int, windows_per_subject: int) -> dict:
    from jexo.evaluate import reference as reference_module
    from jexo.evaluate.sweep import measure
    from jexo.evaluate.walking import level_walking
    from jexo.propagate.controller import step_config

    lengths = {name: (s.thigh_length_m, s.shank_length_m) for name, s in subjects.items()}
    walking = level_walking(dataset, lengths, max_speed_m_s=max_speed,
                            max_windows_per_subject=windows_per_subject)
    # The command response runs the artefact's step config; here with each propagation.
    original = reference_module.evaluation_step_config
    reference_module.evaluation_step_config = lambda m, n: step_config(
        m, n_samples=n, propagation=propagation)
    try:
        fn = reference_module.controller_reference(params, meta, walking, n_samples=n_samples)
        result = measure(fn, walking, sweeps=("step_length", "step_clearance"))
    finally:
        reference_module.evaluation_step_config = original
    keep = ("change_from", "change_to", "hip_rom_change_deg", "knee_rom_change_deg",
            "tracking_slope", "tracking_max_error")
    out = {"windows": len(walking)}
    for kind in ("step_length", "step_clearance"):
        sweep = result[kind]
        out[kind] = {k: sweep.get(k) for k in keep if k in sweep} | {
            "values": sweep["values"], "hip_rom_deg": sweep["hip_rom_deg"],
            "knee_rom_deg": sweep["knee_rom_deg"], "implied": sweep.get(
                "implied_step_length_m" if kind == "step_length" else "implied_foot_lift_m")}
    out["self_selected_hip_rom_deg"] = result["self_selected"].get("hip_rom_deg")
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True)
    parser.add_argument("--data", required=True, help="held-out logs")
    parser.add_argument("--json", required=True)
    parser.add_argument("--samples", type=int, default=32)
    parser.add_argument("--max-windows", type=int, default=4000)
    parser.add_argument("--response-windows", type=int, default=600,
                        help="level windows per subject for the command response")
    parser.add_argument("--skip", default="", help="comma list of parts to skip: "
                                                   "timing,response,gains")
    args = parser.parse_args(argv)
    skip = set(filter(None, args.skip.split(",")))

    from jexo.data.dataset import load_dataset
    from jexo.evaluate import lag
    from jexo.evaluate.subjects import subjects_from_logs
    from jexo.models.artefact import load_artefact
    from jexo.propagate.step import DEFAULT_LOOKAHEAD_S

    params, meta = load_artefact(args.model)
    dataset = load_dataset(args.data)
    out = {"model": args.model, "data": args.data, "machine_start": machine(),
           "lookahead_s": DEFAULT_LOOKAHEAD_S}
    start = time.perf_counter()
    if "timing" not in skip:
        out["open_loop"] = lag.open_loop_timing(params, meta, dataset, n_samples=args.samples,
                                                max_windows=args.max_windows)
        print(lag.format_table(out["open_loop"]), flush=True)
    if "gains" not in skip:
        out["gains"] = {p: {c: gains(params, meta, dataset, c, p, 400, args.samples)
                            for c in ("level", "stairs_up", "stairs_down")}
                        for p in ("terrain", "gaussian")}
        print(json.dumps(out["gains"], indent=1), flush=True)
    if "response" not in skip:
        subjects = subjects_from_logs(args.data)
        out["command_response"] = {
            p: {f"<= {v} m/s": command_response(params, meta, dataset, subjects, p, v,
                                               args.samples, args.response_windows)
                for v in (0.25, 0.7)} for p in ("terrain", "gaussian")}
        for p, per in out["command_response"].items():
            for band, r in per.items():
                sl, cl = r["step_length"], r["step_clearance"]
                print(f"{p:>9} {band}: hip ROM 0.18->0.34 {sl['hip_rom_change_deg']:+.1f} deg, "
                      f"step length slope {sl.get('tracking_slope', float('nan')):.2f}, "
                      f"knee ROM 0.06->0.16 {cl['knee_rom_change_deg']:+.1f} deg", flush=True)
    out["wall_s"] = round(time.perf_counter() - start, 1)
    out["machine_end"] = machine()
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1, default=float) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
