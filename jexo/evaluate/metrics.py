"""Error and calibration metrics, numpy in and out (evaluation runs on the host).

Conventions (used by :mod:`jexo.evaluate` and its JSON keys):
- MAE in the data's physical units (metres, m/s, radians).
- Gait-phase error in % of the gait cycle, circular: the angle between predicted and true
  (cos, sin) phase vectors, so 99 % vs 1 % is a 2 % error.
- R² = 1 - SS_res / SS_tot per column; "overall" is the mean of the per-column values
  (the columns have different units, so pooling them would weight rad/s over rad).
- Calibration of a Gaussian prediction N(mu, sigma^2): the fraction of true values inside
  mu ± k sigma (a calibrated normal gives 0.683 for k=1 and 0.954 for k=2) and the mean
  Gaussian negative log-likelihood. NLL depends on units; callers pass values in the
  models' normalised units so the average over columns is meaningful.
"""

from __future__ import annotations

import numpy as np

SIGMA_FLOOR = 1e-6  # keeps the NLL finite for a degenerate (all members agree) prediction


def mean_absolute_error(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Per-column MAE over the leading axis: ``(n, k) -> (k,)``."""
    return np.mean(np.abs(np.asarray(pred, np.float64) - np.asarray(true, np.float64)), axis=0)


def mean_error(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Per-column mean signed error (bias, ``pred - true``) over the leading axis."""
    return np.mean(np.asarray(pred, np.float64) - np.asarray(true, np.float64), axis=0)


def phase_percent(cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
    """Gait phase in [0, 100) from its polar form (cos 2 pi gp / 100, sin 2 pi gp / 100)."""
    return np.mod(np.degrees(np.arctan2(sin, cos)) / 3.6, 100.0)


def phase_error_percent(pred_cos: np.ndarray, pred_sin: np.ndarray, true_cos: np.ndarray,
                        true_sin: np.ndarray) -> np.ndarray:
    """Absolute circular phase error in % of the cycle, per sample (in [0, 50])."""
    pred = np.arctan2(pred_sin, pred_cos)
    true = np.arctan2(true_sin, true_cos)
    diff = np.angle(np.exp(1j * (pred - true)))  # wrapped to (-pi, pi]
    return np.abs(diff) * 100.0 / (2.0 * np.pi)


def r2_score(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Per-column coefficient of determination over the leading axis: ``(n, k) -> (k,)``."""
    pred = np.asarray(pred, np.float64)
    true = np.asarray(true, np.float64)
    ss_res = np.sum((true - pred) ** 2, axis=0)
    ss_tot = np.sum((true - true.mean(axis=0)) ** 2, axis=0)
    return 1.0 - ss_res / np.maximum(ss_tot, np.finfo(np.float64).tiny)


def coverage(mu: np.ndarray, sigma: np.ndarray, true: np.ndarray, k: float) -> np.ndarray:
    """Per-column fraction of samples with ``|true - mu| <= k * sigma``: ``(n, c) -> (c,)``."""
    return np.mean(np.abs(np.asarray(true) - np.asarray(mu)) <= k * np.asarray(sigma), axis=0)


def gaussian_nll(mu: np.ndarray, sigma: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Per-column mean negative log-likelihood of ``true`` under N(mu, sigma^2)."""
    sigma = np.maximum(np.asarray(sigma, np.float64), SIGMA_FLOOR)
    z = (np.asarray(true, np.float64) - np.asarray(mu, np.float64)) / sigma
    return np.mean(0.5 * np.log(2.0 * np.pi) + np.log(sigma) + 0.5 * z**2, axis=0)


def calibration(mu: np.ndarray, sigma: np.ndarray, true: np.ndarray) -> dict[str, float]:
    """Coverage of the 1- and 2-sigma intervals and NLL, averaged over columns."""
    return {
        "coverage_1sigma": float(np.mean(coverage(mu, sigma, true, 1.0))),
        "coverage_2sigma": float(np.mean(coverage(mu, sigma, true, 2.0))),
        "nll": float(np.mean(gaussian_nll(mu, sigma, true))),
    }
