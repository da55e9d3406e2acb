"""Train a whole controller from a dataset: split, normalise, FEM, CPM, sigma_max.

Paper Sec. II-C/D, in order:
1. Subjects -> training and validation users (7 + 2); each member gets its own random
   subset of the training users (:mod:`jexo.train.subsets`).
2. Normalisers fit on the training users only (validation users stay unseen).
3. FEM ensemble: windows -> the 12 features, all 6 x 12 nets in one jitted step, early
   stopping per net on the validation users.
4. CPM ensemble: ground-truth features -> the 8 joint kinematics (noise, dropout, L2 as in
   the paper), trained on the real pairs plus interpolated ones (:mod:`jexo.train.augment`).
5. Beyond the paper: per-feature and per-output sigma scales fitted on the validation
   users so the Gaussians are calibrated (:mod:`jexo.train.calibration`).
6. sigma_max per output = the largest predictive std the full controller gives over the
   validation windows (calibrated FEM Gaussian -> Monte-Carlo through the CPMs), so that
   K and D span their range on data like the training data.
"""

from __future__ import annotations

import dataclasses
import json
import time
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jexo.data.dataset import Dataset
from jexo.errors import JexoError
from jexo.evaluate.predict import predict, predict_feature_gaussian
from jexo.models.artefact import ArtefactMeta, ControllerParams
from jexo.models.cpm import cpm_apply, cpm_l2_penalty
from jexo.models.ensemble import cpm_ensemble_init, fem_ensemble_init
from jexo.models.fem import fem_apply
from jexo.models.fem_batched import fem_members_apply_noisy
from jexo.models.fem_conv import conv_fem_apply
from jexo.models.normalization import fit_channel_normalizer, fit_range_scaler
from jexo.names import FEATURES, MEMORY_CHANNELS, OUTPUTS
from jexo.propagate.step import StepConfig
from jexo.train.augment import TRUNK, interpolate_pairs, warp_pairs
from jexo.train.calibration import fit_sigma_scale
from jexo.train.config import OptimConfig, TrainConfig
from jexo.train.ensemble_trainer import make_ensemble_trainer
from jexo.train.subsets import member_sample_mask, member_subjects, split_subjects
from jexo.x2_constants import D_S, K_S


