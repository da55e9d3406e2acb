"""scripts/sim_findings.py with a chosen propagation, plus the closed loop's timing per joint.

    python scripts/loop_findings.py --propagation terrain -- --model RUN --subjects 20 --out DIR

Runs ``sim_findings.py`` (arguments after ``--``) with the controller's ``propagation``
(``terrain``, the default, or ``gaussian``, the paper's one normal), then adds to its
``findings.json``: the closed-loop lags of every row summarised per speed and joint kind
(median and 10-90 % over conditions, ms and % of the cycle; :func:`jexo.evaluate.timing.
closed_loop_lags`: ``lag`` reference vs joints, ``lag_own`` reference vs the wearer's own
gait, ``lag_walked`` joints vs own gait, ``lag_intent`` the adapted intent vs own gait),
the propagation, and the machine with its load.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def annotate(out: Path, propagation: str, start_machine: dict | None) -> dict:
    """Add the closed-loop lags, the propagation and the machine to ``out``'s findings."""
    from loop_timing import machine

    from jexo.evaluate import timing
    from jexo.sim.findings import markdown

    summary = json.loads((out / "findings.json").read_text())
    rows = json.loads((out / "results.json").read_text())
    summary["closed_loop_lag"] = timing.summarize_closed_loop_lags(rows)
    summary["propagation"] = propagation
    if start_machine is not None:
        summary["machine_start"] = start_machine
    summary["machine_end"] = machine()
    (out / "findings.json").write_text(json.dumps(summary, indent=1) + "\n")
    (out / "findings.md").write_text("\n".join(markdown(summary)) + "\n")
    return summary


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    own, rest = (argv[:argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv \
        else (argv, [])
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--propagation", default="terrain", choices=("terrain", "gaussian"))
    parser.add_argument("--lookahead-s", type=float, default=None,
                        help="the step's look-ahead [s] (default: the step's own, 17.5 ms)")
    parser.add_argument("--annotate", metavar="DIR",
                        help="only add the timing to an existing sim_findings output DIR")
    args = parser.parse_args(own)
    if args.annotate:
        annotate(Path(args.annotate), args.propagation, None)
        return 0

    import sim_findings
    from loop_timing import machine

    from jexo.propagate import controller

    start_machine = machine()
    original = controller.step_config
    options = {"propagation": args.propagation} | (
        {} if args.lookahead_s is None else {"lookahead_s": args.lookahead_s})
    controller.step_config = lambda meta, **config: original(meta, **{**options, **config})
    try:
        code = sim_findings.main(rest)
    finally:
        controller.step_config = original
    out = Path(rest[rest.index("--out") + 1]) if "--out" in rest else Path("sim_findings")
    summary = annotate(out, args.propagation, start_machine)
    for speed, entry in summary["closed_loop_lag"].items():
        cells = ", ".join(f"{k} {v['median']:+.0f}" for k, v in entry.items()
                          if k.endswith("_ms"))
        print(f"closed-loop lag @ {speed} m/s (median ms): {cells}")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
