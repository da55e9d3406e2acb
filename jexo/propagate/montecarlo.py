"""Monte-Carlo propagation of the feature Gaussian through the CPM ensemble (paper Sec. II-D).

The paper samples N feature vectors from N(mu_f, sigma_f^2), pushes the batch through all
CPMs and fits a normal per output. Here the batch goes through all members x outputs
(6 x 8 nets) in ONE call, and the fit pools every member's N predictions: the pooled mean and
(ddof=0) variance, i.e. mean of the per-member variances + variance of the member means.
All members see the same N samples (common random numbers: the spread between members is
then the models' disagreement, not sampling noise).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
from jax import Array

from jexo.propagate.gaussian import fit_normal

# features (N, 12) physical -> outputs (members, 8, N) physical
EnsembleFn = Callable[[Array], Array]


def sample_features(mu_f: Array, sigma_f: Array, key: Array, n_samples: int) -> Array:
    """``n_samples`` feature vectors (N, 12) drawn from the diagonal N(mu_f, sigma_f^2)."""
    eps = jax.random.normal(key, (n_samples, mu_f.shape[-1]), mu_f.dtype)
    return mu_f + sigma_f * eps


def propagate_monte_carlo(ensemble: EnsembleFn, mu_f: Array, sigma_f: Array, key: Array,
                          n_samples: int) -> tuple[Array, Array]:
    """Mean and std (8,) of the ensemble's outputs under feature uncertainty, by sampling.

    Args:
        ensemble: all CPM nets, physical features (N, 12) -> physical outputs (M, 8, N).
        mu_f, sigma_f: (12,) feature mean and std, physical units.
        key: PRNG key for the samples (same key, same result).
        n_samples: N, static.
    """
    outputs = ensemble(sample_features(mu_f, sigma_f, key, n_samples))  # (M, 8, N)
    return fit_normal(outputs, axis=(0, 2))
