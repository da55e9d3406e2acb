"""The terrain mixture against a float64 numpy reference of itself, and its reductions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from propagate_fixtures import np_cpm_outputs, np_fem_features, random_params, random_window

from jexo.models.normalization import RangeScaler
from jexo.names import FEATURES
from jexo.propagate.command import Command, as_command_arrays
from jexo.propagate.step import StepConfig, feature_members, step
from jexo.propagate.terrain import (
    STAIR_THRESHOLD_M,
    TERRAINS,
    command_belief,
    member_belief,
    moments,
    sample_components,
)
from jexo.propagate.unscented import UnscentedConfig

HEIGHTS = [FEATURES.index("step_height_l"), FEATURES.index("step_height_r")]
N = 64
# members=4: seed 1, window 0 votes level, up, level, level; seed 0 up, up, down, down.
SPLIT = (random_params(1, members=4), random_window(0))
TWO_WAY = (random_params(0, members=4), random_window(0))
MC = StepConfig(n_samples=N, impl="reference", lookahead_s=0.0)
SIGMA = StepConfig(mode="sigma", impl="reference", lookahead_s=0.0)
GAUSSIAN = {"propagation": "gaussian"}


def np_belief(members, scale):
    """float64: per terrain the members' share and mean, the pooled within-terrain std."""
    members = np.asarray(members, np.float64)
    height = members[:, HEIGHTS].mean(axis=1)
    vote = np.where(height > STAIR_THRESHOLD_M, 2, np.where(height < -STAIR_THRESHOLD_M, 0, 1))
    weights = np.array([np.mean(vote == k) for k in range(len(TERRAINS))])
    means = np.array([members[vote == k].mean(0) if np.any(vote == k) else members.mean(0)
                      for k in range(len(TERRAINS))])
    within = np.sqrt(np.mean((members - means[vote]) ** 2, axis=0))
    return weights, means, np.tile(within * np.asarray(scale, np.float64), (3, 1))


def np_mixture_mc(params, weights, means, sigmas, eps):
    """float64 Monte-Carlo: sample i in the component its stratum (i + 1/2) / N falls in."""
    n = len(eps)
    cum = np.cumsum(weights)
    component = [min(int(np.searchsorted(cum, (i + 0.5) / n)), 2) for i in range(n)]
    out = np_cpm_outputs(params, means[component] + sigmas[component] * eps)  # (M, 8, N)
    return out.mean(axis=(0, 2)), out.std(axis=(0, 2))


def np_mixture_sigma(params, weights, means, sigmas):
    """float64 cubature per component (2n axis points at +-sqrt(n) sigma), pooled."""
    comp_mean, comp_var = [], []
    for mu, sigma in zip(means, sigmas, strict=True):
        offsets = np.diag(np.sqrt(12.0) * sigma)
        points = np.concatenate([mu + offsets, mu - offsets])
        out = np_cpm_outputs(params, points)  # (M, 8, 24): equal weights 1 / 24
        m = out.mean(axis=2)
        comp_mean.append(m.mean(0))
        comp_var.append(out.var(axis=2).mean(0) + m.var(0))
    comp_mean, comp_var = np.array(comp_mean), np.array(comp_var)
    mean = weights @ comp_mean
    var = weights @ (comp_var + (comp_mean - mean) ** 2)
    return mean, np.sqrt(var)


def test_member_belief_matches_numpy():
    params, window = SPLIT
    members = np_fem_features(params, window)
    scale = np.linspace(0.8, 1.6, 12)
    belief = member_belief(jnp.asarray(members, jnp.float32), jnp.asarray(scale, jnp.float32))
    weights, means, sigmas = np_belief(members, scale)
    np.testing.assert_allclose(belief.weights, [0.0, 0.75, 0.25])
    np.testing.assert_allclose(weights, belief.weights)
    np.testing.assert_allclose(belief.means, means, atol=2e-6)
    np.testing.assert_allclose(belief.sigmas, sigmas, atol=2e-6)
    mean, std = moments(belief)
    # The mixture's mean is the members' mean; its variance holds the terrains' gap.
    np.testing.assert_allclose(mean, members.mean(0), atol=2e-6)
    gap = weights @ (means - members.mean(0)) ** 2
    np.testing.assert_allclose(std, np.sqrt(sigmas[0] ** 2 + gap), atol=2e-6)


@pytest.mark.parametrize("case", [SPLIT, TWO_WAY], ids=["level_and_up", "up_and_down"])
def test_step_matches_numpy_mixture_monte_carlo(case):
    params, window = case
    key = jax.random.key(4)
    got = step(params, window, as_command_arrays(None), key, config=MC)
    weights, means, sigmas = np_belief(np_fem_features(params, window), np.ones(12))
    eps = np.asarray(jax.random.normal(key, (N, 12)), np.float64)  # the step's own draws
    mean, std = np_mixture_mc(params, weights, means, sigmas, eps)
    np.testing.assert_allclose(got.theta_d, mean[:4], atol=3e-5)
    np.testing.assert_allclose(got.dtheta_d, mean[4:], atol=3e-5)
    want_k = params.k_s * np.clip(1.0 - std[:4] / params.sigma_max[:4], 0.0, 1.0)
    np.testing.assert_allclose(got.K, want_k, rtol=1e-4, atol=1e-3)


