"""Drive the real-time controller loop from a log file, as the X2 would at ~333 Hz.

    python examples/realtime_loop.py --model RUN_DIR [--log LOG.csv] [--step-every 7]

Each log row is pushed as one raw sensor sample (``RealtimeController.push``): resampled
onto the 100 Hz window, the controller ``step`` every k-th sample, a fallback to K = D = 0
while the window fills or a sensor is bad. Prints the references every ``--print-every``
seconds of log time, then latency percentiles and counters. Without ``--model`` it saves a
random-weight artefact (``init_controller_params`` + ``save_artefact``) into a temporary
directory first, so the loop runs before any training; the default log is the bundled
real walking recording.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from importlib import resources

import jax
import numpy as np

from jexo.data.log import read_trial
from jexo.data.pipeline import with_velocities
from jexo.data.window import WindowConfig
from jexo.models import ArtefactMeta, FEMConfig, init_controller_params, save_artefact
from jexo.names import RAW_COLUMNS
from jexo.propagate.command import Command
from jexo.propagate.controller import load
from jexo.propagate.driver import RealtimeController
from jexo.propagate.realtime import RealtimeConfig


def random_artefact(run_dir: str, hidden: int) -> None:
    """A random-weight controller artefact with the paper's counts (6 members)."""
    fem = FEMConfig(hidden=hidden)
    params = init_controller_params(jax.random.key(0), fem)
    save_artefact(run_dir, params, ArtefactMeta(fem=fem, provenance={"weights": "random"}))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", help="run directory of a trained artefact")
    parser.add_argument("--log", help="X2 log CSV (default: the bundled real walk)")
    parser.add_argument("--mode", choices=("mc", "sigma"), default="mc")
    parser.add_argument("--n-samples", type=int, default=256)
    parser.add_argument("--step-every", type=int, default=1,
                        help="run step every k-th sample (1: every sample; 7: ~50 Hz)")
    parser.add_argument("--repeat", type=int, default=1, help="replay the log this many times")
    parser.add_argument("--print-every", type=float, default=0.25, help="seconds of log time")
    parser.add_argument("--override", nargs=2, action="append", metavar=("FEATURE", "VALUE"),
                        default=[], help="therapist override, e.g. step_length_l 0.34")
    parser.add_argument("--phase-advance", type=float, default=0.0, help="% of the cycle")
    parser.add_argument("--pace", action="store_true", help="sleep to replay at log speed")
    parser.add_argument("--hidden", type=int, default=32, help="random artefact LSTM width")
    args = parser.parse_args()

    if args.model is None:
        args.model = tempfile.mkdtemp(prefix="jexo-random-")
        print(f"no --model: saving a random-weight artefact to {args.model}")
        random_artefact(args.model, args.hidden)
    log = args.log or resources.files("jexo.data.examples") / "real_walk_1p35ms.csv"
    trial = read_trial(log)
    columns = with_velocities(trial)  # as the training pipeline does
    samples = np.stack([columns[c] for c in RAW_COLUMNS], axis=1)
    duration = trial.time[-1] - trial.time[0] + np.median(np.diff(trial.time))

    controller = load(args.model, mode=args.mode, n_samples=args.n_samples)
    command = Command(dict((k, float(v)) for k, v in args.override), args.phase_advance)
    config = RealtimeConfig(step_every=args.step_every,
                            window=WindowConfig(thigh_length_m=trial.meta["thigh_length_m"],
                                                shank_length_m=trial.meta["shank_length_m"]))
    start = time.perf_counter()
    rt = RealtimeController(controller, config, command)
    print(f"{controller}; compiled in {time.perf_counter() - start:.1f} s; log {log} "
          f"({len(trial.time)} samples, {duration:.2f} s) x {args.repeat}")
    print(f"{'t [s]':>7} {'status':>15} {'theta_d hip_l knee_l [deg]':>27} "
          f"{'K hip_l knee_l':>15} {'D hip_l knee_l':>15} {'ms':>6}")
    next_print, wall0 = 0.0, time.perf_counter()
    for rep in range(args.repeat):
        for t_log, values in zip(trial.time, samples, strict=True):
            t = rep * duration + t_log - trial.time[0]
            if args.pace:
                time.sleep(max(0.0, t - (time.perf_counter() - wall0)))
            tick = rt.push(values, t)
            if t >= next_print:
                ref = tick.reference
                print(f"{t:7.3f} {tick.status:>15} {np.degrees(ref.theta_d[0]):13.1f} "
                      f"{np.degrees(ref.theta_d[2]):13.1f} {ref.K[0]:7.1f} {ref.K[2]:7.1f} "
                      f"{ref.D[0]:7.2f} {ref.D[2]:7.2f} {1e3 * tick.latency_s:6.2f}")
                next_print += args.print_every
    stats = rt.stats()
    print(f"\n{stats['samples']} samples, {stats['steps']} steps, {stats['fallbacks']} fallback "
          f"ticks, {stats['rejected']} rejected; latency p50 {stats['p50_ms']:.2f} ms, p90 "
          f"{stats['p90_ms']:.2f}, p99 {stats['p99_ms']:.2f}, max {stats['max_ms']:.2f}; "
          f"{stats['deadline_misses']} over the {stats['deadline_ms']:.1f} ms deadline")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
