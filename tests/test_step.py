"""The controller step against a float64 numpy forward pass of the same ensembles.

The numpy reference (tests/propagate_fixtures.py) is written from the parameter layout,
independently of the jax heads.
"""

from functools import cache, partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from propagate_fixtures import np_cpm_outputs, np_fem_features, random_params, random_window

from jexo.models import ArtefactMeta, CPMConfig, FEMConfig, save_artefact
from jexo.names import FEATURES
from jexo.propagate.command import PHASE_COS, PHASE_SIN, Command, neutral_command
from jexo.propagate.controller import Controller, load
from jexo.propagate.montecarlo import propagate_monte_carlo
from jexo.propagate.step import (
    DEFAULT_LOOKAHEAD_S,
    StepConfig,
    cpm_ensemble_physical,
    look_ahead,
)
from jexo.propagate.unscented import propagate_unscented

PARAMS = random_params(0)
WINDOW = random_window(0)
N_MC = 8192
N_REF = 40_000
MC = Controller.from_params(PARAMS, n_samples=N_MC)
SIGMA = Controller.from_params(PARAMS, mode="sigma")


@cache
def np_reference():
    """numpy's own Monte-Carlo of the CPM ensemble at WINDOW's Gaussian: (M, 8, N_REF)."""
    mu, sigma = np_gaussian(PARAMS, WINDOW)
    return np_cpm_outputs(PARAMS, np.random.default_rng(5).normal(mu, sigma, (N_REF, 12)))


def np_gaussian(params, window, lookahead_s=DEFAULT_LOOKAHEAD_S):
    features = np_fem_features(params, window)
    return np_look_ahead(features.mean(0), features.std(0), lookahead_s)


def np_look_ahead(mu, sigma, seconds):
    """float64: each leg's (cos, sin) rotated by 2 pi seconds / stride time, stride = l / v."""
    mu, sigma = mu.astype(np.float64).copy(), sigma.astype(np.float64).copy()
    for s in ("l", "r"):
        c, n = FEATURES.index(f"phase_cos_{s}"), FEATURES.index(f"phase_sin_{s}")
        stride = abs(mu[FEATURES.index(f"step_length_{s}")]) / max(
            abs(mu[FEATURES.index(f"step_velocity_{s}")]), 1e-3)
        angle = 2 * np.pi * seconds / np.clip(stride, 0.4, 6.0)
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        mu[[c, n]] = rot @ mu[[c, n]]
        sigma[[c, n]] = np.sqrt((rot**2) @ (sigma[[c, n]] ** 2))
    return mu, sigma


def test_look_ahead_advances_the_phase_at_the_features_rate():
    """l = 0.3 m, v = 0.1 m/s: a 3 s stride, so 0.3 s ahead is 10 % of the cycle."""
    mu = np.zeros(12, np.float32)
    for s in ("l", "r"):
        mu[FEATURES.index(f"step_length_{s}")] = 0.3
        mu[FEATURES.index(f"step_velocity_{s}")] = 0.1
    mu[FEATURES.index("phase_cos_l")], mu[FEATURES.index("phase_cos_r")] = 1.0, -1.0
    ahead, _ = look_ahead(jnp.asarray(mu), jnp.full(12, 0.1), 0.3)
    for s, start in (("l", 0.0), ("r", 50.0)):
        c, n = FEATURES.index(f"phase_cos_{s}"), FEATURES.index(f"phase_sin_{s}")
        phase = np.degrees(np.arctan2(ahead[n], ahead[c])) / 3.6 % 100
        assert phase == pytest.approx(start + 10.0, abs=1e-3)
    np.testing.assert_array_equal(look_ahead(jnp.asarray(mu), jnp.ones(12), 0.0)[0], mu)


def np_cubature(params, mu, sigma):
    """Independent float64 cubature rule: 2n points mu +- sqrt(n) sigma_j, weights 1/(2n)."""
    n = mu.size
    points = np.concatenate([mu + np.sqrt(n) * np.diag(sigma), mu - np.sqrt(n) * np.diag(sigma)])
    y = np_cpm_outputs(params, points)  # (M, 8, 2n)
    means, variances = y.mean(-1), y.var(-1)
    return means.mean(0), np.sqrt(variances.mean(0) + means.var(0))


def np_gains(params, std):
    p = jax.tree_util.tree_map(np.asarray, params)
    ratio = np.clip(1 - std / p.sigma_max, 0, 1)
    return p.k_s * ratio[:4], p.d_s * ratio[4:]


