"""Session recording: everything ``jexo serve`` saw and sent, on disk while it runs.

One session is one directory ``ROOT/<UTC start>[_<label>]/`` holding:

- ``session.json``: how the server ran (model, step rate, seed, ramp rates, peer, ...);
  written at start, rewritten at a clean stop with the end time and counts;
- ``samples_000.csv`` + ``samples_000.json``: the sensor samples in the X2 log format
  (:mod:`jexo.data.log`), readable by ``jexo inspect`` and ``jexo train``. The sidecar is
  written before the first sample, so a killed session is readable. A new segment
  (``samples_001``, ...) starts where the log format needs one: a client restart (seq 0) or
  a gap over the format's 0.1 s. Samples the format refuses (NaN, out of its bounds, time
  not increasing) are left out of these files and kept in the stream;
- ``stream.bin``: one fixed-size little-endian record per handled sample
  (:data:`STREAM_FIELDS`, struct :data:`STREAM_STRUCT`, also written into ``session.json``):
  the sample exactly as received (float64), the therapist command the controller got (after
  the ramp), the loop's status, step count and 40 numbers of the reference after this
  sample (float32, as the controller computes them), the push latency (arrival -> result),
  and what the reply to it carried (``reply_status``, ``reply_step_index``: the sample was
  answered at once with the reference of that step, held; :mod:`jexo.serve.stepper`) and
  ``step_skipped`` (ingested without its step: a newer sample waited): what ``jexo replay``
  feeds back through the controller. Binary
  because packing a record costs the writer thread ~1 us where formatting 75 numbers as text
  costs ~50 us, time it would hold the GIL against the UDP loop; a record cut short by a
  kill is simply not read. ``numpy.fromfile(path, jexo.serve.record.STREAM_DTYPE)`` reads it;
- ``changes.jsonl``: the therapist's changes and page connections, one JSON object a line,
  with timestamps, written as they happen.

The UDP loop only appends a tuple to a bounded deque (:meth:`SessionRecorder.record`, well
under a microsecond); a writer thread formats and appends to the files every ``flush_s``
(0.5 s) with one ``os.write`` per file and ``fsync``, so a crash or ``kill -9`` loses at
most the last ``flush_s`` of samples. If the disk stalls for longer than the queue holds
(``max_rows``, 30 s at 333 Hz), newer rows are counted (``overflow``) and dropped rather
than blocking the loop.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import os
import re
import struct
import sys
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from jexo import names
from jexo.data.log import FORMAT_VERSION, LogConfig, validate_sidecar
from jexo.errors import ConfigError
from jexo.serve.protocol import SENSOR_FIELDS, VERSION

logger = logging.getLogger("jexo.serve")

SESSION_FILE = "session.json"
STREAM_FILE = "stream.bin"
CHANGES_FILE = "changes.jsonl"
SAMPLES_STEM = "samples_{:03d}"
SESSION_FORMAT = "jexo-session"
SESSION_VERSION = 2  # 2: the reply's own status and step, step_skipped

OUTPUT_COLUMNS = (*(f"theta_d_{j}" for j in names.JOINTS),
                  *(f"dtheta_d_{j}" for j in names.JOINTS),
                  *(f"K_{j}" for j in names.JOINTS), *(f"D_{j}" for j in names.JOINTS),
                  *(f"mu_{f}" for f in names.FEATURES), *(f"sigma_{f}" for f in names.FEATURES))
COMMAND_COLUMNS = ("cmd_mask_bits", *(f"cmd_{f}" for f in names.FEATURES), "cmd_phase_advance")
# (name, struct code) per record field: inputs as received (float64), the command and the
# reference as the controller computes them (float32).
STREAM_FIELDS = (("wall_time_unix_s", "d"), ("seq", "I"), ("restart", "B"),
                 ("sample_time_s", "d"), *((name, "d") for name in SENSOR_FIELDS),
                 ("cmd_mask_bits", "I"), *((name, "f") for name in COMMAND_COLUMNS[1:]),
                 ("status", "B"), ("stepped", "B"), ("step_index", "I"),
                 *((name, "f") for name in OUTPUT_COLUMNS), ("push_latency_s", "f"),
                 ("reply_status", "B"), ("reply_step_index", "I"), ("step_skipped", "B"))
STREAM_COLUMNS = tuple(name for name, _ in STREAM_FIELDS)
STREAM_STRUCT = "<" + "".join(code for _, code in STREAM_FIELDS)
_NUMPY_CODES = {"d": "<f8", "f": "<f4", "I": "<u4", "B": "u1"}
STREAM_DTYPE = np.dtype([(name, _NUMPY_CODES[code]) for name, code in STREAM_FIELDS])
_STREAM = struct.Struct(STREAM_STRUCT)
assert _STREAM.size == STREAM_DTYPE.itemsize  # packed, no padding, either way
_SAMPLE_COLUMNS = ("time", *SENSOR_FIELDS)
_SAMPLE_FORMAT = ",".join(["%.9f"] + ["%.9g"] * len(SENSOR_FIELDS)) + "\n"
_SENSORS = slice(4, 4 + len(SENSOR_FIELDS))

DEFAULT_SIDECAR = {"subject_id": "unknown", "trial_condition": "mixed",
                   "controller_condition": "assist", "nominal_rate_hz": names.SENSOR_RATE_HZ}


def _log_bounds(config: LogConfig | None = None):
    """Per sensor column (lower, upper): the bounds :func:`jexo.data.log.read_trial` checks."""
    config = config or LogConfig()
    bounds = []
    for name in SENSOR_FIELDS:
        if name in names.FOOT_LOADS:
            bounds.append((0.0, sys.float_info.max))  # finite, >= 0
        elif name in names.JOINT_VELOCITIES:
            bounds.append((-config.max_abs_velocity_rad_s, config.max_abs_velocity_rad_s))
        elif name in names.INTERACTION_TORQUES:
            bounds.append((-config.max_abs_torque_nm, config.max_abs_torque_nm))
        else:
            bounds.append((-config.max_abs_angle_rad, config.max_abs_angle_rad))
    return tuple(bounds)


_BOUNDS = _log_bounds()
_MAX_GAP_S = LogConfig().max_gap_s


def check_sidecar(sidecar: dict | None) -> dict:
    """The sample logs' sidecar fields with defaults; LogFormatError naming a bad field."""
    full = {**DEFAULT_SIDECAR, **(sidecar or {})}
    validate_sidecar({"format_version": FORMAT_VERSION, "trial": "samples_000", **full},
                     "session sidecar (--subject, --trial-condition, ...)", "samples_000")
    return full


