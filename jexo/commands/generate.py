"""``jexo generate --out DIR --subjects N --seed S``: a synthetic cohort as X2 logs."""

from __future__ import annotations

HELP = "generate virtual subjects walking on level ground, ramps and stairs, as X2 logs"


def add_arguments(parser) -> None:
    from jexo.names import CONTROLLER_CONDITIONS

    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    parser.add_argument("--subjects", type=int, default=9, metavar="N",
                        help="number of virtual subjects (default 9, the paper's cohort)")
    parser.add_argument("--seed", type=int, default=0, metavar="S",
                        help="random seed; the same seed gives byte-identical files")
    parser.add_argument("--minutes", type=float, default=3.0, metavar="M",
                        help="minutes of walking per subject, shared by the conditions "
                             "(default 3)")
    parser.add_argument("--instructed-minutes", type=float, default=None, metavar="M",
                        help="minutes of instructed walking per subject on top (longer/shorter "
                             "steps, higher/lower lift, quicker/slower, as a therapist "
                             "instructs; default two thirds of --minutes, 0 for none)")
    parser.add_argument("--conditions", nargs="+", default=list(CONTROLLER_CONDITIONS),
                        choices=CONTROLLER_CONDITIONS, help="controller conditions")
    parser.add_argument("--workers", type=int, default=2,
                        help="processes to use (default 2; results do not depend on it)")
    parser.add_argument("--force", action="store_true",
                        help="write into a directory that already holds logs")


def run(args) -> int:
    import time
    from pathlib import Path

    from tqdm import tqdm

    from jexo.data.synthetic.generate import generate_cohort
    from jexo.errors import ConfigError

    if args.subjects < 1:
        raise ConfigError(f"--subjects must be at least 1, got {args.subjects}")
    if not args.minutes > 0:
        raise ConfigError(f"--minutes must be positive, got {args.minutes}")
    if args.instructed_minutes is not None and not args.instructed_minutes >= 0:
        raise ConfigError(f"--instructed-minutes must be 0 or more, got "
                          f"{args.instructed_minutes}")
    out = Path(args.out)
    if out.exists() and any(out.rglob("*.csv")) and not args.force:
        raise ConfigError(f"{out} already holds logs; choose another --out or pass --force")
    start = time.perf_counter()
    blocks = args.subjects * len(args.conditions)
    with tqdm(total=blocks, unit="subject-condition", desc="generating") as bar:
        paths = generate_cohort(out, args.subjects, args.seed, args.minutes,
                                tuple(args.conditions), workers=args.workers,
                                progress=lambda written: bar.update(1),
                                instructed_minutes=args.instructed_minutes)
    seconds = time.perf_counter() - start
    size = sum(p.stat().st_size for p in paths) / 1e6
    print(f"wrote {len(paths)} trials ({size:.1f} MB) for {args.subjects} subjects to {out} "
          f"in {seconds:.1f} s")
    return 0
