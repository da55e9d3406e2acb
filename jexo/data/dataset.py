"""Windows and labels for training (paper Sec. II-B): 30 samples (300 ms), step 5 (50 ms).

The windows are the real-time loop's (:mod:`jexo.data.window`, through
:func:`jexo.data.pipeline.process_trial`). Each window's labels are the 12 features and 8
joint kinematics at its last sample; windows whose last sample lies outside a complete
stride of both legs, and windows that span a restart of the window (a sensor gap: the
real-time loop is transparent there), are dropped. Nothing is
normalised here: :mod:`jexo.models.normalization` fits its statistics on training subjects
only and the artefact stores them.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from jexo import names
from jexo.data.log import LogConfig, Trial, read_trial
from jexo.data.pipeline import PipelineConfig, ProcessedTrial, process_trial
from jexo.errors import JexoError


@dataclass(frozen=True)
class Dataset:
    """Windows and labels of many trials; rows of every ``(n, ...)`` array match."""

    windows: np.ndarray  # (n, 30, C) float32, physical units, channels order (stride memory
    # last when the pipeline keeps it: names.MEMORY_CHANNELS, constant over the window)
    features: np.ndarray  # (n, 12) float32, names.FEATURES order
    kinematics: np.ndarray  # (n, 8) float32, names.OUTPUTS order
    time: np.ndarray  # (n,) time of the window's last sample [s]
    subject: np.ndarray  # (n,) index into subjects
    condition: np.ndarray  # (n,) index into names.TRIAL_CONDITIONS
    controller: np.ndarray  # (n,) index into names.CONTROLLER_CONDITIONS
    trial: np.ndarray  # (n,) index into trials
    subjects: tuple[str, ...]  # subject ids, sorted
    trials: tuple[str, ...]  # trial names (CSV stems), in load order
    channels: tuple[str, ...] = names.CHANNELS

    def __len__(self) -> int:
        return len(self.windows)

    def select(self, rows) -> Dataset:
        """The rows ``rows`` (a boolean mask or indices) of every per-window array."""
        per_row = {f.name: getattr(self, f.name)[rows] for f in fields(self)
                   if isinstance(getattr(self, f.name), np.ndarray)}
        return Dataset(**per_row, subjects=self.subjects, trials=self.trials,
                       channels=self.channels)

    def subject_rows(self, subject_ids: Iterable[str]) -> np.ndarray:
        """Boolean mask of the windows that belong to the given subject ids."""
        wanted = [self.subjects.index(s) for s in subject_ids]
        return np.isin(self.subject, wanted)


def window_ends(valid: np.ndarray, since_restart: np.ndarray,
                length: int = names.WINDOW_LENGTH, step: int = names.WINDOW_STEP) -> np.ndarray:
    """Indices of the last sample of each kept window: every ``step``-th, valid ones whose
    window lies after the last restart only."""
    ends = np.arange(length - 1, len(valid), step)
    return ends[valid[ends] & (since_restart[ends] >= length - 1)]


def trial_windows(processed: ProcessedTrial, length: int = names.WINDOW_LENGTH,
                  step: int = names.WINDOW_STEP) -> tuple[np.ndarray, np.ndarray]:
    """``(windows (n, length, C + M), ends (n,))`` of one processed trial: the channels, and
    the stride memory at each window's last point as M constant channels (as
    :func:`jexo.data.window.fem_window` gives the real-time loop's FEM)."""
    ends = window_ends(processed.valid, processed.since_restart, length, step)
    view = np.lib.stride_tricks.sliding_window_view(processed.channels, length, axis=0)
    # sliding_window_view puts the window axis last: (T - length + 1, C, length).
    windows = np.swapaxes(view[ends - (length - 1)], 1, 2)
    memory = processed.memory[ends]
    memory = np.broadcast_to(memory[:, None, :], (len(ends), length, memory.shape[1]))
    return np.concatenate([windows, memory.astype(windows.dtype)], axis=2), ends


def load_dataset(source: str | Path | Iterable[str | Path | Trial | ProcessedTrial],
                 config: PipelineConfig | None = None, log_config: LogConfig | None = None,
                 length: int = names.WINDOW_LENGTH, step: int = names.WINDOW_STEP) -> Dataset:
    """Windows and labels of a directory of logs (searched recursively) or a list of trials.

    Raises:
        LogFormatError: for the first log that does not validate (naming it).
        JexoError: if a directory holds no logs.
    """
    config = config or PipelineConfig()
    log_config = log_config or LogConfig()
    if isinstance(source, str | Path):
        path = Path(source)
        items = sorted(path.rglob("*.csv")) if path.is_dir() else [path]
        if not items:
            raise JexoError(f"{path}: no .csv logs found")
    else:
        items = list(source)
    processed = [_processed(item, config, log_config) for item in items]
    memory_width = len(names.MEMORY_CHANNELS) if config.stride_memory else 0
    for p in processed:
        if p.memory.shape[1] != memory_width:
            raise JexoError(f"{p.name}: processed with{'out' if memory_width else ''} the "
                            f"stride memory, but the dataset's config has stride_memory="
                            f"{config.stride_memory}")
    subjects = tuple(sorted({str(p.meta["subject_id"]) for p in processed}))

    parts: dict[str, list[np.ndarray]] = {k: [] for k in (
        "windows", "features", "kinematics", "time", "subject", "condition", "controller",
        "trial")}
    for index, p in enumerate(processed):
        windows, ends = trial_windows(p, length, step)
        n = len(ends)
        parts["windows"].append(windows.astype(np.float32))
        parts["features"].append(p.features[ends].astype(np.float32))
        parts["kinematics"].append(p.kinematics[ends].astype(np.float32))
        parts["time"].append(p.time[ends])
        parts["subject"].append(np.full(n, subjects.index(str(p.meta["subject_id"]))))
        parts["condition"].append(
            np.full(n, names.TRIAL_CONDITIONS.index(p.meta["trial_condition"])))
        parts["controller"].append(
            np.full(n, names.CONTROLLER_CONDITIONS.index(p.meta["controller_condition"])))
        parts["trial"].append(np.full(n, index))
    fem_channels = config.window_config().fem_channels
    n_channels = len(fem_channels)
    empty = {"windows": (0, length, n_channels), "features": (0, len(names.FEATURES)),
             "kinematics": (0, len(names.OUTPUTS))}
    arrays = {k: np.concatenate(v) if v else np.zeros(empty.get(k, (0,)))
              for k, v in parts.items()}
    for k in ("subject", "condition", "controller", "trial"):
        arrays[k] = arrays[k].astype(np.int32)
    return Dataset(**arrays, subjects=subjects, trials=tuple(p.name for p in processed),
                   channels=fem_channels)


def _processed(item, config: PipelineConfig, log_config: LogConfig) -> ProcessedTrial:
    if isinstance(item, ProcessedTrial):
        return item
    trial = item if isinstance(item, Trial) else read_trial(item, log_config)
    return process_trial(trial, config)
