"""Fit a normal distribution per feature / per output over ensemble members or samples.

The paper (Sec. II-D) "fits a normal" to the six members' FEM outputs and to the CPM outputs
of the Monte-Carlo samples. We use the maximum-likelihood fit (mean and the population
standard deviation, ``ddof=0``), as ``scipy.stats.norm.fit`` does; with pooled samples it
makes the total variance exactly "mean of the per-member variances + variance of the member
means" (the law of total variance), which the sigma-point mode reproduces.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array


def fit_normal(samples: Array, axis: int | tuple[int, ...] = 0) -> tuple[Array, Array]:
    """Maximum-likelihood normal fit along ``axis``: ``(mean, std)`` with ``ddof=0``."""
    mean = jnp.mean(samples, axis=axis)
    std = jnp.sqrt(jnp.var(samples, axis=axis))
    return mean, std


def combine_members(means: Array, variances: Array, axis: int = 0) -> tuple[Array, Array]:
    """Pool per-member Gaussians (equal weights) into one: ``(mean, std)``.

    Total variance = mean of the per-member variances + variance (``ddof=0``) of the member
    means, which equals the pooled-sample variance of an equal-size sample per member.
    """
    mean = jnp.mean(means, axis=axis)
    variance = jnp.mean(variances, axis=axis) + jnp.var(means, axis=axis)
    return mean, jnp.sqrt(variance)
