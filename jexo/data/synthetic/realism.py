"""Generated level walking against real recorded gait, over the gait cycle.

The reference is the LocoMuJoCo treadmill walk in ``shared/data`` (hip and knee flexion
positive). Its ``time`` column is stretched five-fold: the pelvis moves 1.348 m in the file's
"5 s" while its own velocity column says 1.35 m/s, and every angle's derivative column is
5.0 x the numerical derivative along ``time``; the samples are 500 Hz, one second, just under
one stride. :func:`load_reference` recovers the true time base from the file itself
(position change over integrated velocity) and builds one gait cycle per leg, with heel
strike at the most forward ankle position (forward kinematics with the X2 segment lengths).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jexo.data.kinematics import ankle_position

CYCLE_POINTS = 101


def time_scale(columns: dict[str, np.ndarray]) -> float:
    """True seconds per unit of the file's ``time`` column (from pelvis position vs velocity)."""
    t = columns["time"]
    moved = columns["pelvis_tx"][-1] - columns["pelvis_tx"][0]
    integrated = np.trapezoid(columns["dpelvis_tx"], t)
    return float(moved / integrated)


def load_reference(path: str | Path) -> dict:
    """Real gait cycles: ``{"phase": (101,), "hip_l", "knee_l", ...: (101,) rad, ...}``.

    Phase 0 is the leg's heel strike; the ~5 % of the cycle the recording does not cover is
    NaN. Also returns the stride time [s], the double support fraction is not observable
    (no foot contact in the file) and is left out.
    """
    raw = np.genfromtxt(path, delimiter=",", names=True)
    cols = {n: np.asarray(raw[n], dtype=np.float64) for n in raw.dtype.names}
    t = cols["time"] * time_scale(cols)
    strikes = {}
    for side in ("l", "r"):
        thigh_abs_plus_trunk = cols[f"hip_flexion_{side}"]
        x, _ = ankle_position(thigh_abs_plus_trunk, cols[f"knee_angle_{side}"],
                              -cols["pelvis_tilt"])
        strikes[side] = t[int(np.argmax(x))]
    stride = 2.0 * abs(strikes["l"] - strikes["r"])
    out = {"phase": np.linspace(0, 100, CYCLE_POINTS), "stride_time_s": stride,
           "speed_m_s": float(np.mean(cols["dpelvis_tx"])), "time_scale": time_scale(cols)}
    for side in ("l", "r"):
        phase = ((t - strikes[side]) / stride) % 1.0 * 100.0
        order = np.argsort(phase)
        covered = _covered(phase[order], out["phase"])
        for joint, name in (("hip", f"hip_flexion_{side}"), ("knee", f"knee_angle_{side}")):
            curve = np.interp(out["phase"], phase[order], cols[name][order])
            out[f"{joint}_{side}"] = np.where(covered, curve, np.nan)
    return out


def _covered(samples: np.ndarray, grid: np.ndarray, max_gap: float = 1.0) -> np.ndarray:
    """Grid points within ``max_gap`` (phase %) of a recorded sample."""
    i = np.clip(np.searchsorted(samples, grid), 1, len(samples) - 1)
    near = np.minimum(np.abs(samples[i] - grid), np.abs(samples[i - 1] - grid))
    return near <= max_gap


def cycle_average(time: np.ndarray, signal: np.ndarray, strikes: np.ndarray) -> np.ndarray:
    """Mean of ``signal`` over the strides between consecutive ``strikes``, at 101 phases."""
    curves = []
    for a, b in zip(strikes[:-1], strikes[1:], strict=True):
        curves.append(np.interp(a + (b - a) * np.linspace(0, 1, CYCLE_POINTS), time, signal))
    return np.mean(curves, axis=0)


def compare_curves(generated: np.ndarray, real: np.ndarray) -> dict[str, float]:
    """Pearson r and range of motion ratio (generated / real) where the real curve exists."""
    ok = np.isfinite(real)
    g, r = generated[ok], real[ok]
    return {"r": float(np.corrcoef(g, r)[0, 1]), "rom_generated_deg": float(np.degrees(np.ptp(g))),
            "rom_real_deg": float(np.degrees(np.ptp(r))), "rom_ratio": float(np.ptp(g) / np.ptp(r))}
