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
a scripted controller with a known response checks it (tests/test_command_response.py);
:func:`command_response` runs it on a trained controller.
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp
import numpy as np

from jexo.data.dataset import Dataset
from jexo.evaluate.controller import params_and_meta
from jexo.evaluate.goals import goals
from jexo.evaluate.reference import ReferenceFn, controller_reference
from jexo.evaluate.response import (
    LABEL_KINDS,
    QUANTITIES,
    mean_over_subjects,
    profile_lead_pct,
    response,
)
from jexo.evaluate.walking import Walking, level_walking, only_subjects
from jexo.names import COMMAND_RANGES, FEATURES, PHASE_ADVANCE_RANGE, SIDES
from jexo.propagate.command import CommandArrays, neutral_command

PHASE_ADVANCE = "phase_advance"
SWEEPS = ("step_length", "step_clearance", "step_velocity", "step_height", PHASE_ADVANCE)
UNITS = {"step_length": "m", "step_clearance": "m", "step_velocity": "m/s", "step_height": "m",
         PHASE_ADVANCE: "% cycle"}
GRID_POINTS = 7  # evenly over each range, plus the anchors below
# Values every sweep contains: the change pairs and the tracking range's ends.
ANCHORS = {"step_length": (0.15, 0.18, 0.34, 0.45), "step_clearance": (0.06, 0.16),
           "step_velocity": (0.12, 0.32), "step_height": (-0.10, 0.0, 0.10),
           PHASE_ADVANCE: (-10.0, 0.0, 10.0)}
# The "change" each sweep reports: from -> to.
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
# Walking-speed bands [m/s] of the per-speed command response (jexo.evaluate.walking.
# walking_speed_m_s): the paper's treadmill speeds 0.14 and 0.19 m/s share one band, whose
# edges lie halfway to the neighbouring protocol speeds (a 0.14 m/s belt is walked at
# 0.13-0.14 by the labels, 0.19 at 0.18-0.20).
SPEED_BANDS_M_S = {"below 0.125": (0.0, 0.125),
                   "0.125-0.205 (paper 0.14, 0.19)": (0.125, 0.205),
                   "0.205-0.3": (0.205, 0.3),
                   "0.3-0.75": (0.3, 0.75)}
RESPONSE_KEYS = QUANTITIES  # per-value lists in every sweep
MIN_LOGGED_STRIDES = 4  # whole strides (both legs) a subject must walk to enter a sweep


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


def change_key(quantity: str) -> str:
    """``hip_rom_deg`` -> ``hip_rom_change_deg`` (the unit stays last)."""
    for unit in ("_rad_s", "_deg", "_pct", "_m"):
        if quantity.endswith(unit):
            return quantity.removesuffix(unit) + "_change" + unit
    raise ValueError(f"quantity {quantity!r} has no known unit suffix")


