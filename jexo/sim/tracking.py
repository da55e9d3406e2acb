"""Command tracking: what the simulated wearer actually walked, by the logs' own definitions.

A closed loop's trace (:class:`jexo.sim.types.Trace`) holds the joint angles, the trunk
pitch and the foot-plate loads; from them the stride features are measured exactly as the
data pipeline measures a log (:mod:`jexo.data.events`: heel strikes from the foot-plate
loads; :mod:`jexo.data.kinematics`: the ankles by forward kinematics with the wearer's
segment lengths; :mod:`jexo.data.features`: landing step height and length, clearance,
step velocity per stride). The wearer's *intended* features come from their own plan by the
same functions (heel strikes where the planned phase wraps).

Per condition, :func:`tracking_summary` leaves out the first ``settle_strides`` strides
(both legs, in time order) after the command's onset and reports, per feature kind, the
median over the remaining strides (``realized_*``), the wearer's own intent
(``intended_*``), the therapist's value (``commanded_*``, NaN when not commanded), the
error ``realized - commanded`` and the share of the way from intent to command the wearer
moved (``moved_*``: 1 = walked the command, 0 = walked their own gait).
"""

from __future__ import annotations

import numpy as np

from jexo.data.events import EventConfig, heel_strikes_from_load, stride_intervals
from jexo.data.features import Landing, Stride, leg_landings, leg_strides
from jexo.data.kinematics import relative_foot_position
from jexo.names import SIDES

KINDS = ("step_height", "step_length", "step_clearance", "step_velocity")
SETTLE_STRIDES = 5
MIN_MOVE_M = 0.01  # below this a command asks for no change: no "moved" share
EVENTS = EventConfig()  # the pipeline's defaults


def strides_from_events(time, q, trunk, strikes: dict, thigh_m: float, shank_m: float,
                        config: EventConfig = EVENTS
                        ) -> tuple[list[Stride], list[Landing]]:
    """Strides and landings of both legs (time order) from angles and heel-strike times.

    ``q`` (T, 4) hip/knee angles in JOINTS order, ``trunk`` (T,) pitch [rad], ``strikes``
    ``{"l": times, "r": times}`` [s].
    """
    q = np.asarray(q, np.float64)
    dx, dz = relative_foot_position(q[:, 0], q[:, 2], q[:, 1], q[:, 3],
                                    np.asarray(trunk, np.float64), thigh_m, shank_m)
    strides, landings = [], []
    for side in SIDES:
        intervals = stride_intervals(strikes[side], config)
        strides += leg_strides(side, time, dx, dz, intervals)
        landings += leg_landings(side, time, dx, dz, strikes[side])
    return (sorted(strides, key=lambda s: (s.start_s, s.leg)),
            sorted(landings, key=lambda s: (s.time_s, s.leg)))


def realized_strides(time, q, trunk, foot_load, thigh_m: float, shank_m: float,
                     config: EventConfig = EVENTS):
    """What was walked: strides and landings from a trace (heel strikes from foot loads)."""
    time = np.asarray(time, np.float64)
    load = np.asarray(foot_load, np.float64)
    strikes = {side: heel_strikes_from_load(time, load[:, i], config)
               for i, side in enumerate(SIDES)}
    return strides_from_events(time, q, trunk, strikes, thigh_m, shank_m, config)


def phase_strikes(time, phase) -> dict:
    """Heel-strike times per leg where a planned phase (T, 2) [%] wraps around."""
    time, phase = np.asarray(time, np.float64), np.asarray(phase, np.float64)
    out = {}
    for i, side in enumerate(SIDES):
        wraps = np.flatnonzero(np.diff(phase[:, i]) < -50.0)
        # The strike lies where the phase would have reached 100 between the samples.
        before, after = phase[wraps, i], phase[wraps + 1, i]
        frac = (100.0 - before) / np.maximum(100.0 - before + after, 1e-9)
        out[side] = time[wraps] + frac * (time[wraps + 1] - time[wraps])
    return out


