"""Deterministic sigma-point (unscented) propagation: an alternative to Monte-Carlo.

Beyond the paper. The feature Gaussian is diagonal, so its 2n + 1 sigma points (n = 12)
lie on the axes: mu and mu +- sqrt(n + lambda) sigma_j e_j, with the scaled unscented
transform's weights (Julier & Uhlmann 2004; Wan & van der Merwe 2000):

    lambda = alpha^2 (n + kappa) - n
    Wm_0 = lambda / (n + lambda),  Wc_0 = Wm_0 + 1 - alpha^2 + beta,  W_i = 1 / (2 (n + lambda))

Each member's CPM outputs at the sigma points give that member's mean and variance; members
are pooled with the law of total variance (mean of the per-member variances + variance of
the member means), which is exactly what the Monte-Carlo pooled fit estimates as N -> inf,
so the two modes estimate the same quantity.

Default alpha = 1, beta = 0, kappa = 0: lambda = 0, the centre weight is 0 and the 2n axis
points at +- sqrt(n) sigma carry 1 / (2n) each: the spherical-radial cubature rule
(Arasaratnam & Haykin 2009), all weights positive. ``kappa = 3 - n`` (the classic choice,
a per-axis 3-point Gauss-Hermite rule) puts weight 1 - n/3 = -3 on the centre point; measured
with ``scripts/sigma_point_accuracy.py`` it is 5-10x less accurate on the CPM ensemble, so it
is not the default. A negative variance estimate (possible with a negative centre weight) is
clamped at 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
from jax import Array

from jexo.propagate.gaussian import combine_members
from jexo.propagate.montecarlo import EnsembleFn


@dataclass(frozen=True)
class UnscentedConfig:
    """Scaled unscented transform parameters (defaults: the cubature rule)."""

    alpha: float = 1.0
    beta: float = 0.0
    kappa: float = 0.0

    def weights(self, n: int) -> tuple[float, float, float, float]:
        """(spread, Wm_0, Wc_0, W_i) for an n-dimensional Gaussian."""
        scale = self.alpha**2 * (n + self.kappa)  # n + lambda
        if scale <= 0:
            raise ValueError(f"UnscentedConfig gives n + lambda = {scale} <= 0 for n = {n}")
        lam = scale - n
        wm0 = lam / scale
        return scale**0.5, wm0, wm0 + 1.0 - self.alpha**2 + self.beta, 0.5 / scale


DEFAULT_UNSCENTED = UnscentedConfig()


def sigma_points(mu_f: Array, sigma_f: Array, config: UnscentedConfig) -> Array:
    """The 2n + 1 sigma points (2n + 1, n) of a diagonal Gaussian: mu, then +axis, -axis."""
    spread = config.weights(mu_f.shape[-1])[0]
    offsets = jnp.diag(spread * sigma_f)
    return jnp.concatenate([mu_f[None], mu_f + offsets, mu_f - offsets], axis=0)


def propagate_unscented(ensemble: EnsembleFn, mu_f: Array, sigma_f: Array,
                        config: UnscentedConfig = DEFAULT_UNSCENTED) -> tuple[Array, Array]:
    """Mean and std (8,) of the ensemble's outputs under feature uncertainty, by sigma points.

    Args:
        ensemble: all CPM nets, physical features (P, 12) -> physical outputs (M, 8, P).
        mu_f, sigma_f: (12,) feature mean and std, physical units.
        config: unscented transform parameters.
    """
    n = mu_f.shape[-1]
    _, wm0, wc0, wi = config.weights(n)
    wm = jnp.full(2 * n + 1, wi, mu_f.dtype).at[0].set(wm0)
    wc = jnp.full(2 * n + 1, wi, mu_f.dtype).at[0].set(wc0)
    outputs = ensemble(sigma_points(mu_f, sigma_f, config))  # (M, 8, 2n + 1)
    means = outputs @ wm  # (M, 8)
    variances = jnp.maximum((outputs - means[..., None]) ** 2 @ wc, 0.0)
    return combine_members(means, variances, axis=0)
