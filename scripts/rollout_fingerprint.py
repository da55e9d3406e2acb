"""Fingerprint a tiny closed-loop sweep: its table and a SHA-256 of every result array.

Two checkouts that give the same fingerprint on the same machine roll out bitwise the same
loops (a refactor of ``jexo.sim`` must not change a number). The sweep uses the tiny
random-weight controller of ``tests/sim_tiny.py`` (quick to compile) and covers the
transparent and closed loop, a weak and a guided wearer (the adaptation state in the carry).

    PYTHONPATH=$PWD:$PWD/tests python scripts/rollout_fingerprint.py --json out.json --code COMMIT
    python scripts/rollout_fingerprint.py --compare a.json b.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys

SPEC = "closed=0,1;strength=1,0.5;guidance=0,1;speed=0.35;duration=4"
CHUNK = 8


def fingerprint(spec_text: str) -> dict:
    import jax
    import numpy as np
    import sim_tiny

    from jexo.sim.sweep import parse_spec, run_sweep
    from jexo.sim.x2_model import put_model

    try:  # the types moved out of the rollout module
        from jexo.sim.types import RolloutConfig
    except ImportError:
        from jexo.sim.rollout import RolloutConfig

    spec = parse_spec(spec_text)
    rows, result = run_sweep(put_model(), sim_tiny.params(), sim_tiny.controller(), spec,
                             config=RolloutConfig(duration_s=spec.duration_s), chunk=CHUNK,
                             progress=False)
    paths = jax.tree_util.tree_flatten_with_path(result)[0]
    arrays = {jax.tree_util.keystr(path): np.ascontiguousarray(np.asarray(leaf))
              for path, leaf in paths}
    return {"spec": spec_text, "machine": _machine(), "rows": rows,
            "sha256": {name: hashlib.sha256(a.tobytes()).hexdigest()
                       for name, a in arrays.items()},
            "shapes": {name: list(a.shape) for name, a in arrays.items()}}


def _machine() -> dict:
    import platform

    import jax

    model = next((line.split(":", 1)[1].strip() for line in _read("/proc/cpuinfo")
                  if line.startswith("model name")), platform.processor())
    flags = next((line.split(":", 1)[1].split() for line in _read("/proc/cpuinfo")
                  if line.startswith("flags")), [])
    return {"cpu": model, "isa": sorted(f for f in flags if f.startswith(("avx", "amx", "fma"))),
            "jax": jax.__version__}


def _read(path):
    try:
        with open(path) as f:
            return f.read().splitlines()
    except OSError:
        return []


def compare(a: dict, b: dict) -> list[str]:
    """The differences between two fingerprints (empty: bitwise equal)."""
    diffs = []
    if a["spec"] != b["spec"]:
        diffs.append(f"specs differ: {a['spec']!r} vs {b['spec']!r}")
    for i, (ra, rb) in enumerate(zip(a["rows"], b["rows"], strict=True)):
        for k in sorted(set(ra) | set(rb)):
            if ra.get(k) != rb.get(k) and not (ra.get(k) != ra.get(k) and rb.get(k) != rb.get(k)):
                diffs.append(f"row {i} {k}: {ra.get(k)!r} vs {rb.get(k)!r}")
    # Leaf names may differ (a positional carry became named), the arrays may not: compare
    # the multiset of (shape, hash).
    def arrays(f):
        return sorted((tuple(f["shapes"][n]), h) for n, h in f["sha256"].items())
    if arrays(a) != arrays(b):
        diffs.append("result arrays differ: "
                     f"{len(set(arrays(a)) - set(arrays(b)))} of {len(arrays(a))} hashes")
    return diffs


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="write the fingerprint here")
    parser.add_argument("--spec", default=SPEC)
    parser.add_argument("--code", help="which code ran (a commit), recorded in the JSON")
    parser.add_argument("--compare", nargs=2, metavar="JSON", help="compare two fingerprints")
    args = parser.parse_args(argv)
    if args.compare:
        a, b = (json.loads(open(p).read()) for p in args.compare)
        diffs = compare(a, b)
        print("\n".join(diffs) if diffs else
              f"bitwise equal: {len(a['rows'])} rows, {len(a['sha256'])} result arrays")
        return 1 if diffs else 0
    out = {"code": args.code, **fingerprint(args.spec)}
    text = json.dumps(out, indent=1, default=float) + "\n"
    if args.json:
        with open(args.json, "w") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
