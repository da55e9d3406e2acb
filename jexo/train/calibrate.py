"""Calibration to a user: the cohort controller adapted on their first minutes of walking.

A clinic session starts with the user walking in transparent mode, and every completed
stride of that walk is labelled by the logs' own pipeline (forward kinematics of the
encoders at each landing). From the first ``minutes`` of it this module adapts the FEM
ensemble to the user and recalibrates its sigmas on the user's own strides; the CPMs,
sigma_max, K and D are the cohort's.

Design (``method``):

- ``"ridge"`` (default): every member's output layer (the dense activations -> tanh outputs,
  the only part a person's size and style should shift; the convolutions stay the cohort's
  features) is refitted on the user's windows by nonlinear least squares (Gauss-Newton
  through the tanh), **ridge-regularised toward the member's cohort weights** (L2-SP,
  Li, Grandvalet & Davoine 2018, "Explicit inductive bias for transfer learning with
  convolutional networks", ICML): with few strides the solution stays at the cohort's,
  with many it becomes the user's. Fine-tuning only the last layer on a new subject's
  data is the usual subject-specific transfer of gait estimators (the first layers hold
  what generalises across users, e.g. Yosinski et al. 2014 on transferability); the
  penalty is what keeps the cohort ("without losing it"). Its strength is chosen per
  feature by blocked cross-validation over the calibration minutes (contiguous time
  blocks, so neighbouring windows of a stride never sit on both sides).
- ``"affine"``: a per-user gain and offset of each output's pre-activation (the classic
  per-subject linear recalibration of step-length estimators, e.g. the subject-specific
  correction factor of Zijlstra & Hof 2003's inverted-pendulum step length).
- ``"bias"``: a per-user offset of each output only.

All three write the result into the members' own output-layer weights, so a calibrated
controller has exactly the cohort controller's structure (every step implementation,
fused kernels included, serves it unchanged).

Sigmas: ``feature_sigma_scale`` is refitted on out-of-fold predictions of the calibration
windows (the same blocks), so the coverage is that of strides the adaptation did not see.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jexo import names
from jexo.data.dataset import Dataset, load_dataset
from jexo.data.log import read_trial
from jexo.data.pipeline import PipelineConfig, ProcessedTrial, process_trial
from jexo.errors import JexoError
from jexo.models.artefact import ArtefactMeta, ControllerParams
from jexo.models.fem import fem_hidden
from jexo.models.fem_conv import conv_fem_hidden
from jexo.train.calibration import fit_sigma_scale

METHODS = ("ridge", "affine", "bias", "none")
DEFAULT_MINUTES = 2.0
# Ridge strengths to cross-validate, relative to the mean squared activation (scale-free).
PENALTIES = (0.003, 0.01, 0.03, 0.1, 0.3, 1.0)
FOLDS = 4  # contiguous time blocks of the calibration windows
GAUSS_NEWTON_STEPS = 3
WINDOW_EVERY = 2  # calibration windows every 2nd training window (100 ms): same strides
TARGET_CLIP = 0.999  # normalised labels outside the tanh's range are pulled just inside
CHUNK = 256


@dataclasses.dataclass(frozen=True)
class CalibrationConfig:
    """How :func:`calibrate_controller` adapts (see the module docstring)."""

    method: str = "ridge"
    penalties: tuple[float, ...] = PENALTIES
    folds: int = FOLDS
    gauss_newton_steps: int = GAUSS_NEWTON_STEPS
    window_every: int = WINDOW_EVERY

    def __post_init__(self):
        if self.method not in METHODS:
            raise JexoError(f"unknown calibration method {self.method!r}; known: "
                            f"{', '.join(METHODS)}")
        if self.folds < 2:
            raise JexoError(f"calibration needs at least 2 folds, got {self.folds}")


# --- The user's first minutes ---------------------------------------------------------------

def _log_paths(source: str | Path | Iterable[str | Path]) -> list[Path]:
    if isinstance(source, str | Path):
        path = Path(source)
        if path.is_dir():
            paths = sorted(path.rglob("*.csv"))
        elif path.is_file():
            paths = [path]
        else:
            raise JexoError(f"{path}: no such log or directory")
    else:
        paths = [Path(p) for p in source]
    if not paths:
        raise JexoError(f"{source}: no .csv logs found")
    return paths


def calibration_data(source, channels: Sequence[str], minutes: float = DEFAULT_MINUTES,
                     controller: str | None = "transparent", user: str | None = None
                     ) -> tuple[Dataset, dict[str, Any]]:
    """The windows of the first ``minutes`` of a user's walking, and their record.

    Logs are taken in path order (``jexo serve`` names sessions by their start time; a lab
    numbers its trials), those of another controller condition skipped (``controller=None``
    takes all), until ``minutes`` of log time are used; the last log is cut there.

    Returns ``(dataset, record)``; ``record`` is the artefact's ``calibration`` entry:
    ``{"user", "logs", "minutes", "start_s", "end_s", "spans"}`` where ``logs`` lists the
    logs used in order (every one whole except the last, used from ``start_s`` = 0 to
    ``end_s`` of its own time), ``spans`` the same as ``[log, start_s, end_s]`` per log.

    Raises:
        JexoError: no logs, logs of several users without ``user``, no log of the
            condition, or no complete stride (no labelled window) in the minutes given.
    """
    if not minutes > 0:
        raise JexoError(f"calibration minutes must be positive, got {minutes}")
    pipeline = PipelineConfig.for_controller(tuple(channels))  # with its stride memory or not
    budget = 60.0 * minutes
    used: list[tuple[ProcessedTrial, Path, float]] = []
    users: set[str] = set()
    for path in _log_paths(source):
        trial = read_trial(path)
        meta = trial.meta
        if user is not None and str(meta.get("subject_id")) != user:
            continue
        if controller is not None and meta.get("controller_condition") != controller:
            continue
        users.add(str(meta.get("subject_id")))
        processed = process_trial(trial, pipeline)
        duration = float(processed.time[-1] - processed.time[0])
        take = min(duration, budget)
        used.append((processed, path, float(processed.time[0] + take)))
        budget -= take
        if budget <= 0:
            break
    if not used:
        raise JexoError(f"{source}: no log of controller condition {controller!r}"
                        + (f" for user {user!r}" if user else ""))
    if len(users) > 1:
        raise JexoError(f"{source} holds logs of several users ({', '.join(sorted(users))}); "
                        "name one with user=... (jexo calibrate --user)")
    dataset = load_dataset([p for p, _, _ in used], pipeline)
    keep = np.zeros(len(dataset), bool)
    for index, (processed, _, end) in enumerate(used):
        keep |= (dataset.trial == index) & (dataset.time <= labelled_until(processed, end))
    if not keep.any():
        raise JexoError(f"no complete stride in the first {minutes:g} min of {source}: "
                        "calibration needs labelled landings (walk longer, or pass more "
                        "minutes)")
    spans = [[str(path), round(float(p.time[0]), 3), round(end, 3)] for p, path, end in used]
    record = {"user": users.pop(), "logs": [s[0] for s in spans], "minutes": float(minutes),
              "start_s": spans[-1][1], "end_s": spans[-1][2], "spans": spans,
              "controller_condition": controller, "windows": int(keep.sum())}
    return dataset.select(keep), record


def labelled_until(processed: ProcessedTrial, end_s: float) -> float:
    """The last window time whose labels (both legs' strides) have landed by ``end_s``.

    A window is labelled with the strides of both legs that contain its last sample; both
    must have ended (landed) by the cut, or the calibration would use a landing after it.
    """
    last = []
    for leg in names.SIDES:
        ends = [s.end_s for s in processed.strides if s.leg == leg and s.end_s <= end_s]
        last.append(max(ends) if ends else -np.inf)
    return float(min(last))


# --- Output-layer refits ---------------------------------------------------------------------

@functools.lru_cache(maxsize=8)
def _hidden_fn(fem_cfg):
    """Jitted dense activations of every member on a chunk of normalised windows."""
    if fem_cfg.arch == "conv":  # (M, chunk, D)
        return jax.jit(jax.vmap(jax.vmap(lambda p, x: conv_fem_hidden(p, x, fem_cfg),
                                         in_axes=(None, 0)), in_axes=(0, None)))
    return jax.jit(jax.vmap(jax.vmap(jax.vmap(lambda p, x: fem_hidden(p, x, fem_cfg),
                                              in_axes=(None, 0)), in_axes=(0, None)),
                            in_axes=(0, None)))  # (M, F, chunk, D)


def hidden_activations(params: ControllerParams, windows: np.ndarray, fem_cfg) -> np.ndarray:
    """The dense activations every output layer reads, ``(M, F, n, D)`` (``F`` = 1 for the
    conv design, whose one output layer reads them for all 12 features), for physical
    windows: what a calibration refits on, and what calibrated variants share."""
    normalised = params.channel_norm.normalize(jnp.asarray(windows))
    fn = _hidden_fn(fem_cfg)
    axis = 1 if fem_cfg.arch == "conv" else 2
    hidden = np.concatenate([np.asarray(fn(params.fem, normalised[i:i + CHUNK]))
                             for i in range(0, len(windows), CHUNK)], axis=axis)
    return hidden[:, None] if fem_cfg.arch == "conv" else hidden


def output_layer(params: ControllerParams, fem_cfg) -> tuple[np.ndarray, np.ndarray]:
    """Every (member, feature) output: weights ``w (M, F, D)`` and bias ``b (M, F)``."""
    out = params.fem["out"]
    if fem_cfg.arch == "conv":
        return np.swapaxes(np.asarray(out["w"], np.float64), 1, 2), \
            np.asarray(out["b"], np.float64)
    return np.asarray(out["w"], np.float64)[..., 0], np.asarray(out["b"], np.float64)[..., 0]


def feature_gaussian_from_hidden(params: ControllerParams, hidden: np.ndarray, fem_cfg
                                 ) -> dict[str, np.ndarray]:
    """``mu_f, sigma_f (n, 12)`` as the step computes them, from :func:`hidden_activations`
    (of any controller sharing these layers below the output: a cohort controller and its
    calibrations). Cheap: only the output layers run."""
    w, b = output_layer(params, fem_cfg)
    normalised = np.tanh((hidden @ w[..., None])[..., 0] + b[..., None])  # (M, F, n)
    members = _physical(params, normalised)  # (M, n, 12)
    return {"mu_f": members.mean(axis=0),  # fit_normal's ddof=0, as the step
            "sigma_f": members.std(axis=0) * np.asarray(params.feature_sigma_scale)}


def _physical(params: ControllerParams, normalised: np.ndarray) -> np.ndarray:
    """Normalised member predictions (M, F, n) -> physical features (M, n, 12)."""
    return np.moveaxis(normalised, 1, 2) * np.asarray(params.feature_scale.half_range,
                                                      np.float64) \
        + np.asarray(params.feature_scale.center, np.float64)


def _design(method: str, hidden: np.ndarray, w: np.ndarray, b: np.ndarray):
    """What is refitted: the pre-activation u = offset + Z theta, theta0 the cohort's.

    Shapes: ``Z (M, F, n, P)``, ``offset (M, F, n)``, ``theta0 (M, F, P)``, ``penalised (P,)``.
    """
    m, f = w.shape[:2]
    n = hidden.shape[2]
    u0 = (hidden @ w[..., None])[..., 0] + b[..., None]  # (M, F, n)
    if method == "ridge":
        z = np.concatenate([np.broadcast_to(hidden, (m, f, n, hidden.shape[-1])),
                            np.ones((m, f, n, 1))], axis=-1)
        theta0 = np.concatenate([w, b[..., None]], axis=-1)
        penalised = np.r_[np.ones(hidden.shape[-1]), 0.0]
        return z, np.zeros((m, f, n)), theta0, penalised
    if method == "affine":
        z = np.stack([u0, np.ones_like(u0)], axis=-1)
        return z, np.zeros((m, f, n)), np.tile([1.0, 0.0], (m, f, 1)), np.array([1.0, 0.0])
    return np.ones((m, f, n, 1)), u0, np.zeros((m, f, 1)), np.zeros(1)  # bias


def _gauss_newton(z, offset, theta0, penalised, y, penalty, steps: int) -> np.ndarray:
    """Minimise sum (y - tanh(offset + z theta))^2 + lam |theta - theta0|^2 (penalised part).

    ``lam`` = ``penalty`` x n x the mean squared design entry (per net), so one penalty
    means the same for every net and number of windows. ``penalty`` is (F,) or scalar.
    """
    n, p = z.shape[-2], z.shape[-1]
    scale = np.mean(z[..., penalised > 0] ** 2, axis=(-2, -1)) if penalised.any() else 0.0
    lam = np.broadcast_to(np.asarray(penalty, np.float64), y.shape[:1])[None] * n * scale
    reg = lam[..., None, None] * np.diag(penalised)[None, None]  # (M, F, P, P)
    reg = reg + 1e-9 * n * np.eye(p)  # keeps an unpenalised bias solvable
    theta = theta0.copy()
    for _ in range(steps):
        t = _predict(z, offset, theta)
        slope = 1.0 - t**2
        jac = z * slope[..., None]
        jac_t = np.swapaxes(jac, -1, -2)
        lhs = jac_t @ jac + reg  # batched BLAS, not einsum: the one costly product
        rhs = (jac_t @ (y[None] - t)[..., None])[..., 0] \
            - (reg @ (theta - theta0)[..., None])[..., 0]
        theta = theta + np.linalg.solve(lhs, rhs[..., None])[..., 0]
    return theta


def _predict(z, offset, theta) -> np.ndarray:
    """Normalised predictions (M, F, n)."""
    return np.tanh(offset + (z @ theta[..., None])[..., 0])


def _blocks(n: int, folds: int) -> np.ndarray:
    """Fold index of each of n time-ordered windows: contiguous blocks."""
    return np.minimum((np.arange(n) * folds) // max(n, 1), folds - 1)


def calibrate_controller(params: ControllerParams, meta: ArtefactMeta, dataset: Dataset,
                         config: CalibrationConfig = CalibrationConfig(),
                         record: dict[str, Any] | None = None
                         ) -> tuple[ControllerParams, ArtefactMeta, dict[str, Any]]:
    """Adapt a cohort controller to one user's calibration windows.

    Args:
        params, meta: the cohort controller (``load_artefact``).
        dataset: the user's calibration windows, in time order, in ``meta.channels``
            (:func:`calibration_data`).
        config: the method and its settings.
        record: the ``calibration`` record to put into the meta (:func:`calibration_data`).

    Returns:
        ``(params, meta, report)``: the calibrated controller (same structure), its meta
        with ``calibration`` set, and a report (penalties chosen, cross-validated MAE per
        feature before and after, sigma scales, seconds).

    Raises:
        JexoError: channels that differ from the controller's, or no windows.

    Speed: the ridge refit is many small float64 products; with OpenBLAS's threads on a
    loaded machine it ran ~20x slower than with ``OPENBLAS_NUM_THREADS=1`` (which
    ``jexo calibrate`` sets).
    """
    started = time.perf_counter()
    if tuple(dataset.channels) != tuple(meta.channels):
        raise JexoError(f"calibration windows have channels {list(dataset.channels)}, the "
                        f"controller reads {list(meta.channels)}")
    if len(dataset) == 0:
        raise JexoError("no calibration windows: the minutes given hold no complete stride")
    order = np.lexsort((dataset.time, dataset.trial))
    rows = order[::config.window_every]
    windows, true = dataset.windows[rows], dataset.features[rows]
    if len(rows) < 2 * config.folds:
        raise JexoError(f"{len(rows)} calibration windows are too few for {config.folds} "
                        "folds: calibrate on more minutes")
    y = np.clip(np.asarray(params.feature_scale.normalize(true), np.float64),
                -TARGET_CLIP, TARGET_CLIP).T  # (12, n)
    conv = meta.fem.arch == "conv"
    hidden = hidden_activations(params, windows, meta.fem)
    w, b = output_layer(params, meta.fem)
    method = config.method
    z, offset, theta0, penalised = _design("bias" if method == "none" else method, hidden, w, b)
    folds = _blocks(len(rows), config.folds)
    penalties = config.penalties if method == "ridge" else (0.0,)

    def fit(mask, penalty):
        return _gauss_newton(z[:, :, mask], offset[:, :, mask], theta0, penalised, y[:, mask],
                             penalty, config.gauss_newton_steps)

    # Out-of-fold predictions per penalty: (len(penalties), M, F, n).
    oof = np.zeros((len(penalties), *offset.shape))
    if method == "none":
        oof[0] = _predict(z, offset, theta0)
    else:
        for k in range(config.folds):
            test = folds == k
            for i, penalty in enumerate(penalties):
                theta = fit(~test, np.full(y.shape[0], penalty))
                oof[i][:, :, test] = _predict(z[:, :, test], offset[:, :, test], theta)
    cohort_pred = _predict(z, offset, theta0)
    # Per feature, the penalty whose ensemble mean errs least on the held-out blocks.
    cv_mae = np.mean(np.abs(oof.mean(axis=1) - y[None]), axis=-1)  # (P, F) normalised
    best = np.argmin(cv_mae, axis=0)
    chosen = np.asarray(penalties)[best]
    if method == "none":
        theta = theta0
    else:
        theta = fit(np.ones(len(rows), bool), chosen)
    oof_best = oof[best, :, np.arange(y.shape[0])]  # (F, M, n)
    oof_best = np.moveaxis(oof_best, 0, 1)  # (M, F, n)
    params = _write_layer(params, method, theta, w, b, conv)

    # Sigma scale on the out-of-fold strides (physical units; the std the step computes).
    members = _physical(params, oof_best)  # (M, n, 12)
    mu, sigma = members.mean(axis=0), members.std(axis=0)
    sigma_scale = fit_sigma_scale(mu, sigma, true)
    params = params._replace(feature_sigma_scale=jnp.asarray(sigma_scale, jnp.float32))

    record = dict(record or {})
    record.update({"method": method, "windows_used": int(len(rows))})
    meta = dataclasses.replace(meta, calibration=record)
    cohort_mae = np.mean(np.abs(_physical(params, cohort_pred).mean(axis=0) - true), axis=0)
    report = {
        "method": method,
        "windows": int(len(rows)),
        "penalty": dict(zip(names.FEATURES, chosen.round(4).tolist(), strict=True))
        if method == "ridge" else None,
        "cohort_mae": dict(zip(names.FEATURES, cohort_mae.round(5).tolist(), strict=True)),
        "cross_validated_mae": dict(zip(names.FEATURES, np.mean(np.abs(mu - true), axis=0)
                                        .round(5).tolist(), strict=True)),
        "feature_sigma_scale": dict(zip(names.FEATURES, np.asarray(sigma_scale).round(4)
                                        .tolist(), strict=True)),
        "seconds": round(time.perf_counter() - started, 2),
    }
    return params, meta, report


def _write_layer(params: ControllerParams, method: str, theta: np.ndarray, w: np.ndarray,
                 b: np.ndarray, conv: bool) -> ControllerParams:
    """Fold the refitted pre-activation back into each member's output layer."""
    if method == "ridge":
        new_w, new_b = theta[..., :-1], theta[..., -1]
    elif method == "affine":
        gain, shift = theta[..., 0], theta[..., 1]
        new_w, new_b = w * gain[..., None], b * gain + shift
    elif method == "bias":
        new_w, new_b = w, b + theta[..., 0]
    else:
        return params
    out = dict(params.fem["out"])
    if conv:  # (M, F, D) -> (M, D, F)
        out["w"] = jnp.asarray(np.swapaxes(new_w, 1, 2), out["w"].dtype)
        out["b"] = jnp.asarray(new_b, out["b"].dtype)
    else:  # (M, F, D) -> (M, F, D, 1)
        out["w"] = jnp.asarray(new_w[..., None], out["w"].dtype)
        out["b"] = jnp.asarray(new_b[..., None], out["b"].dtype)
    return params._replace(fem={**params.fem, "out": out})
