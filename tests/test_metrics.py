"""Metrics against hand-computed values and plain numpy/python references."""

from __future__ import annotations

import math

import numpy as np
import pytest

from jexo.evaluate import metrics


def test_mae_per_column_by_hand():
    pred = np.array([[0.0, 1.0], [2.0, 3.0]])
    true = np.array([[1.0, 1.0], [0.0, 0.0]])
    np.testing.assert_allclose(metrics.mean_absolute_error(pred, true), [1.5, 1.5])


@pytest.mark.parametrize("pred_pct, true_pct, expected", [
    (99.0, 1.0, 2.0),  # across the heel strike: circular, not 98
    (10.0, 35.0, 25.0),
    (0.0, 50.0, 50.0),
    (70.0, 60.0, 10.0),
])
def test_phase_error_is_circular(pred_pct, true_pct, expected):
    to_xy = lambda p: (math.cos(2 * math.pi * p / 100), math.sin(2 * math.pi * p / 100))  # noqa: E731
    (pc, ps), (tc, ts) = to_xy(pred_pct), to_xy(true_pct)
    got = metrics.phase_error_percent(np.array([pc]), np.array([ps]), np.array([tc]),
                                      np.array([ts]))
    np.testing.assert_allclose(got, [expected], atol=1e-9)
    np.testing.assert_allclose(metrics.phase_percent(np.array([tc]), np.array([ts])),
                               [true_pct], atol=1e-9)


def test_phase_error_ignores_the_vector_length():
    got = metrics.phase_error_percent(np.array([0.3]), np.array([0.0]), np.array([1.0]),
                                      np.array([0.0]))
    assert got[0] == 0.0


def test_r2_against_plain_python():
    rng = np.random.default_rng(0)
    true = rng.normal(size=(50, 3))
    pred = true + rng.normal(scale=[0.1, 0.5, 2.0], size=(50, 3))
    for k in range(3):
        t, p = true[:, k].tolist(), pred[:, k].tolist()
        mean = sum(t) / len(t)
        ss_res = sum((a - b) ** 2 for a, b in zip(t, p, strict=True))
        ss_tot = sum((a - mean) ** 2 for a in t)
        assert metrics.r2_score(pred, true)[k] == pytest.approx(1 - ss_res / ss_tot, rel=1e-12)
    np.testing.assert_allclose(metrics.r2_score(true, true), 1.0)
    # predicting the mean gives 0
    np.testing.assert_allclose(metrics.r2_score(np.broadcast_to(true.mean(0), true.shape), true),
                               0.0, atol=1e-12)


def test_coverage_and_nll_by_hand():
    mu = np.zeros((4, 1))
    sigma = np.ones((4, 1))
    true = np.array([[0.5], [1.5], [-2.5], [1.0]])
    np.testing.assert_allclose(metrics.coverage(mu, sigma, true, 1.0), [0.5])  # 0.5 and 1.0
    np.testing.assert_allclose(metrics.coverage(mu, sigma, true, 2.0), [0.75])
    expected = np.mean([0.5 * math.log(2 * math.pi) + 0.5 * z * z for z in (0.5, 1.5, 2.5, 1)])
    np.testing.assert_allclose(metrics.gaussian_nll(mu, sigma, true), [expected], rtol=1e-12)
    two = metrics.gaussian_nll(mu, 2 * sigma, true)[0]
    assert two == pytest.approx(np.mean([0.5 * math.log(2 * math.pi) + math.log(2)
                                         + 0.5 * (z / 2) ** 2 for z in (0.5, 1.5, 2.5, 1)]))


def test_calibrated_gaussian_gives_nominal_coverage():
    rng = np.random.default_rng(1)
    mu = rng.normal(size=(200_000, 2))
    sigma = rng.uniform(0.5, 2.0, size=mu.shape)
    true = mu + sigma * rng.normal(size=mu.shape)
    cal = metrics.calibration(mu, sigma, true)
    assert cal["coverage_1sigma"] == pytest.approx(0.6827, abs=0.005)
    assert cal["coverage_2sigma"] == pytest.approx(0.9545, abs=0.003)
    # NLL of a calibrated normal: 0.5 log(2 pi e) + E[log sigma]
    assert cal["nll"] == pytest.approx(0.5 * math.log(2 * math.pi * math.e)
                                       + np.mean(np.log(sigma)), abs=0.01)
    overconfident = metrics.calibration(mu, sigma / 3, true)
    assert overconfident["coverage_2sigma"] < 0.6 and overconfident["nll"] > cal["nll"]


def test_sigma_scale_fit_recovers_the_true_spread_of_overconfident_predictions():
    from jexo.train.calibration import fit_sigma_scale

    rng = np.random.default_rng(2)
    n, true_scale = 100_000, np.array([0.5, 1.0, 2.5])  # under-, well-, over-confident
    mu = rng.normal(size=(n, 3))
    sigma = rng.uniform(0.2, 3.0, size=mu.shape)
    true = mu + true_scale * sigma * rng.normal(size=mu.shape)
    scale = fit_sigma_scale(mu, sigma, true)
    np.testing.assert_allclose(scale, true_scale, rtol=0.02)
    # After scaling, the 2-sigma interval holds what a normal's does (plain count).
    inside = np.abs(true - mu) <= 2.0 * scale * sigma
    np.testing.assert_allclose(inside.mean(axis=0), 0.9545, atol=0.002)
