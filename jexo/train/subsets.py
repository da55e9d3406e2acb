"""Which users train which ensemble member (paper Sec. II-D: "6 random subsets of users").

Subjects are split once into training and validation users (the paper: 7 + 2). Each member
then trains on its own random subset of the training users. Shapes stay fixed: a member's
subset is a boolean mask over all training samples, never a ragged index list, so all
members train together under one ``vmap``.
"""

from __future__ import annotations

import itertools
import math

import jax
import numpy as np


def split_subjects(n_subjects: int, n_validation: int, key: jax.Array) -> tuple[np.ndarray,
                                                                               np.ndarray]:
    """Random split of subject indices ``0..n_subjects-1`` into (training, validation).

    Both are sorted index arrays; validation has ``n_validation`` subjects.
    """
    if not 0 < n_validation < n_subjects:
        raise ValueError(f"need 0 < n_validation ({n_validation}) < n_subjects ({n_subjects})")
    order = np.asarray(jax.random.permutation(key, n_subjects))
    return np.sort(order[n_validation:]), np.sort(order[:n_validation])


def member_subjects(n_train_subjects: int, members: int, fraction: float,
                    key: jax.Array) -> np.ndarray:
    """Boolean ``(members, n_train_subjects)``: which training users each member sees.

    Each member gets ``round(fraction * n_train_subjects)`` users (at least one). Subsets are
    distinct while there are enough combinations (with 7 users and 5 per member there are
    21), so no two members are trained on the same users.
    """
    size = min(n_train_subjects, max(1, round(fraction * n_train_subjects)))
    n_distinct = math.comb(n_train_subjects, size)
    if n_distinct <= 10_000:
        combos = list(itertools.combinations(range(n_train_subjects), size))
        pick = np.asarray(jax.random.permutation(key, len(combos)))
        chosen = [combos[i] for i in np.resize(pick, members)]
    else:  # huge cohorts: independent random subsets, distinct with high probability
        keys = jax.random.split(key, members)
        chosen = [np.asarray(jax.random.permutation(k, n_train_subjects))[:size] for k in keys]
    mask = np.zeros((members, n_train_subjects), dtype=bool)
    for m, subset in enumerate(chosen):
        mask[m, list(subset)] = True
    return mask


def member_sample_mask(sample_subject: np.ndarray, train_subjects: np.ndarray,
                       subject_mask: np.ndarray) -> np.ndarray:
    """Boolean ``(members, n)``: member m may train on sample i.

    Args:
        sample_subject: ``(n,)`` subject index of each sample.
        train_subjects: ``(S,)`` subject indices that ``subject_mask``'s columns refer to.
        subject_mask: ``(members, S)`` from :func:`member_subjects`.
    """
    column = {int(s): c for c, s in enumerate(train_subjects)}
    missing = set(np.unique(sample_subject).tolist()) - set(column)
    if missing:
        raise ValueError(f"samples of subjects {sorted(missing)} are not training subjects")
    cols = np.array([column[int(s)] for s in sample_subject], dtype=np.int64)
    return subject_mask[:, cols]
