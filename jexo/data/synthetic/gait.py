"""Joint angles of a planned walk: foot paths, pelvis path and inverse kinematics.

Per leg and sample: within stance the ankle rolls over its foothold
(:mod:`~jexo.data.synthetic.foot`); within swing it travels from toe-off to the next
landing on a smooth path (quintic Hermite, velocities matched at both ends) lifted by a bump
whose height gives the intended clearance above the stance ankle and whose timing depends
on the terrain (early lift on level ground, late forward motion going up stairs).
The pelvis (hip joint) moves forward through keyframes at each landing with the within-step
speed fluctuation of real gait; its height comes from the supporting leg(s) with a stance
knee flexion profile (loading response, mid-stance extension), blended over double support
and never higher than the legs can reach. Hip and knee then follow by two-link inverse
kinematics of the subject's thigh and shank; the hip is the thigh relative to the trunk
(convention of :mod:`jexo.names`: absolute thigh angle = hip - trunk).
"""

from __future__ import annotations

import numpy as np

from jexo.data.synthetic.foot import ankle_offset, stance_pitch
from jexo.data.synthetic.plan import Plan
from jexo.data.synthetic.subjects import Subject

REACH = 0.99995  # fraction of the straight leg the hip may use
IK_SMOOTHING_M = 0.0007  # width of the soft saturation of the leg length in IK
RELEASE = 0.92  # stance fraction from which a leg's reach limit starts to open
SUPPORT_MIN_SMOOTHING_M = 0.004
TRUNK_SWAY_RAD = np.radians(1.2)  # trunk pitch oscillation, twice per stride


def leg_state(plan: Plan, leg: int, t: np.ndarray) -> dict[str, np.ndarray]:
    """Stride index, stride fraction and stance flag of ``leg`` at times ``t``."""
    steps = np.flatnonzero(plan.leg == leg)
    k = np.clip(np.searchsorted(plan.strike[steps], t, side="right") - 1, 0, len(steps) - 2)
    i, j = steps[k], steps[k + 1]
    phase = (t - plan.strike[i]) / (plan.strike[j] - plan.strike[i])
    return {"step": i, "next": j, "phase": phase, "stance": phase < plan.stance[i]}


def stance_ankle(plan: Plan, subject: Subject, i, phase):
    """Ankle (x, z) and velocity d/d phase of foothold ``i`` at stride fraction ``phase``."""
    pitch, dpitch = stance_pitch(phase, plan.strike_pitch[i], plan.foot_flat[i],
                                 plan.heel_off[i], plan.stance[i], plan.toe_off_pitch[i])
    dx, dz, vx, vz = ankle_offset(pitch, plan.slope[i], subject.ankle_height_m,
                                  subject.foot_length_m)
    return plan.x[i] + dx, plan.z[i] + dz, vx * dpitch, vz * dpitch


def _hermite5(s, p0, p1, v0, v1):
    """Quintic Hermite on s in [0, 1]: positions, first derivatives, zero accelerations."""
    s2, s3 = s * s, s * s * s
    h00 = 1 - 10 * s3 + 15 * s2 * s2 - 6 * s3 * s2
    h10 = s - 6 * s3 + 8 * s2 * s2 - 3 * s3 * s2
    h11 = -4 * s3 + 7 * s2 * s2 - 3 * s3 * s2
    return h00 * p0 + (1 - h00) * p1 + h10 * v0 + h11 * v1


def _bump(s, peak):
    """Smooth bump on [0, 1], zero value and slope at both ends, maximum 1 at ``peak``."""
    q = 2.0 * (1.0 - peak) / peak
    return (s**2 * (1 - s) ** q) / (peak**2 * (1 - peak) ** q)


def swing_ankle(plan: Plan, subject: Subject, i, j, phase, lift):
    """Ankle (x, z) in swing of the stride from foothold ``i`` to ``j``; ``lift`` the bump."""
    stance = plan.stance[i]
    T_i, T_j = plan.stride_time[i], plan.stride_time[j]
    duration = (1.0 - stance) * T_i
    x0, z0, vx0, vz0 = stance_ankle(plan, subject, i, stance)
    x1, z1, vx1, vz1 = stance_ankle(plan, subject, j, np.zeros_like(phase))
    s = np.clip((phase - stance) / (1.0 - stance), 0.0, 1.0)
    scale0, scale1 = duration / T_i, duration / T_j  # d/d phase -> d/d s
    x = _hermite5(s, x0, x1, vx0 * scale0, vx1 * scale1 * plan.landing_velocity[j])
    # The swing's shape belongs to the step it lands (over a stair nosing, onto a floor).
    x = x - plan.swing_x_lag[j] * (x1 - x0) * _bump(s, plan.swing_x_lag_peak[j])
    z = _hermite5(s, z0, z1, vz0 * scale0, vz1 * scale1) + lift * _bump(s, plan.swing_peak[j])
    return x, z