def session_name(label: str | None = None, now: float | None = None) -> str:
    stamp = datetime.fromtimestamp(time.time() if now is None else now, UTC)
    name = stamp.strftime("%Y%m%dT%H%M%S.%f")[:-3] + "Z"  # milliseconds: unique per start
    if label:
        if not re.fullmatch(r"[A-Za-z0-9_.-]{1,64}", label):
            raise ConfigError(f"session label {label!r}: use letters, digits, _ . - only")
        name += f"_{label}"
    return name


def _write_json_atomic(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    os.replace(tmp, path)


class _AppendFile:
    """An append-only file written with one ``os.write`` per flush (whole lines)."""

    def __init__(self, path: Path, header: str | None = None):
        self.path = path
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        if header is not None:
            self.write(header)

    def write(self, text: str) -> None:
        self.write_bytes(text.encode())

    def write_bytes(self, data: bytes) -> None:
        data = memoryview(data)
        while data:
            written = os.write(self.fd, data)
            data = data[written:]

    def sync(self) -> None:
        os.fsync(self.fd)

    def close(self) -> None:
        os.close(self.fd)


class SessionRecorder:
    """Records one session under ``root`` (a new directory; never overwrites one).

    Args:
        root: the sessions directory (created if missing).
        info: what ``session.json`` says about the server (model, step_every, ...).
        sidecar: X2 sidecar fields for the sample logs (subject_id, trial_condition, ...);
            missing required ones take :data:`DEFAULT_SIDECAR`.
        label: appended to the session directory's name.
        flush_s: how often the writer thread appends to disk.
        max_rows: the queue bound (rows beyond it are counted in ``overflow``, dropped).
    """

    def __init__(self, root: str | os.PathLike, info: dict | None = None,
                 sidecar: dict | None = None, label: str | None = None,
                 flush_s: float = 0.5, max_rows: int = 10_000):
        self.sidecar = check_sidecar(sidecar)
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.directory = self.root / session_name(label)
        try:
            self.directory.mkdir()
        except FileExistsError:
            raise ConfigError(f"{self.directory} exists already; a session is never "
                              f"overwritten") from None
        self.flush_s, self.max_rows = flush_s, max_rows
        self.started = time.time()
        self.info = {"format": SESSION_FORMAT, "version": SESSION_VERSION,
                     "started_unix_s": self.started, "started_utc": _utc(self.started),
                     "protocol_version": VERSION, "stream_struct": STREAM_STRUCT,
                     "stream_columns": list(STREAM_COLUMNS),
                     "flush_s": flush_s, **(info or {})}
        _write_json_atomic(self.directory / SESSION_FILE, self.info)
        self._rows: collections.deque = collections.deque()
        self.rows_written = 0
        self.samples_written = 0
        self.samples_left_out = 0
        self.overflow = 0
        self.flush_max_s = 0.0
        self.flushed = None  # called with (seconds, rows) after each flush (stall context)
        self._segment = -1
        self._samples: _AppendFile | None = None
        self._last_sample_time = math.nan
        self._stream = _AppendFile(self.directory / STREAM_FILE)
        self._changes = _AppendFile(self.directory / CHANGES_FILE)
        self._changes_lock = threading.Lock()
        self._new_segment()
        self._stream.sync()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="jexo-record", daemon=True)
        self._thread.start()

    # --- called from other threads ---------------------------------------------------------
    def record(self, row: tuple) -> None:
        """Queue one stream row (:data:`STREAM_COLUMNS` order); never blocks."""
        if len(self._rows) < self.max_rows:
            self._rows.append(row)
        else:
            self.overflow += 1

    def change(self, entry: dict) -> None:
        """Append one change/event (a session listener): written and synced at once."""
        with self._changes_lock:
            self._changes.write(json.dumps(entry) + "\n")
            self._changes.sync()

    def close(self) -> None:
        """Stop the writer, write what is queued, and note the clean end in session.json."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join()
        self._flush()
        for f in (self._stream, self._changes, self._samples):
            if f is not None:
                f.close()
        ended = time.time()
        self.info.update(ended_unix_s=ended, ended_utc=_utc(ended), rows=self.rows_written,
                         samples_in_logs=self.samples_written,
                         samples_left_out=self.samples_left_out, overflow=self.overflow,
                         segments=self._segment + 1)
        _write_json_atomic(self.directory / SESSION_FILE, self.info)

    def stats(self) -> dict:
        return {"directory": str(self.directory), "rows": self.rows_written,
                "queued": len(self._rows), "overflow": self.overflow,
                "segments": self._segment + 1, "flush_max_ms": self.flush_max_s * 1e3}

    # --- the writer thread -----------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.wait(self.flush_s):
            try:
                self._flush()
            except OSError:
                logger.exception("session recording: write failed (will retry)")

    def _new_segment(self) -> None:
        if self._samples is not None:
            self._samples.sync()
            self._samples.close()
        self._segment += 1
        stem = SAMPLES_STEM.format(self._segment)
        sidecar = {"format_version": FORMAT_VERSION, "trial": stem, "date": _utc(time.time()),
                   "source": f"jexo serve session {self.directory.name}, segment "
                   f"{self._segment}", **self.sidecar}
        _write_json_atomic(self.directory / f"{stem}.json", sidecar)
        self._samples = _AppendFile(self.directory / f"{stem}.csv",
                                    ",".join(_SAMPLE_COLUMNS) + "\n")
        self._segment_rows = 0
        self._last_sample_time = math.nan

    def _flush(self) -> None:
        started = time.perf_counter()
        rows = [self._rows.popleft() for _ in range(len(self._rows))]
        if not rows:
            return
        stream, samples = [], []
        for row in rows:
            # No time.sleep(0) between rows: measured, it delays a waking UDP thread more
            # than it helps; the serve process's 0.5 ms switch interval bounds the wait.
            stream.append(_STREAM.pack(*row))
            t, values = row[3], row[_SENSORS]
            if row[2] and self._segment_rows:  # a client restart: a new log
                self._write_samples(samples)
                samples = []
                self._new_segment()
            if not (math.isfinite(t) and all(lo <= v <= hi for v, (lo, hi)
                                             in zip(values, _BOUNDS, strict=True))):
                self.samples_left_out += 1
                continue
            if t <= self._last_sample_time:
                self.samples_left_out += 1
                continue
            if t - self._last_sample_time > _MAX_GAP_S and self._segment_rows:
                self._write_samples(samples)
                samples = []
                self._new_segment()
            samples.append(_SAMPLE_FORMAT % (t, *values))
            self._segment_rows += 1
            self._last_sample_time = t
        self._write_samples(samples)
        self._stream.write_bytes(b"".join(stream))
        self._stream.sync()
        self.rows_written += len(rows)
        seconds = time.perf_counter() - started
        self.flush_max_s = max(self.flush_max_s, seconds)
        if self.flushed is not None:
            self.flushed(seconds, len(rows))

    def _write_samples(self, lines: list[str]) -> None:
        if lines:
            self._samples.write("".join(lines))
            self._samples.sync()
            self.samples_written += len(lines)


def _utc(t: float) -> str:
    return datetime.fromtimestamp(t, UTC).isoformat(timespec="milliseconds")