def intended_strides(plan, thigh_m: float, shank_m: float, rate_hz: float = 100.0):
    """The wearer's own intent's strides and landings (a :class:`jexo.sim.types.Plan`)."""
    time = np.arange(plan.q.shape[0]) / rate_hz
    return strides_from_events(time, plan.q, plan.harness[:, 2],
                               phase_strikes(time, plan.phase), thigh_m, shank_m)


def settled(strides: list[Stride], onset_s: float, end_s: float,
            settle_strides: int = SETTLE_STRIDES) -> list[Stride]:
    """Strides that start after ``onset_s`` and end by ``end_s``, less the first few."""
    after = [s for s in strides if s.start_s >= onset_s and s.end_s <= end_s]
    return after[settle_strides:]


def _value(stride: Stride, kind: str) -> float:
    return getattr(stride, f"{kind}_m" if kind != "step_velocity" else "step_velocity_m_s")


def feature_medians(strides: list[Stride]) -> dict[str, float]:
    """Median of each feature kind over ``strides`` (NaN when there are none)."""
    return {kind: float(np.median([_value(s, kind) for s in strides])) if strides
            else float("nan") for kind in KINDS}


def reference_strides(time, theta_d, trunk, realized: list[Stride], thigh_m: float,
                      shank_m: float) -> list[Stride]:
    """The strides the exo's reference ``theta_d`` (T, 4) describes, between the realized
    heel strikes: what the wearer would have walked had they followed it exactly."""
    strikes = {side: np.array(sorted({s.start_s for s in realized if s.leg == side}
                                     | {s.end_s for s in realized if s.leg == side}))
               for side in SIDES}
    return strides_from_events(time, theta_d, trunk, strikes, thigh_m, shank_m)[0]


def tracking_summary(realized: list[Stride], intended: list[Stride], commanded: dict,
                     onset_s: float, end_s: float,
                     settle_strides: int = SETTLE_STRIDES,
                     reference: list[Stride] | None = None) -> dict[str, float]:
    """Per feature kind: realized, intended, commanded, error and moved share (docstring).

    ``commanded`` maps feature kinds to the therapist's value (both legs) or None;
    ``reference`` (optional, :func:`reference_strides`) adds ``reference_*``, the features
    of the exo's reference over the same settled strides.
    """
    walked = settled(realized, onset_s, end_s, settle_strides)
    own = settled(intended, onset_s, end_s, 0)
    real, want = feature_medians(walked), feature_medians(own)
    out = {"strides_measured": float(len(walked))}
    if reference is not None:
        starts = {(s.leg, s.start_s) for s in walked}
        ref = feature_medians([s for s in reference if (s.leg, s.start_s) in starts])
        out |= {f"reference_{kind}": ref[kind] for kind in KINDS}
    for kind in KINDS:
        cmd = commanded.get(kind)
        cmd = float("nan") if cmd is None else float(cmd)
        out[f"realized_{kind}"] = real[kind]
        out[f"intended_{kind}"] = want[kind]
        out[f"commanded_{kind}"] = cmd
        out[f"error_{kind}"] = real[kind] - cmd
        asked = cmd - want[kind]
        out[f"moved_{kind}"] = ((real[kind] - want[kind]) / asked
                                if abs(asked) >= MIN_MOVE_M else float("nan"))
    return out


def step_height_errors(realized: list[Landing], intended: list[Landing], min_rise_m: float,
                       match_s: float = 0.5) -> np.ndarray:
    """Realized minus intended landing step height [m] at the landings on a stair.

    Only intended landings whose height is at least ``min_rise_m`` (up or down) count; each
    is matched with the realized landing of the same leg nearest in time (within
    ``match_s``); unmatched ones are skipped.
    """
    errors = []
    for want in intended:
        if abs(want.step_height_m) < min_rise_m:
            continue
        same = [r for r in realized if r.leg == want.leg]
        if not same:
            continue
        near = min(same, key=lambda r: abs(r.time_s - want.time_s))
        if abs(near.time_s - want.time_s) <= match_s:
            errors.append(near.step_height_m - want.step_height_m)
    return np.asarray(errors)
