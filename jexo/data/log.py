"""The X2 log format: one trial is a CSV file plus a JSON sidecar of the same stem.

CSV: a header row, then one row per sample, comma-separated, numbers only. Columns
(:data:`jexo.names.LOG_COLUMNS`; SI units, sagittal plane, convention in :mod:`jexo.names`):

==========================================  ======  =========================================
``time``                                    s       strictly increasing, any rate (X2: ~333
                                                    Hz, jittery); gaps at most ``max_gap_s``
``hip_l, hip_r``                            rad     thigh relative to backpack, flexion +
``knee_l, knee_r``                          rad     shank relative to thigh, flexion +
``dhip_l, dhip_r, dknee_l, dknee_r``        rad/s   optional: derived when absent
``trunk``                                   rad     backpack IMU pitch, forward lean +
``tau_hip_l, tau_hip_r, tau_knee_l, ...``   Nm      interaction torques (strain gauges)
``fsr_l, fsr_r``                            any     foot-plate loads, >= 0 (unit and offset
                                                    free: events use each trial's own range)
``heel_strike_l, heel_strike_r``            0/1     optional events a lab marked itself
==========================================  ======  =========================================

Further numeric columns a lab records are kept. Sidecar (JSON object):
:data:`SIDECAR_FIELDS` gives each field's type, whether it is required and its default.
:func:`read_trial` validates both files and names file, column and line (or sidecar field)
of the first problem; :func:`write_trial` validates the same way before writing, so anything
written reads back; :func:`make_trial` validates columns and sidecar held in memory.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jexo import names
from jexo.errors import LogFormatError
from jexo.x2_constants import SHANK_LENGTH_M, THIGH_LENGTH_M

FORMAT_VERSION = 1

# Sidecar schema: name -> (accepted JSON types, required, default). ``None`` in the types
# means the field may be null (unknown); numbers never accept booleans.
_NUMBER = (int, float)
SIDECAR_FIELDS: dict[str, tuple[tuple, bool, object]] = {
    "format_version": ((int,), True, None),
    "subject_id": ((str,), True, None),
    "trial_condition": ((str,), True, None),  # one of names.TRIAL_CONDITIONS
    "controller_condition": ((str,), True, None),  # one of names.CONTROLLER_CONDITIONS
    "nominal_rate_hz": (_NUMBER, True, None),  # the logger's nominal rate, e.g. 333
    "thigh_length_m": (_NUMBER, False, THIGH_LENGTH_M),  # hip to knee axis (X2 setting)
    "shank_length_m": (_NUMBER, False, SHANK_LENGTH_M),  # knee to ankle axis (X2 setting)
    "body_mass_kg": ((*_NUMBER, type(None)), False, None),
    "height_m": ((*_NUMBER, type(None)), False, None),
    "age_years": ((*_NUMBER, type(None)), False, None),
    "sex": ((str, type(None)), False, None),
    "trial": ((str,), False, None),  # the CSV stem; refused if it names another file
    "date": ((str, type(None)), False, None),  # ISO 8601
    "device": ((str, type(None)), False, None),  # e.g. "Fourier ExoMotus X2, serial ..."
    "site": ((str, type(None)), False, None),
    "operator": ((str, type(None)), False, None),
    "speed_m_s": ((*_NUMBER, type(None)), False, None),  # treadmill / mean walking speed
    "incline_deg": ((*_NUMBER, type(None)), False, None),  # ramp trials
    "stair_riser_m": ((*_NUMBER, type(None)), False, None),  # stair trials
    "notes": ((str, type(None)), False, None),
    "source": ((str, type(None)), False, None),  # provenance, licence of converted data
}
# Plausible bounds that catch unit mistakes (mm for m, deg for rad).
_SEGMENT_RANGE_M = (0.2, 0.7)
_RATE_TOLERANCE = 0.25  # measured median rate may differ from nominal by this fraction


@dataclass(frozen=True)
class LogConfig:
    """Validation bounds for a log."""

    max_gap_s: float = 0.1  # longest allowed interval between consecutive samples
    max_abs_angle_rad: float = math.pi  # hip, knee, trunk
    max_abs_velocity_rad_s: float = 50.0  # X2 safety limit is 4.5; humans stay below ~15
    max_abs_torque_nm: float = 500.0  # X2 actuator limit is 100 Nm


@dataclass(frozen=True)
class Trial:
    """One validated trial: ``columns`` name -> float64 array (T,), ``meta`` the sidecar."""

    columns: dict[str, np.ndarray]
    meta: dict
    path: Path | None = None

    @property
    def time(self) -> np.ndarray:
        return self.columns["time"]

    @property
    def name(self) -> str:
        return self.path.stem if self.path is not None else (self.meta.get("trial") or "trial")


def sidecar_path(csv_path: str | Path) -> Path:
    """The JSON sidecar that belongs to a CSV log (same stem, ``.json``)."""
    return Path(csv_path).with_suffix(".json")


def read_trial(csv_path: str | Path, config: LogConfig = LogConfig()) -> Trial:
    """Read and validate one trial (CSV + sidecar).

    Raises:
        LogFormatError: naming file, column and line of the first problem, or the sidecar
            field that does not match.
    """
    path = Path(csv_path)
    if not path.is_file():
        raise LogFormatError(f"{path}: no such log file")
    meta = _read_sidecar(path)
    columns = _read_csv(path)
    validate_columns(columns, str(path), config, line_of_row=lambda i: f"line {i + 2}")
    _check_rate(columns["time"], meta, str(sidecar_path(path)))
    return Trial(columns=columns, meta=meta, path=path)


def make_trial(columns: dict, meta: dict, name: str = "trial",
               config: LogConfig = LogConfig()) -> Trial:
    """A validated in-memory trial (no files), with sidecar defaults filled in."""
    cols, full_meta = _validated(columns, meta, name, name, f"{name} sidecar", config)
    return Trial(columns=cols, meta=full_meta)


def write_trial(csv_path: str | Path, columns: dict, meta: dict,
                config: LogConfig = LogConfig()) -> Path:
    """Validate and write one trial as CSV + sidecar; returns the CSV path.

    ``columns`` maps log column names to 1-D arrays of equal length; ``meta`` is the sidecar
    (``format_version`` and ``trial`` are filled in, defaults added). Output is
    deterministic: the same inputs give byte-identical files.
    """
    path = Path(csv_path)
    if path.suffix != ".csv":
        raise LogFormatError(f"{path}: a log file must end in .csv")
    cols, full_meta = _validated(columns, meta, path.stem, f"{path} (being written)",
                                 f"{sidecar_path(path)} (being written)", config)
    order = [c for c in names.LOG_COLUMNS if c in cols] + sorted(
        c for c in cols if c not in names.LOG_COLUMNS)
    table = np.column_stack([cols[c] for c in order])
    # Time with fixed microsecond resolution; other columns to 7 significant digits.
    fmt = ["%.6f" if c == "time" else "%.7g" for c in order]
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.StringIO()
    np.savetxt(buffer, table, fmt=fmt, delimiter=",", header=",".join(order), comments="")
    path.write_text(buffer.getvalue())
    sidecar_path(path).write_text(json.dumps(full_meta, indent=2) + "\n")
    return path


def _validated(columns: dict, meta: dict, stem: str, where_csv: str, where_json: str,
               config: LogConfig) -> tuple[dict[str, np.ndarray], dict]:
    cols = {key: np.asarray(values, dtype=np.float64) for key, values in columns.items()}
    validate_columns(cols, where_csv, config, line_of_row=lambda i: f"row {i}")
    full_meta = validate_sidecar({"format_version": FORMAT_VERSION, "trial": stem, **meta},
                                 where_json, stem)
    _check_rate(cols["time"], full_meta, where_json)
    return cols, full_meta


def validate_sidecar(meta: dict, where: str, stem: str) -> dict:
    """Check a sidecar against :data:`SIDECAR_FIELDS`; return it with defaults filled in."""
    if not isinstance(meta, dict):
        raise LogFormatError(f"{where}: the sidecar must be a JSON object")
    out = dict(meta)
    for name, (types, required, default) in SIDECAR_FIELDS.items():
        if name not in meta:
            if required:
                raise LogFormatError(f"{where}: missing field '{name}'")
            out[name] = default
            continue
        value = meta[name]
        if isinstance(value, bool) or not isinstance(value, types):
            expected = _describe_types(types)
            raise LogFormatError(
                f"{where}: field '{name}' must be {expected}, got {json.dumps(value)}")
    if out["format_version"] > FORMAT_VERSION or out["format_version"] < 1:
        raise LogFormatError(f"{where}: field 'format_version' is {out['format_version']}; "
                             f"this jexo reads version {FORMAT_VERSION}")
    for name, allowed in (("trial_condition", names.TRIAL_CONDITIONS),
                          ("controller_condition", names.CONTROLLER_CONDITIONS)):
        if out[name] not in allowed:
            raise LogFormatError(f"{where}: field '{name}' is {out[name]!r}; "
                                 f"expected one of {', '.join(allowed)}")
    for name in ("thigh_length_m", "shank_length_m"):
        lo, hi = _SEGMENT_RANGE_M
        if not lo <= out[name] <= hi:
            raise LogFormatError(f"{where}: field '{name}' is {out[name]} m; expected a "
                                 f"length in metres between {lo} and {hi}")
    if out["nominal_rate_hz"] <= 0:
        raise LogFormatError(f"{where}: field 'nominal_rate_hz' must be positive")
    for name in ("body_mass_kg", "height_m"):
        if out[name] is not None and out[name] <= 0:
            raise LogFormatError(f"{where}: field '{name}' must be positive or null")
    if out["trial"] is not None and out["trial"] != stem:
        raise LogFormatError(f"{where}: field 'trial' is {out['trial']!r} but the log file's "
                             f"stem is {stem!r} (a sidecar copied from another trial?)")
    return out


def validate_columns(columns: dict[str, np.ndarray], where: str,
                     config: LogConfig = LogConfig(), line_of_row=lambda i: f"row {i}") -> None:
    """Check required columns, finiteness, time, gaps and plausible ranges.

    ``line_of_row(i)`` says where data row ``i`` sits (a file line, an array row).
    """
    for name in names.LOG_REQUIRED_COLUMNS:
        if name not in columns:
            raise LogFormatError(f"{where}: missing column '{name}'")
    lengths = {name: np.shape(v) for name, v in columns.items()}
    n = len(columns["time"])
    for name, shape in lengths.items():
        if shape != (n,):
            raise LogFormatError(f"{where}: column '{name}' has shape {shape}, "
                                 f"expected ({n},) like 'time'")
    if n < 2:
        raise LogFormatError(f"{where}: needs at least 2 samples, has {n}")
    for name, values in columns.items():
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise LogFormatError(f"{where}: {line_of_row(bad[0])}, column '{name}': "
                                 f"value {values[bad[0]]} is not finite")
    time = columns["time"]
    dt = np.diff(time)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        i = bad[0] + 1
        raise LogFormatError(f"{where}: {line_of_row(i)}, column 'time': time {time[i]:.6f} s "
                             f"does not increase (previous {time[i - 1]:.6f} s)")
    bad = np.flatnonzero(dt > config.max_gap_s)
    if bad.size:
        i = bad[0] + 1
        raise LogFormatError(f"{where}: {line_of_row(i)}, column 'time': gap of {dt[i - 1]:.3f} s "
                             f"after {time[i - 1]:.6f} s exceeds {config.max_gap_s} s")
    bounds = [(names.JOINTS + ("trunk",), config.max_abs_angle_rad, "rad"),
              (names.JOINT_VELOCITIES, config.max_abs_velocity_rad_s, "rad/s"),
              (names.INTERACTION_TORQUES, config.max_abs_torque_nm, "Nm")]
    for group, limit, unit in bounds:
        for name in group:
            if name in columns:
                bad = np.flatnonzero(np.abs(columns[name]) > limit)
                if bad.size:
                    raise LogFormatError(
                        f"{where}: {line_of_row(bad[0])}, column '{name}': "
                        f"{columns[name][bad[0]]:g} {unit} is outside +-{limit:g} {unit}"
                        + (" (degrees instead of radians?)" if unit == "rad" else ""))
    for name in names.FOOT_LOADS:
        bad = np.flatnonzero(columns[name] < 0)
        if bad.size:
            raise LogFormatError(f"{where}: {line_of_row(bad[0])}, column '{name}': "
                                 f"foot load {columns[name][bad[0]]:g} is negative")
    for name in ("heel_strike_l", "heel_strike_r"):
        if name in columns:
            bad = np.flatnonzero((columns[name] != 0) & (columns[name] != 1))
            if bad.size:
                raise LogFormatError(f"{where}: {line_of_row(bad[0])}, column '{name}': "
                                     f"{columns[name][bad[0]]:g} is not 0 or 1")


def _describe_types(types: tuple) -> str:
    words = ["a number" if float in types else "an integer" if int in types else None,
             "a string" if str in types else None, "null" if type(None) in types else None]
    return " or ".join(w for w in words if w)


def _read_sidecar(path: Path) -> dict:
    side = sidecar_path(path)
    if not side.is_file():
        raise LogFormatError(f"{path}: missing sidecar {side.name} (JSON with subject and "
                             f"trial information, same stem as the CSV)")
    try:
        meta = json.loads(side.read_text())
    except json.JSONDecodeError as err:
        raise LogFormatError(f"{side}: not valid JSON (line {err.lineno}: {err.msg})") from None
    return validate_sidecar(meta, str(side), path.stem)


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    text = path.read_text(encoding="utf-8-sig")  # tolerate the BOM spreadsheet exports add
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise LogFormatError(f"{path}: empty file (expected a header row)")
    header = [h.strip() for h in lines[0].split(",")]
    seen = set()
    for col, name in enumerate(header):
        if not name:
            raise LogFormatError(f"{path}: line 1: column {col + 1} has an empty name")
        if name in seen:
            raise LogFormatError(f"{path}: line 1: column '{name}' appears twice")
        seen.add(name)
    try:
        table = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2,
                           dtype=np.float64)
    except ValueError:
        raise _first_bad_cell(path, lines, header) from None
    if table.shape[0] == 0:
        raise LogFormatError(f"{path}: no data rows after the header")
    return {name: np.ascontiguousarray(table[:, j]) for j, name in enumerate(header)}


def _first_bad_cell(path: Path, lines: list[str], header: list[str]) -> LogFormatError:
    """The error naming the cell numpy could not parse."""
    for i, row in enumerate(csv.reader(lines[1:]), start=2):
        if not row:
            return LogFormatError(f"{path}: line {i}: empty line")
        if len(row) != len(header):
            return LogFormatError(f"{path}: line {i}: {len(row)} fields, the header has "
                                  f"{len(header)}")
        for name, cell in zip(header, row, strict=True):
            try:
                float(cell)
            except ValueError:
                return LogFormatError(f"{path}: line {i}, column '{name}': {cell.strip()!r} "
                                      f"is not a number")
    return LogFormatError(f"{path}: could not be parsed as numeric CSV")


def _check_rate(time: np.ndarray, meta: dict, where: str) -> None:
    """Refuse a sidecar whose nominal rate does not match the samples (a mismatched file)."""
    measured = 1.0 / float(np.median(np.diff(time)))
    nominal = float(meta["nominal_rate_hz"])
    if abs(measured - nominal) > _RATE_TOLERANCE * nominal:
        raise LogFormatError(f"{where}: field 'nominal_rate_hz' is {nominal:g} Hz but the log's "
                             f"samples come at {measured:.1f} Hz (median)")
