"""The wearer's intended gait: joint trajectories for an intent schedule, without files.

``intended_gait(subject, segments, rate_hz=100.0, seed=0) -> dict`` is what a virtual
wearer wants to do (the simulation's reference for the human, and the noise-free truth
behind a generated log). ``segments`` is a list of :class:`~jexo.data.synthetic.terrain.Segment`
(``duration_s``, ``terrain``, ``speed_m_s`` and optional ``step_length_m``, ``clearance_m``,
``step_velocity_m_s`` overrides, e.g. the therapist's settings). Returned keys:

- ``time`` (T,) s, uniform at ``rate_hz`` from 0 over the segments' total duration;
- ``hip_l, hip_r, knee_l, knee_r`` (T,) rad (flexion positive, :mod:`jexo.names`) and
  ``dhip_l, ...`` rad/s; ``trunk``, ``dtrunk`` (forward lean positive);
- ``contact_l, contact_r`` (T,) bool (foot on the ground), ``phase_l, phase_r`` (T,) gait
  phase in [0, 100) from each leg's own heel strikes;
- ``heel_strikes``: ``{"l": times, "r": times}`` s; ``toe_offs`` likewise;
- ``strides``: list of dicts (``leg``, ``start_s``, ``end_s``, ``step_height_m``,
  ``step_length_m``, ``step_clearance_m``, ``step_velocity_m_s``) with the paper's
  definitions applied to the forward kinematics of these angles;
- ``features`` (T, 12) in :data:`jexo.names.FEATURES` order (NaN outside complete strides);
- ``pelvis_x``, ``pelvis_z``, ``ankle_x_l``, ... (T,) m, world frame, for plots and sims.
"""

from __future__ import annotations

import numpy as np

from jexo import names
from jexo.data.kinematics import relative_foot_position
from jexo.data.synthetic.gait import joint_angles, leg_state, solve_lift
from jexo.data.synthetic.plan import Plan, plan_steps
from jexo.data.synthetic.subjects import Subject
from jexo.data.synthetic.terrain import Segment

_PATH_POINTS = 101
GRID_RATE_HZ = 1000.0
GRID_PAD_S = 1.0
SMOOTHING_S = 0.012  # Gaussian sigma applied to the planned joint angles
_SMOOTHED = ("hip_l", "hip_r", "knee_l", "knee_r", "trunk", "pelvis_x", "pelvis_z")
_INTERPOLATED = ("ankle_x_l", "ankle_z_l", "ankle_x_r", "ankle_z_r")


def simulate(subject: Subject, segments: list[Segment], rng: np.random.Generator):
    """Plan a trial; returns ``(plan, motion)`` with ``motion(t) -> dict`` at any times.

    The angles are evaluated on a 1 kHz grid and smoothed with a Gaussian of
    :data:`SMOOTHING_S` (muscles, soft tissue and the exoskeleton's links do not turn
    corners: this removes the kinks where the planner switches between constraints), then
    interpolated to the requested times.
    """
    plan = plan_steps(subject, segments, rng)
    lift = solve_lift(plan, subject)
    total = float(sum(s.duration_s for s in segments))
    grid = np.arange(-GRID_PAD_S, total + GRID_PAD_S, 1.0 / GRID_RATE_HZ)
    raw = joint_angles(plan, subject, grid, lift)
    half = int(4 * SMOOTHING_S * GRID_RATE_HZ)
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / (SMOOTHING_S * GRID_RATE_HZ)) ** 2)
    kernel /= kernel.sum()
    smooth = {k: _convolve_edge(raw[k], kernel) for k in _SMOOTHED}

    def motion(t):
        t = np.asarray(t, dtype=np.float64)
        out = {k: np.interp(t, grid, v) for k, v in smooth.items()}
        for k in _INTERPOLATED:
            out[k] = np.interp(t, grid, raw[k])
        for leg, side in enumerate(names.SIDES):
            state = leg_state(plan, leg, t)
            out[f"contact_{side}"] = state["stance"]
            out[f"stride_fraction_{side}"] = state["phase"]
        return out

    return plan, motion


def _convolve_edge(x, kernel):
    """Convolution with the ends held (no pull towards zero at the edges)."""
    half = len(kernel) // 2
    padded = np.concatenate([np.full(half, x[0]), x, np.full(half, x[-1])])
    return np.convolve(padded, kernel, mode="valid")


