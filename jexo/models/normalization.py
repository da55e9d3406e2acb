"""Input and output normalisation, as small pytrees stored in the artefact.

- Channels (FEM input, 15): ``(x - mean) / std``, fit on the training subjects only.
- Features (12) and outputs (8): ``(y - center) / half_range`` maps the training range into
  (-1, 1), the range of the heads' tanh; a margin keeps the training data strictly inside
  (tanh never reaches +-1). Phase cos/sin are fixed: center 0, half range 1.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

FIXED_UNIT_PREFIX = "phase_"  # features already on the unit circle: center 0, half range 1
STD_FLOOR = 1e-6  # a constant channel is divided by this instead of 0


class ChannelNormalizer(NamedTuple):
    """Per-channel standardisation of FEM inputs; ``mean``, ``std`` are (C,) physical units."""

    mean: jax.Array
    std: jax.Array

    def normalize(self, x: jax.Array) -> jax.Array:
        """Physical (..., C) -> standardised (..., C)."""
        return (x - self.mean) / self.std

    def denormalize(self, z: jax.Array) -> jax.Array:
        """Standardised (..., C) -> physical (..., C)."""
        return z * self.std + self.mean


class RangeScaler(NamedTuple):
    """Affine map of physical values (K,) to [-1, 1]: ``(y - center) / half_range``."""

    center: jax.Array
    half_range: jax.Array

    def normalize(self, y: jax.Array) -> jax.Array:
        """Physical (..., K) -> normalised (..., K)."""
        return (y - self.center) / self.half_range

    def denormalize(self, z: jax.Array) -> jax.Array:
        """Normalised (..., K) -> physical (..., K)."""
        return z * self.half_range + self.center

    def denormalize_std(self, sigma: jax.Array) -> jax.Array:
        """A standard deviation in normalised units -> physical units."""
        return sigma * self.half_range


def fit_channel_normalizer(samples: np.ndarray) -> ChannelNormalizer:
    """Mean and std per channel of training samples (..., C), NaN ignored.

    Pass the training subjects' data only, so validation users stay unseen.
    """
    flat = np.asarray(samples, np.float64).reshape(-1, np.shape(samples)[-1])
    mean = np.nanmean(flat, axis=0)
    std = np.maximum(np.nanstd(flat, axis=0), STD_FLOOR)
    return ChannelNormalizer(jnp.asarray(mean, jnp.float32), jnp.asarray(std, jnp.float32))


def fit_range_scaler(
    values: np.ndarray, names: Sequence[str], *, margin: float = 0.1
) -> RangeScaler:
    """Center and half range per column of training values (n, K), NaN ignored.

    ``margin`` widens the half range by that fraction, so the training data lands inside
    ``[-1 / (1 + margin), 1 / (1 + margin)]``, strictly within the tanh's reach. Columns named
    ``phase_*`` get center 0, half range 1.
    """
    values = np.asarray(values, np.float64)
    if values.ndim != 2 or values.shape[1] != len(names):
        raise ValueError(f"values must be (n, {len(names)}) for names {tuple(names)}, "
                         f"got shape {values.shape}")
    lo, hi = np.nanmin(values, axis=0), np.nanmax(values, axis=0)
    center = (hi + lo) / 2
    half = np.maximum((hi - lo) / 2 * (1 + margin), STD_FLOOR)
    fixed = np.array([n.startswith(FIXED_UNIT_PREFIX) for n in names])
    center = np.where(fixed, 0.0, center)
    half = np.where(fixed, 1.0, half)
    return RangeScaler(jnp.asarray(center, jnp.float32), jnp.asarray(half, jnp.float32))


def identity_channel_normalizer(channels: int) -> ChannelNormalizer:
    """Mean 0, std 1: for random-weight controllers in tests and benchmarks."""
    return ChannelNormalizer(jnp.zeros((channels,)), jnp.ones((channels,)))


def identity_range_scaler(size: int) -> RangeScaler:
    """Center 0, half range 1: for random-weight controllers in tests and benchmarks."""
    return RangeScaler(jnp.zeros((size,)), jnp.ones((size,)))