def _train_stage(name: str, head_names: tuple[str, ...], apply_fn, params, optim: OptimConfig,
                 x, y, sample_mask, x_val, y_val, key, *, penalty_fn=None, progress: bool,
                 log: list, log_file=None, multi_output: bool = False,
                 members_apply=None) -> tuple[Any, dict]:
    """Train one stacked ensemble to early stopping; returns (best params, stage summary)."""
    from tqdm.auto import tqdm

    trainer = make_ensemble_trainer(apply_fn, optax.adam(learning_rate(optim, sample_mask)),
                                    patience=optim.patience, min_delta=optim.min_delta,
                                    penalty_fn=penalty_fn, multi_output=multi_output,
                                    targets=len(head_names), members_apply=members_apply,
                                    huber_delta=optim.huber_delta,
                                    plateau=optim.plateau_patience,
                                    plateau_factor=optim.plateau_factor)
    state = trainer.init(params)
    members, heads = state.active.shape
    x, y = jnp.asarray(x), jnp.asarray(y)
    start = time.perf_counter()
    bar = tqdm(range(optim.max_epochs), desc=f"train {name}", disable=not progress,
               unit="epoch", dynamic_ncols=True)
    for epoch in bar:
        key, sub = jax.random.split(key)
        state, losses = trainer.train_epoch(state, x, y, sample_mask, optim.batch_size, sub,
                                            optim.max_steps_per_epoch)
        val = trainer.validation_loss(state.params, x_val, y_val)
        was_active = np.asarray(state.active)
        state = trainer.end_epoch(state, val)
        active = np.asarray(state.active)
        record = {
            "stage": name,
            "epoch": epoch + 1,
            "train_loss": float(np.mean(np.asarray(losses)[:, was_active])),
            "val_loss": float(np.mean(np.asarray(val))),
            "best_val_loss": float(np.mean(np.asarray(state.best_loss))),
            "members_training": int(active.any(axis=1).sum()),
            "nets_training": int(active.sum()),
            "seconds": round(time.perf_counter() - start, 2),
        }
        log.append(record)
        if log_file is not None:
            log_file.write(json.dumps(record) + "\n")
            log_file.flush()
        bar.set_postfix(loss=f"{record['train_loss']:.4f}", val=f"{record['val_loss']:.4f}",
                        members=f"{record['members_training']}/{members}")
        if not active.any():
            stopped_by = "validation"
            break
        if optim.max_seconds is not None and record["seconds"] >= optim.max_seconds:
            stopped_by = "time budget"
            break
    else:
        stopped_by = "epoch cap"
    bar.close()
    best_epoch = np.asarray(state.best_columns)  # (M, K) normalised MSE per target
    summary = {
        "epochs": int(state.epoch),
        "seconds": round(time.perf_counter() - start, 2),
        "best_val_loss_per_member": np.mean(best_epoch, axis=1).round(6).tolist(),
        "best_val_loss_per_head": dict(zip(head_names, np.mean(best_epoch, axis=0).round(6)
                                           .tolist(), strict=True)),
        "stopped_early_nets": int((~np.asarray(state.active)).sum()),
        "nets": members * heads,
        # what ended the stage: "validation" (every net's patience ran out), "epoch cap",
        # "time budget"
        "stopped_by": stopped_by,
    }
    return state.best_params, summary