def intended_gait(subject: Subject, segments: list[Segment], rate_hz: float = 100.0,
                  seed: int = 0) -> dict:
    """The wearer's intended gait for ``segments`` (see the module docstring)."""
    total = float(sum(s.duration_s for s in segments))
    time = np.arange(int(round(total * rate_hz))) / rate_hz
    plan, motion = simulate(subject, segments, np.random.default_rng(seed))
    out = dict(motion(time), time=time)
    for name in ("hip_l", "hip_r", "knee_l", "knee_r", "trunk"):
        out["d" + name] = np.gradient(out[name], time)
    events = gait_events(plan, 0.0, total)
    out.update(events)
    out["strides"] = true_strides(subject, motion, events)
    out["features"] = feature_labels(time, out["strides"], events["heel_strikes"])
    for side in names.SIDES:
        out[f"phase_{side}"] = _phase(time, events["heel_strikes"][side])
    return out


def gait_events(plan: Plan, start: float, end: float) -> dict:
    """Heel-strike and toe-off times per leg within ``[start, end]``."""
    strikes, toe_offs = {}, {}
    for leg, side in enumerate(names.SIDES):
        i = np.flatnonzero(plan.leg == leg)
        hs = plan.strike[i]
        to = hs + plan.stance[i] * plan.stride_time[i]
        strikes[side] = hs[(hs >= start) & (hs <= end)]
        toe_offs[side] = to[(to >= start) & (to <= end)]
    return {"heel_strikes": strikes, "toe_offs": toe_offs}


def true_strides(subject: Subject, motion, events) -> list[dict]:
    """The paper's stride features from the forward kinematics of the true angles."""
    out = []
    for side in names.SIDES:
        hs = events["heel_strikes"][side]
        if len(hs) < 2:
            continue
        t = hs[:-1, None] + (hs[1:] - hs[:-1])[:, None] * np.linspace(0, 1, _PATH_POINTS)
        m = motion(t.ravel())
        dx, dz = relative_foot_position(m["hip_l"], m["knee_l"], m["hip_r"], m["knee_r"],
                                        m["trunk"], subject.thigh_length_m,
                                        subject.shank_length_m)
        sign = 1.0 if side == "l" else -1.0
        x, z = (sign * dx).reshape(t.shape), (sign * dz).reshape(t.shape)
        for k in range(len(hs) - 1):
            out.append({"leg": side, "start_s": float(hs[k]), "end_s": float(hs[k + 1]),
                        "step_height_m": float(z[k, -1]), "step_length_m": float(x[k, -1]),
                        "step_clearance_m": float(z[k].max()),
                        "step_velocity_m_s": float(x[k, -1] / (hs[k + 1] - hs[k]))})
    return sorted(out, key=lambda s: (s["start_s"], s["leg"]))


def feature_labels(time, strides: list[dict], strikes: dict) -> np.ndarray:
    """Per-sample (T, 12) labels: each sample carries its stride's features, per leg."""
    out = np.full((len(time), len(names.FEATURES)), np.nan)
    for j, side in enumerate(names.SIDES):
        phase = _phase(time, strikes[side])
        base = 6 * j
        out[:, base] = np.cos(2 * np.pi * phase / 100)
        out[:, base + 1] = np.sin(2 * np.pi * phase / 100)
        for s in (s for s in strides if s["leg"] == side):
            inside = (time >= s["start_s"]) & (time < s["end_s"])
            out[inside, base + 2:base + 6] = (s["step_height_m"], s["step_length_m"],
                                              s["step_clearance_m"], s["step_velocity_m_s"])
    return out


def _phase(time, strikes):
    """Gait phase [0, 100) between consecutive strikes; NaN outside."""
    if len(strikes) < 2:
        return np.full(len(time), np.nan)
    k = np.searchsorted(strikes, time, side="right") - 1
    inside = (k >= 0) & (k < len(strikes) - 1)
    kk = np.clip(k, 0, len(strikes) - 2)
    phase = 100 * (time - strikes[kk]) / (strikes[kk + 1] - strikes[kk])
    return np.where(inside, phase, np.nan)
