"""Cached, resumable pipeline stages for ``jexo demo``.

A stage writes into ``DIR/<name>.partial`` and is renamed to ``DIR/<name>`` with a
``stage.json`` marker only when it finished, so an interrupted run resumes at the first
unfinished stage and a finished one is reused. A stage's marker records the parameters it
ran with; different parameters mean the stage (and everything after it) runs again.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from pathlib import Path

from jexo.errors import JexoError

MANIFEST = "jexo-demo.json"


def prepare_output(out: Path, *, force: bool) -> None:
    """Create ``out`` or check that it is a jexo demo directory we may write into."""
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not (out / MANIFEST).exists():
        if not force:
            raise JexoError(
                f"{out} exists and is not a jexo demo directory; refusing to write into it "
                "(choose another --out, or pass --force to use it anyway)"
            )
    out.mkdir(parents=True, exist_ok=True)
    manifest = out / MANIFEST
    if not manifest.exists():
        manifest.write_text(json.dumps({"created": time.strftime("%Y-%m-%dT%H:%M:%S")}) + "\n")


def run_stage(out: Path, name: str, params: dict, body: Callable[[Path], dict], *,
              force: bool = False, log: Callable[[str], None] = print
              ) -> tuple[Path, dict, bool]:
    """Run ``body(stage_dir) -> summary`` unless a finished stage with ``params`` exists.

    Returns the stage directory, the stage's summary (stored in its marker) and whether
    the stage ran now (False: reused).
    """
    final = Path(out) / name
    marker = final / "stage.json"
    if marker.exists() and not force:
        record = json.loads(marker.read_text())
        if record.get("params") == params:
            log(f"[{name}] reusing {final} (finished {record['finished']})")
            return final, record["summary"], False
        log(f"[{name}] parameters changed; running again")
    partial = Path(out) / f"{name}.partial"
    if partial.exists():
        shutil.rmtree(partial)
    partial.mkdir(parents=True)
    start = time.perf_counter()
    summary = body(partial)
    seconds = time.perf_counter() - start
    record = {"params": params, "summary": summary, "seconds": round(seconds, 2),
              "finished": time.strftime("%Y-%m-%dT%H:%M:%S")}
    # Paths the stage recorded point into the partial directory; point them at the final one.
    text = json.dumps(record, indent=2).replace(str(partial), str(final))
    (partial / "stage.json").write_text(text + "\n")
    record = json.loads(text)
    if final.exists():
        shutil.rmtree(final)
    partial.rename(final)
    log(f"[{name}] done in {seconds:.1f} s")
    return final, record["summary"], True
