"""``jexo calibrate --model RUN --data USER_LOGS --out RUN_USER``: adapt to one user."""

from __future__ import annotations

HELP = "adapt a trained controller to one user from their first minutes of transparent walking"

REPORT_FILE = "calibration_report.json"
METHOD_NAMES = ("ridge", "affine", "bias", "none")  # jexo.train.calibrate.METHODS (no jax here)


def add_arguments(parser) -> None:
    parser.add_argument("--model", required=True, metavar="RUN",
                        help="the cohort controller (a jexo train run directory)")
    parser.add_argument("--data", required=True, metavar="USER_LOGS",
                        help="the user's logs (a directory searched recursively, or one log; "
                             "a session recorded by jexo serve works too)")
    parser.add_argument("--minutes", type=float, default=2.0, metavar="M",
                        help="use the first M minutes of walking, logs in path order "
                             "(default 2)")
    parser.add_argument("--out", required=True, metavar="RUN_USER",
                        help="run directory for the calibrated artefact and its report")
    parser.add_argument("--user", default=None,
                        help="the user's subject id, when USER_LOGS holds several users")
    parser.add_argument("--condition", default="transparent",
                        choices=("transparent", "assist", "any"),
                        help="controller condition of the logs to use (default transparent: "
                             "the clinic's first walk)")
    parser.add_argument("--method", default="ridge", choices=METHOD_NAMES,
                        help="ridge (default): refit each member's output layer, ridge toward "
                             "the cohort weights; affine: per-feature gain and offset; bias: "
                             "per-feature offset; none: only the sigmas")
    parser.add_argument("--force", action="store_true",
                        help="replace an existing artefact in RUN_USER")


def run(args) -> int:
    import os

    # The refit is many small float64 products: OpenBLAS's threads cost more than they give
    # there, and on a loaded machine their spin-waits made it ~20x slower (measured). Set
    # before numpy loads; an explicit setting wins.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    import json
    import time
    from pathlib import Path

    from jexo.errors import JexoError
    from jexo.models.artefact import ARTEFACT_DIR, CURRENT_FILE, load_artefact, save_artefact
    from jexo.train.calibrate import CalibrationConfig, calibrate_controller, calibration_data

    out = Path(args.out)
    if (out / ARTEFACT_DIR / CURRENT_FILE).exists() and not args.force:
        raise JexoError(f"{out} already holds a controller; pass --force to replace it")
    started = time.perf_counter()
    params, meta = load_artefact(args.model, channels=None)
    dataset, record = calibration_data(
        args.data, meta.channels, args.minutes,
        controller=None if args.condition == "any" else args.condition, user=args.user)
    record["model"] = str(Path(args.model).resolve())
    params, meta, report = calibrate_controller(params, meta, dataset,
                                                CalibrationConfig(method=args.method), record)
    save_artefact(out, params, meta, overwrite=args.force)
    report["calibration"] = meta.calibration
    report["wall_seconds"] = round(time.perf_counter() - started, 1)
    staging = out / f".{REPORT_FILE}.tmp"  # a reader sees the old report or the new one
    staging.write_text(json.dumps(report, indent=1) + "\n")
    os.replace(staging, out / REPORT_FILE)
    print(f"calibrated to {record['user']} on {record['windows']} windows of "
          f"{len(record['logs'])} logs ({args.minutes:g} min) in {report['wall_seconds']:.1f} s")
    print(f"wrote {out / ARTEFACT_DIR}, {out / REPORT_FILE}")
    return 0
