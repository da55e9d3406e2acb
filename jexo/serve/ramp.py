"""Bounded-rate therapist commands: the controller never sees a step in an override.

The page sets a *target* (what the therapist asked for); the UDP loop moves the *applied*
command toward it once per sensor sample (a server tick), by at most ``rate * dt`` where
``dt`` is the time since the previous sample (sensor clock, clipped to :data:`MAX_TICK_S`
so a pause in the stream does not let the command jump when samples resume):

- an override switched on starts at the feature's live self-selected mean (the FEM's own
  estimate) and ramps to the target;
- an override released ramps back toward the live self-selected mean, and the mask is
  released once the applied value is within one tick's move of it (no jump either way);
- the phase advance ramps to its target at :data:`PHASE_ADVANCE_RATE`.

Rates (:data:`RAMP_RATES`, SI per second): 2 cm/s for step height, length and clearance,
2 cm/s per second for step velocity, 2 % of the gait cycle per second for the advance. A
10 cm change of step length takes 5 s, about four strides.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from jexo import names
from jexo.propagate.command import CommandArrays

RAMP_RATES = {"step_height": 0.02, "step_length": 0.02, "step_clearance": 0.02,
              "step_velocity": 0.02}  # m/s (height, length, clearance), m/s^2 (velocity)
PHASE_ADVANCE_RATE = 2.0  # % of the gait cycle per second
MAX_TICK_S = 0.05  # longest sensor interval one tick may ramp over

N_FEATURES = len(names.FEATURES)


def feature_rates(rates: dict[str, float] = RAMP_RATES) -> np.ndarray:
    """Per-feature rate (12,) in FEATURES order; the phase cos/sin are never ramped (0)."""
    out = np.zeros(N_FEATURES)
    for i, feature in enumerate(names.FEATURES):
        kind = feature.rsplit("_", 1)[0]
        out[i] = rates.get(kind, 0.0)
    return out


@dataclass
class Target:
    """What the therapist asked for: overrides by feature index, and the phase advance."""

    mask: np.ndarray = field(default_factory=lambda: np.zeros(N_FEATURES, bool))
    values: np.ndarray = field(default_factory=lambda: np.zeros(N_FEATURES))
    phase_advance: float = 0.0


class CommandRamp:
    """The applied command, moved toward a :class:`Target` at bounded rates (one thread).

    Plain Python floats over the 12 features: cheaper per tick than numpy on arrays this
    small, which matters in the UDP loop (a few microseconds while ramping, ~0 settled).
    """

    def __init__(self, rates: dict[str, float] = RAMP_RATES,
                 phase_rate: float = PHASE_ADVANCE_RATE, max_tick_s: float = MAX_TICK_S):
        for kind, rate in rates.items():
            if not (math.isfinite(rate) and rate > 0):
                raise ValueError(f"ramp rate of {kind} must be positive, got {rate}")
        if not (math.isfinite(phase_rate) and phase_rate > 0):
            raise ValueError(f"phase advance ramp rate must be positive, got {phase_rate}")
        self.rate_by_kind = dict(rates)
        self.rates = feature_rates(rates).tolist()
        self.phase_rate = float(phase_rate)
        self.max_tick_s = float(max_tick_s)
        self.reset()

    def reset(self) -> None:
        """Nothing applied: no override, no phase advance."""
        self.mask = [False] * N_FEATURES
        self.values = [0.0] * N_FEATURES
        self.phase_advance = 0.0
        self._mask_built: list | None = None  # the mask behind the cached array and bits
        self._arrays = self._build()
        self._settled_on: Target | None = None  # the target last reached (identity check)
        self._target: Target | None = None  # the target of the cached plain lists below
        self._goal_mask: list[bool] = []
        self._goal_values: list[float] = []
        self._goal_phase = 0.0

    @property
    def arrays(self) -> CommandArrays:
        """The applied command as the controller takes it (rebuilt only when it changes)."""
        return self._arrays

    def settled(self, target: Target) -> bool:
        """True when the applied command equals the target (no ramp in progress)."""
        self._read(target)
        return self.phase_advance == self._goal_phase and all(
            on == self.mask[i] and (not on or self.values[i] == self._goal_values[i])
            for i, on in enumerate(self._goal_mask))

    def _read(self, target: Target) -> None:
        """The target as plain Python lists, once per target (numpy scalars cost ~10x more
        per element in the per-tick loop)."""
        if target is not self._target:
            self._target = target
            self._goal_mask = [bool(on) for on in target.mask]
            self._goal_values = [float(v) for v in target.values]
            self._goal_phase = float(target.phase_advance)

    def tick(self, target: Target, self_selected, dt: float) -> CommandArrays:
        """Advance by one server tick of ``dt`` seconds; returns the applied command.

        ``self_selected`` (12,): the FEM's own feature means from the latest step (None or
        NaN where unknown: an override then starts at its target, and a release releases).
        """
        if target is self._settled_on:  # the hot path: nothing to do
            return self._arrays
        if self.settled(target):
            self._settled_on = target
            return self._arrays
        dt = min(max(float(dt), 0.0), self.max_tick_s) if math.isfinite(dt) else 0.0
        live = ([math.nan] * N_FEATURES if self_selected is None
                else self_selected.tolist() if isinstance(self_selected, np.ndarray)
                else [float(x) for x in self_selected])
        goal_mask, goal_values = self._goal_mask, self._goal_values
        for i in range(N_FEATURES):
            wanted = goal_mask[i]
            if not (wanted or self.mask[i]):
                continue
            goal = goal_values[i] if wanted else live[i]
            if wanted and not self.mask[i]:  # switched on: start from the live mean
                self.mask[i] = True
                self.values[i] = live[i] if math.isfinite(live[i]) else goal
            if not math.isfinite(goal):  # releasing with no live mean known: release
                self.mask[i], self.values[i] = False, 0.0
                continue
            move = self.rates[i] * dt
            gap = goal - self.values[i]
            if abs(gap) <= move:
                if wanted:
                    self.values[i] = goal  # reached: the target exactly
                else:
                    self.mask[i], self.values[i] = False, 0.0  # back at self-selected
            else:
                self.values[i] += math.copysign(move, gap)
        phase_gap = self._goal_phase - self.phase_advance
        phase_move = self.phase_rate * dt
        self.phase_advance = (self._goal_phase if abs(phase_gap) <= phase_move
                              else self.phase_advance + math.copysign(phase_move, phase_gap))
        self._arrays = self._build()
        return self._arrays

    def _build(self) -> CommandArrays:
        if self.mask != self._mask_built:  # the mask changes rarely: its array and bits kept
            self._mask_built = list(self.mask)
            self._mask_array = np.array(self.mask, bool)
            self._bits = sum(1 << i for i, on in enumerate(self.mask) if on)
        values = np.array(self.values, np.float32)
        phase = np.float32(self.phase_advance)
        arrays = CommandArrays(self._mask_array, values, phase)
        self.record_fields = (self._bits, *values.tolist(), float(phase))
        return arrays


def mask_from_bits(bits: int) -> np.ndarray:
    """The (12,) override mask from :attr:`CommandRamp.record_fields`' bit field."""
    return (int(bits) >> np.arange(N_FEATURES)) & 1 == 1
