"""Listing recorded sessions and replaying one through the controller.

Replay feeds the recorded stream (every sample exactly as received, with the command the
controller got after the ramp, and the client restarts) through a fresh real-time
controller built as the server's was (``session.json``: model, step rate, seed, mode,
samples), and compares each reference with the one recorded as sent. The step is
deterministic, so on the same machine and versions the references agree exactly; the
comparison reports the largest differences per output group.

Timing is not replayed: replay never calls a step late. Where the server answered
``late`` (K = D = 0 until the next step) the recorded K and D are checked to be zero and the
other outputs are compared.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from jexo import names
from jexo.errors import ConfigError
from jexo.names import STATUS_CODES, status_name
from jexo.serve.protocol import SENSOR_FIELDS
from jexo.serve.record import (
    CHANGES_FILE,
    COMMAND_COLUMNS,
    OUTPUT_COLUMNS,
    SESSION_FILE,
    SESSION_FORMAT,
    STREAM_COLUMNS,
    STREAM_DTYPE,
    STREAM_FILE,
    STREAM_STRUCT,
)

GROUPS = {"theta_d": slice(0, 4), "dtheta_d": slice(4, 8), "K": slice(8, 12),
          "D": slice(12, 16), "mu_f": slice(16, 28), "sigma_f": slice(28, 40)}
_COL = {name: i for i, name in enumerate(STREAM_COLUMNS)}
_SENSORS = slice(_COL[SENSOR_FIELDS[0]], _COL[SENSOR_FIELDS[-1]] + 1)
_COMMAND = slice(_COL[COMMAND_COLUMNS[0]], _COL[COMMAND_COLUMNS[-1]] + 1)
_OUTPUTS = slice(_COL[OUTPUT_COLUMNS[0]], _COL[OUTPUT_COLUMNS[-1]] + 1)


def read_session_info(directory: str | Path) -> dict:
    """``session.json`` of a session directory; ConfigError naming what is wrong."""
    path = Path(directory) / SESSION_FILE
    if not path.is_file():
        raise ConfigError(f"{directory}: not a jexo session (no {SESSION_FILE})")
    try:
        info = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ConfigError(f"{path}: not valid JSON ({err.msg})") from None
    if info.get("format") != SESSION_FORMAT:
        raise ConfigError(f"{path}: not a jexo session file (format {info.get('format')!r})")
    return info


def read_stream(directory: str | Path) -> np.ndarray:
    """The recorded stream (rows, len(STREAM_COLUMNS)) as float64; a record cut short (a
    kill during the write itself) is left out."""
    path = Path(directory) / STREAM_FILE
    if not path.is_file():
        raise ConfigError(f"{directory}: no {STREAM_FILE}")
    info = read_session_info(directory)
    if info.get("stream_struct", STREAM_STRUCT) != STREAM_STRUCT:
        raise ConfigError(f"{path}: recorded with another record layout "
                          f"({info.get('stream_struct')}); this jexo reads {STREAM_STRUCT}")
    data = path.read_bytes()
    records = np.frombuffer(data, STREAM_DTYPE, count=len(data) // STREAM_DTYPE.itemsize)
    return np.stack([records[name].astype(np.float64) for name in STREAM_COLUMNS], axis=1) \
        if len(records) else np.zeros((0, len(STREAM_COLUMNS)))


def stream_rows(directory: str | Path) -> int:
    """How many complete records a session's stream holds (without reading it)."""
    path = Path(directory) / STREAM_FILE
    return path.stat().st_size // STREAM_DTYPE.itemsize if path.is_file() else 0


def _count_lines(path: Path) -> int:
    if not path.is_file():
        return 0
    with path.open("rb") as f:
        return sum(chunk.count(b"\n") for chunk in iter(lambda: f.read(1 << 20), b""))


def list_sessions(root: str | Path) -> list[dict]:
    """One summary per session directory under ``root``, oldest first."""
    root = Path(root)
    if not root.is_dir():
        raise ConfigError(f"{root}: no such sessions directory")
    sessions = []
    for directory in sorted(p for p in root.iterdir() if (p / SESSION_FILE).is_file()):
        try:
            info = read_session_info(directory)
        except ConfigError as err:
            sessions.append({"name": directory.name, "error": str(err)})
            continue
        rows = stream_rows(directory)
        segments = sorted(directory.glob("samples_*.csv"))
        sessions.append({
            "name": directory.name, "path": str(directory),
            "started_utc": info.get("started_utc"),
            "closed": "ended_utc" in info, "ended_utc": info.get("ended_utc"),
            "samples": rows, "minutes_at_333hz": rows / names.SENSOR_RATE_HZ / 60,
            "segments": [p.name for p in segments],
            "changes": _count_lines(directory / CHANGES_FILE),
            "model": info.get("model"), "step_every": info.get("step_every")})
    return sessions


def format_sessions(sessions: list[dict]) -> str:
    if not sessions:
        return "no sessions"
    lines = [f"{'session':<34}{'started (UTC)':<25}{'samples':>9}{'min':>7}{'logs':>5}"
             f"{'changes':>8}  state"]
    for s in sessions:
        if "error" in s:
            lines.append(f"{s['name']:<34}{s['error']}")
            continue
        state = "closed" if s["closed"] else "not closed (killed or still running)"
        lines.append(f"{s['name']:<34}{(s['started_utc'] or '?')[:23]:<25}{s['samples']:>9}"
                     f"{s['minutes_at_333hz']:>7.1f}{len(s['segments']):>5}{s['changes']:>8}"
                     f"  {state}")
    return "\n".join(lines)