@pytest.mark.parametrize("case", [SPLIT, TWO_WAY], ids=["level_and_up", "up_and_down"])
def test_step_matches_numpy_mixture_sigma_points(case):
    params, window = case
    got = step(params, window, as_command_arrays(None), jax.random.key(0), config=SIGMA)
    weights, means, sigmas = np_belief(np_fem_features(params, window), np.ones(12))
    mean, _ = np_mixture_sigma(params, weights, means, sigmas)
    np.testing.assert_allclose(got.theta_d, mean[:4], atol=3e-5)
    np.testing.assert_allclose(got.dtheta_d, mean[4:], atol=3e-5)


def level_params(seed=2):
    """Random params whose members all land within 1 cm of level (step height's scaler)."""
    params = random_params(seed, members=4)
    center = np.asarray(params.feature_scale.center).copy()
    half = np.asarray(params.feature_scale.half_range).copy()
    center[HEIGHTS], half[HEIGHTS] = 0.0, 0.01
    return params._replace(feature_scale=RangeScaler(jnp.asarray(center), jnp.asarray(half)))


@pytest.mark.parametrize("mode", ["mc", "sigma"])
@pytest.mark.parametrize("command", [None, Command({"step_length_l": 0.3,
                                                     "step_clearance_r": 0.1},
                                                    phase_advance=5.0)])
def test_an_ensemble_agreeing_on_the_terrain_is_todays_step(mode, command):
    params = level_params()
    window = random_window(1)
    members = np.asarray(feature_members(params, window, MC))
    assert np.all(np.abs(members[:, HEIGHTS]) < 0.011)
    cfg = StepConfig(mode=mode, n_samples=N, impl="reference")  # with the look-ahead
    key = jax.random.key(7)
    cmd = as_command_arrays(command)
    terrain = step(params, window, cmd, key, config=cfg)
    today = step(params, window, cmd, key, config=StepConfig(
        mode=mode, n_samples=N, impl="reference", **GAUSSIAN))
    for got, want in zip(terrain, today, strict=True):
        if mode == "mc":  # the same draws of the same normal: bit for bit
            np.testing.assert_array_equal(got, want)
        else:  # the same points, pooled by another (equal-weight) path
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)


def test_a_step_height_override_keeps_its_terrain_only():
    params, window = SPLIT
    belief = member_belief(jnp.asarray(np_fem_features(params, window), jnp.float32),
                           jnp.ones(12))
    up = command_belief(belief, as_command_arrays(Command({"step_height_l": 0.15,
                                                           "step_height_r": 0.15})))
    np.testing.assert_array_equal(up.weights, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(up.means[2, HEIGHTS], [0.15, 0.15])
    level = command_belief(belief, as_command_arrays(Command({"step_height_l": 0.0})))
    np.testing.assert_array_equal(level.weights, [0.0, 1.0, 0.0])
    np.testing.assert_allclose(moments(level)[0][HEIGHTS[1]], belief.means[1, HEIGHTS[1]])
    other = command_belief(belief, as_command_arrays(Command({"step_length_l": 0.3})))
    np.testing.assert_array_equal(other.weights, belief.weights)
    np.testing.assert_allclose(other.means[:, FEATURES.index("step_length_l")], 0.3)


def test_samples_follow_the_weights_to_within_one():
    for weights in ([0.0, 0.75, 0.25], [0.5, 0.0, 0.5], [1 / 6, 2 / 3, 1 / 6], [0, 1, 0]):
        index = np.asarray(sample_components(jnp.asarray(weights, jnp.float32), 32))
        counts = np.bincount(index, minlength=3)
        assert np.all(np.abs(counts - 32 * np.asarray(weights)) <= 1), (weights, counts)
        assert np.all(counts[np.asarray(weights) == 0] == 0)


@pytest.mark.parametrize("mode", ["mc", "sigma"])
def test_more_uncertainty_still_gives_softer_impedance(mode):
    """Members twice as far from their terrain's mean: wider outputs, lower K and D."""
    params, window = SPLIT
    params = params._replace(sigma_max=jnp.full(8, 50.0))  # K, D inside their range
    members = np_fem_features(params, window)
    belief = member_belief(jnp.asarray(members, jnp.float32), jnp.ones(12))
    cfg = StepConfig(mode=mode, n_samples=N, impl="reference", lookahead_s=0.0,
                     unscented=UnscentedConfig())
    from jexo.propagate.step import reference_from_belief

    narrow = reference_from_belief(params, belief, jax.random.key(1), config=cfg)
    wide = reference_from_belief(params, belief._replace(sigmas=2.0 * belief.sigmas),
                                 jax.random.key(1), config=cfg)
    assert np.all(np.asarray(wide.K) <= np.asarray(narrow.K))
    assert np.all(np.asarray(wide.D) <= np.asarray(narrow.D))
    assert np.sum(np.asarray(wide.K)) < np.sum(np.asarray(narrow.K))
