"""`jexo evaluate` (accuracy, calibration, command response) before and after a refactor.

    python scripts/evaluate_equality.py --old /tmp/eq_old --work /tmp/eqdata \
        --out docs/equality/evaluate.json

``--old`` is a checkout of the earlier commit (``git worktree add /tmp/eq_old 1d70db5``),
``--new`` one or more later ones (default: the repository this script is in; e.g. the end of
a refactor and today's main). One data set and one tiny artefact, both made with the OLD
code (so the new code also reads what the old one wrote), are evaluated by each codebase in
its own process, same command line. The JSON written holds every result, every commit, and
per later commit whether it agrees with the old one on the keys both report: ``equal``
(every common number bitwise the same), else the largest absolute difference and the keys
that differ. Keys that only the later code reports (new measurements) are listed, not
compared.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EVALUATE_ARGS = ["--command-windows", "200", "--command-samples", "8", "--samples", "16",
                 "--max-windows", "1000"]


def jexo(code: Path, *args: str, cwd: Path) -> None:
    """Run ``jexo ARGS`` with the package of ``code`` first on the path."""
    env = {**os.environ, "PYTHONPATH": str(code)}
    subprocess.run([sys.executable, "-m", "jexo.cli", *args], cwd=cwd, env=env, check=True,
                   stdout=subprocess.DEVNULL)


def commit(code: Path) -> dict:
    def git(*args):
        return subprocess.run(["git", "-C", str(code), *args], capture_output=True, text=True,
                              check=True).stdout.strip()

    return {"commit": git("rev-parse", "HEAD"), "subject": git("log", "-1", "--format=%s"),
            "uncommitted_changes": bool(git("status", "--porcelain", "--untracked-files=no"))}


def leaves(tree, prefix: str = ""):
    """(dotted key, value) of every non-container leaf."""
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield from leaves(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            yield from leaves(v, f"{prefix}[{i}]")
    else:
        yield prefix, tree


def compare(old: dict, new: dict) -> dict:
    """Agreement of the keys both results have; the keys only one of them has."""
    a, b = dict(leaves(old)), dict(leaves(new))
    differing, largest, by_part = [], 0.0, {}
    for key in a.keys() & b.keys():
        x, y = a[key], b[key]
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            continue
        if x != y:
            differing.append(key)
            if isinstance(x, (int, float)) and isinstance(y, (int, float)):
                diff = abs(float(x) - float(y))
                relative = diff / max(abs(float(x)), abs(float(y)), 1e-300)
                largest = max(largest, diff)
                part = by_part.setdefault(key.split(".")[0], {"values": 0, "max_abs": 0.0,
                                                              "max_relative": 0.0})
                part["values"] += 1
                part["max_abs"] = max(part["max_abs"], diff)
                part["max_relative"] = max(part["max_relative"], relative)
    return {"equal": not differing and not (a.keys() - b.keys()),
            "compared_values": len(a.keys() & b.keys()), "differing_keys": sorted(differing),
            "max_abs_difference": largest, "differences_by_key": by_part,
            "only_old": sorted(a.keys() - b.keys()),
            "only_new_top_level": sorted({k.split(".")[0].split("[")[0]
                                          for k in b.keys() - a.keys()}),
            "only_new_count": len(b.keys() - a.keys())}


def machine() -> dict:
    cpu = "unknown"
    flags: list[str] = []
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and cpu == "unknown":
                cpu = line.split(":", 1)[1].strip()
            if line.startswith("flags") and not flags:
                flags = line.split(":", 1)[1].split()
    except OSError:
        pass
    isa = [f for f in ("avx2", "avx512f", "amx_tile") if f in flags]
    return {"cpu": cpu, "isa": platform.machine(), "vector_extensions": isa,
            "cores": os.cpu_count(), "load_1min": os.getloadavg()[0],
            "note": "2-core machine shared with other jobs; equality does not depend on it"}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--old", required=True, type=Path, help="checkout of the earlier commit")
    parser.add_argument("--new", type=Path, action="append",
                        help="checkout to compare with --old (repeatable; default: this one)")
    parser.add_argument("--work", type=Path, help="data and artefact directory (kept; reused)")
    parser.add_argument("--out", type=Path, default=REPO / "docs/equality/evaluate.json")
    args = parser.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="jexo-equality-"))
    work.mkdir(parents=True, exist_ok=True)
    old = args.old.resolve()
    news = [p.resolve() for p in (args.new or [REPO])]
    steps = [("train", ["generate", "--out", "train", "--subjects", "3", "--seed", "1",
                        "--minutes", "1"]),
             ("test", ["generate", "--out", "test", "--subjects", "2", "--seed", "7",
                       "--minutes", "1"]),
             ("run", ["train", "--data", "train", "--out", "run", "--config", "tiny",
                      "--quiet"])]
    for made, command in steps:  # all with the old code
        if not (work / made).exists():
            print(f"[old] jexo {' '.join(command)}")
            jexo(old, *command, cwd=work)
    results = []
    for code in [old, *news]:
        name = "old" if code == old else f"new{len(results)}"
        print(f"[{name}] jexo evaluate ({code})")
        out = work / f"evaluate_{name}.json"
        jexo(code, "evaluate", "--model", "run", "--data", "test", "--json", str(out),
             *EVALUATE_ARGS, cwd=work)
        results.append(json.loads(out.read_text()))
    report = {
        "what": "jexo evaluate (accuracy, calibration, command response of the whole "
                "controller) by several codebases on the same logs and the same artefact",
        "data": "jexo generate --subjects 3 --seed 1 --minutes 1 (training), --subjects 2 "
                "--seed 7 --minutes 1 (test); jexo train --config tiny; all by the old code",
        "evaluate_args": EVALUATE_ARGS,
        "old": {**commit(old), "result": results[0]},
        "new": [{**commit(code), "comparison": compare(results[0], result), "result": result}
                for code, result in zip(news, results[1:], strict=True)],
        "machine": machine(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1) + "\n")
    for entry in report["new"]:
        c = entry["comparison"]
        print(f"{entry['commit'][:8]}: equal {c['equal']} ({c['compared_values']} values "
              f"compared, max abs difference {c['max_abs_difference']:.3g}, differing "
              f"{len(c['differing_keys'])}); new keys: {c['only_new_top_level']}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