def build_controller(info: dict, model: str | None = None):
    """A real-time controller as the session's server built it (never late: no deadline)."""
    from jexo.propagate.controller import load
    from jexo.propagate.driver import RealtimeController
    from jexo.propagate.realtime import RealtimeConfig

    run_dir = model or info.get("model")
    if not run_dir:
        raise ConfigError("the session does not name its model; pass --model RUN_DIR")
    options = {"mode": info.get("mode", "mc")}
    if info.get("n_samples") is not None:
        options["n_samples"] = int(info["n_samples"])
    return RealtimeController(load(run_dir, **options),
                              RealtimeConfig(step_every=int(info.get("step_every", 1))),
                              seed=int(info.get("seed", 0)), deadline_s=math.inf)


def replay_session(directory: str | Path, model: str | None = None, progress: bool = True,
                   limit: int | None = None) -> dict:
    """Feed a session's stream through the controller; compare the references.

    Returns a JSON-ready report: rows replayed, per-group largest absolute difference,
    status agreement, and ``reproduced`` (every compared number equal to float32
    precision, 1e-6 relative).
    """
    from jexo.propagate.command import CommandArrays
    from jexo.serve.ramp import mask_from_bits

    directory = Path(directory)
    info = read_session_info(directory)
    stream = read_stream(directory)
    if limit is not None:
        stream = stream[:limit]
    realtime = build_controller(info, model)
    recorded_created = info.get("model_created")
    model_changed = (recorded_created is not None
                     and realtime.controller.meta.created != recorded_created)
    late, error = STATUS_CODES["late"], STATUS_CODES["error"]
    worst = dict.fromkeys(GROUPS, 0.0)
    worst_row = dict.fromkeys(GROUPS, -1)
    mismatched_status, skipped_errors, late_rows, late_nonzero_gains = 0, 0, 0, 0
    exact_rows = 0
    last_report = time.monotonic()
    for n, row in enumerate(stream):
        status = int(row[_COL["status"]])
        if row[_COL["restart"]]:
            realtime.reset()
        if status == error:  # the server's controller raised on this sample
            skipped_errors += 1
            continue
        command = row[_COMMAND]
        realtime.command = CommandArrays(mask_from_bits(int(command[0])),
                                         command[1:-1].astype(np.float32),
                                         np.float32(command[-1]))
        tick = realtime.push_after(row[_SENSORS],
                                   realtime.clock.advance(float(row[_COL["sample_time_s"]])),
                                   step=not row[_COL["step_skipped"]])
        ref = tick.reference
        got = np.concatenate([np.ravel(x) for x in (ref.theta_d, ref.dtheta_d, ref.K, ref.D,
                                                    ref.mu_f, ref.sigma_f)]).astype(np.float64)
        want = row[_OUTPUTS]  # recorded as float32, as computed
        diff = np.abs(got - want)
        diff[np.isnan(got) & np.isnan(want)] = 0.0
        if status == late:
            late_rows += 1
            late_nonzero_gains += bool(np.any(want[8:16] != 0))
            diff[8:16] = 0.0  # the server zeroed K, D for lateness; replay is never late
        elif STATUS_CODES.get(tick.status, -1) != status:
            mismatched_status += 1
        exact_rows += bool(np.all(diff == 0))
        for group, cols in GROUPS.items():
            d = float(np.max(diff[cols]))
            if d > worst[group]:
                worst[group], worst_row[group] = d, n
        if progress and time.monotonic() - last_report > 5:
            print(f"replay: {n + 1}/{len(stream)} samples", file=sys.stderr, flush=True)
            last_report = time.monotonic()
    compared = len(stream) - skipped_errors
    scale = float(np.nanmax(np.abs(stream[:, _OUTPUTS]))) if len(stream) else 1.0
    tolerance = 1e-6 * max(scale, 1.0)
    reproduced = (all(v <= tolerance for v in worst.values()) and mismatched_status == 0
                  and late_nonzero_gains == 0)
    return {"session": str(directory), "model": model or info.get("model"),
            "rows": int(len(stream)), "compared": int(compared),
            "exact_rows": int(exact_rows), "max_abs_diff": worst, "worst_row": worst_row,
            "tolerance": tolerance, "status_mismatches": int(mismatched_status),
            "late_rows": int(late_rows), "late_rows_with_gains": int(late_nonzero_gains),
            "skipped_controller_errors": int(skipped_errors),
            "model_changed_since_recording": bool(model_changed),
            "statuses": {status_name(int(code)): int(count) for code, count in
                         zip(*np.unique(stream[:, _COL["status"]], return_counts=True),
                             strict=True)} if len(stream) else {},
            "reproduced": bool(reproduced)}


def format_replay(report: dict) -> str:
    lines = [f"replayed {report['compared']} of {report['rows']} samples of "
             f"{report['session']} through {report['model']}",
             f"  identical references: {report['exact_rows']} samples",
             "  largest difference: " + ", ".join(
                 f"{k} {v:.3g}" for k, v in report["max_abs_diff"].items()),
             f"  statuses recorded: {report['statuses']}; mismatched: "
             f"{report['status_mismatches']} (late, not replayed: {report['late_rows']})",
             "  REPRODUCED" if report["reproduced"] else
             f"  NOT reproduced (tolerance {report['tolerance']:.3g})"]
    if report.get("model_changed_since_recording"):
        lines.append("  note: the model's artefact was replaced after this session was recorded")
    return "\n".join(lines)
