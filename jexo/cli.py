"""The ``jexo`` command line: one subcommand per module in :mod:`jexo.commands`.

Each command module defines ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``; heavy imports happen inside ``run`` so that ``jexo --help`` is quick.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from jexo.errors import JexoError

COMMANDS = ("demo", "generate", "inspect", "train", "calibrate", "evaluate", "serve", "replay",
            "sweep", "bench")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jexo",
        description="Data-driven control of lower-limb exoskeletons in JAX "
        "(FEM ensemble -> therapist input -> CPM ensemble -> impedance).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"jexo.commands.{name}")
        except ModuleNotFoundError as err:
            if err.name != f"jexo.commands.{name}":
                raise
            continue
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 1
    try:
        return int(args._run(args) or 0)
    except JexoError as err:
        print(f"jexo {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"jexo {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