def learning_rate(optim: OptimConfig, sample_mask: np.ndarray):
    """The Adam rate: constant, or a cosine decay over all planned steps of the stage."""
    if optim.final_lr_fraction >= 1.0:
        return optim.learning_rate
    steps = -(-int(np.asarray(sample_mask).sum(axis=1).max()) // optim.batch_size)
    if optim.max_steps_per_epoch is not None:
        steps = min(steps, optim.max_steps_per_epoch)
    return optax.cosine_decay_schedule(optim.learning_rate, max(1, steps * optim.max_epochs),
                                       alpha=optim.final_lr_fraction)


def _init(init_fn, key, cfg, members: int, heads: int):
    """A stacked ensemble init, jitted (one compilation instead of many eager ops)."""
    return jax.jit(init_fn, static_argnums=(1, 2, 3))(key, cfg, members, heads)


def _subsample(rows: np.ndarray, limit: int | None, key: jax.Array) -> np.ndarray:
    if limit is None or len(rows) <= limit:
        return rows
    return np.sort(np.asarray(jax.random.choice(key, rows, (limit,), replace=False)))


def calibrate(params: ControllerParams, windows: np.ndarray, features: np.ndarray,
              kinematics: np.ndarray, config: TrainConfig, key: jax.Array
              ) -> tuple[ControllerParams, dict]:
    """Sigma scales and sigma_max from the validation windows (beyond the paper for scales).

    1. ``feature_sigma_scale`` (12,): calibrates the FEM Gaussian on the true features.
    2. With it in place (it widens the Monte-Carlo input), the full chain's output
       Gaussian per window: ``sigma_max`` (8,) = its largest std, as the controller step
       computes it, so K and D span their range; ``output_sigma_scale`` (8,) calibrates it
       on the true kinematics for reporting (K and D use the unscaled ratio, unchanged).
    """
    step_cfg = StepConfig(n_samples=config.sigma_max_samples, fem=config.fem, cpm=config.cpm)
    k_fem, k_mc = jax.random.split(key)
    raw = predict_feature_gaussian(params, windows, step_cfg)
    feature_scale = fit_sigma_scale(raw["mu_f"], raw["sigma_f"], features)
    params = params._replace(feature_sigma_scale=jnp.asarray(feature_scale))
    chain = predict(params, windows, features, step_cfg, k_mc)
    output_scale = fit_sigma_scale(chain["mean"], chain["std"], kinematics)
    params = params._replace(sigma_max=jnp.asarray(np.max(chain["std"], axis=0), jnp.float32),
                             output_sigma_scale=jnp.asarray(output_scale))
    summary = {"feature_sigma_scale": dict(zip(FEATURES, feature_scale.round(4).tolist(),
                                               strict=True)),
               "output_sigma_scale": dict(zip(OUTPUTS, output_scale.round(4).tolist(),
                                              strict=True))}
    return params, summary


def train_controller(dataset: Dataset, config: TrainConfig, progress: bool = True,
                     log_path: str | Path | None = None
                     ) -> tuple[ControllerParams, ArtefactMeta, dict]:
    """Train FEM and CPM ensembles and return ``(params, meta, report)``.

    Args:
        dataset: windows and labels of all subjects (``jexo.data.dataset.load_dataset``).
        config: a :class:`TrainConfig` (e.g. ``preset("cpu")``).
        progress: show a tqdm bar per stage (epoch, loss, members still training).
        log_path: optional JSON-lines file, one record per epoch, written as training goes.

    Returns:
        The controller's arrays, its metadata (for ``save_artefact``) and a JSON-able
        training report (split, per-stage summaries, per-epoch log, sigma_max, timings).
    """
    channels = tuple(dataset.channels)
    with_memory = channels[-len(MEMORY_CHANNELS):] == MEMORY_CHANNELS
    if with_memory != config.stride_memory:
        raise JexoError(f"the dataset's windows {'carry' if with_memory else 'lack'} the "
                        f"stride memory but config.stride_memory={config.stride_memory}: "
                        f"load it with PipelineConfig(stride_memory={config.stride_memory})")
    # The FEM's input width follows the dataset's windows (with the stride memory or not).
    config = dataclasses.replace(config, fem=dataclasses.replace(config.fem,
                                                                 channels=len(channels)))
    n_subjects = len(dataset.subjects)
    if n_subjects <= config.validation_subjects:
        raise JexoError(f"{n_subjects} subjects in the data; training needs more than the "
                        f"{config.validation_subjects} validation subjects")
    started = time.perf_counter()
    keys = iter(jax.random.split(jax.random.key(config.seed), 10))
    train_s, val_s = split_subjects(n_subjects, config.validation_subjects, next(keys))
    train_rows = np.flatnonzero(np.isin(dataset.subject, train_s))
    val_rows = _subsample(np.flatnonzero(np.isin(dataset.subject, val_s)),
                          config.max_validation_samples, next(keys))
    subject_mask = member_subjects(len(train_s), config.members, config.subset_fraction,
                                   next(keys))
    sample_mask = member_sample_mask(dataset.subject[train_rows], train_s, subject_mask)

    channel_norm = fit_channel_normalizer(dataset.windows[train_rows])
    feature_scale = fit_range_scaler(dataset.features[train_rows], FEATURES)
    # Kinematic warps for the CPM (each command's effect, jexo.train.augment.warp_pairs); the
    # output range covers them so the heads' tanh can reach them.
    warped = warp_pairs(dataset.features[train_rows], dataset.kinematics[train_rows],
                        dataset.windows[train_rows, :, TRUNK], dataset.condition[train_rows],
                        config.augment, jax.random.fold_in(jax.random.key(config.seed), 15))
    output_scale = fit_range_scaler(np.concatenate([dataset.kinematics[train_rows],
                                                    warped.kinematics]), OUTPUTS)
    norm_windows = lambda rows: np.asarray(channel_norm.normalize(dataset.windows[rows]))  # noqa: E731
    norm_features = lambda rows: np.asarray(feature_scale.normalize(dataset.features[rows]))  # noqa: E731
    norm_kinematics = lambda rows: np.asarray(output_scale.normalize(dataset.kinematics[rows]))  # noqa: E731

    log: list[dict] = []
    log_file = open(log_path, "w") if log_path is not None else None
    try:
        conv = config.fem.arch == "conv"
        fem, fem_summary = _train_stage(
            "FEM", FEATURES, partial(conv_fem_apply if conv else fem_apply, cfg=config.fem),
            _init(fem_ensemble_init, next(keys), config.fem, config.members, len(FEATURES)),
            config.fem_optim, norm_windows(train_rows), norm_features(train_rows), sample_mask,
            norm_windows(val_rows), norm_features(val_rows), next(keys),
            progress=progress, log=log, log_file=log_file, multi_output=conv,
            # the paper's design: all 72 nets in the batched layout (one scan, big GEMMs)
            members_apply=None if conv else partial(
                fem_members_apply_noisy, noise_std=config.fem.noise_std,
                unroll=config.fem.unroll))

        cpm_x, cpm_y = norm_features(train_rows), norm_kinematics(train_rows)
        aug = interpolate_pairs(cpm_x, cpm_y, dataset.condition[train_rows], config.augment,
                                next(keys))
        # An interpolated pair is for the members that may see both of its parents.
        aug_mask = sample_mask[:, aug.anchor] & sample_mask[:, aug.partner]
        cpm, cpm_summary = _train_stage(
            "CPM", OUTPUTS, partial(cpm_apply, cfg=config.cpm),
            _init(cpm_ensemble_init, next(keys), config.cpm, config.members, len(OUTPUTS)),
            config.cpm_optim,
            np.concatenate([cpm_x, aug.features, feature_scale.normalize(warped.features)]),
            np.concatenate([cpm_y, aug.kinematics, output_scale.normalize(warped.kinematics)]),
            np.concatenate([sample_mask, aug_mask, sample_mask[:, warped.source]], axis=1),
            norm_features(val_rows), norm_kinematics(val_rows), next(keys),
            penalty_fn=partial(cpm_l2_penalty, cfg=config.cpm), progress=progress, log=log,
            log_file=log_file)
    finally:
        if log_file is not None:
            log_file.close()
    cpm_summary["augmented_samples"] = len(aug.features)
    cpm_summary["warped_samples"] = len(warped.features)

    params = ControllerParams(
        fem=fem, cpm=cpm, channel_norm=channel_norm, feature_scale=feature_scale,
        output_scale=output_scale, sigma_max=jnp.ones(len(OUTPUTS), jnp.float32),
        k_s=jnp.asarray(K_S, jnp.float32), d_s=jnp.asarray(D_S, jnp.float32))
    params, calibration = calibrate(params, dataset.windows[val_rows],
                                    dataset.features[val_rows], dataset.kinematics[val_rows],
                                    config, next(keys))
    sigma_max = np.asarray(params.sigma_max)

    split = {
        "train_subjects": [dataset.subjects[i] for i in train_s],
        "validation_subjects": [dataset.subjects[i] for i in val_s],
        "member_subjects": [[dataset.subjects[train_s[c]] for c in np.flatnonzero(row)]
                            for row in subject_mask],
    }
    provenance = {**split, "windows": len(dataset), "train_windows": len(train_rows),
                  "validation_windows_used": len(val_rows), "trials": len(dataset.trials),
                  "train_config": config.to_dict()}
    meta = ArtefactMeta(fem=config.fem, cpm=config.cpm, members=config.members,
                        channels=channels, provenance=provenance)
    report = {
        "config": config.to_dict(),
        **split,
        "fem": fem_summary,
        "cpm": cpm_summary,
        "sigma_max": dict(zip(OUTPUTS, np.asarray(sigma_max).round(6).tolist(), strict=True)),
        "calibration": calibration,
        "seconds": round(time.perf_counter() - started, 2),
        "log": log,
    }
    return params, meta, report
