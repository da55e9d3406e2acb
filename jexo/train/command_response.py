"""Command response: how the controller's reference answers each therapist override.

On held-out subjects' level walking (at most ``max_speed_m_s``, the rehabilitation speeds),
each override of :data:`jexo.names.COMMAND_RANGES` is swept over its range, and the phase
advance over :data:`jexo.names.PHASE_ADVANCE_RANGE`, with the same value on both legs; the
controller is stepped on every window (the FEM's Gaussian, the command, Monte-Carlo through
the CPMs, with one fixed key: common random numbers, so values differ only by the command).
For each commanded value the reference trajectory gives:

- ``hip_rom_deg`` / ``knee_rom_deg``: range of motion of the reference angle per reference
  stride (max - min), median over strides of both legs, mean over subjects;
- ``hip_rms_velocity_rad_s`` / ``knee_rms_velocity_rad_s``: RMS of the reference velocity
  over all windows and both legs, mean over subjects;
- ``implied_step_length_m`` / ``implied_foot_lift_m`` / ``implied_step_height_m``: what the
  reference itself implies if tracked perfectly: forward kinematics of its own four joint
  angles (the subject's segment lengths, the logged trunk pitch) give the ankle separation,
  and the paper's feature definitions (:mod:`jexo.data.features`) are applied to it at the
  reference's own landings (where the reference's gait phase, after the command, wraps
  from 100 to 0): step length = forward separation at the landing, foot lift = highest
  swing ankle relative to the stance ankle over the stride, step height = height at landing;
- ``hip_lead_pct``: how far the reference hip trajectory runs ahead of the self-selected one
  over the subject's true gait cycle [% of the cycle] (what the phase advance should move).

See :data:`RESPONSE_KEYS` / docs/evaluation.md for the JSON layout. The measurement itself
(:func:`measure`) takes any ``reference_fn(command) -> (theta_d, dtheta_d, phase_pct)``, so
a scripted controller with a known response checks it (tests/test_command_response.py).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jexo.data.dataset import Dataset
from jexo.data.kinematics import relative_foot_position
from jexo.names import (
    CHANNELS,
    COMMAND_RANGES,
    FEATURES,
    PHASE_ADVANCE_RANGE,
    SIDES,
    TRIAL_CONDITIONS,
    WINDOW_STEP,
)
from jexo.propagate.command import CommandArrays, apply_command, neutral_command
from jexo.x2_constants import SHANK_LENGTH_M, THIGH_LENGTH_M

PHASE_ADVANCE = "phase_advance"
SWEEPS = ("step_length", "step_clearance", "step_velocity", "step_height", PHASE_ADVANCE)
UNITS = {"step_length": "m", "step_clearance": "m", "step_velocity": "m/s", "step_height": "m",
         PHASE_ADVANCE: "% cycle"}
GRID_POINTS = 7  # evenly over each range, plus the anchors below
# Values every sweep contains: the pairs and the tracking range's ends.
ANCHORS = {"step_length": (0.15, 0.18, 0.34, 0.45), "step_clearance": (0.06, 0.16),
           "step_velocity": (0.12, 0.32), "step_height": (-0.10, 0.0, 0.10),
           PHASE_ADVANCE: (-10.0, 0.0, 10.0)}
# The "change" of each sweep: from -> to (issue 15's pairs).
CHANGE_PAIRS = {"step_length": (0.18, 0.34), "step_clearance": (0.06, 0.16),
                "step_velocity": (0.12, 0.32), "step_height": (-0.10, 0.10),
                PHASE_ADVANCE: (-10.0, 10.0)}
# The quantity that should follow each command one to one, over this commanded range.
TRACKING = {"step_length": ("implied_step_length_m", (0.15, 0.45)),
            "step_clearance": ("implied_foot_lift_m", (0.06, 0.16)),
            "step_height": ("implied_step_height_m", (-0.10, 0.10)),
            PHASE_ADVANCE: ("hip_lead_pct", (-10.0, 10.0))}
# What should rise with each command (physics of gait): checked for monotonicity.
RISES_WITH = {"step_length": ("hip_rom_deg", "implied_step_length_m"),
              "step_clearance": ("knee_rom_deg", "implied_foot_lift_m"),
              "step_velocity": ("hip_rms_velocity_rad_s", "knee_rms_velocity_rad_s"),
              "step_height": ("implied_step_height_m",),
              PHASE_ADVANCE: ("hip_lead_pct",)}
MONOTONE_TOLERANCE = 0.02  # a dip smaller than this share of the quantity's span is noise
QUANTITIES = ("hip_rom_deg", "knee_rom_deg", "hip_rms_velocity_rad_s", "knee_rms_velocity_rad_s",
              "implied_step_length_m", "implied_foot_lift_m", "implied_step_height_m",
              "hip_lead_pct")
RESPONSE_KEYS = QUANTITIES  # per-value lists in every sweep
# Issue 15's goals on unseen subjects: (sweep, key, comparison, target).
GOALS = {
    "step_length_hip_rom_change_deg": ("step_length", "hip_rom_change_deg", ">=", 10.0),
    "step_length_tracking_slope": ("step_length", "tracking_slope", ">=", 0.8),
    "step_length_tracking_max_error_m": ("step_length", "tracking_max_error", "<=", 0.03),
    "step_clearance_foot_lift_change_m": ("step_clearance", "implied_foot_lift_change_m", ">=",
                                          0.06),
    "step_clearance_knee_rom_change_deg": ("step_clearance", "knee_rom_change_deg", ">=", 10.0),
    "step_velocity_hip_rms_velocity_change_rad_s": ("step_velocity",
                                                    "hip_rms_velocity_change_rad_s", ">", 0.0),
    "step_velocity_knee_rms_velocity_change_rad_s": ("step_velocity",
                                                     "knee_rms_velocity_change_rad_s", ">", 0.0),
}
LABEL_KINDS = ("step_length", "step_clearance", "step_height", "step_velocity")
MIN_STRIDE_S = 0.4  # reference landings closer than this to the previous one are jitter
LEAD_BINS = 50  # gait-cycle bins of the hip profile for the lead
PLOT_FILE = "command_response.png"
TRUNK = CHANNELS.index("trunk")
JOINT_ANGLES = {"hip": (0, 1), "knee": (2, 3)}  # (left, right) columns of theta_d

SOURCES = ("controller", "cpm")  # what feeds the CPMs: the FEM's Gaussian, or the labels
ReferenceFn = Callable[[CommandArrays], tuple[np.ndarray, np.ndarray, np.ndarray]]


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


def segment_lengths_from_logs(directory: str | Path) -> dict[str, tuple[float, float]]:
    """Subject id -> (thigh, shank) [m] from the JSON sidecars of the logs in ``directory``."""
    lengths = {}
    for sidecar in sorted(Path(directory).rglob("*.json")):
        try:
            meta = json.loads(sidecar.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(meta, dict) and "subject_id" in meta:
            lengths[str(meta["subject_id"])] = (
                float(meta.get("thigh_length_m", THIGH_LENGTH_M)),
                float(meta.get("shank_length_m", SHANK_LENGTH_M)))
    return lengths


def level_walking(dataset: Dataset, segment_lengths: dict | None = None, *,
                  max_speed_m_s: float = 0.7, max_windows_per_subject: int | None = 1200,
                  min_run_windows: int = 160) -> Walking:
    """The level-walking windows at most ``max_speed_m_s`` fast, as contiguous runs.

    The walking speed of a window is ``v_l + v_r`` (each leg's step velocity is its step
    length over the stride time; the body travels both steps per stride), from its labels.
    Per subject, every run contributes its first windows (at least ``min_run_windows``,
    an equal share of ``max_windows_per_subject`` otherwise), so slow and faster walking
    both enter.
    """
    v = [FEATURES.index(f"step_velocity_{s}") for s in SIDES]
    speed = dataset.features[:, v].sum(axis=1)
    chosen = (dataset.condition == TRIAL_CONDITIONS.index("level")) & (speed <= max_speed_m_s)
    rows = np.flatnonzero(chosen)
    if len(rows) == 0:
        raise ValueError(f"no level walking at <= {max_speed_m_s} m/s in the data: the "
                         f"command response needs some")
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
        phases.append(_phase_pct(dataset.features[rows, c], dataset.features[rows, n]))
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


def _phase_pct(cos, sin) -> np.ndarray:
    return np.mod(np.degrees(np.arctan2(sin, cos)) / 3.6, 100.0)


# --- the controller as a reference function -------------------------------------------------


@partial(jax.jit, static_argnames="step_cfg")
def _feature_chunk(params, windows, step_cfg):
    from jexo.propagate.step import feature_gaussian

    return jax.vmap(partial(feature_gaussian, config=step_cfg), in_axes=(None, 0))(params,
                                                                                  windows)


@partial(jax.jit, static_argnames="step_cfg")
def _command_chunk(params, mu_f, sigma_f, command, key, step_cfg):
    """The reference mean and the commanded features of each window (one key for all)."""
    from jexo.propagate.montecarlo import propagate_monte_carlo
    from jexo.propagate.step import cpm_ensemble_physical

    ensemble = partial(cpm_ensemble_physical, params, config=step_cfg)

    def one(mu, sigma):
        mu, sigma = apply_command(mu, sigma, command)
        mean, _ = propagate_monte_carlo(ensemble, mu, sigma, key, step_cfg.n_samples)
        return mean, mu

    return jax.vmap(one)(mu_f, sigma_f)


def controller_reference(params, meta, walking: Walking, *, n_samples: int = 32,
                         seed: int = 0, chunk: int = 256, source: str = "controller"
                         ) -> ReferenceFn:
    """``reference_fn`` of a trained controller: the FEM runs once, the CPMs per command.

    The same arithmetic as :func:`jexo.propagate.step.step` (its mean), split so that a sweep
    does not rerun the FEM for every commanded value. ``source="cpm"``: the CPM alone, fed
    the subject's own features (labels, sigma 0) instead of the FEM's Gaussian.
    """
    from jexo.propagate.step import StepConfig

    if source not in SOURCES:
        raise ValueError(f"command response source must be one of {SOURCES}, got {source!r}")
    step_cfg = StepConfig(n_samples=n_samples, **({"fem": meta.fem, "cpm": meta.cpm}
                                                  if meta is not None else {}))
    n = len(walking)
    pad = (-n) % chunk
    if source == "cpm":
        mu_f = jnp.asarray(np.concatenate([walking.labels, np.repeat(walking.labels[:1], pad,
                                                                     axis=0)]), jnp.float32)
        sigma_f = jnp.zeros_like(mu_f)
    else:
        windows = np.concatenate([walking.windows, np.repeat(walking.windows[:1], pad, axis=0)])
        gauss = [_feature_chunk(params, jnp.asarray(windows[i:i + chunk], jnp.float32),
                                step_cfg=step_cfg) for i in range(0, n + pad, chunk)]
        mu_f = jnp.concatenate([g[0] for g in gauss])
        sigma_f = jnp.concatenate([g[1] for g in gauss])
    key = jax.random.key(seed)

    def reference(command: CommandArrays):
        outs = [_command_chunk(params, mu_f[i:i + chunk], sigma_f[i:i + chunk], command, key,
                               step_cfg=step_cfg) for i in range(0, n + pad, chunk)]
        mean = np.concatenate([np.asarray(o[0]) for o in outs])[:n].astype(np.float64)
        mu = np.concatenate([np.asarray(o[1]) for o in outs])[:n].astype(np.float64)
        phase = np.stack([_phase_pct(mu[:, FEATURES.index(f"phase_cos_{s}")],
                                     mu[:, FEATURES.index(f"phase_sin_{s}")])
                          for s in SIDES], axis=1)
        return mean[:, :4], mean[:, 4:], phase

    return reference


# --- the measurement ------------------------------------------------------------------------


def sweep_values(kind: str) -> list[float]:
    """The commanded values of one sweep: evenly over its range plus :data:`ANCHORS`."""
    low, high = PHASE_ADVANCE_RANGE if kind == PHASE_ADVANCE else COMMAND_RANGES[kind]
    values = np.r_[np.linspace(low, high, GRID_POINTS), ANCHORS[kind]]
    return sorted({round(float(v), 4) for v in values if low <= v <= high})


def command_for(kind: str, value: float) -> CommandArrays:
    """The same override on both legs (or the phase advance), as arrays."""
    base = neutral_command()
    if kind == PHASE_ADVANCE:
        return base._replace(phase_advance=jnp.asarray(value, jnp.float32))
    idx = [FEATURES.index(f"{kind}_{s}") for s in SIDES]
    return base._replace(mask=base.mask.at[jnp.asarray(idx)].set(True),
                         values=base.values.at[jnp.asarray(idx)].set(value))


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


def change_key(quantity: str) -> str:
    """``hip_rom_deg`` -> ``hip_rom_change_deg`` (the unit stays last)."""
    for unit in ("_rad_s", "_deg", "_pct", "_m"):
        if quantity.endswith(unit):
            return quantity.removesuffix(unit) + "_change" + unit
    raise ValueError(f"quantity {quantity!r} has no known unit suffix")


def _monotone(values: np.ndarray) -> bool:
    values = np.asarray(values, np.float64)
    if not np.all(np.isfinite(values)):
        return False
    span = values.max() - values.min()
    return bool(np.all(np.diff(values) >= -MONOTONE_TOLERANCE * max(span, 1e-12)))


def _summarise(per_subject: dict) -> dict:
    return {q: float(np.nanmean(per_subject[q])) if np.isfinite(per_subject[q]).any()
            else float("nan") for q in QUANTITIES if q != "hip_lead_pct"}


def measure(reference_fn: ReferenceFn, walking: Walking, sweeps=SWEEPS,
            progress: Callable[[str], None] | None = None) -> dict:
    """The command-response dict (keys: docs/evaluation.md) of ``reference_fn`` on ``walking``.

    ``reference_fn(command)`` returns ``theta_d (n, 4)``, ``dtheta_d (n, 4)`` (JOINTS order)
    and the reference's own gait phase ``(n, 2)`` [0, 100) after the command.
    """
    baseline = response(*reference_fn(neutral_command()), walking)
    base_profile = baseline["hip_profile"]

    def summary(per):
        leads = [profile_lead_pct(per["hip_profile"][s, leg], base_profile[s, leg])
                 for s in range(len(walking.subjects)) for leg in (0, 1)]
        return {**_summarise(per), "hip_lead_pct": float(np.nanmean(leads))
                if np.isfinite(leads).any() else float("nan")}

    result = {"self_selected": {**summary(baseline),
                                "strides": int(baseline["strides"].sum())},
              "logged": logged_gait(walking)}
    for kind in sweeps:
        values = sweep_values(kind)
        rows = []
        for value in values:
            if progress is not None:
                progress(f"{kind} = {value:g} {UNITS[kind]}")
            per = response(*reference_fn(command_for(kind, value)), walking)
            rows.append({**summary(per), "strides": int(per["strides"].sum())})
        sweep = {"unit": UNITS[kind], "values": values,
                 **{q: [r[q] for r in rows] for q in QUANTITIES},
                 "strides": [r["strides"] for r in rows]}
        low, high = CHANGE_PAIRS[kind]
        i, j = values.index(round(low, 4)), values.index(round(high, 4))
        sweep["change_from"], sweep["change_to"] = low, high
        for q in QUANTITIES:
            sweep[change_key(q)] = rows[j][q] - rows[i][q]
        if kind in TRACKING:
            quantity, (lo, hi) = TRACKING[kind]
            inside = [k for k, v in enumerate(values) if lo - 1e-9 <= v <= hi + 1e-9]
            x = np.asarray([values[k] for k in inside])
            y = np.asarray([rows[k][quantity] for k in inside])
            ok = np.isfinite(y)
            sweep["tracks"] = quantity
            sweep["tracking_range"] = [lo, hi]
            sweep["tracking_slope"] = float(np.polyfit(x[ok], y[ok], 1)[0]) if ok.sum() >= 2 \
                else float("nan")
            sweep["tracking_max_error"] = float(np.max(np.abs(y[ok] - x[ok]))) if ok.any() \
                else float("nan")
        sweep["monotonic"] = {q: _monotone(sweep[q]) for q in RISES_WITH[kind]}
        result[kind] = sweep
    result["goals"] = goals(result)
    result["settings"] = {"windows": len(walking), "subjects": list(walking.subjects),
                          "segment_lengths": walking.segment_lengths,
                          "runs": int(walking.run.max()) + 1 if len(walking) else 0}
    return result


def logged_gait(walking: Walking) -> dict:
    """The same measurements on the subjects' logged angles with their true gait phase.

    A check of the measurement itself: ``implied_*`` here should match ``labels_*``, the
    subjects' features from the data pipeline (median over windows, mean over subjects).
    """
    per = response(walking.kinematics[:, :4], walking.kinematics[:, 4:], walking.true_phase,
                   walking, with_labels=True)
    out = {**_summarise(per), "strides": int(per["strides"].sum())}
    for kind in LABEL_KINDS:
        values = per.get(f"labels_{kind}", np.full(1, np.nan))
        out[f"labels_{kind}_{UNITS[kind].replace('/', '_')}"] = float(np.nanmean(values)) \
            if np.isfinite(values).any() else float("nan")
    return out


def goals(result: dict) -> dict:
    """Issue 15's goals: ``{name: {value, target, met}}`` for the sweeps that were run."""
    out = {}
    for name, (kind, key, op, target) in GOALS.items():
        if kind not in result:
            continue
        value = result[kind].get(key, float("nan"))
        met = {">=": value >= target, "<=": value <= target, ">": value > target}[op]
        out[name] = {"value": value, "target": f"{op} {target:g}", "met": bool(met)}
    return out