def test_feature_gaussian_matches_numpy():
    ref = MC.step(WINDOW, None, jax.random.key(0))
    mu, sigma = np_gaussian(PARAMS, WINDOW)
    np.testing.assert_allclose(ref.mu_f, mu, atol=2e-5)
    np.testing.assert_allclose(ref.sigma_f, sigma, atol=2e-5)


def test_feature_sigma_scale_widens_only_the_feature_std():
    scale = np.linspace(0.5, 3.0, 12).astype(np.float32)
    scaled = Controller.from_params(PARAMS._replace(feature_sigma_scale=scale), n_samples=64)
    ref = scaled.step(WINDOW, None, jax.random.key(0))
    mu, sigma = np_gaussian(PARAMS, WINDOW, lookahead_s=0.0)
    mu, sigma = np_look_ahead(mu, scale * sigma, DEFAULT_LOOKAHEAD_S)  # scaled, then ahead
    np.testing.assert_allclose(ref.mu_f, mu, atol=2e-5)
    np.testing.assert_allclose(ref.sigma_f, sigma, atol=5e-5)


def test_monte_carlo_step_matches_numpy_within_mc_error():
    ref = MC.step(WINDOW, None, jax.random.key(1))
    y = np_reference()  # numpy's own Monte-Carlo, 5x larger, from numpy's generator
    want_mean, want_std = y.mean(axis=(0, 2)), y.std(axis=(0, 2))
    # Standard errors of the jax estimate (N samples shared by all members).
    se_mean = y.mean(0).std(-1) / np.sqrt(N_MC)
    spread = ((y - want_mean[None, :, None]) ** 2).mean(0)  # per-sample variance contribution
    se_std = spread.std(-1) / np.sqrt(N_MC) / (2 * want_std)
    got = np.concatenate([ref.theta_d, ref.dtheta_d])
    assert np.all(np.abs(got - want_mean) < 5 * se_mean * np.sqrt(1 + N_MC / N_REF))
    # The K, D formula inverted gives back the std where it is not clipped.
    k, d = np_gains(PARAMS, want_std)
    tolerance = 5 * se_std * np.sqrt(1 + N_MC / N_REF) / np.asarray(PARAMS.sigma_max)
    np.testing.assert_array_less(np.abs(np.asarray(ref.K) - k), tolerance[:4] * 80 + 1e-4)
    np.testing.assert_array_less(np.abs(np.asarray(ref.D) - d), tolerance[4:] * 8 + 1e-4)
    assert np.any((k > 0) & (k < np.asarray(PARAMS.k_s)))  # the test sees unclipped gains


def test_sigma_point_step_matches_numpy_cubature():
    ref = SIGMA.step(WINDOW)
    mean, std = np_cubature(PARAMS, *np_gaussian(PARAMS, WINDOW))
    np.testing.assert_allclose(np.concatenate([ref.theta_d, ref.dtheta_d]), mean, atol=1e-4)
    k, d = np_gains(PARAMS, std)
    np.testing.assert_allclose(ref.K, k, atol=2e-3)
    np.testing.assert_allclose(ref.D, d, atol=2e-4)


@pytest.mark.parametrize("spread, beats_n", [(0.05, 256), (0.15, 32)])
def test_sigma_point_accuracy_vs_monte_carlo(spread, beats_n):
    """jexo's sigma points (25 CPM points) beat jexo's Monte-Carlo with N samples, both
    against an independent float64 numpy Monte-Carlo of 4 x 10^4 samples, at feature stds
    of ``spread`` x the features' half range (0.15: about a trained FEM's error, the
    paper's ~3 cm over a ~+-20 cm range). RMS errors over the 8 outputs in units of the
    reference std; jexo's Monte-Carlo over 200 independent keys."""
    mu, _ = np_gaussian(PARAMS, WINDOW)
    sigma = spread * np.asarray(PARAMS.feature_scale.half_range)
    y = np_cpm_outputs(PARAMS, np.random.default_rng(7).normal(mu, sigma, (N_REF, 12)))
    want_mean, want_std = y.mean(axis=(0, 2)), y.std(axis=(0, 2))
    ensemble = partial(cpm_ensemble_physical, PARAMS, config=StepConfig(impl="reference"))
    mu32, sigma32 = jnp.asarray(mu, jnp.float32), jnp.asarray(sigma, jnp.float32)
    mean, std = (np.asarray(a, np.float64) for a in propagate_unscented(ensemble, mu32, sigma32))
    keys = jax.random.split(jax.random.key(11), 200)
    mc_mean, mc_std = (np.asarray(a, np.float64) for a in jax.jit(jax.vmap(
        lambda k: propagate_monte_carlo(ensemble, mu32, sigma32, k, beats_n)))(keys))

    def rms(error):
        return np.sqrt(np.mean(error**2))

    sigma_error = rms((mean - want_mean) / want_std), rms(std / want_std - 1)
    mc_error = rms((mc_mean - want_mean) / want_std), rms(mc_std / want_std - 1)
    assert sigma_error[0] < mc_error[0] and sigma_error[1] < mc_error[1], (sigma_error, mc_error)
    # jexo's Monte-Carlo itself is unbiased against the reference: its mean over the 200
    # keys lies within 5 standard errors (a broken sampler, e.g. sigma ignored, fails).
    se = mc_mean.std(0) / np.sqrt(len(keys))
    assert np.all(np.abs(mc_mean.mean(0) - want_mean) < 5 * se + 1e-4 * want_std)


