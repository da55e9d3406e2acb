"""Gaussian fit, therapist command, impedance law, MC and sigma-point propagation.

References: numpy (float64) formulas, rotations by hand, analytic moments of linear and
quadratic functions of a Gaussian.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jexo.errors import ConfigError
from jexo.names import FEATURES
from jexo.propagate.command import (
    PHASE_COS,
    PHASE_SIN,
    Command,
    CommandArrays,
    apply_command,
    neutral_command,
    stack_commands,
)
from jexo.propagate.gaussian import combine_members, fit_normal
from jexo.propagate.impedance import SafetyLimits, impedance_gains, impedance_torque
from jexo.propagate.montecarlo import propagate_monte_carlo
from jexo.propagate.unscented import UnscentedConfig, propagate_unscented

RNG = np.random.default_rng(0)
MU = jnp.asarray(RNG.normal(0, 0.3, 12), jnp.float32)
SIGMA = jnp.asarray(RNG.uniform(0.01, 0.2, 12), jnp.float32)


def test_fit_normal_and_pooling_match_numpy():
    samples = RNG.normal(1.0, 2.0, (6, 8, 50))
    mean, std = fit_normal(jnp.asarray(samples), axis=(0, 2))
    np.testing.assert_allclose(mean, samples.mean(axis=(0, 2)), rtol=1e-5)
    np.testing.assert_allclose(std, samples.std(axis=(0, 2)), rtol=1e-5)
    # Pooling per-member Gaussians = the pooled-sample fit (law of total variance).
    pooled_mean, pooled_std = combine_members(jnp.asarray(samples.mean(-1)),
                                              jnp.asarray(samples.var(-1)))
    np.testing.assert_allclose(pooled_mean, samples.mean(axis=(0, 2)), rtol=1e-5)
    np.testing.assert_allclose(pooled_std, samples.std(axis=(0, 2)), rtol=1e-5)


@pytest.mark.parametrize("jit", [False, True])
def test_override_sets_mean_exactly_and_keeps_sigma(jit):
    command = Command({"step_length_l": 0.34, "step_velocity_r": 0.19}).arrays()
    fn = jax.jit(apply_command) if jit else apply_command
    mu, sigma = fn(MU, SIGMA, command)
    assert float(mu[FEATURES.index("step_length_l")]) == np.float32(0.34)
    assert float(mu[FEATURES.index("step_velocity_r")]) == np.float32(0.19)
    others = [i for i, f in enumerate(FEATURES) if f not in ("step_length_l", "step_velocity_r")]
    np.testing.assert_array_equal(np.asarray(mu)[others], np.asarray(MU)[others])
    np.testing.assert_array_equal(sigma, SIGMA)


def test_phase_advance_of_25_percent_rotates_by_90_degrees():
    mu, sigma = apply_command(MU, SIGMA, Command(phase_advance=25.0).arrays())
    for c, s in zip(PHASE_COS, PHASE_SIN, strict=True):
        # (cos a, sin a) -> (cos(a + 90 deg), sin(a + 90 deg)) = (-sin a, cos a)
        np.testing.assert_allclose([mu[c], mu[s]], [-MU[s], MU[c]], atol=1e-6)
        np.testing.assert_allclose([sigma[c], sigma[s]], [SIGMA[s], SIGMA[c]], atol=1e-6)


@pytest.mark.parametrize("delta", [-7.5, 2.0, 60.0, 130.0])
def test_phase_advance_is_a_rotation_of_the_phase(delta):
    phase = 37.0  # % of the cycle
    base = Command({"phase_l": phase, "phase_r": phase}).arrays()
    mu, _ = apply_command(MU, SIGMA, base._replace(phase_advance=jnp.float32(delta)))
    angle = 2 * math.pi * (phase + delta) / 100
    for c, s in zip(PHASE_COS, PHASE_SIN, strict=True):
        np.testing.assert_allclose([mu[c], mu[s]], [math.cos(angle), math.sin(angle)], atol=1e-6)
        assert abs(float(mu[c] ** 2 + mu[s] ** 2) - 1.0) < 1e-6  # never leaves the circle


def test_commands_vmap_equals_loop():
    commands = [None, Command({"step_height_l": 0.17}, 10.0), Command(phase_advance=-3.0)]
    batched = jax.vmap(apply_command, in_axes=(None, None, 0))(MU, SIGMA,
                                                                 stack_commands(commands))
    for b, command in enumerate(commands):
        arrays = neutral_command() if command is None else command.arrays()
        single = apply_command(MU, SIGMA, arrays)
        for got, want in zip(batched, single, strict=True):
            np.testing.assert_allclose(got[b], want, atol=1e-7)
    assert len(jax.tree_util.tree_leaves(stack_commands(commands))) == 3
    assert isinstance(stack_commands(commands), CommandArrays)


@pytest.mark.parametrize("overrides, phase_advance, message", [
    ({"step_lenght_l": 0.3}, 0.0, "unknown feature 'step_lenght_l'"),
    ({"step_length_l": float("nan")}, 0.0, "finite"),
    ({"phase_cos_l": 1.0}, 0.0, "set phase_l"),
    ({"step_length_l": 34.0}, 0.0, "plausible range"),
    ({"phase_r": 120.0}, 0.0, "[0, 100]"),
    ({}, float("inf"), "phase_advance"),
])
def test_command_validation_names_the_problem(overrides, phase_advance, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        Command(overrides, phase_advance)


def test_gains_stay_in_range_and_follow_the_formula():
    sigma_max = jnp.asarray(RNG.uniform(0.1, 1.0, 8), jnp.float32)
    k_s, d_s = jnp.asarray([80.0, 80, 60, 60]), jnp.asarray([8.0, 8, 6, 6])
    sigmas = jnp.asarray(RNG.uniform(0.0, 2.0, (200, 8)), jnp.float32).at[0].set(0.0)
    k, d = jax.vmap(lambda s: impedance_gains(s[:4], s[4:], sigma_max, k_s, d_s))(sigmas)
    assert jnp.all((k >= 0) & (k <= k_s)) and jnp.all((d >= 0) & (d <= d_s))
    ratio = np.clip(1 - np.asarray(sigmas) / np.asarray(sigma_max), 0, 1)
    np.testing.assert_allclose(k, ratio[:, :4] * np.asarray(k_s), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(d, ratio[:, 4:] * np.asarray(d_s), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(k[0], k_s)  # no uncertainty: full stiffness


def test_impedance_law_with_safety_limits():
    theta, theta_d = jnp.asarray([0.1, 0.5, -0.2, 2.0]), jnp.zeros(4)
    dtheta, dtheta_d = jnp.asarray([1.0, 0.0, 5.0, 0.0]), jnp.zeros(4)
    k, d = jnp.full(4, 80.0), jnp.full(4, 8.0)
    tau = impedance_torque(theta, dtheta, theta_d, dtheta_d, k, d, SafetyLimits())
    # 8 + 8 = 16 Nm; 40 Nm; |dtheta| = 5 > 4.5 rad/s -> 0; 160 Nm clipped to 100.
    np.testing.assert_allclose(tau, [16.0, 40.0, 0.0, 100.0], rtol=1e-6)


def _quadratic_ensemble(a, c, b):
    """Member m, output o: y = b + sum_j a[m,o,j] f_j + c[m,o,j] f_j^2 (features (P, 12))."""
    def ensemble(features):
        return (b[..., None] + jnp.einsum("moj,pj->mop", a, features)
                + jnp.einsum("moj,pj->mop", c, features**2))
    return ensemble


def _quadratic_moments(a, c, b, mu, sigma):
    """Exact pooled mean and std of the ensemble above under N(mu, diag sigma^2)."""
    mu, var = np.asarray(mu, np.float64), np.asarray(sigma, np.float64) ** 2
    mean = b + a @ mu + c @ (mu**2 + var)  # (M, 8)
    member_var = ((a + 2 * c * mu) ** 2) @ var + (2 * c**2) @ (var**2)
    return mean.mean(0), np.sqrt(member_var.mean(0) + mean.var(0))


def test_monte_carlo_and_sigma_points_match_analytic_moments():
    a = RNG.normal(0, 1, (3, 8, 12))
    b = RNG.normal(0, 1, (3, 8))
    linear = _quadratic_ensemble(jnp.asarray(a), jnp.zeros((3, 8, 12)), jnp.asarray(b))
    want_mean, want_std = _quadratic_moments(a, np.zeros_like(a), b, MU, SIGMA)
    # Linear outputs: sigma points are exact.
    mean, std = propagate_unscented(linear, MU, SIGMA, UnscentedConfig())
    np.testing.assert_allclose(mean, want_mean, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(std, want_std, rtol=1e-5)
    # Quadratic outputs: the sigma-point mean is exact (degree-3 rule).
    c = RNG.normal(0, 1, (3, 8, 12))
    quadratic = _quadratic_ensemble(jnp.asarray(a), jnp.asarray(c), jnp.asarray(b))
    want_mean, want_std = _quadratic_moments(a, c, b, MU, SIGMA)
    mean, _ = propagate_unscented(quadratic, MU, SIGMA, UnscentedConfig())
    np.testing.assert_allclose(mean, want_mean, rtol=1e-5, atol=1e-5)
    # Monte-Carlo: within 5 standard errors at N = 20000 (analytic SE of the pooled mean).
    n = 20_000
    mean, std = jax.jit(propagate_monte_carlo, static_argnums=(0, 4))(
        quadratic, MU, SIGMA, jax.random.key(1), n)
    per_sample_std = np.sqrt(((np.mean(a, 0) + 2 * np.mean(c, 0) * np.asarray(MU)) ** 2)
                             @ np.asarray(SIGMA) ** 2)
    assert np.all(np.abs(np.asarray(mean) - want_mean) < 5 * per_sample_std / np.sqrt(n) + 1e-4)
    np.testing.assert_allclose(std, want_std, rtol=0.02)


def test_monte_carlo_same_key_same_result():
    a = jnp.asarray(RNG.normal(0, 1, (2, 8, 12)))
    ens = _quadratic_ensemble(a, a * 0.5, jnp.zeros((2, 8)))
    first = propagate_monte_carlo(ens, MU, SIGMA, jax.random.key(3), 64)
    again = propagate_monte_carlo(ens, MU, SIGMA, jax.random.key(3), 64)
    other = propagate_monte_carlo(ens, MU, SIGMA, jax.random.key(4), 64)
    np.testing.assert_array_equal(first[0], again[0])
    assert not np.array_equal(first[0], other[0])
