"""The held-out level walking a command-response sweep runs on, and the subjects' legs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jexo.data.dataset import Dataset
from jexo.data.synthetic.norms import STRIDE_OVER_STEPS
from jexo.evaluate.metrics import phase_percent
from jexo.names import CHANNELS, FEATURES, SIDES, TRIAL_CONDITIONS, WINDOW_STEP
from jexo.x2_constants import SHANK_LENGTH_M, THIGH_LENGTH_M

TRUNK = CHANNELS.index("trunk")
STEP_VELOCITIES = [FEATURES.index(f"step_velocity_{s}") for s in SIDES]


def walking_speed_m_s(features: np.ndarray) -> np.ndarray:
    """Walking (treadmill belt) speed [m/s] of each window from its labels (..., 12).

    The body travels one stride per stride time; a stride is the two landing steps plus
    the foot's roll-over, STRIDE_OVER_STEPS (1.07) times their sum, so the speed is
    1.07 (v_l + v_r). On the generated treadmill trials it gives 0.13-0.14 m/s at a belt
    of 0.14 m/s and 0.18-0.20 at 0.19 (``v_l + v_r`` alone: 0.89-0.96 of the belt).
    """
    return STRIDE_OVER_STEPS * features[..., STEP_VELOCITIES].sum(axis=-1)


@dataclass(frozen=True)
class Walking:
    """The held-out level walking a sweep runs on; rows are windows in time order per run."""

    windows: np.ndarray  # (n, 30, C) physical
    time: np.ndarray  # (n,) s, window's last sample
    run: np.ndarray  # (n,) contiguous stretch of windows (one trial, no gaps)
    subject: np.ndarray  # (n,) index into subjects
    true_phase: np.ndarray  # (n, 2) the subject's gait phase [0, 100), legs l, r
    kinematics: np.ndarray  # (n, 8) the logged joint angles and velocities (OUTPUTS order)
    labels: np.ndarray  # (n, 12) the subject's own features (FEATURES order)
    trunk: np.ndarray  # (n,) rad, logged trunk pitch at the window's last sample
    thigh: np.ndarray  # (n,) m
    shank: np.ndarray  # (n,) m
    subjects: tuple[str, ...]
    segment_lengths: str  # where the segment lengths came from ("logs" or "x2_default")

    def __len__(self) -> int:
        return len(self.time)


def level_walking(dataset: Dataset, segment_lengths: dict | None = None, *,
                  max_speed_m_s: float = 0.7, max_windows_per_subject: int | None = 1200,
                  min_run_windows: int = 160,
                  speed_band: tuple[float, float] | None = None) -> Walking:
    """The level-walking windows at most ``max_speed_m_s`` fast, as contiguous runs.

    The speed ``max_speed_m_s`` bounds is ``v_l + v_r`` (each leg's step velocity is its
    step length over the stride time), from the window's labels. ``speed_band`` (low, high)
    keeps only the windows whose walking speed (:func:`walking_speed_m_s`) lies in
    [low, high); a run then ends where the speed leaves the band. Per subject, every run
    contributes its first windows (at least ``min_run_windows``, an equal share of
    ``max_windows_per_subject`` otherwise), so slow and faster walking both enter.
    """
    speed = dataset.features[:, STEP_VELOCITIES].sum(axis=1)
    chosen = (dataset.condition == TRIAL_CONDITIONS.index("level")) & (speed <= max_speed_m_s)
    where = f"<= {max_speed_m_s} m/s"
    if speed_band is not None:
        walked = walking_speed_m_s(dataset.features)
        chosen &= (walked >= speed_band[0]) & (walked < speed_band[1])
        where = f"{speed_band[0]:g}-{speed_band[1]:g} m/s (walking speed)"
    rows = np.flatnonzero(chosen)
    if len(rows) == 0:
        raise ValueError(f"no level walking at {where} in the data: the command response "
                         f"needs some")
    rows = rows[np.lexsort((dataset.time[rows], dataset.trial[rows]))]
    gap = np.diff(dataset.time[rows]) > 1.5 * WINDOW_STEP / 100.0
    new_run = np.r_[True, gap | (np.diff(dataset.trial[rows]) != 0)]
    run = np.cumsum(new_run) - 1
    keep = []
    for s in np.unique(dataset.subject[rows]):
        runs = np.unique(run[dataset.subject[rows] == s])
        share = len(rows) if max_windows_per_subject is None else max(
            min_run_windows, max_windows_per_subject // len(runs))
        if max_windows_per_subject is not None and len(runs) * share > max_windows_per_subject:
            # More runs than the cap holds: runs spread evenly over the subject's trials.
            fit = max(1, max_windows_per_subject // share)
            runs = runs[np.unique(np.linspace(0, len(runs) - 1, fit).round().astype(int))]
        taken = 0
        for r in runs:
            idx = np.flatnonzero(run == r)[:share]
            if max_windows_per_subject is not None:
                idx = idx[:max(0, max_windows_per_subject - taken)]
            keep.append(idx)
            taken += len(idx)
    keep = np.sort(np.concatenate(keep))
    rows, run = rows[keep], run[keep]
    phases = []
    for s in SIDES:
        c, n = FEATURES.index(f"phase_cos_{s}"), FEATURES.index(f"phase_sin_{s}")
        phases.append(phase_percent(dataset.features[rows, c], dataset.features[rows, n]))
    names = [dataset.subjects[i] for i in dataset.subject[rows]]
    known = segment_lengths or {}
    thigh = np.array([known.get(n, (THIGH_LENGTH_M, SHANK_LENGTH_M))[0] for n in names])
    shank = np.array([known.get(n, (THIGH_LENGTH_M, SHANK_LENGTH_M))[1] for n in names])
    source = "logs" if names and all(n in known for n in names) else "x2_default"
    subjects, subject = np.unique(np.asarray(names), return_inverse=True)
    return Walking(windows=dataset.windows[rows], time=dataset.time[rows].astype(np.float64),
                   run=np.unique(run, return_inverse=True)[1], subject=subject,
                   true_phase=np.stack(phases, axis=1),
                   kinematics=dataset.kinematics[rows].astype(np.float64),
                   labels=dataset.features[rows].astype(np.float64),
                   trunk=dataset.windows[rows, -1, TRUNK].astype(np.float64),
                   thigh=thigh, shank=shank,
                   subjects=tuple(str(s) for s in subjects), segment_lengths=source)


def only_subjects(walking: Walking, keep: np.ndarray) -> Walking:
    """``walking`` restricted to the subjects whose indices are in ``keep`` (re-indexed)."""
    rows = np.flatnonzero(np.isin(walking.subject, keep))
    subjects, subject = np.unique(walking.subject[rows], return_inverse=True)
    return Walking(windows=walking.windows[rows], time=walking.time[rows],
                   run=np.unique(walking.run[rows], return_inverse=True)[1], subject=subject,
                   true_phase=walking.true_phase[rows], kinematics=walking.kinematics[rows],
                   labels=walking.labels[rows], trunk=walking.trunk[rows],
                   thigh=walking.thigh[rows], shank=walking.shank[rows],
                   subjects=tuple(walking.subjects[i] for i in subjects),
                   segment_lengths=walking.segment_lengths)

