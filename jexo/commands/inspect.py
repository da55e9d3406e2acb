"""``jexo inspect LOG.csv [--json FILE]``: validate one log and show its strides."""

from __future__ import annotations

HELP = "validate one X2 log (CSV + JSON sidecar) and show its strides and features"


def add_arguments(parser) -> None:
    parser.add_argument("log", nargs="?",
                        help="the trial's CSV file (its sidecar: same stem, .json)")
    parser.add_argument("--example", metavar="NAME",
                        help="inspect a bundled example log instead (e.g. real_walk_1p35ms)")
    parser.add_argument("--json", metavar="FILE",
                        help="also write the summary as JSON to FILE ('-': JSON to stdout only)")


def run(args) -> int:
    import json
    from pathlib import Path

    from jexo.data.examples import available, example_log
    from jexo.data.inspect import format_table, inspect_log
    from jexo.errors import JexoError

    if (args.log is None) == (args.example is None):
        raise JexoError("give a log file or --example NAME "
                        f"(bundled: {', '.join(available())})")
    summary = inspect_log(args.log or example_log(args.example))
    if args.json == "-":
        print(json.dumps(summary, indent=2))
        return 0
    print(format_table(summary))
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")
        print(f"\nwrote {args.json}")
    return 0