def ankle_paths(plan: Plan, subject: Subject, t: np.ndarray, lift: np.ndarray):
    """World ankle positions ``{leg: (x, z)}`` and leg states at times ``t``."""
    out, states = {}, {}
    for leg in (0, 1):
        st = leg_state(plan, leg, t)
        i, j, phase = st["step"], st["next"], st["phase"]
        sx, sz, _, _ = stance_ankle(plan, subject, i, np.minimum(phase, plan.stance[i]))
        wx, wz = swing_ankle(plan, subject, i, j, phase, lift[i])
        out[leg] = (np.where(st["stance"], sx, wx), np.where(st["stance"], sz, wz))
        states[leg] = st
    return out, states


def solve_lift(plan: Plan, subject: Subject, samples: int = 48, iterations: int = 30):
    """Bump height per step giving its intended clearance above the stance ankle.

    Clearance is the paper's c: the highest point of the swing ankle relative to the
    stance ankle. Bisection, vectorised over all steps; zero where the path without a bump
    already rises higher (e.g. leaving the upper stair going down).
    """
    n = len(plan)
    lo, hi = np.zeros(n), np.full(n, 0.6)
    i = np.arange(n - 2)
    stance = plan.stance[i]
    phase = stance[:, None] + (1 - stance[:, None]) * np.linspace(0, 1, samples)[None, :]
    t = plan.strike[i, None] + phase * plan.stride_time[i, None]
    other = np.broadcast_to(i[:, None] + 1, t.shape)
    other_phase = (t - plan.strike[other]) / plan.stride_time[other]
    _, oz, _, _ = stance_ankle(plan, subject, other, np.minimum(other_phase, plan.stance[other]))
    ii, jj = np.broadcast_to(i[:, None], t.shape), np.broadcast_to(i[:, None] + 2, t.shape)
    _, base = swing_ankle(plan, subject, ii, jj, phase, np.zeros(t.shape))
    swing = (phase - stance[:, None]) / (1 - stance[:, None])
    bump = _bump(swing, plan.swing_peak[jj])
    rel = base - oz
    target = plan.clearance[i + 2]
    for _ in range(iterations):
        mid = 0.5 * (lo[i] + hi[i])
        high = (rel + mid[:, None] * bump).max(axis=1) > target
        hi[i] = np.where(high, mid, hi[i])
        lo[i] = np.where(high, lo[i], mid)
    return 0.5 * (lo + hi)


def pelvis_x(plan: Plan, t: np.ndarray, ankles_at_strike: np.ndarray) -> np.ndarray:
    """Forward hip position: keyframes at each landing, cubic between, speed fluctuation.

    ``ankles_at_strike`` (n, 2): trailing and leading ankle x at each step's landing.
    """
    key = ankles_at_strike[:, 0] + plan.pelvis_lead * (ankles_at_strike[:, 1]
                                                       - ankles_at_strike[:, 0])
    tk = plan.strike
    slope = np.gradient(key, tk)
    k = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, len(tk) - 2)
    dt = tk[k + 1] - tk[k]
    s = (t - tk[k]) / dt
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    x = h00 * key[k] + h10 * dt * slope[k] + h01 * key[k + 1] + h11 * dt * slope[k + 1]
    # Faster in double support, slower in mid single support (real gait: about +-10 %).
    return x + plan.speed_modulation[k] * (key[k + 1] - key[k]) / (2 * np.pi) * np.sin(
        2 * np.pi * s)


def _leg_reach(subject: Subject, knee):
    a, b = subject.thigh_length_m, subject.shank_length_m
    return np.sqrt(a * a + b * b + 2 * a * b * np.cos(knee))


def _stance_knee(plan: Plan, i, progress):
    """Stance knee flexion profile over stance progress in [0, 1] (cosine-eased keyframes)."""
    keys_u = np.array([0.0, 0.25, 0.6, 0.82, 1.0])
    vals = np.stack([plan.knee_contact[i], plan.knee_loading[i], plan.knee_midstance[i],
                     plan.knee_pre_swing[i], plan.knee_late[i]])
    seg = np.clip(np.searchsorted(keys_u, progress, side="right") - 1, 0, len(keys_u) - 2)
    u = (progress - keys_u[seg]) / (keys_u[seg + 1] - keys_u[seg])
    w = 0.5 - 0.5 * np.cos(np.pi * np.clip(u, 0, 1))
    lo = np.take_along_axis(vals, seg[None], 0)[0]
    hi = np.take_along_axis(vals, seg[None] + 1, 0)[0]
    return lo + w * (hi - lo)