def test_override_and_phase_advance_through_step():
    neutral = SIGMA.step(WINDOW)
    command = Command({"step_length_l": 0.34, "step_height_r": -0.17}, phase_advance=25.0)
    ref = SIGMA.step(WINDOW, command)
    assert float(ref.mu_f[FEATURES.index("step_length_l")]) == np.float32(0.34)
    assert float(ref.mu_f[FEATURES.index("step_height_r")]) == np.float32(-0.17)
    for c, s in zip(PHASE_COS, PHASE_SIN, strict=True):
        np.testing.assert_allclose([ref.mu_f[c], ref.mu_f[s]],
                                   [-neutral.mu_f[s], neutral.mu_f[c]], atol=1e-6)
    assert not np.allclose(ref.theta_d, neutral.theta_d)  # the command reaches the CPMs


def test_gains_in_range_for_any_uncertainty():
    windows = [random_window(s) * 3 for s in range(3)]
    for sigma_max in (1e-3, 0.3, 1e3):
        params = PARAMS._replace(sigma_max=jnp.full(8, sigma_max, jnp.float32))
        for window in windows:
            ref = SIGMA._step(params, window, neutral_command(), jax.random.key(0))
            assert np.all((ref.K >= 0) & (ref.K <= params.k_s))
            assert np.all((ref.D >= 0) & (ref.D <= params.d_s))
            if sigma_max == 1e-3:
                assert np.all(ref.K == 0) and np.all(ref.D == 0)
            if sigma_max == 1e3:
                assert np.all(ref.K > 0.99 * params.k_s)


def test_same_key_same_result_and_batch_equals_singles():
    controller = MC
    keys = jax.random.split(jax.random.key(2), 3)
    windows = np.stack([random_window(s) for s in range(3)])
    commands = [None, Command({"step_clearance_l": 0.12}), Command(phase_advance=5.0)]
    batch = controller.step_batch(windows, commands, keys)
    for b in range(3):
        single = controller.step(windows[b], commands[b], keys[b])
        again = controller.step(windows[b], commands[b], keys[b])
        for got, want, repeat in zip(batch, single, again, strict=True):
            np.testing.assert_array_equal(want, repeat)
            np.testing.assert_allclose(got[b], want, rtol=1e-5, atol=1e-5)
    other = controller.step(windows[0], None, jax.random.key(99))
    assert not np.array_equal(other.theta_d, batch.theta_d[0])
    defaults = controller.step_batch(windows[:2])  # no commands, the fixed default key
    np.testing.assert_allclose(defaults.K[1], controller.step(windows[1]).K, rtol=1e-5)


def test_paper_counts_and_artefact_round_trip(tmp_path):
    """6 members x 12 features, 6 x 8 outputs; saved, loaded with jexo's load, same result."""
    fem_cfg, cpm_cfg = FEMConfig(hidden=4, dense=4), CPMConfig(widths=(8, 8, 8, 8))
    params = random_params(1, fem_cfg, cpm_cfg, members=6)
    save_artefact(tmp_path, params, ArtefactMeta(fem=fem_cfg, cpm=cpm_cfg, members=6))
    controller = load(tmp_path, mode="sigma", propagation="gaussian")  # the paper's normal
    assert controller.meta.members == 6
    ref = controller.step(WINDOW)
    assert [np.shape(x) for x in ref] == [(12,), (12,), (4,), (4,), (4,), (4,)]
    mu, sigma = np_gaussian(params, WINDOW)
    np.testing.assert_allclose(ref.mu_f, mu, atol=2e-5)
    mean, _ = np_cubature(params, mu, sigma)
    np.testing.assert_allclose(np.concatenate([ref.theta_d, ref.dtheta_d]), mean, atol=1e-4)


def test_unknown_controller_option_is_refused():
    with pytest.raises(Exception, match="unknown controller option"):
        Controller.from_params(PARAMS, n_sample=5)
