"""Evaluate a trained controller on held-out subjects; stable JSON keys, paper side by side.

Keys of the dict :func:`evaluate` returns (dotted = nested; units in brackets):

- ``fem_mae.<feature>`` for the 8 step features (``step_height_l`` ... ``step_velocity_r``):
  mean absolute error of the FEM ensemble mean [m or m/s].
- ``fem_median_ae.<feature>``: the median absolute error [m or m/s] (robust to the few
  strides whose labels jump, e.g. at terrain transitions).
- ``fem_mae_by_condition.<condition>.<feature>``: the MAE per trial condition.
- ``phase_error_pct.l`` / ``.r``: mean circular gait-phase error [% of the cycle].
- ``cpm_r2.<output>`` and ``cpm_r2.overall``: R² of the CPM ensemble mean on the
  ground-truth features vs the true kinematics (the paper's CPM figure); overall is the
  mean over the 8 outputs.
- ``controller_r2.<output>`` / ``.overall``: the same for the full chain (window -> FEM
  Gaussian -> Monte-Carlo through the CPMs), i.e. what the exoskeleton is sent.
- ``calibration.fem.{coverage_1sigma, coverage_2sigma, nll}``: the FEM Gaussian
  N(mu_f, sigma_f^2) against the true features, averaged over the 12 features (NLL in
  normalised units); ``calibration.fem.per_feature.coverage_2sigma.<feature>``.
- ``calibration.cpm.{coverage_1sigma, coverage_2sigma, nll}``: the full chain's output
  Gaussian (the std that sets K and D, times the artefact's calibrated
  ``output_sigma_scale``) against the true kinematics, over the 8 outputs.
  The FEM sigma already includes ``feature_sigma_scale`` (applied in the controller step).
- ``paper.*``: the paper's figures (Sec. III) in the same units, for comparison.
- ``data.{windows, windows_evaluated, subjects}``, ``settings.{n_samples, seed}``;
  ``data.calibration_excluded.{user, windows_excluded, logs, minutes}`` for a controller
  calibrated to a user: the windows of its calibration minutes are never test data
  (:mod:`jexo.evaluate.holdout`; ``data.windows`` counts what is left).
- ``per_subject.subjects.<id>`` (only with ``per_subject=True``): ``windows``,
  ``height_m`` (sidecar; None if unknown), ``step_length_{l,r}_m`` (median labelled step
  on level ground), ``step_length_ratio`` (longer / shorter), ``fem_mae.<feature>``,
  ``fem_bias.<feature>`` (mean of predicted - true), ``fem_coverage_2sigma`` (over the 12
  features) and ``fem_coverage_2sigma_per_feature.<feature>``;
  ``per_subject.spread.<kind>.{mean, best, worst, worst_over_best}`` of the subjects'
  MAE (both legs) for each step feature kind (:mod:`jexo.evaluate.per_subject`).
- ``command_response.*`` (only with ``command_response=True``; ``jexo evaluate`` asks for
  it): how the reference answers each therapist override on the subjects' level walking
  (:mod:`jexo.evaluate.sweep`; every key in docs/evaluation.md), or
  ``command_response.skipped`` saying why it could not be measured.
- ``command_response_by_speed.<band>`` (only with ``command_by_speed=True``; ``jexo
  evaluate`` asks for it): the same on each walking-speed band alone
  (:data:`jexo.evaluate.sweep.SPEED_BANDS_M_S`), or ``.skipped`` for a band without walking.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import numpy as np

from jexo.data.dataset import Dataset
from jexo.evaluate import plots as plotting
from jexo.evaluate import sweep
from jexo.evaluate.accuracy import STEP_KINDS, summarize
from jexo.evaluate.controller import evaluation_step_config, params_and_meta
from jexo.evaluate.holdout import without_calibration
from jexo.evaluate.per_subject import per_subject as per_subject_metrics
from jexo.evaluate.per_subject import spread
from jexo.evaluate.predict import predict
from jexo.evaluate.subjects import Subject


def evaluate(model, dataset: Dataset, *, n_samples: int = 64, max_windows: int | None = 4000,
             seed: int = 0, plots: str | Path | None = None, command_response: bool = False,
             segment_lengths: dict | None = None, command_samples: int = 32,
             command_windows: int | None = 1200, command_source: str = "controller",
             per_subject: bool = False, subjects: dict[str, Subject] | None = None,
             command_by_speed: bool = False, progress=None) -> dict[str, Any]:
    """Metrics of a controller on ``dataset`` (meant: subjects never seen in training).

    Args:
        model: a run directory, a ``jexo.load`` controller, ``(params, meta)`` or
            ``ControllerParams``.
        dataset: windows and labels to evaluate on (less a calibrated controller's own
            calibration windows, :mod:`jexo.evaluate.holdout`).
        n_samples: Monte-Carlo samples per window for the full chain.
        max_windows: evaluate a random subset of this many windows (None: all).
        seed: the subset and the Monte-Carlo samples.
        plots: directory for PNG plots (features over time, joints over the gait cycle,
            and the command response).
        command_response: also sweep every override (:mod:`jexo.evaluate.sweep`).
        segment_lengths: subject id -> (thigh, shank) [m] for its forward kinematics
            (``jexo.evaluate.segment_lengths_from_logs``; the X2's where missing).
        command_samples: Monte-Carlo samples per step in the sweeps.
        command_windows: level-walking windows per subject stepped per commanded value.
        command_source: ``"controller"`` (the whole step) or ``"cpm"`` (the CPMs alone on the
            subjects' own features).
        per_subject: also the metrics of each subject (:mod:`jexo.evaluate.per_subject`).
        subjects: subject id -> sidecar facts for the per-subject table
            (``jexo.evaluate.subjects_from_logs``).
        command_by_speed: also the command response on each walking-speed band alone
            (:func:`jexo.evaluate.sweep.command_response_by_speed`).
        progress: called with a line per commanded value.

    Raises:
        JexoError: every window of ``dataset`` is calibration data of the controller.
    """
    params, meta = params_and_meta(model)
    dataset, excluded = without_calibration(dataset, getattr(meta, "calibration", None))
    step_cfg = evaluation_step_config(meta, n_samples)
    key_rows, key_mc = jax.random.split(jax.random.key(seed))
    rows = np.arange(len(dataset))
    if max_windows is not None and len(rows) > max_windows:
        rows = np.sort(np.asarray(jax.random.choice(key_rows, rows, (max_windows,),
                                                    replace=False)))
    data = dataset.select(rows)
    pred = predict(params, data.windows, data.features, step_cfg, key_mc)
    result = summarize(pred, data, params)
    result["data"] = {"windows": len(dataset), "windows_evaluated": len(data),
                      "subjects": list(dataset.subjects)}
    if excluded is not None:
        result["data"]["calibration_excluded"] = excluded
    if per_subject:
        by_subject = per_subject_metrics(pred, data, subjects)
        result["per_subject"] = {"subjects": by_subject,
                                 "spread": {kind: spread(by_subject, kind)
                                            for kind in STEP_KINDS}}
    result["settings"] = {"n_samples": n_samples, "seed": seed}
    if plots is not None:
        Path(plots).mkdir(parents=True, exist_ok=True)
        result["plots"] = [str(plotting.plot_features_over_time(pred, data, Path(plots))),
                           str(plotting.plot_joints_over_cycle(pred, data, Path(plots)))]
    if command_response:
        options = {"n_samples": command_samples, "seed": seed,
                   "max_windows_per_subject": command_windows, "source": command_source,
                   "progress": progress}
        try:
            response = sweep.command_response((params, meta), dataset, segment_lengths,
                                              **options)
        except ValueError as error:  # e.g. no slow level walking among these subjects
            response = {"skipped": str(error)}
        result["command_response"] = response
        if command_by_speed:
            result["command_response_by_speed"] = sweep.command_response_by_speed(
                (params, meta), dataset, segment_lengths, **options)
        if plots is not None and "skipped" not in response:
            result["plots"].append(str(plotting.plot_command_response(
                response, Path(plots) / plotting.COMMAND_RESPONSE_FILE)))
    return result
