"""The reference's lead/lag on logs (open loop), broken down by stage of the controller.

On held-out level walking, the controller is stepped on every window (the window ending at
the log's sample t) and its joint-angle reference is compared with the joint angles the
log holds at t (:mod:`jexo.evaluate.timing`: lag > 0 = the reference behind the wearer).
Four references separate the stages, each one stage more of the real chain:

- ``cpm_labels``: the CPM ensemble's mean on the subject's true features (the CPM alone);
- ``cpm_true_phase``: on the FEM's step features but the true phase (the FEM's step features);
- ``cpm_fem``: on the FEM's mean (adds the FEM's phase estimate);
- ``paper_mc``: the Monte-Carlo mean of the paper's one normal through the CPMs (adds the
  feature uncertainty's smoothing), the reference for the window's end;
- ``controller``: what ``step`` sends as configured (the terrain mixture, and the phase
  looked ahead to when the reference acts: it should lead the logged joints by about the
  look-ahead, which the hold then uses up).

The FEM's phase itself: the circular mean of estimated minus true phase per speed band
(% of the cycle and ms at the band's median cycle). Per speed band (walking speed from the
labels, ``v_l + v_r``) and overall, pooled over subjects and runs.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jexo.data.dataset import Dataset
from jexo.evaluate import timing
from jexo.names import FEATURES, JOINTS, SIDES, TRIAL_CONDITIONS, WINDOW_STEP

SPEED_BANDS = ((0.10, 0.14), (0.14, 0.19), (0.19, 0.25), (0.25, 0.40), (0.40, 0.70),
               (0.70, 2.00))
STAGES = ("cpm_labels", "cpm_true_phase", "cpm_fem", "paper_mc", "controller")
MIN_RUN_WINDOWS = 40  # shorter stretches hold too little of a cycle to time
PHASE_COLUMNS = {s: (FEATURES.index(f"phase_cos_{s}"), FEATURES.index(f"phase_sin_{s}"))
                 for s in SIDES}
CHUNK = 256


def walking_speed(features: np.ndarray) -> np.ndarray:
    """Walking speed [m/s] of each row: the two legs' step velocities added."""
    return features[:, [FEATURES.index(f"step_velocity_{s}") for s in SIDES]].sum(axis=1)


