"""What one reference does to the gait: its strides, ranges of motion, implied features, lead.

:func:`response` measures one commanded reference per subject (see
:mod:`jexo.evaluate.sweep` for the quantities' definitions); :func:`mean_over_subjects`
reduces it to the numbers a sweep reports.
"""

from __future__ import annotations

import numpy as np

from jexo.data.kinematics import relative_foot_position
from jexo.evaluate.walking import Walking
from jexo.names import FEATURES, SIDES

QUANTITIES = ("hip_rom_deg", "knee_rom_deg", "hip_rms_velocity_rad_s", "knee_rms_velocity_rad_s",
              "implied_step_length_m", "implied_foot_lift_m", "implied_step_height_m",
              "hip_lead_pct")
LABEL_KINDS = ("step_length", "step_clearance", "step_height", "step_velocity")
MIN_STRIDE_S = 0.4  # reference landings closer than this to the previous one are jitter
LEAD_BINS = 50  # gait-cycle bins of the hip profile for the lead
JOINT_ANGLES = {"hip": (0, 1), "knee": (2, 3)}  # (left, right) columns of theta_d


def reference_strides(time: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """Landing times of one leg where its (reference) phase wraps from 100 to 0.

    The phase is unwrapped and made non-decreasing, so jitter around a wrap is one landing;
    landings closer than :data:`MIN_STRIDE_S` to the previous one are dropped.
    """
    step = np.diff(phase)
    unwrapped = phase + 100.0 * np.r_[0, np.cumsum(step < -50.0)] - 100.0 * np.r_[
        0, np.cumsum(step > 50.0)]
    mono = np.maximum.accumulate(unwrapped)
    landings = []
    for k in range(int(np.floor(mono[0] / 100.0)) + 1, int(np.floor(mono[-1] / 100.0)) + 1):
        i = int(np.searchsorted(mono, 100.0 * k))  # first sample at or past the wrap
        if i == 0:
            continue
        f = (100.0 * k - mono[i - 1]) / max(mono[i] - mono[i - 1], 1e-9)
        t = time[i - 1] + f * (time[i] - time[i - 1])
        if not landings or t - landings[-1] >= MIN_STRIDE_S:
            landings.append(float(t))
    return np.asarray(landings)


def response(theta_d: np.ndarray, dtheta_d: np.ndarray, phase: np.ndarray,
             walking: Walking, with_labels: bool = False) -> dict:
    """Per-subject measurements of one commanded reference (see the module docstring).

    Returns ``{quantity: (subjects,) array}`` plus ``strides`` (subjects,) and
    ``hip_profile`` (subjects, 2, LEAD_BINS), the hip reference over the true gait cycle.
    ``with_labels``: also ``labels_<kind>`` (subjects,), the median over the same strides of
    the subject's own feature (the label of the stride's last window).
    """
    label_kinds = LABEL_KINDS if with_labels else ()
    dx, dz = relative_foot_position(theta_d[:, 0], theta_d[:, 2], theta_d[:, 1],
                                    theta_d[:, 3], walking.trunk, walking.thigh, walking.shank)
    n_sub = len(walking.subjects)
    out = {q: np.full(n_sub, np.nan) for q in QUANTITIES if q != "hip_lead_pct"}
    out["strides"] = np.zeros(n_sub, int)
    out["hip_profile"] = np.full((n_sub, 2, LEAD_BINS), np.nan)
    for s in range(n_sub):
        per = {k: [] for k in ("hip", "knee", "length", "lift", "height", *label_kinds)}
        for r in np.unique(walking.run[walking.subject == s]):
            rows = np.flatnonzero(walking.run == r)
            t = walking.time[rows]
            for leg, side_sign in ((0, 1.0), (1, -1.0)):
                landings = reference_strides(t, phase[rows, leg])
                x, z = side_sign * dx[rows], side_sign * dz[rows]
                for t0, t1 in zip(landings[:-1], landings[1:], strict=True):
                    inside = (t >= t0) & (t <= t1)
                    if inside.sum() < 3:
                        continue
                    for joint, cols in JOINT_ANGLES.items():
                        angle = theta_d[rows[inside], cols[leg]]
                        per[joint].append(np.degrees(angle.max() - angle.min()))
                    per["length"].append(np.interp(t1, t, x))
                    per["height"].append(np.interp(t1, t, z))
                    per["lift"].append(max(z[inside].max(), np.interp(t1, t, z)))
                    last = rows[np.flatnonzero(inside)[-1]]
                    for kind in label_kinds:
                        per[kind].append(walking.labels[last, FEATURES.index(
                            f"{kind}_{SIDES[leg]}")])
        if per["hip"]:
            out["hip_rom_deg"][s], out["knee_rom_deg"][s] = (np.median(per["hip"]),
                                                             np.median(per["knee"]))
            out["implied_step_length_m"][s] = np.median(per["length"])
            out["implied_foot_lift_m"][s] = np.median(per["lift"])
            out["implied_step_height_m"][s] = np.median(per["height"])
            out["strides"][s] = len(per["hip"])
            for kind in label_kinds:
                out.setdefault(f"labels_{kind}", np.full(n_sub, np.nan))[s] = np.median(
                    per[kind])
        mine = walking.subject == s
        for joint, cols in JOINT_ANGLES.items():
            out[f"{joint}_rms_velocity_rad_s"][s] = np.sqrt(np.mean(dtheta_d[mine][:, cols] ** 2))
        bins = np.minimum((walking.true_phase[mine] / 100.0 * LEAD_BINS).astype(int),
                          LEAD_BINS - 1)
        for leg in (0, 1):
            hip = theta_d[mine, leg]
            count = np.bincount(bins[:, leg], minlength=LEAD_BINS)
            total = np.bincount(bins[:, leg], weights=hip, minlength=LEAD_BINS)
            out["hip_profile"][s, leg] = np.where(count > 0, total / np.maximum(count, 1),
                                                  np.nan)
    return out


def profile_lead_pct(profile: np.ndarray, baseline: np.ndarray) -> float:
    """Circular shift [% cycle] by which ``profile`` runs ahead of ``baseline``.

    ``profile(phi) ~ baseline(phi + lead)``: least squares over shifts in 0.5 % steps
    (linear interpolation of the baseline around the cycle), NaN bins ignored.
    """
    bins = len(baseline)
    centres = (np.arange(bins) + 0.5) / bins * 100.0
    ok = np.isfinite(baseline)
    if ok.sum() < 4 or np.isfinite(profile).sum() < 4:
        return float("nan")
    xp = np.r_[centres[ok] - 100.0, centres[ok], centres[ok] + 100.0]
    fp = np.tile(baseline[ok], 3)
    shifts = np.arange(-50.0, 50.0, 0.5)
    errors = [np.nanmean((profile - np.interp(np.mod(centres + d, 100.0), xp, fp)) ** 2)
              for d in shifts]
    return float(shifts[int(np.argmin(errors))])



def mean_over_subjects(per_subject: dict) -> dict:
    """Each quantity but the lead (which needs a baseline) averaged over the subjects."""
    return {q: float(np.nanmean(per_subject[q])) if np.isfinite(per_subject[q]).any()
            else float("nan") for q in QUANTITIES if q != "hip_lead_pct"}
