"""``jexo evaluate --model RUN_DIR --data DIR``: metrics on held-out subjects vs the paper, and
the command response (each therapist override swept over its range, jexo.evaluate.sweep).
"""

from __future__ import annotations

HELP = ("evaluate a trained controller on logs of unseen subjects, beside the paper's numbers, "
        "and how its reference answers each therapist override")


def add_arguments(parser) -> None:
    parser.add_argument("--model", required=True, help="run directory written by `jexo train`")
    parser.add_argument("--data", required=True, help="directory of X2 logs to evaluate on")
    parser.add_argument("--json", metavar="FILE", help="also write all metrics as JSON to FILE")
    parser.add_argument("--plots", metavar="DIR", help="write PNG plots to DIR")
    parser.add_argument("--max-windows", type=int, default=4000,
                        help="evaluate a random subset of this many windows (default 4000)")
    parser.add_argument("--samples", type=int, default=64,
                        help="Monte-Carlo samples per window for the full chain (default 64)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-command-response", action="store_true",
                        help="skip the command response (sweeps of every therapist override "
                             "on the subjects' level walking, JSON key command_response)")
    parser.add_argument("--command-windows", type=int, default=1200,
                        help="level-walking windows per subject stepped per commanded value "
                             "(default 1200)")
    parser.add_argument("--command-source", choices=("controller", "cpm"), default="controller",
                        help="what the sweeps step: the whole controller (default) or the CPMs "
                             "alone on the subjects' own features (the CPM's share)")
    parser.add_argument("--command-samples", type=int, default=32,
                        help="Monte-Carlo samples per step in the sweeps (default 32)")
    parser.add_argument("--timing", action="store_true",
                        help="also the reference's lead/lag behind the logged joints per speed "
                             "band and controller stage, in ms and %% of the cycle (JSON key "
                             "timing; jexo.evaluate.lag)")
    parser.add_argument("--no-speed-bands", action="store_true",
                        help="skip the command response per walking-speed band (JSON key "
                             "command_response_by_speed; bands: jexo.evaluate.sweep."
                             "SPEED_BANDS_M_S, the paper's 0.14-0.19 m/s its own)")
    parser.add_argument("--compare", metavar="RUN_DIR",
                        help="also evaluate this controller on the same windows (e.g. the "
                             "uncalibrated one beside a calibrated --model; the windows of "
                             "either one's calibration are left out of both) and print the "
                             "two side by side (JSON key compared_with)")
    parser.add_argument("--per-subject", action="store_true",
                        help="also each subject alone: MAE, bias and 2-sigma coverage beside "
                             "its height and step-length ratio (JSON key per_subject)")


def run(args) -> int:
    import json
    import sys
    from pathlib import Path

    from jexo.data.dataset import load_dataset
    from jexo.data.pipeline import PipelineConfig
    from jexo.evaluate import (
        evaluate,
        format_command_response_rows,
        format_command_response_table,
        format_per_subject_table,
        format_table,
        subjects_from_logs,
    )
    from jexo.evaluate.holdout import without_calibration
    from jexo.models.artefact import load_artefact

    sweep = not args.no_command_response
    subjects = subjects_from_logs(args.data)
    names = [args.model] + ([args.compare] if args.compare else [])
    artefacts = {name: load_artefact(name) for name in names}
    # The logs' windows as each model was trained on them (with the stride memory or not).
    loaded = {}
    datasets = {}
    for name, (_, meta) in artefacts.items():
        channels = tuple(meta.channels)
        if channels not in loaded:
            loaded[channels] = load_dataset(args.data, PipelineConfig.for_controller(channels))
        datasets[name] = loaded[channels]
    if args.compare:
        # Each is evaluated on the data less the other's calibration windows (and, inside
        # evaluate, less its own): both on the same windows.
        other = {args.model: args.compare, args.compare: args.model}
        datasets = {name: without_calibration(data, getattr(artefacts[other[name]][1],
                                                            "calibration", None))[0]
                    for name, data in datasets.items()}
    options = dict(n_samples=args.samples, max_windows=args.max_windows, seed=args.seed,
                   command_response=sweep,
                   segment_lengths={name: (s.thigh_length_m, s.shank_length_m)
                                    for name, s in subjects.items()} if sweep else None,
                   command_samples=args.command_samples, command_windows=args.command_windows,
                   command_source=args.command_source, per_subject=args.per_subject,
                   subjects=subjects, command_by_speed=sweep and not args.no_speed_bands,
                   progress=_progress if sweep else None)
    results = {}
    for name in names:
        results[name] = evaluate(artefacts[name], datasets[name],
                                 plots=args.plots if name == args.model else None, **options)
        if sweep:
            print(file=sys.stderr)
    for name, result in results.items():
        if len(results) > 1:
            print(f"\n== {name}")
        _print_accuracy(result, format_table, format_per_subject_table)
    result = results[args.model]
    response = result.get("command_response")
    if response is not None:
        print("\ncommand response (same override on both legs, level walking <= "
              f"{response.get('settings', {}).get('max_speed_m_s', 0.7)} m/s):")
        print(response["skipped"] if "skipped" in response
              else format_command_response_table(response))
        rows = []
        for band in ("all speeds", *result.get("command_response_by_speed", {})):
            for name, r in results.items():
                tag = f" | {Path(name).name}" if len(results) > 1 else ""
                rows.append((f"{band}{tag}", r["command_response"] if band == "all speeds"
                             else r["command_response_by_speed"][band]))
        print("\nper walking speed [m/s] (SL step length 0.18->0.34 m, CL clearance "
              "0.06->0.16 m, SV step velocity 0.12->0.32 m/s):")
        print(format_command_response_rows(rows))
    if args.timing:
        from jexo.evaluate import lag

        params, meta = artefacts[args.model]
        result["timing"] = lag.open_loop_timing(params, meta, datasets[args.model],
                                                n_samples=args.samples, seed=args.seed)
        print("\nreference lag behind the logged joints (level walking; > 0: behind):")
        print(lag.format_table(result["timing"]))
    if args.compare:
        result = {**result, "compared_with": {"model": args.compare,
                                              "result": results[args.compare]}}
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
        print(f"wrote {args.json}")
    for path in result.get("plots", []):
        print(f"wrote {path}")
    return 0


def _print_accuracy(result, format_table, format_per_subject_table) -> None:
    print(f"{result['data']['windows_evaluated']} of {result['data']['windows']} windows, "
          f"subjects {', '.join(result['data']['subjects'])}")
    excluded = result["data"].get("calibration_excluded")
    if excluded is not None:
        print(f"left out {excluded['windows_excluded']} windows of user {excluded['user']}: "
              f"the controller was calibrated on them ({', '.join(excluded['logs'])})")
    print(format_table(result))
    if "per_subject" in result:
        print("\nper subject (FEM, mean of both legs):")
        print(format_per_subject_table(result["per_subject"]))


def _progress(line: str) -> None:
    import sys

    print(f"\r[command response] {line:<40}", end="", file=sys.stderr, flush=True)