def level_runs(dataset: Dataset, max_windows: int | None = 6000) -> tuple[np.ndarray, np.ndarray]:
    """Rows of level walking in time order and their contiguous-run labels (no gaps, one
    trial), runs shorter than :data:`MIN_RUN_WINDOWS` dropped; at most ``max_windows`` rows
    (whole runs, spread over the data)."""
    rows = np.flatnonzero(dataset.condition == TRIAL_CONDITIONS.index("level"))
    rows = rows[np.lexsort((dataset.time[rows], dataset.trial[rows]))]
    gap = np.diff(dataset.time[rows]) > 1.5 * WINDOW_STEP / 100.0
    run = np.cumsum(np.r_[True, gap | (np.diff(dataset.trial[rows]) != 0)])
    ids, counts = np.unique(run, return_counts=True)
    keep = ids[counts >= MIN_RUN_WINDOWS]
    if max_windows is not None and counts[counts >= MIN_RUN_WINDOWS].sum() > max_windows:
        per = max(MIN_RUN_WINDOWS, max_windows // max(len(keep), 1))
        chosen = np.concatenate([np.flatnonzero(run == r)[:per] for r in keep])
        chosen = chosen[:max_windows]
    else:
        chosen = np.flatnonzero(np.isin(run, keep))
    return rows[chosen], run[chosen]


@partial(jax.jit, static_argnames="step_cfg")
def _stages(params, windows, labels, key, step_cfg):
    from jexo.propagate.command import neutral_command
    from jexo.propagate.montecarlo import propagate_monte_carlo
    from jexo.propagate.step import cpm_ensemble_physical, feature_gaussian, step

    ensemble = partial(cpm_ensemble_physical, params, config=step_cfg)
    phase_idx = jnp.asarray([c for s in SIDES for c in PHASE_COLUMNS[s]])
    neutral = neutral_command()

    def one(window, label):
        mu_f, sigma_f = feature_gaussian(params, window, step_cfg)
        true_phase = mu_f.at[phase_idx].set(label[phase_idx])
        points = jnp.stack([label, true_phase, mu_f])
        means = jnp.mean(ensemble(points), axis=0).T  # (3, 8)
        mc, _ = propagate_monte_carlo(ensemble, mu_f, sigma_f, key, step_cfg.n_samples)
        sent = step(params, window, neutral, key, config=step_cfg)
        controller = jnp.concatenate([sent.theta_d, sent.dtheta_d])
        return jnp.concatenate([means, mc[None], controller[None]]), mu_f

    return jax.vmap(one)(windows, labels)


def stage_references(params, meta, windows: np.ndarray, labels: np.ndarray, *,
                     n_samples: int = 32, seed: int = 0, **step_options):
    """``(references (n, stages, 8), mu_f (n, 12))`` for windows and their labels;
    ``step_options``: :class:`~jexo.propagate.step.StepConfig` fields of the ``controller``
    stage (e.g. ``lookahead_s=0``)."""
    from jexo.propagate.step import StepConfig

    step_cfg = StepConfig(n_samples=n_samples, **({"fem": meta.fem, "cpm": meta.cpm}
                                                  if meta is not None else {}), **step_options)
    n = len(windows)
    pad = (-n) % CHUNK
    windows = np.concatenate([windows, np.repeat(windows[:1], pad, axis=0)])
    labels = np.concatenate([labels, np.repeat(labels[:1], pad, axis=0)])
    key = jax.random.key(seed)
    outs = [_stages(params, jnp.asarray(windows[i:i + CHUNK], jnp.float32),
                    jnp.asarray(labels[i:i + CHUNK], jnp.float32), key, step_cfg=step_cfg)
            for i in range(0, n + pad, CHUNK)]
    refs = np.concatenate([np.asarray(o[0]) for o in outs])[:n].astype(np.float64)
    mu_f = np.concatenate([np.asarray(o[1]) for o in outs])[:n].astype(np.float64)
    return refs, mu_f


def _band_name(band) -> str:
    return f"{band[0]:.2f}-{band[1]:.2f}"


def breakdown(time, run, speed, kinematics, labels, refs, mu_f) -> dict:
    """The timing table from arrays (pure numpy; see the module docstring).

    ``time`` (n,) s, ``run`` (n,) contiguous-run labels, ``speed`` (n,) m/s, ``kinematics``
    (n, 8) logged (angles first), ``labels`` / ``mu_f`` (n, 12) true / FEM features,
    ``refs`` (n, len(STAGES), 8) the stage references.
    """
    time, run, speed = (np.asarray(a, np.float64) for a in (time, run, speed))
    dt = float(np.median(np.diff(time)[np.diff(run) == 0]))
    true_phase = np.stack([timing.phase_from_cos_sin(*labels[:, PHASE_COLUMNS[s]].T)
                           for s in SIDES], axis=1)
    est_phase = np.stack([timing.phase_from_cos_sin(*mu_f[:, PHASE_COLUMNS[s]].T)
                          for s in SIDES], axis=1)
    out = {"stages": list(STAGES), "dt_s": dt, "bands": {}}
    selections = {"all": np.ones(len(time), bool)}
    selections |= {_band_name(b): (speed >= b[0]) & (speed < b[1]) for b in SPEED_BANDS}
    for name, chosen in selections.items():
        if chosen.sum() < MIN_RUN_WINDOWS:
            continue
        # A band's rows keep their run labels; a speed change inside a run splits it.
        sub_run = np.cumsum(np.r_[True, np.diff(np.flatnonzero(chosen)) > 1]) * 100_000 \
            + run[chosen]
        cycle = _cycle(time[chosen], true_phase[chosen], sub_run)
        if not np.isfinite(cycle):
            continue
        entry = {"windows": int(chosen.sum()), "cycle_s": cycle,
                 "speed_m_s": float(np.median(speed[chosen]))}
        offset = np.mean([timing.phase_offset(est_phase[chosen, i], true_phase[chosen, i])
                          for i in range(len(SIDES))])
        entry["fem_phase_offset_pct"] = float(offset)
        entry["fem_phase_delay_ms"] = float(-offset / 100.0 * cycle * 1e3)
        for k, stage in enumerate(STAGES):
            entry[stage] = timing.joint_lags(refs[chosen, k, :len(JOINTS)],
                                             kinematics[chosen, :len(JOINTS)], dt, cycle,
                                             JOINTS, sub_run)
        entry["lag_ms"] = {stage: _mean_lag(entry[stage], 1e3, "lag_s") for stage in STAGES}
        entry["lag_pct"] = {stage: _mean_lag(entry[stage], 1.0, "lag_pct") for stage in STAGES}
        out["bands"][name] = entry
    return out


def _cycle(time, phase, run) -> float:
    cycles = [timing.cycle_from_phase(time[run == r], phase[run == r]) for r in np.unique(run)]
    cycles = [c for c in cycles if np.isfinite(c)]
    return float(np.median(cycles)) if cycles else float("nan")


def _mean_lag(per_joint: dict, scale: float, key: str) -> dict[str, float]:
    """Mean over legs per joint kind (hip, knee)."""
    kinds = {}
    for joint, values in per_joint.items():
        kinds.setdefault(joint.rsplit("_", 1)[0], []).append(values[key] * scale)
    return {k: float(np.mean(v)) for k, v in kinds.items()}


def open_loop_timing(params, meta, dataset: Dataset, *, n_samples: int = 32, seed: int = 0,
                     max_windows: int | None = 6000, **step_options) -> dict:
    """The open-loop timing table of a controller on ``dataset`` (module docstring)."""
    rows, run = level_runs(dataset, max_windows)
    if len(rows) == 0:
        return {"skipped": "no level walking runs long enough to time"}
    refs, mu_f = stage_references(params, meta, dataset.windows[rows],
                                  dataset.features[rows], n_samples=n_samples, seed=seed,
                                  **step_options)
    return breakdown(dataset.time[rows], run, walking_speed(dataset.features[rows]),
                     dataset.kinematics[rows].astype(np.float64),
                     dataset.features[rows].astype(np.float64), refs, mu_f)


def format_table(result: dict) -> str:
    """Lines: per speed band, the FEM phase offset and each stage's hip / knee lag [ms]."""
    if "skipped" in result:
        return result["skipped"]
    head = f"{'speed band':<11}{'cycle s':>8}{'FEM phase %':>12}" + "".join(
        f"{s + ' hip/knee ms':>28}" for s in STAGES) + f"{'controller hip/knee %':>26}"
    lines = [head]
    for name, e in result["bands"].items():
        cells = "".join(f"{e['lag_ms'][s]['hip']:>20.0f} / {e['lag_ms'][s]['knee']:>5.0f}"
                        for s in STAGES)
        pct = e["lag_pct"]["controller"]
        lines.append(f"{name:<11}{e['cycle_s']:>8.2f}{e['fem_phase_offset_pct']:>12.1f}{cells}"
                     f"{pct['hip']:>18.1f} / {pct['knee']:>5.1f}")
    return "\n".join(lines)
