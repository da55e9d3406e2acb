"""One trial through the data pipeline: log -> 100 Hz channels, labels and strides.

Stages (each its own module and tests): heel strikes on the raw samples
(:mod:`~jexo.data.events`), the FEM's channels at 100 Hz from the one causal window
(:mod:`~jexo.data.window`: every raw sample pushed as the real-time loop pushes it),
forward kinematics (:mod:`~jexo.data.kinematics`), stride features and per-sample labels
(:mod:`~jexo.data.features`), joint kinematics labels resampled onto the window's grid
(:mod:`~jexo.data.resample`).

A log without joint velocities gets them before anything else (:func:`with_velocities`:
central differences over one grid period, +-10 ms, evaluated at each raw sample), so that
its samples are what an X2 streams (the X2 always sends velocities); the window then
treats them like measured ones.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from jexo import names
from jexo.data import window
from jexo.data.channels import derive_velocities
from jexo.data.events import (
    EventConfig,
    gait_phase,
    heel_strikes_from_load,
    heel_strikes_from_marks,
    stride_intervals,
)
from jexo.data.features import (
    Landing,
    Stride,
    feature_matrix,
    leg_labels,
    leg_landings,
    leg_strides,
)
from jexo.data.kinematics import relative_foot_position
from jexo.data.log import Trial
from jexo.data.resample import interpolate
from jexo.errors import ConfigError

EVENT_SOURCES = ("auto", "marks", "load")


@dataclass(frozen=True)
class PipelineConfig:
    """How a trial becomes training data (defaults: paper Sec. II-B)."""

    rate_hz: float = names.SAMPLE_RATE_HZ
    channels: tuple[str, ...] = names.CHANNELS
    # "auto": the lab's heel_strike_* columns when present, else the foot-plate loads.
    event_source: str = "auto"
    events: EventConfig = field(default_factory=EventConfig)
    # The stride memory (jexo.data.stride_memory) as extra FEM input; its events always come
    # from the foot loads, causally (the stream has no marked events).
    stride_memory: bool = False

    def window_config(self) -> window.WindowConfig:
        """The causal window these trials are pushed through (jexo.data.window)."""
        return window.WindowConfig(rate_hz=self.rate_hz, channels=self.channels,
                                   memory=self.stride_memory, events=self.events)

    @classmethod
    def for_controller(cls, fem_channels: tuple[str, ...], **overrides) -> PipelineConfig:
        """The pipeline that gives a controller the windows it was trained on (its artefact's
        ``meta.channels``: the channels, with the stride memory or not); ConfigError else."""
        cfg = window.config_for_channels(fem_channels)
        return cls(channels=cfg.channels, stride_memory=cfg.memory, **overrides)


@dataclass(frozen=True)
class ProcessedTrial:
    """A trial at ``rate_hz``; rows of every array are the samples of ``time``."""

    time: np.ndarray  # (T,) s, the window's grid (jexo.data.window.run_log)
    channels: np.ndarray  # (T, C) float32 FEM input in config.channels order, physical units
    since_restart: np.ndarray  # (T,) grid points since the window last restarted (a gap)
    memory: np.ndarray  # (T, M) stride memory at each point, MEMORY_CHANNELS (M = 0 if off)
    features: np.ndarray  # (T, 12) FEATURES order; NaN outside a complete stride
    kinematics: np.ndarray  # (T, 8) OUTPUTS order (rad, rad/s)
    valid: np.ndarray  # (T,) bool: inside a complete stride of both legs
    phase: np.ndarray  # (T, 2) gait phase [0, 100) of legs l, r; NaN outside strides
    strides: list[Stride]  # complete strides of both legs, in time order
    landings: list[Landing]  # every heel strike of both legs, in time order
    heel_strikes: dict[str, np.ndarray]  # leg -> strike times [s]
    event_source: str  # "marks" or "load"
    rejected_samples: int  # raw samples the window did not accept (implausible values)
    meta: dict
    name: str


def detect_heel_strikes(trial: Trial, config: PipelineConfig = PipelineConfig()
                        ) -> tuple[dict[str, np.ndarray], str]:
    """Heel-strike times per leg on the raw samples, and which columns they came from."""
    if config.event_source not in EVENT_SOURCES:
        raise ConfigError(f"event_source {config.event_source!r}; expected one of "
                          f"{', '.join(EVENT_SOURCES)}")
    cols, time = trial.columns, trial.time
    has_marks = all(f"heel_strike_{s}" in cols for s in names.SIDES)
    source = config.event_source
    if source == "auto":
        source = "marks" if has_marks else "load"
    if source == "marks":
        if not has_marks:
            raise ConfigError(f"{trial.name}: event_source 'marks' but the log has no "
                              f"heel_strike_l / heel_strike_r columns")
        strikes = {s: heel_strikes_from_marks(time, cols[f"heel_strike_{s}"], config.events)
                   for s in names.SIDES}
    else:
        strikes = {s: heel_strikes_from_load(time, cols[f"fsr_{s}"], config.events)
                   for s in names.SIDES}
    return strikes, source


def with_velocities(trial: Trial, rate_hz: float = names.SAMPLE_RATE_HZ
                    ) -> dict[str, np.ndarray]:
    """The trial's columns, with the joint velocities it lacks derived at each raw sample
    over +-1 grid period (:func:`jexo.data.channels.derive_velocities`; the 100 Hz grid's
    central difference, as the pipeline computed them on the grid before the window)."""
    return {**trial.columns, **derive_velocities(trial.time, trial.columns, 1.0 / rate_hz)}


def process_trial(trial: Trial, config: PipelineConfig = PipelineConfig()) -> ProcessedTrial:
    """Run the pipeline on one validated trial (see the module docstring)."""
    thigh, shank = trial.meta["thigh_length_m"], trial.meta["shank_length_m"]
    strikes, source = detect_heel_strikes(trial, config)

    # Stride paths from the raw samples: the strike times fall between them.
    raw = with_velocities(trial, config.rate_hz)
    raw_dx, raw_dz = relative_foot_position(raw["hip_l"], raw["knee_l"], raw["hip_r"],
                                            raw["knee_r"], raw["trunk"], thigh, shank)

    grid = window.run_log(trial.time, np.column_stack([raw[c] for c in names.RAW_COLUMNS]),
                          config.window_config(), segment_lengths=(thigh, shank))
    time = grid.time
    kinematics = np.column_stack(
        list(interpolate(time, trial.time, {name: raw[name] for name in names.OUTPUTS})
             .values()))

    labels, phases, strides, landings = [], [], [], []
    for side in names.SIDES:
        intervals = stride_intervals(strikes[side], config.events)
        leg = leg_strides(side, trial.time, raw_dx, raw_dz, intervals)
        labels.append(leg_labels(time, intervals, leg))
        phases.append(gait_phase(time, intervals))
        strides.extend(leg)
        landings.extend(leg_landings(side, trial.time, raw_dx, raw_dz, strikes[side]))
    features = feature_matrix(*labels)
    return ProcessedTrial(
        time=time, channels=grid.channels, since_restart=grid.points, memory=grid.memory,
        features=features,
        kinematics=kinematics,
        valid=np.all(np.isfinite(features), axis=1), phase=np.column_stack(phases),
        strides=sorted(strides, key=lambda s: (s.start_s, s.leg)),
        landings=sorted(landings, key=lambda s: (s.time_s, s.leg)), heel_strikes=strikes,
        event_source=source, rejected_samples=int(grid.rejected.sum()), meta=trial.meta,
        name=trial.name)
