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
- ``data.{windows, windows_evaluated, subjects}``, ``settings.{n_samples, seed}``.
- ``command_response.*`` (only with ``command_response=True``; ``jexo evaluate`` asks for
  it): how the reference answers each therapist override on the subjects' level walking
  (:mod:`jexo.train.command_response`; every key in docs/evaluation.md), or
  ``command_response.skipped`` saying why it could not be measured.
"""

from __future__ import annotations

import os
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jexo.data.dataset import Dataset
from jexo.models.artefact import ArtefactMeta, ControllerParams, load_artefact
from jexo.names import FEATURES, OUTPUTS, SIDES, TRIAL_CONDITIONS
from jexo.propagate.montecarlo import propagate_monte_carlo
from jexo.propagate.step import StepConfig, cpm_ensemble_physical, feature_gaussian
from jexo.train import metrics

STEP_FEATURES = tuple(f for f in FEATURES if not f.startswith("phase_"))
# Paper Sec. III, validation users: FEM MAE [m, m/s] per feature kind and the CPM's R².
PAPER = {
    "fem_mae": {"step_height": 0.031, "step_length": 0.026, "step_velocity": 0.016,
                "step_clearance": 0.027},
    "cpm_r2": 0.68,
}
CHUNK = 128  # windows per jitted call


def _controller(model) -> tuple[ControllerParams, ArtefactMeta | None]:
    if isinstance(model, str | os.PathLike):
        return load_artefact(model)
    if isinstance(model, ControllerParams):
        return model, None
    if hasattr(model, "params") and hasattr(model, "meta"):  # a jexo.load(...) Controller
        return model.params, model.meta
    params, meta = model
    return params, meta


def _one_window(params: ControllerParams, window, true_features, key, step_cfg: StepConfig):
    mu_f, sigma_f = feature_gaussian(params, window, step_cfg)
    ensemble = partial(cpm_ensemble_physical, params, config=step_cfg)
    mean, std = propagate_monte_carlo(ensemble, mu_f, sigma_f, key, step_cfg.n_samples)
    cpm_true = jnp.mean(ensemble(true_features[None]), axis=(0, 2))
    return {"mu_f": mu_f, "sigma_f": sigma_f, "cpm_true": cpm_true, "mean": mean, "std": std}


# params are an argument (not closed over), and chunks are padded to CHUNK windows, so one
# compilation serves every call with the same architecture and step config.
@partial(jax.jit, static_argnames="step_cfg")
def _predict_chunk(params, windows, features, keys, step_cfg: StepConfig):
    one = partial(_one_window, step_cfg=step_cfg)
    return jax.vmap(one, in_axes=(None, 0, 0, 0))(params, windows, features, keys)


@partial(jax.jit, static_argnames="step_cfg")
def _feature_chunk(params, windows, step_cfg: StepConfig):
    gaussian = jax.vmap(partial(feature_gaussian, config=step_cfg), in_axes=(None, 0))
    mu_f, sigma_f = gaussian(params, windows)
    return {"mu_f": mu_f, "sigma_f": sigma_f}


def _pad(a: np.ndarray, pad: int) -> np.ndarray:
    return np.concatenate([a, np.repeat(a[:1], pad, axis=0)])


def predict_feature_gaussian(params: ControllerParams, windows: np.ndarray,
                             step_cfg: StepConfig) -> dict[str, np.ndarray]:
    """The FEM Gaussian alone per window: ``mu_f, sigma_f (n, 12)`` (physical units)."""
    n = len(windows)
    windows = _pad(windows, (-n) % CHUNK)
    outs = [_feature_chunk(params, windows[i:i + CHUNK], step_cfg=step_cfg)
            for i in range(0, len(windows), CHUNK)]
    return jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs])[:n], *outs)


def predict(params: ControllerParams, windows: np.ndarray, features: np.ndarray,
            step_cfg: StepConfig, key: jax.Array) -> dict[str, np.ndarray]:
    """Everything evaluation needs, per window (physical units).

    Returns ``mu_f, sigma_f (n, 12)`` (FEM Gaussian), ``cpm_true (n, 8)`` (CPM ensemble mean
    on the true features) and ``mean, std (n, 8)`` (full chain, Monte-Carlo with
    ``step_cfg.n_samples`` samples; the std is the one that sets K and D).
    """
    n = len(windows)
    pad = (-n) % CHUNK
    windows = np.concatenate([windows, np.repeat(windows[:1], pad, axis=0)])
    features = np.concatenate([features, np.repeat(features[:1], pad, axis=0)])
    keys = jax.random.split(key, n + pad)
    outs = [_predict_chunk(params, windows[i:i + CHUNK], features[i:i + CHUNK],
                           keys[i:i + CHUNK], step_cfg=step_cfg)
            for i in range(0, n + pad, CHUNK)]
    return jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs])[:n], *outs)


def evaluate(model, dataset: Dataset, *, n_samples: int = 64, max_windows: int | None = 4000,
             seed: int = 0, plots: str | Path | None = None, command_response: bool = False,
             segment_lengths: dict | None = None, command_samples: int = 32,
             command_windows: int | None = 1200, command_source: str = "controller",
             progress=None) -> dict[str, Any]:
    """Metrics of a controller on ``dataset`` (meant: subjects never seen in training).

    Args:
        model: a run directory, a ``jexo.load`` controller, ``(params, meta)`` or
            ``ControllerParams``.
        dataset: windows and labels to evaluate on.
        n_samples: Monte-Carlo samples per window for the full chain.
        max_windows: evaluate a random subset of this many windows (None: all).
        seed: the subset and the Monte-Carlo samples.
        plots: directory for PNG plots (features over time, joints over the gait cycle,
            and the command response).
        command_response: also sweep every override (:mod:`jexo.train.command_response`).
        segment_lengths: subject id -> (thigh, shank) [m] for its forward kinematics
            (``command_response.segment_lengths_from_logs``; the X2's where missing).
        command_samples: Monte-Carlo samples per step in the sweeps.
        command_windows: level-walking windows per subject stepped per commanded value.
        command_source: ``"controller"`` (the whole step) or ``"cpm"`` (the CPMs alone on the
            subjects' own features).
        progress: called with a line per commanded value.
    """
    params, meta = _controller(model)
    step_cfg = StepConfig(n_samples=n_samples,
                          **({"fem": meta.fem, "cpm": meta.cpm} if meta is not None else {}))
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
    result["settings"] = {"n_samples": n_samples, "seed": seed}
    if plots is not None:
        from jexo.train.plots import plot_features_over_time, plot_joints_over_cycle

        Path(plots).mkdir(parents=True, exist_ok=True)
        result["plots"] = [str(plot_features_over_time(pred, data, Path(plots))),
                           str(plot_joints_over_cycle(pred, data, Path(plots)))]
    if command_response:
        from jexo.train import command_response as cr

        try:
            response = cr.command_response((params, meta), dataset, segment_lengths,
                                           n_samples=command_samples, seed=seed,
                                           max_windows_per_subject=command_windows,
                                           source=command_source, progress=progress)
        except ValueError as error:  # e.g. no slow level walking among these subjects
            response = {"skipped": str(error)}
        result["command_response"] = response
        if plots is not None and "skipped" not in response:
            result["plots"].append(str(cr.plot(response, Path(plots) / cr.PLOT_FILE)))
    return result


def summarize(pred: dict[str, np.ndarray], data: Dataset,
              params: ControllerParams) -> dict[str, Any]:
    """The metric dict (see the module docstring) from :func:`predict`'s output."""
    true_f, true_k = data.features.astype(np.float64), data.kinematics.astype(np.float64)
    mae = metrics.mean_absolute_error(pred["mu_f"], true_f)
    phase = {}
    for s in SIDES:
        c, n = FEATURES.index(f"phase_cos_{s}"), FEATURES.index(f"phase_sin_{s}")
        phase[s] = float(np.mean(metrics.phase_error_percent(
            pred["mu_f"][:, c], pred["mu_f"][:, n], true_f[:, c], true_f[:, n])))

    def r2(predicted):
        values = metrics.r2_score(predicted, true_k)
        return {**dict(zip(OUTPUTS, values.tolist(), strict=True)),
                "overall": float(np.mean(values))}

    f_half = np.asarray(params.feature_scale.half_range, np.float64)
    o_half = np.asarray(params.output_scale.half_range, np.float64)
    o_scale = np.asarray(params.output_sigma_scale, np.float64)  # calibrated (fit.calibrate)
    fem_cal = metrics.calibration(pred["mu_f"] / f_half, pred["sigma_f"] / f_half, true_f / f_half)
    fem_cov2 = metrics.coverage(pred["mu_f"], pred["sigma_f"], true_f, 2.0)
    fem_cal["per_feature"] = {"coverage_2sigma": dict(zip(FEATURES, fem_cov2.tolist(),
                                                          strict=True))}
    by_condition = {}
    for c in np.unique(data.condition):
        rows = data.condition == c
        mae_c = metrics.mean_absolute_error(pred["mu_f"][rows], true_f[rows])
        by_condition[TRIAL_CONDITIONS[c]] = {f: float(mae_c[FEATURES.index(f)])
                                             for f in STEP_FEATURES}
    median = np.median(np.abs(pred["mu_f"] - true_f), axis=0)
    return {
        "fem_mae": {f: float(mae[FEATURES.index(f)]) for f in STEP_FEATURES},
        "fem_median_ae": {f: float(median[FEATURES.index(f)]) for f in STEP_FEATURES},
        "fem_mae_by_condition": by_condition,
        "phase_error_pct": phase,
        "cpm_r2": r2(pred["cpm_true"]),
        "controller_r2": r2(pred["mean"]),
        "calibration": {
            "fem": fem_cal,
            "cpm": metrics.calibration(pred["mean"] / o_half, pred["std"] * o_scale / o_half,
                                       true_k / o_half),
        },
        "paper": {"fem_mae": {f: PAPER["fem_mae"][f.rsplit("_", 1)[0]] for f in STEP_FEATURES},
                  "cpm_r2": {"overall": PAPER["cpm_r2"]}},
    }


def format_table(result: dict[str, Any]) -> str:
    """A plain-text table of the headline numbers beside the paper's."""
    lines = [f"{'metric':<34}{'jexo':>12}{'paper':>12}  unit"]
    for f in STEP_FEATURES:
        unit, scale = ("cm/s", 100.0) if "velocity" in f else ("cm", 100.0)
        lines.append(f"{'FEM MAE ' + f:<34}{result['fem_mae'][f] * scale:>12.2f}"
                     f"{result['paper']['fem_mae'][f] * scale:>12.2f}  {unit}")
    for s in SIDES:
        lines.append(f"{'phase error ' + s:<34}{result['phase_error_pct'][s]:>12.2f}"
                     f"{'-':>12}  % cycle")
    lines.append(f"{'CPM R2 overall (true features)':<34}{result['cpm_r2']['overall']:>12.3f}"
                 f"{result['paper']['cpm_r2']['overall']:>12.2f}")
    lines.append(f"{'controller R2 overall (windows)':<34}"
                 f"{result['controller_r2']['overall']:>12.3f}{'-':>12}")
    for part in ("fem", "cpm"):
        cal = result["calibration"][part]
        for name in ("coverage_1sigma", "coverage_2sigma", "nll"):
            ideal = {"coverage_1sigma": "0.683", "coverage_2sigma": "0.954", "nll": "-"}[name]
            lines.append(f"{part.upper() + ' ' + name:<34}{cal[name]:>12.3f}{ideal:>12}"
                         f"  {'(ideal)' if ideal != '-' else ''}")
    return "\n".join(lines)
