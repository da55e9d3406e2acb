"""Terrain as a discrete latent of the feature belief: a mixture over the members' terrains.

The FEM ensemble's members each predict 12 features; the paper fits one normal over them
and samples it. Step height is then a Gaussian, and on level ground its tail reaches the
heights of stairs: a sample 6 cm up asks the CPMs for a stair-like stride, blended into the
level reference. Stairs are a discrete alternative, not a neighbour of level walking. Here
each member votes for a terrain from its two step heights (down a stair, level or a ramp,
up a stair: :func:`terrain_of`), and the belief is a mixture with one component per
terrain: weight = the share of members voting for it, mean = their mean, and a std shared
by the components (the members' spread about their own terrain's mean, pooled, times the
artefact's calibrated ``feature_sigma_scale``). When every member votes for one terrain the
mixture is that one component, exactly the paper's normal (:func:`member_belief`).

A therapist's step-height override is conditioning: the belief keeps only the terrain of
the commanded height (its members' mean, or the whole ensemble's if none voted for it),
so a commanded stair is never blended with level strides nor the reverse. The other
overrides and the phase advance act on every component alike
(:func:`jexo.propagate.command.apply_command`).

Propagation samples what the mixture says. Monte-Carlo: sample i (of N) belongs to the
component whose cumulative weight first reaches (i + 1/2) / N (stratified: the components
get their share of the samples to within one), with the paper's standard-normal draws
``mu_k + sigma_k eps_i``. Sigma points: each component's cubature points, pooled over
components with the law of total variance. Both pool the CPM members as before, so K and D
still fall as the spread grows (more uncertainty, softer impedance), and a mixture whose
components disagree is wider than any one of them.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jexo.names import FEATURES, SIDES
from jexo.propagate.command import CommandArrays, apply_command
from jexo.propagate.gaussian import combine_members, fit_normal
from jexo.propagate.montecarlo import EnsembleFn
from jexo.propagate.unscented import UnscentedConfig, propagate_unscented, sigma_points

TERRAINS = ("stairs_down", "level", "stairs_up")
LEVEL = TERRAINS.index("level")
# Half the lowest riser the data hold (12 cm): a stair step rises at least that, a ramp's
# (<= 10 deg over a <= 0.35 m step) and level ground's rise less.
STAIR_THRESHOLD_M = 0.06
HEIGHTS = tuple(FEATURES.index(f"step_height_{s}") for s in SIDES)


class FeatureBelief(NamedTuple):
    """A mixture of diagonal normals over the 12 physical features, one per terrain."""

    weights: Array  # (K,) summing to 1
    means: Array  # (K, 12)
    sigmas: Array  # (K, 12)


def single(mu_f: Array, sigma_f: Array) -> FeatureBelief:
    """The paper's one normal as a belief of one component."""
    return FeatureBelief(jnp.ones((1,), mu_f.dtype), mu_f[None], sigma_f[None])


def terrain_of(heights: Array) -> Array:
    """Terrain index (:data:`TERRAINS`) of step heights (..., 2) (left, right) [m]: their
    mean against +-:data:`STAIR_THRESHOLD_M`."""
    mean = jnp.mean(heights, axis=-1)
    return jnp.where(mean > STAIR_THRESHOLD_M, 2, jnp.where(mean < -STAIR_THRESHOLD_M, 0, 1))


def member_belief(members: Array, sigma_scale: Array) -> FeatureBelief:
    """The terrain mixture of the members' physical features (M, 12) (module docstring).

    If all members vote for one terrain, that component is exactly ``fit_normal`` over the
    members (std times ``sigma_scale``) and the others have weight 0.
    """
    n_members = members.shape[0]
    votes = jax.nn.one_hot(terrain_of(members[:, jnp.asarray(HEIGHTS)]), len(TERRAINS),
                           dtype=members.dtype)  # (M, K)
    counts = votes.sum(axis=0)
    weights = counts / n_members
    mean, std = fit_normal(members, axis=0)
    own = (votes.T @ members) / jnp.maximum(counts, 1.0)[:, None]
    means = jnp.where(counts[:, None] > 0, own, mean)
    spread = votes @ means  # each member's own terrain mean (M, 12)
    pooled = jnp.sqrt(jnp.mean((members - spread) ** 2, axis=0))
    agree = jnp.max(counts) == n_members
    means = jnp.where(agree, mean, means)
    sigma = jnp.where(agree, std, pooled) * sigma_scale
    return FeatureBelief(weights, means, jnp.broadcast_to(sigma, means.shape))


