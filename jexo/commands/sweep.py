"""``jexo sweep``: closed-loop MJX rollouts of a trained controller over a design of conditions.

SPEC (``--grid``): ``;``-separated ``factor=v1,v2,...`` items, every combination is run;
with ``random=N`` factors may be ``lo:hi`` ranges sampled for N conditions. Factors: speed,
clearance, step_length, step_velocity (operator-set, both legs; m, m/s), phase_advance (%),
k_scale, d_scale, closed (0/1), strength and guidance of the wearer (0..1), terrain (level,
ramp_up, ramp_down, stairs_up, stairs_down), subject / subjects=N, mc; scalars duration (s),
seed. Example: ``--grid "clearance=0.06,0.10,0.14;guidance=0,1;subjects=4;duration=12"``
(see jexo.sim.sweep). Every row also holds the command tracking of jexo.sim.tracking: the
stride features the wearer walked (after 5 settling strides), the exo reference's, the
wearer's own, and the error to the command.
"""

from __future__ import annotations

HELP = "closed-loop MJX sweep of a trained controller over therapist settings and subjects"


def add_arguments(parser) -> None:
    parser.add_argument("--model", required=True, metavar="RUN_DIR",
                        help="training run directory holding the controller artefact")
    parser.add_argument("--grid", required=True, metavar="SPEC",
                        help='design, e.g. "clearance=0.06,0.16;guidance=0,1;strength=1,0.3;'
                             'subjects=4;duration=18" (factors also: speed, step_length, '
                             'step_velocity, terrain=level,ramp_up,ramp_down,stairs_up,'
                             'stairs_down, k_scale, closed, ...)')
    parser.add_argument("--out", default="sweep", metavar="DIR",
                        help="directory for results.json, results.csv and figures")
    parser.add_argument("--json", metavar="FILE", help="also write the results table here")
    parser.add_argument("--chunk", type=int, default=64,
                        help="conditions per compiled batch (default 64)")
    parser.add_argument("--impl", default="jax", choices=("jax", "warp"),
                        help="MJX backend (warp needs a CUDA GPU and mujoco-warp)")
    parser.add_argument("--samples", type=int, default=None,
                        help="Monte-Carlo samples per controller step (default: artefact's)")
    group = parser.add_argument_group(
        "distributed", "one sweep over several processes / hosts (jax.distributed); every "
        "process runs the same command, process 0 writes the results")
    group.add_argument("--distributed", action="store_true",
                       help="join a multi-process run: auto-detected under SLURM and Open "
                            "MPI, or given by the three options below")
    group.add_argument("--coordinator", metavar="HOST:PORT",
                       help="address of process 0 (implies --distributed)")
    group.add_argument("--num-processes", type=int, metavar="N", help="processes in the run")
    group.add_argument("--process-id", type=int, metavar="I", help="this process, 0..N-1")
    group.add_argument("--join-timeout", type=int, default=300, metavar="S",
                       help="seconds a process waits for the others to join (default 300)")


def run(args) -> int:
    import functools
    import time
    from pathlib import Path

    started = time.perf_counter()
    distributed = args.distributed or any(
        x is not None for x in (args.coordinator, args.num_processes, args.process_id))
    if distributed:  # before anything touches a jax backend
        from jexo.sim.distributed import initialize

        initialize(args.coordinator, args.num_processes, args.process_id,
                   timeout_s=args.join_timeout)

    import jax

    from jexo.models.artefact import load_artefact
    from jexo.propagate.controller import step_config
    from jexo.propagate.step import step
    from jexo.sim import plots
    from jexo.sim.batch import device_mesh
    from jexo.sim.sweep import SCALARS, parse_spec, run_sweep, write_json, write_table
    from jexo.sim.types import RolloutConfig, window_for
    from jexo.sim.x2_model import put_model

    spec = parse_spec(args.grid)
    if distributed:
        from jexo.sim.distributed import read_artefact

        params, meta = read_artefact(args.model)
    else:
        params, meta = load_artefact(args.model)
    overrides = {} if args.samples is None else {"n_samples": args.samples}
    step_fn = functools.partial(step, config=step_config(meta, **overrides))
    config = RolloutConfig(duration_s=spec.duration_s, impl=args.impl, window=window_for(meta))
    mesh = device_mesh() if jax.device_count() > 1 else None
    where = (f"{jax.process_count()} processes x {jax.local_device_count()}"
             if distributed else f"{jax.device_count()}")
    if jax.process_index() == 0:
        print(f"jexo sweep: {args.grid!r} on {where} {jax.devices()[0].platform} "
              f"device(s), impl={args.impl}")
    rows, result = run_sweep(put_model(args.impl), params, step_fn, spec, config=config,
                             chunk=args.chunk, mesh=mesh)
    if rows is None:  # not process 0: it writes the table
        return 0
    out = Path(args.out)
    paths = write_table(rows, out)
    swept = [k for k in spec.factors if k not in SCALARS]
    labels = [", ".join(f"{k}={row[k]}" for k in swept) or "default" for row in rows]
    plots.plot_kinematics_by_setting(result.trace, labels, out / "kinematics.png",
                                     title=args.grid)
    plots.plot_power_cycle(result.trace, out / "power_cycle.png")
    plots.plot_commanded_vs_realized(rows, out / "commanded_vs_realized.png", title=args.grid)
    if args.json:
        write_json(rows, args.json)
    keys = ("power_hip", "power_knee", "rom_hip", "rom_knee", "fell", "realized_step_length",
            "realized_step_clearance", "realized_step_velocity", "stair_height_error_max")
    print(" | ".join(["condition".ljust(30), *keys]))
    for label, row in zip(labels, rows, strict=True):
        print(" | ".join([label[:30].ljust(30),
                          *(f"{row[k]:.3g}" if k in row else "-" for k in keys)]))
    print(f"wrote {paths['json']}, {paths['csv']}, {out / 'kinematics.png'}, "
          f"{out / 'power_cycle.png'}, {out / 'commanded_vs_realized.png'} "
          f"({time.perf_counter() - started:.1f} s)")
    return 0