def command_response(model, dataset: Dataset, segment_lengths: dict | None = None, *,
                     n_samples: int = 32, seed: int = 0, max_speed_m_s: float = 0.7,
                     max_windows_per_subject: int | None = 1200, sweeps=SWEEPS,
                     source: str = "controller",
                     progress: Callable[[str], None] | None = None) -> dict:
    """Sweep every override of a trained controller on ``dataset``'s level walking.

    Args:
        model: a run directory, a ``jexo.load`` controller, ``(params, meta)`` or params.
        dataset: held-out subjects (windows and labels).
        segment_lengths: subject id -> (thigh, shank) [m] for the forward kinematics
            (:func:`segment_lengths_from_logs`); the X2's 0.39 / 0.40 m where missing.
        n_samples: Monte-Carlo samples per controller step (one fixed key for all).
        max_windows_per_subject: cap on the windows stepped per subject and command.
        source: ``"controller"`` (the whole step, as the exoskeleton gets it) or ``"cpm"``
            (the CPMs alone on the subject's own features: the CPM's share of the response).
    """
    from jexo.train.evaluate import _controller

    params, meta = _controller(model)
    walking = level_walking(dataset, segment_lengths, max_speed_m_s=max_speed_m_s,
                            max_windows_per_subject=max_windows_per_subject)
    reference_fn = controller_reference(params, meta, walking, n_samples=n_samples, seed=seed,
                                        source=source)
    result = measure(reference_fn, walking, sweeps, progress=progress)
    result["settings"].update({"n_samples": n_samples, "seed": seed, "source": source,
                               "max_speed_m_s": max_speed_m_s})
    return result