def moments(belief: FeatureBelief) -> tuple[Array, Array]:
    """The mixture's mean and std (12,) (law of total variance); a one-component belief's
    own normal exactly."""
    if belief.weights.shape[0] == 1:
        return belief.means[0], belief.sigmas[0]
    w = belief.weights[:, None]
    mean = jnp.sum(w * belief.means, axis=0)
    var = jnp.sum(w * (belief.sigmas**2 + (belief.means - mean) ** 2), axis=0)
    top = jnp.argmax(belief.weights)
    only = belief.weights[top] == 1.0
    return (jnp.where(only, belief.means[top], mean),
            jnp.where(only, belief.sigmas[top], jnp.sqrt(var)))


def command_belief(belief: FeatureBelief, command: CommandArrays) -> FeatureBelief:
    """The therapist's command on every component; a step-height override keeps only the
    commanded height's terrain (module docstring)."""
    means, sigmas = jax.vmap(apply_command, in_axes=(0, 0, None))(belief.means, belief.sigmas,
                                                                  command)
    if belief.weights.shape[0] == 1:
        return FeatureBelief(belief.weights, means, sigmas)
    heights = jnp.asarray(HEIGHTS)
    told = command.mask[heights]
    commanded = jnp.sum(jnp.where(told, command.values[heights], 0.0)) / jnp.maximum(
        jnp.sum(told), 1)
    terrain = terrain_of(jnp.stack([commanded, commanded]))
    weights = jnp.where(jnp.any(told), jax.nn.one_hot(terrain, len(TERRAINS),
                                                      dtype=belief.weights.dtype),
                        belief.weights)
    return FeatureBelief(weights, means, sigmas)


def sample_components(weights: Array, n_samples: int) -> Array:
    """Component index (N,) of each sample: stratified by the weights (module docstring)."""
    u = (jnp.arange(n_samples, dtype=weights.dtype) + 0.5) / n_samples
    index = jnp.searchsorted(jnp.cumsum(weights), u, side="left")
    return jnp.minimum(index, weights.shape[0] - 1)


def sample_belief(belief: FeatureBelief, key: Array, n_samples: int) -> Array:
    """``n_samples`` feature vectors (N, 12) from the mixture, the paper's draws for one
    component (``jexo.propagate.montecarlo.sample_features``)."""
    eps = jax.random.normal(key, (n_samples, belief.means.shape[-1]), belief.means.dtype)
    if belief.weights.shape[0] == 1:
        return belief.means[0] + belief.sigmas[0] * eps
    component = sample_components(belief.weights, n_samples)
    return belief.means[component] + belief.sigmas[component] * eps


def propagate_belief_monte_carlo(ensemble: EnsembleFn, belief: FeatureBelief, key: Array,
                                 n_samples: int) -> tuple[Array, Array]:
    """Mean and std (8,) of the CPM ensemble's outputs over the mixture, by sampling."""
    return fit_normal(ensemble(sample_belief(belief, key, n_samples)), axis=(0, 2))


def propagate_belief_unscented(ensemble: EnsembleFn, belief: FeatureBelief,
                               config: UnscentedConfig) -> tuple[Array, Array]:
    """Mean and std (8,) over the mixture by each component's sigma points (one ensemble
    call for all), pooled over members, then over components by their weights."""
    n_components, n = belief.means.shape
    if n_components == 1:
        return propagate_unscented(ensemble, belief.means[0], belief.sigmas[0], config)
    _, wm0, wc0, wi = config.weights(n)
    wm = jnp.full(2 * n + 1, wi, belief.means.dtype).at[0].set(wm0)
    wc = jnp.full(2 * n + 1, wi, belief.means.dtype).at[0].set(wc0)
    points = jax.vmap(sigma_points, in_axes=(0, 0, None))(belief.means, belief.sigmas, config)
    outputs = ensemble(points.reshape(-1, n))  # (M, 8, K (2n + 1))
    outputs = outputs.reshape(*outputs.shape[:2], n_components, 2 * n + 1)
    member_means = outputs @ wm  # (M, 8, K)
    member_vars = jnp.maximum((outputs - member_means[..., None]) ** 2 @ wc, 0.0)
    means, stds = jax.vmap(combine_members, in_axes=(2, 2, None), out_axes=0)(
        member_means, member_vars, 0)  # (K, 8)
    w = belief.weights[:, None]
    mean = jnp.sum(w * means, axis=0)
    std = jnp.sqrt(jnp.sum(w * (stds**2 + (means - mean) ** 2), axis=0))
    top = jnp.argmax(belief.weights)
    only = belief.weights[top] == 1.0
    return jnp.where(only, means[top], mean), jnp.where(only, stds[top], std)
