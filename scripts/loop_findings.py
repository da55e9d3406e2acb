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

import numpy as np

PAIRS = ("lag", "lag_own", "lag_walked", "lag_intent")


def lag_summary(rows: list[dict]) -> dict:
    """{speed: {pair_kind_unit: {median, p10, p90, n}}} over the rows that hold the column."""
    out = {}
    for speed in sorted({r["speed"] for r in rows}):
        group = [r for r in rows if r["speed"] == speed]
        entry = {}
        for pair in PAIRS:
            for kind in ("hip", "knee"):
                for unit in ("ms", "pct"):
                    key = f"{pair}_{kind}_{unit}"
                    values = np.array([r.get(key, np.nan) for r in group], float)
                    values = values[np.isfinite(values)]
                    if values.size:
                        entry[key] = {"median": float(np.median(values)),
                                      "p10": float(np.percentile(values, 10)),
                                      "p90": float(np.percentile(values, 90)),
                                      "n": int(values.size)}
        out[f"{speed:g}"] = entry
    return out


def lag_markdown(lags: dict) -> list[str]:
    """The closed-loop lag table (median [10-90 %] ms, and % of the cycle) per speed."""
    lines = ["", "## Closed-loop timing (median over conditions [10-90 %]; > 0: behind)", "",
             "| speed [m/s] | pair | hip ms | knee ms | hip % | knee % |",
             "|---|---|---|---|---|---|"]
    names = {"lag": "reference vs joints", "lag_own": "reference vs own gait",
             "lag_walked": "joints vs own gait", "lag_intent": "adapted intent vs own gait"}
    for speed, entry in lags.items():
        for pair, label in names.items():
            cells = []
            for kind, unit in (("hip", "ms"), ("knee", "ms"), ("hip", "pct"), ("knee", "pct")):
                v = entry.get(f"{pair}_{kind}_{unit}")
                if v is None:
                    cells.append("-")
                elif unit == "ms":
                    cells.append(f"{v['median']:+.0f} [{v['p10']:+.0f}, {v['p90']:+.0f}]")
                else:
                    cells.append(f"{v['median']:+.1f}")
            lines.append(f"| {speed} | {label} | " + " | ".join(cells) + " |")
    return lines


def annotate(out: Path, propagation: str, start_machine: dict | None) -> dict:
    """Add the closed-loop lags, the propagation and the machine to ``out``'s findings."""
    from loop_timing import machine

    summary = json.loads((out / "findings.json").read_text())
    rows = json.loads((out / "results.json").read_text())
    summary["closed_loop_lag"] = lag_summary(rows)
    summary["propagation"] = propagation
    if start_machine is not None:
        summary["machine_start"] = start_machine
    summary["machine_end"] = machine()
    (out / "findings.json").write_text(json.dumps(summary, indent=1) + "\n")
    md = (out / "findings.md").read_text().split("\n## Closed-loop timing")[0].rstrip("\n")
    (out / "findings.md").write_text(md + "\n" + "\n".join(lag_markdown(
        summary["closed_loop_lag"])) + "\n")
    return summary


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    own, rest = (argv[:argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv \
        else (argv, [])
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--propagation", default="terrain", choices=("terrain", "gaussian"))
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
    controller.step_config = lambda meta, **config: original(
        meta, **{"propagation": args.propagation, **config})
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
