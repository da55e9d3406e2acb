"""``jexo evaluate --model RUN_DIR --data DIR``: metrics on held-out subjects vs the paper."""

from __future__ import annotations

HELP = "evaluate a trained controller on logs of unseen subjects, beside the paper's numbers"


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


def run(args) -> int:
    import json
    from pathlib import Path

    from jexo.data.dataset import load_dataset
    from jexo.train.evaluate import evaluate, format_table

    dataset = load_dataset(args.data)
    result = evaluate(args.model, dataset, n_samples=args.samples, max_windows=args.max_windows,
                      seed=args.seed, plots=args.plots)
    print(f"{result['data']['windows_evaluated']} of {result['data']['windows']} windows, "
          f"subjects {', '.join(result['data']['subjects'])}")
    print(format_table(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
        print(f"wrote {args.json}")
    for path in result.get("plots", []):
        print(f"wrote {path}")
    return 0