def monotone(values: np.ndarray) -> bool:
    """Finite and never falling by more than :data:`MONOTONE_TOLERANCE` of its span."""
    values = np.asarray(values, np.float64)
    if not np.all(np.isfinite(values)):
        return False
    span = values.max() - values.min()
    return bool(np.all(np.diff(values) >= -MONOTONE_TOLERANCE * max(span, 1e-12)))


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
        return {**mean_over_subjects(per), "hip_lead_pct": float(np.nanmean(leads))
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
        result[kind] = summarize_sweep(kind, values, rows)
    result["goals"] = goals(result)
    result["settings"] = {"windows": len(walking), "subjects": list(walking.subjects),
                          "segment_lengths": walking.segment_lengths,
                          "runs": int(walking.run.max()) + 1 if len(walking) else 0}
    return result


def summarize_sweep(kind: str, values: list[float], rows: list[dict]) -> dict:
    """One sweep's result: the per-value lists, its change from -> to, tracking, monotonicity.

    ``rows[k]`` holds the quantities (mean over subjects) and ``strides`` at ``values[k]``.
    """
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
    sweep["monotonic"] = {q: monotone(sweep[q]) for q in RISES_WITH[kind]}
    return sweep


def logged_gait(walking: Walking) -> dict:
    """The same measurements on the subjects' logged angles with their true gait phase.

    A check of the measurement itself: ``implied_*`` here should match ``labels_*``, the
    subjects' features from the data pipeline (median over windows, mean over subjects).
    """
    per = response(walking.kinematics[:, :4], walking.kinematics[:, 4:], walking.true_phase,
                   walking, with_labels=True)
    out = {**mean_over_subjects(per), "strides": int(per["strides"].sum())}
    for kind in LABEL_KINDS:
        values = per.get(f"labels_{kind}", np.full(1, np.nan))
        out[f"labels_{kind}_{UNITS[kind].replace('/', '_')}"] = float(np.nanmean(values)) \
            if np.isfinite(values).any() else float("nan")
    return out


def enough_strides(walking: Walking, min_strides: int = MIN_LOGGED_STRIDES
                   ) -> tuple[Walking, dict[str, str]]:
    """``walking`` without the subjects who walked fewer than ``min_strides`` complete
    strides (both legs together, on their own logged gait), and why each was left out.

    A range of motion needs whole strides: a speed band a subject crossed in a few seconds
    would give NaN rows, or one stride's noise. ``ValueError`` when nobody is left.
    """
    logged = response(walking.kinematics[:, :4], walking.kinematics[:, 4:],
                      walking.true_phase, walking)["strides"]
    short = np.flatnonzero(logged < min_strides)
    why = {}
    for s in short:
        mine = walking.subject == s
        seconds = sum(np.ptp(walking.time[mine & (walking.run == r)])
                      for r in np.unique(walking.run[mine]))
        why[walking.subjects[s]] = (f"{int(logged[s])} whole strides in {seconds:.1f} s of "
                                    f"level walking (needs {min_strides})")
    if len(short) == len(walking.subjects):
        raise ValueError("too little level walking to measure strides: " + "; ".join(
            f"{name}: {text}" for name, text in why.items()))
    if len(short):
        walking = only_subjects(walking, np.setdiff1d(np.arange(len(walking.subjects)), short))
    return walking, why


def command_response(model, dataset: Dataset, segment_lengths: dict | None = None, *,
                     n_samples: int = 32, seed: int = 0, max_speed_m_s: float = 0.7,
                     max_windows_per_subject: int | None = 1200, sweeps=SWEEPS,
                     source: str = "controller", speed_band: tuple[float, float] | None = None,
                     min_strides: int = MIN_LOGGED_STRIDES,
                     progress: Callable[[str], None] | None = None) -> dict:
    """Sweep every override of a trained controller on ``dataset``'s level walking.

    Args:
        model: a run directory, a ``jexo.load`` controller, ``(params, meta)`` or params.
        dataset: held-out subjects (windows and labels).
        segment_lengths: subject id -> (thigh, shank) [m] for the forward kinematics
            (:func:`jexo.evaluate.walking.segment_lengths_from_logs`); the X2's 0.39 / 0.40 m
            where missing.
        n_samples: Monte-Carlo samples per controller step (one fixed key for all).
        max_windows_per_subject: cap on the windows stepped per subject and command.
        source: ``"controller"`` (the whole step, as the exoskeleton gets it) or ``"cpm"``
            (the CPMs alone on the subject's own features: the CPM's share of the response).
        speed_band: only the windows walked at a speed in [low, high) m/s
            (:func:`jexo.evaluate.walking.walking_speed_m_s`).
        min_strides: whole logged strides (both legs) a subject needs to enter the sweep
            (:func:`enough_strides`); 1 accepts one stride's noise (a tutorial-sized cohort).
    """
    params, meta = params_and_meta(model)
    walking = level_walking(dataset, segment_lengths, max_speed_m_s=max_speed_m_s,
                            max_windows_per_subject=max_windows_per_subject,
                            speed_band=speed_band)
    walking, too_short = enough_strides(walking, min_strides)
    reference_fn = controller_reference(params, meta, walking, n_samples=n_samples, seed=seed,
                                        source=source)
    result = measure(reference_fn, walking, sweeps, progress=progress)
    if too_short:
        result["settings"]["left_out"] = too_short
    result["settings"].update({"n_samples": n_samples, "seed": seed, "source": source,
                               "max_speed_m_s": max_speed_m_s})
    if speed_band is not None:
        result["settings"]["speed_band_m_s"] = list(speed_band)
    return result


def command_response_by_speed(model, dataset: Dataset, segment_lengths: dict | None = None, *,
                              bands: dict[str, tuple[float, float]] | None = None,
                              progress: Callable[[str], None] | None = None,
                              **options) -> dict:
    """:func:`command_response` on each walking-speed band alone (default
    :data:`SPEED_BANDS_M_S`): ``{band: result}``, a band without (enough) level walking as
    ``{"skipped": why}``. ``options`` are :func:`command_response`'s; the window cap holds
    per band."""
    params_meta = params_and_meta(model)
    out = {}
    for name, band in (SPEED_BANDS_M_S if bands is None else bands).items():
        def line(text, name=name):
            if progress is not None:
                progress(f"{name} m/s: {text}")

        try:
            out[name] = command_response(params_meta, dataset, segment_lengths,
                                         speed_band=band, progress=line, **options)
        except ValueError as error:  # no (or too little) walking in this band
            out[name] = {"skipped": str(error), "settings": {"speed_band_m_s": list(band)}}
    return out