def format_table(result: dict) -> str:
    """Plain-text command-response table: each sweep's change and tracking, goals."""
    lines = [f"{'override':<28}{'hip ROM':>10}{'knee ROM':>10}{'hip RMS v':>11}"
             f"{'knee RMS v':>11}{'step len':>10}{'foot lift':>10}",
             f"{'(change from -> to)':<28}{'[deg]':>10}{'[deg]':>10}{'[rad/s]':>11}"
             f"{'[rad/s]':>11}{'[cm]':>10}{'[cm]':>10}"]
    for kind in SWEEPS:
        if kind not in result:
            continue
        s = result[kind]
        label = f"{kind} {s['change_from']:g}->{s['change_to']:g} {s['unit']}"
        lines.append(f"{label:<28}{s['hip_rom_change_deg']:>+10.1f}"
                     f"{s['knee_rom_change_deg']:>+10.1f}"
                     f"{s['hip_rms_velocity_change_rad_s']:>+11.2f}"
                     f"{s['knee_rms_velocity_change_rad_s']:>+11.2f}"
                     f"{100 * s['implied_step_length_change_m']:>+10.1f}"
                     f"{100 * s['implied_foot_lift_change_m']:>+10.1f}")
    for kind in SWEEPS:
        if kind in result and "tracks" in result[kind]:
            s = result[kind]
            lo, hi = s["tracking_range"]
            lines.append(f"{kind}: {s['tracks']} vs command over {lo:g}-{hi:g}: slope "
                         f"{s['tracking_slope']:.2f}, max error {s['tracking_max_error']:.3g}; "
                         f"monotonic {s['monotonic']}")
    for name, g in result.get("goals", {}).items():
        lines.append(f"goal {name}: {g['value']:.3g} (target {g['target']}) "
                     f"{'met' if g['met'] else 'MISSED'}")
    return "\n".join(lines)


