"""Sigma scales that calibrate an ensemble's Gaussian on held-out data (beyond the paper).

Six members agree with each other more than with the truth, so the spread of the FEM
ensemble under-states its error (2-sigma coverage ~0.8 instead of 0.954). The fix is one
factor per column, fitted on the validation users: the scale ``s`` that makes the
``|true - mu| <= 2 s sigma`` interval hold the same share of samples as it would for a
normal (0.954). A quantile, unlike an RMS match, is not pulled up by the few strides whose
labels jump at terrain transitions.
"""

from __future__ import annotations

import math

import numpy as np

from jexo.evaluate.metrics import SIGMA_FLOOR

TWO_SIGMA = 2.0
TWO_SIGMA_COVERAGE = math.erf(TWO_SIGMA / math.sqrt(2.0))  # 0.9545 for a normal


def fit_sigma_scale(mu: np.ndarray, sigma: np.ndarray, true: np.ndarray,
                    k: float = TWO_SIGMA, target: float = TWO_SIGMA_COVERAGE) -> np.ndarray:
    """Per-column scale ``(c,)`` such that ``mu ± k * scale * sigma`` covers ``target``.

    Args:
        mu, sigma, true: ``(n, c)`` predicted means, predicted stds and true values.
        k: the interval half-width in sigmas.
        target: the share of samples the interval should hold.
    """
    z = np.abs(np.asarray(true, np.float64) - np.asarray(mu, np.float64)) / np.maximum(
        np.asarray(sigma, np.float64), SIGMA_FLOOR)
    scale = np.quantile(z, target, axis=0) / k
    return np.maximum(scale, SIGMA_FLOOR).astype(np.float32)
