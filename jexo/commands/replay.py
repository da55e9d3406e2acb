"""``jexo replay SESSION`` / ``jexo replay --list DIR``: recorded serving sessions."""

from __future__ import annotations

HELP = "list recorded jexo serve sessions, or replay one through the controller and compare"


def add_arguments(parser) -> None:
    parser.add_argument("session", nargs="?",
                        help="a session directory (under jexo serve's --sessions DIR)")
    parser.add_argument("--list", metavar="DIR", default=None,
                        help="list the sessions recorded under DIR instead")
    parser.add_argument("--model", default=None, metavar="RUN_DIR",
                        help="the controller to replay through (default: the session's)")
    parser.add_argument("--limit", type=int, default=None,
                        help="replay only the first N samples")
    parser.add_argument("--json", metavar="FILE", default=None,
                        help="also write the report as JSON to FILE ('-': JSON only, stdout)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def run(args) -> int:
    import json
    from pathlib import Path

    from jexo.errors import JexoError
    from jexo.serve.replay import format_replay, format_sessions, list_sessions, replay_session

    if (args.session is None) == (args.list is None):
        raise JexoError("give a SESSION directory to replay, or --list DIR")
    if args.list is not None:
        result = list_sessions(args.list)
        text = format_sessions(result)
        code = 0
    else:
        result = replay_session(args.session, model=args.model, progress=not args.quiet,
                                limit=args.limit)
        text = format_replay(result)
        code = 0 if result["reproduced"] else 1
    if args.json == "-":
        print(json.dumps(result, indent=1))
        return code
    print(text)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
        print(f"wrote {args.json}")
    return code