def plot(result: dict, path: str | Path) -> Path:
    """Commanded vs implied (step length, foot lift) and ROM / RMS velocity per sweep."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("step_length", "implied_step_length_m", "implied step length [m]", True),
              ("step_clearance", "implied_foot_lift_m", "implied foot lift [m]", True),
              ("step_length", ("hip_rom_deg", "knee_rom_deg"), "reference ROM [deg]", False),
              ("step_clearance", ("hip_rom_deg", "knee_rom_deg"), "reference ROM [deg]", False),
              ("step_velocity", ("hip_rms_velocity_rad_s", "knee_rms_velocity_rad_s"),
               "RMS reference velocity [rad/s]", False),
              (PHASE_ADVANCE, "hip_lead_pct", "hip reference lead [% cycle]", True)]
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5))
    for ax, (kind, keys, ylabel, identity) in zip(axes.ravel(), panels, strict=True):
        if kind not in result:
            ax.set_visible(False)
            continue
        s = result[kind]
        x = np.asarray(s["values"])
        for key in (keys,) if isinstance(keys, str) else keys:
            ax.plot(x, s[key], "o-", label=key.split("_")[0] if not identity else "reference")
        if identity:
            ax.plot(x, x, "k--", lw=1, label="commanded")
        ax.set_xlabel(f"commanded {kind.replace('_', ' ')} [{s['unit']}]")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Command response on held-out subjects (level walking, same override on both "
                 "legs)")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