def pelvis_z(plan: Plan, subject: Subject, xp, ankles, states) -> np.ndarray:
    """Hip height from the supporting legs' stance knee profiles, capped by leg reach."""
    heights, weights, caps = [], [], []
    for leg in (0, 1):
        ax, az = ankles[leg]
        st = states[leg]
        progress = np.clip(st["phase"] / plan.stance[st["step"]], 0.0, 1.0)
        d = _leg_reach(subject, _stance_knee(plan, st["step"], progress))
        dx = xp - ax
        heights.append(az + np.sqrt(np.maximum(d * d - dx * dx, 1e-4)))
        weights.append(np.where(st["stance"], np.sin(np.pi * progress) + 1e-9, 0.0))
        reach = REACH * (subject.thigh_length_m + subject.shank_length_m)
        # A leg limits the hip in stance; the limit opens smoothly from just before toe-off
        # (the foot may leave a little early) and closes again before landing, so the hip
        # is low enough when the foot lands.
        free_from = RELEASE * plan.stance[st["step"]]
        free = np.clip((st["phase"] - free_from) / (1.0 - free_from), 0.0, 1.0)
        allowance = plan.swing_allowance[st["step"]] * np.sin(np.pi * free) ** 2
        caps.append(az + np.sqrt(np.maximum(reach * reach - dx * dx, 1e-4)) + allowance)
    w = np.stack(weights)
    h = np.stack(heights)
    z = (h * w).sum(0) / w.sum(0)
    # In double support the hip can be no higher than the lower of the two legs allows:
    # ``support_min`` blends the weighted mean towards the soft minimum of the supporting
    # legs' heights (it equals the mean in single support).
    supporting = np.stack([states[leg]["stance"] for leg in (0, 1)])
    hs = np.where(supporting, h, h.max(0) + 1.0)
    low = hs.min(0)
    soft_min = low - SUPPORT_MIN_SMOOTHING_M * np.log(
        np.exp(-(hs - low) / SUPPORT_MIN_SMOOTHING_M).sum(0))
    beta = 0.5 * (plan.support_min[states[0]["step"]] + plan.support_min[states[1]["step"]])
    z = z + beta * (np.minimum(soft_min, z) - z)
    # Soft minimum with the legs' reach (1.5 mm smoothing) so the hip stays reachable.
    m = np.minimum(np.minimum(caps[0], caps[1]), z)
    tau = 0.0015
    return m - tau * np.log(np.exp((m - z) / tau) + np.exp((m - caps[0]) / tau)
                            + np.exp((m - caps[1]) / tau))


def leg_ik(subject: Subject, hip_x, hip_z, ankle_x, ankle_z):
    """Absolute thigh angle (from the downward vertical, forward +) and knee flexion."""
    a, b = subject.thigh_length_m, subject.shank_length_m
    rx, rz = ankle_x - hip_x, ankle_z - hip_z
    # Soft saturation short of full extension: a knee never snaps straight (IK is singular
    # there), it approaches ~3 deg smoothly; the foot then falls short by millimetres.
    d_max = (a + b) * REACH
    d = np.hypot(rx, rz)
    d = d_max - IK_SMOOTHING_M * np.logaddexp(0.0, (d_max - d) / IK_SMOOTHING_M)
    d = np.clip(d, abs(a - b) + 1e-6, d_max)
    knee = np.pi - np.arccos(np.clip((a * a + b * b - d * d) / (2 * a * b), -1, 1))
    thigh = np.arctan2(rx, -rz) + np.arccos(np.clip((a * a + d * d - b * b) / (2 * a * d), -1,
                                                    1))
    return thigh, knee


def trunk_pitch(plan: Plan, subject: Subject, t: np.ndarray, left_phase: np.ndarray):
    """Trunk (backpack) pitch: habitual lean + speed/terrain lean + twice-per-stride sway."""
    lean = np.interp(t, plan.strike, plan.lean)
    return subject.trunk_lean_rad + lean + TRUNK_SWAY_RAD * np.cos(4 * np.pi * left_phase - 0.6)


def joint_angles(plan: Plan, subject: Subject, t: np.ndarray, lift: np.ndarray) -> dict:
    """Everything at times ``t``: joint angles (jexo convention), trunk, ankles, pelvis."""
    ankles, states = ankle_paths(plan, subject, t, lift)
    steps = np.arange(1, len(plan))
    at_strike, _ = ankle_paths(plan, subject, plan.strike[steps], lift)
    lead = plan.leg[steps]
    trail_x = np.where(lead == 0, at_strike[1][0], at_strike[0][0])
    lead_x = np.where(lead == 0, at_strike[0][0], at_strike[1][0])
    pair = np.column_stack([np.r_[trail_x[0], trail_x], np.r_[lead_x[0], lead_x]])
    pair[0] = pair[1] - (pair[2] - pair[1])
    xp = pelvis_x(plan, t, pair)
    zp = pelvis_z(plan, subject, xp, ankles, states)
    trunk = trunk_pitch(plan, subject, t, states[0]["phase"])
    out = {"trunk": trunk, "pelvis_x": xp, "pelvis_z": zp}
    for leg, side in ((0, "l"), (1, "r")):
        thigh, knee = leg_ik(subject, xp, zp, *ankles[leg])
        out[f"hip_{side}"] = thigh + trunk
        out[f"knee_{side}"] = knee
        out[f"ankle_x_{side}"], out[f"ankle_z_{side}"] = ankles[leg]
        out[f"contact_{side}"] = states[leg]["stance"]
        out[f"stride_fraction_{side}"] = states[leg]["phase"]
    return out
