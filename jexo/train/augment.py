"""CPM data augmentation: interpolate (features, kinematics) pairs between nearby conditions.

Paper Sec. II-C: "weighted interpolation of feature/kinematics pairs by the features'
Euclidean distance, to fill the feature space (e.g. moderate step heights between stairs and
level walking)". Here: for a random anchor sample, the partner is drawn from the ``k``
nearest samples (Euclidean distance over the normalised features) that belong to a
*different* condition; the new pair is ``(1 - w) * anchor + w * partner`` for features and
kinematics alike, with ``w ~ U(0, 1)``. The phase (cos, sin) enters the distance, so
partners sit at nearly the same gait phase and interpolating their joint angles is
meaningful; the interpolated phase vector is put back on the unit circle.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import numpy as np

from jexo.names import FEATURES, SIDES


@dataclasses.dataclass(frozen=True)
class AugmentConfig:
    """Switch and size of the CPM augmentation (the paper gives no numbers)."""

    enabled: bool = True
    ratio: float = 0.5  # new samples per original training sample
    neighbours: int = 8  # partner drawn among this many nearest other-condition samples
    chunk: int = 512  # anchors per distance block (memory: chunk x n floats)


class AugmentedPairs(NamedTuple):
    """New samples and where they came from (rows of the original arrays)."""

    features: np.ndarray  # (k, 12)
    kinematics: np.ndarray  # (k, 8)
    anchor: np.ndarray  # (k,) int, row of the first parent
    partner: np.ndarray  # (k,) int, row of the second parent (another condition)


def _phase_columns() -> list[tuple[int, int]]:
    return [(FEATURES.index(f"phase_cos_{s}"), FEATURES.index(f"phase_sin_{s}")) for s in SIDES]


def interpolate_pairs(features: np.ndarray, kinematics: np.ndarray, condition: np.ndarray,
                      cfg: AugmentConfig, key: jax.Array) -> AugmentedPairs:
    """New (features, kinematics) pairs interpolated across conditions.

    Args:
        features: ``(n, 12)`` normalised features (FEATURES order).
        kinematics: ``(n, 8)`` targets in any consistent units.
        condition: ``(n,)`` condition label of each sample (any hashable values).
        cfg: the augmentation config.
        key: PRNG key.

    Returns:
        :class:`AugmentedPairs` with ``round(cfg.ratio * n)`` rows; empty when augmentation
        is disabled or all samples share one condition. The parents' rows let a caller
        give an augmented sample only to members that may see both parents.
    """
    n = features.shape[0]
    count = int(round(cfg.ratio * n)) if cfg.enabled else 0
    _, codes = np.unique(condition, return_inverse=True)
    if count == 0 or codes.max(initial=0) == 0:
        none = np.zeros(0, np.int64)
        return AugmentedPairs(features[:0].copy(), kinematics[:0].copy(), none, none)
    k_anchor, k_partner, k_weight = jax.random.split(key, 3)
    anchors = np.asarray(jax.random.randint(k_anchor, (count,), 0, n))
    choice = np.asarray(jax.random.randint(k_partner, (count,), 0, cfg.neighbours))
    weight = np.asarray(jax.random.uniform(k_weight, (count, 1)), np.float64)

    feats = np.asarray(features, np.float64)
    sq_norm = np.sum(feats**2, axis=1)
    partners = np.empty(count, np.int64)
    for start in range(0, count, cfg.chunk):
        a = anchors[start:start + cfg.chunk]
        d2 = sq_norm[a, None] + sq_norm[None, :] - 2.0 * feats[a] @ feats.T
        d2[codes[a][:, None] == codes[None, :]] = np.inf  # partners from other conditions
        k = min(cfg.neighbours, n - 1)
        nearest = np.argpartition(d2, k - 1, axis=1)[:, :k]
        near_d2 = np.take_along_axis(d2, nearest, axis=1)
        order = near_d2.argsort(axis=1)
        nearest = np.take_along_axis(nearest, order, axis=1)
        # Fewer than k other-condition samples: choose among the finite ones only.
        finite = np.maximum(np.isfinite(near_d2).sum(axis=1), 1)
        pick = choice[start:start + len(a)] % finite
        partners[start:start + cfg.chunk] = nearest[np.arange(len(a)), pick]

    new_f = (1.0 - weight) * feats[anchors] + weight * feats[partners]
    kin = np.asarray(kinematics, np.float64)
    new_k = (1.0 - weight) * kin[anchors] + weight * kin[partners]
    for c, s in _phase_columns():
        norm = np.maximum(np.hypot(new_f[:, c], new_f[:, s]), 1e-9)
        new_f[:, c] /= norm
        new_f[:, s] /= norm
    return AugmentedPairs(new_f.astype(features.dtype), new_k.astype(kinematics.dtype),
                          anchors.astype(np.int64), partners)
