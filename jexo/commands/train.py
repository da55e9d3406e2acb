"""``jexo train --data DIR --out RUN_DIR``: train FEM and CPM ensembles, save the artefact."""

from __future__ import annotations

HELP = "train the FEM and CPM ensembles on a directory of logs and save the controller"

REPORT_FILE = "train_report.json"
LOG_FILE = "train_log.jsonl"


PRESET_NAMES = ("default", "paper", "cpu", "tiny")  # jexo.train.config.PRESETS (no jax here)


def add_arguments(parser) -> None:
    parser.add_argument("--data", required=True, help="directory of X2 logs (CSV + JSON)")
    parser.add_argument("--out", required=True, help="run directory for the artefact and report")
    parser.add_argument("--config", default="default", choices=PRESET_NAMES,
                        help="training preset: default (temporal-conv FEM, one net per member, "
                             "converges on 2 CPU cores), paper (the paper's 72 bi-LSTMs, full "
                             "size), cpu (the paper's design, toy size), tiny (tests)")
    parser.add_argument("--seed", type=int, default=None, help="override the preset's seed")
    parser.add_argument("--max-epochs", type=int, default=None,
                        help="cap the preset's FEM and CPM epochs (early stopping still applies; "
                             "the default preset's epoch is a validation check every 80 "
                             "(FEM) or 120 (CPM) steps)")
    parser.add_argument("--stride-memory", action="store_true",
                        help="the FEM also sees each leg's last completed stride, measured "
                             "causally from the stream (TrainConfig.stride_memory)")
    parser.add_argument("--force", action="store_true",
                        help="replace an existing artefact in RUN_DIR")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args) -> int:
    import json
    import time
    from pathlib import Path

    from jexo.data.dataset import load_dataset
    from jexo.data.pipeline import PipelineConfig
    from jexo.errors import JexoError
    from jexo.models.artefact import ARTEFACT_DIR, CURRENT_FILE, save_artefact
    from jexo.train.config import preset
    from jexo.train.fit import train_controller

    out = Path(args.out)
    if (out / ARTEFACT_DIR / CURRENT_FILE).exists() and not args.force:
        raise JexoError(f"{out} already holds a trained controller; pass --force to replace it")
    import dataclasses

    overrides = {} if args.seed is None else {"seed": args.seed}
    if args.stride_memory:
        overrides["stride_memory"] = True
    config = preset(args.config, **overrides)
    if args.max_epochs is not None:
        cap = lambda o: dataclasses.replace(o, max_epochs=min(o.max_epochs, args.max_epochs))  # noqa: E731
        config = dataclasses.replace(config, fem_optim=cap(config.fem_optim),
                                     cpm_optim=cap(config.cpm_optim))
    started = time.perf_counter()
    dataset = load_dataset(args.data, PipelineConfig(stride_memory=config.stride_memory))
    print(f"loaded {len(dataset)} windows of {len(dataset.subjects)} subjects from {args.data} "
          f"in {time.perf_counter() - started:.1f} s")
    out.mkdir(parents=True, exist_ok=True)
    params, meta, report = train_controller(dataset, config, progress=not args.quiet,
                                            log_path=out / LOG_FILE)
    meta.provenance["data"] = str(Path(args.data).resolve())
    save_artefact(out, params, meta, overwrite=args.force)
    report["data"] = str(Path(args.data).resolve())
    report["wall_seconds"] = round(time.perf_counter() - started, 1)
    (out / REPORT_FILE).write_text(json.dumps(report, indent=1) + "\n")
    print(f"trained in {report['seconds']:.0f} s (FEM {report['fem']['epochs']} epochs, "
          f"stopped by {report['fem']['stopped_by']}; CPM {report['cpm']['epochs']} epochs, "
          f"stopped by {report['cpm']['stopped_by']}); validation subjects "
          f"{', '.join(report['validation_subjects'])}")
    print(f"wrote {out / ARTEFACT_DIR}, {out / REPORT_FILE}, {out / LOG_FILE}")
    return 0
