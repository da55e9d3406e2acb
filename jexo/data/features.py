"""Stride features per leg (paper Sec. II-B) and the per-sample labels built from them.

For a stride of leg L between its heel strikes i and i+1 (duration dt), the swing-foot path
relative to the stance foot is ``(x_k, z_k) = ankle_L - ankle_R`` (world frame, x forward,
z up) at ``k = 0..100`` percent of the stride; for leg R the mirror ``ankle_R - ankle_L``.
Landing step height ``h = z_100``, landing step length ``l = x_100``, step clearance
``c = max_k z_k``, step velocity ``v = x_100 / dt``. Each sample carries, per leg, the
features of the stride of that leg it lies in, so the labels look ahead to the landing that
ends the stride.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jexo import names
from jexo.data.events import gait_phase, phase_polar, stride_index

PATH_POINTS = 101  # k = 0..100


@dataclass(frozen=True)
class Stride:
    """One complete stride of one leg and its features (metres, seconds)."""

    leg: str  # "l" or "r"
    start_s: float
    end_s: float
    step_height_m: float
    step_length_m: float
    step_clearance_m: float
    step_velocity_m_s: float
    path_x_m: np.ndarray  # (101,) swing foot relative to stance foot, x forward
    path_z_m: np.ndarray  # (101,) z up

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    def features(self) -> tuple[float, float, float, float]:
        """(h, l, c, v) in :data:`names.FEATURE_KINDS` order after the phase."""
        return (self.step_height_m, self.step_length_m, self.step_clearance_m,
                self.step_velocity_m_s)


@dataclass(frozen=True)
class Landing:
    """One heel strike: where the landing foot is relative to the other (metres).

    Defined at every strike, also where no complete stride surrounds it (short trials).
    """

    leg: str
    time_s: float
    step_height_m: float  # h at the landing
    step_length_m: float  # l at the landing


def leg_landings(leg: str, time: np.ndarray, foot_dx: np.ndarray, foot_dz: np.ndarray,
                 strikes: np.ndarray) -> list[Landing]:
    """Landings of ``leg`` at its heel-strike times ``strikes``."""
    sign = 1.0 if leg == "l" else -1.0
    return [Landing(leg=leg, time_s=float(t),
                    step_height_m=float(sign * np.interp(t, time, foot_dz)),
                    step_length_m=float(sign * np.interp(t, time, foot_dx)))
            for t in strikes]


def stride_path(time: np.ndarray, rel_x: np.ndarray, rel_z: np.ndarray,
                start_s: float, end_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The relative foot path at k = 0..100 percent of ``[start_s, end_s]`` (linear interp.)."""
    t_k = start_s + (end_s - start_s) * np.linspace(0.0, 1.0, PATH_POINTS)
    return np.interp(t_k, time, rel_x), np.interp(t_k, time, rel_z)


def leg_strides(leg: str, time: np.ndarray, foot_dx: np.ndarray, foot_dz: np.ndarray,
                intervals: np.ndarray) -> list[Stride]:
    """Strides of ``leg`` ("l" or "r") from the left-minus-right ankle position ``foot_d*``."""
    sign = 1.0 if leg == "l" else -1.0
    strides = []
    for start, end in intervals:
        x, z = stride_path(time, sign * foot_dx, sign * foot_dz, start, end)
        strides.append(Stride(leg=leg, start_s=float(start), end_s=float(end),
                              step_height_m=float(z[-1]), step_length_m=float(x[-1]),
                              step_clearance_m=float(z.max()),
                              step_velocity_m_s=float(x[-1] / (end - start)),
                              path_x_m=x, path_z_m=z))
    return strides


def leg_labels(time: np.ndarray, intervals: np.ndarray, strides: list[Stride]) -> np.ndarray:
    """Per-sample ``(T, 6)`` labels of one leg in :data:`names.FEATURE_KINDS` order.

    NaN for samples outside a complete stride of the leg.
    """
    cos, sin = phase_polar(gait_phase(time, intervals))
    per_stride = np.array([s.features() for s in strides]).reshape(-1, 4)
    i = stride_index(time, intervals)
    stride_values = np.full((len(time), 4), np.nan)
    stride_values[i >= 0] = per_stride[i[i >= 0]]
    return np.column_stack([cos, sin, stride_values])


def feature_matrix(labels_l: np.ndarray, labels_r: np.ndarray) -> np.ndarray:
    """Both legs' labels ``(T, 12)`` in :data:`names.FEATURES` order."""
    assert names.FEATURES[:6] == tuple(f"{k}_l" for k in names.FEATURE_KINDS)
    return np.concatenate([labels_l, labels_r], axis=1)
