"""Test logs with strides constructed analytically, and helpers that break log files.

The walk: straight-legged hips swinging as ``trunk + A cos(2 pi (t - t_strike) / T)``, the
right leg half a stride behind the left, an optional knee bump in each leg's swing and a
constant right-knee offset; heel strikes of the left leg at ``first_strike_s + n T``. The
foot-plate load of each leg is a trapezoid whose rising edge crosses the detector's 20 %
threshold exactly at the strike, so detected strikes can be compared with the construction.
"""

from __future__ import annotations

import numpy as np

from jexo.data.events import EventConfig
from jexo.data.log import write_trial

META = {"subject_id": "s01", "trial_condition": "level", "controller_condition": "transparent",
        "nominal_rate_hz": 333.0}
RAMP_S = 0.03  # load rise and fall time
STANCE_FRACTION = 0.6


def jittery_time(duration_s: float, rate_hz: float = 333.0, jitter: float = 0.2,
                 seed: int = 0) -> np.ndarray:
    """Strictly increasing sample times with +-``jitter`` relative period jitter."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * rate_hz)
    dt = (1.0 + rng.uniform(-jitter, jitter, n)) / rate_hz
    return np.concatenate([[0.0], np.cumsum(dt[:-1])])


def strike_times(duration_s: float, stride_s: float, first_strike_s: float, leg: str):
    """The constructed heel strikes of one leg within ``[0, duration_s]``."""
    first = first_strike_s + (0.0 if leg == "l" else stride_s / 2)
    return np.arange(first, duration_s, stride_s)


def walk_columns(time: np.ndarray, stride_s: float = 1.0, first_strike_s: float = 0.3,
                 amplitude: float = 0.3, knee_swing: float = 0.0, knee_offset_r: float = 0.0,
                 trunk: float = 0.0) -> dict[str, np.ndarray]:
    """Log columns of the constructed walk at ``time``."""
    on = EventConfig().contact_on
    cols = {"time": time, "trunk": np.full_like(time, trunk)}
    for leg, delay in (("l", 0.0), ("r", stride_s / 2)):
        p = ((time - first_strike_s - delay) / stride_s) % 1.0  # stride fraction since strike
        cols[f"hip_{leg}"] = trunk + amplitude * np.cos(2 * np.pi * p)
        swing = (p >= STANCE_FRACTION) * np.sin(np.pi * (p - STANCE_FRACTION)
                                               / (1 - STANCE_FRACTION)) ** 2
        cols[f"knee_{leg}"] = knee_swing * swing + (knee_offset_r if leg == "r" else 0.0)
        since_ramp = (((time - first_strike_s - delay + on * RAMP_S) / stride_s) % 1.0) * stride_s
        rise = np.clip(since_ramp / RAMP_S, 0, 1)
        fall = np.clip((STANCE_FRACTION * stride_s + on * RAMP_S - since_ramp) / RAMP_S, 0, 1)
        cols[f"fsr_{leg}"] = 200.0 * rise * fall  # N
        cols[f"tau_hip_{leg}"] = np.zeros_like(time)
        cols[f"tau_knee_{leg}"] = np.zeros_like(time)
    return cols


def write_walk(path, duration_s: float = 4.0, meta: dict | None = None, seed: int = 0,
               **walk) -> tuple:
    """Write the constructed walk at jittery 333 Hz; returns ``(csv_path, columns)``."""
    cols = walk_columns(jittery_time(duration_s, seed=seed), **walk)
    return write_trial(path, cols, {**META, **(meta or {})}), cols


def replace_cell(csv_path, line: int, column: str, text: str) -> None:
    """Overwrite one cell of a CSV (``line`` 1-based as in an editor; 1 is the header)."""
    lines = csv_path.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[line - 1].split(",")
    cells[header.index(column)] = text
    lines[line - 1] = ",".join(cells)
    csv_path.write_text("\n".join(lines) + "\n")


def drop_column(csv_path, column: str) -> None:
    rows = [line.split(",") for line in csv_path.read_text().splitlines()]
    j = rows[0].index(column)
    csv_path.write_text("\n".join(",".join(r[:j] + r[j + 1:]) for r in rows) + "\n")
