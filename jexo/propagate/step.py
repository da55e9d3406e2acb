"""The controller step: one pure, jittable function from a window to impedance references.

    window (30, 15) physical --normalise--> FEM ensemble (M x 12 nets) --> (M, 12)
      --denormalise, fit a normal over members--> mu_f, sigma_f (12,) physical
        (``propagation="terrain"``, default: a mixture with one normal per terrain the
        members vote for, :mod:`jexo.propagate.terrain`; one normal when they agree)
      --look ahead: each leg's phase advanced to the time the reference will be applied
        (``lookahead_s`` x the phase rate 100 v / l of the FEM's own step features)-->
      --therapist command (overrides, phase advance)--> mu_f, sigma_f
      --Monte-Carlo N samples (or sigma points) of the belief through all M x 8 CPMs in
        one call-->
      outputs (M, 8, N) physical --pooled normal fit--> mean, std (8,)
      --> theta_d, dtheta_d = mean; K, D from std / sigma_max (paper Sec. II-D)

``step`` has no Python side effects; it jits with ``config`` static and vmaps over windows,
commands, keys (and params). The paper does not give N; the default N = 256 is the size
the performance goals use (MC std error of a mean: sigma / 16 per member-pooled output).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jexo.data.events import EventConfig
from jexo.errors import ConfigError
from jexo.models import fused
from jexo.models.artefact import ControllerParams
from jexo.models.cpm import DEFAULT_CPM_CONFIG, CPMConfig
from jexo.models.fem import DEFAULT_FEM_CONFIG, FEMConfig
from jexo.names import FEATURES, SAMPLE_RATE_HZ, SENSOR_RATE_HZ, SIDES
from jexo.propagate.command import CommandArrays, rotate_phase
from jexo.propagate.gaussian import fit_normal
from jexo.propagate.impedance import impedance_gains
from jexo.propagate.terrain import (
    FeatureBelief,
    command_belief,
    member_belief,
    moments,
    propagate_belief_monte_carlo,
    propagate_belief_unscented,
    single,
)
from jexo.propagate.unscented import UnscentedConfig

MODES = ("mc", "sigma")
PROPAGATIONS = ("terrain", "gaussian")


def hold_delay_s(sample_period_s: float, step_period_s: float, latency_s: float = 0.0) -> float:
    """Mean age of a reference while it is applied: the newest sample's mean age (half a
    sample period: it was taken uniformly within the last one), the compute latency, and
    half the step period (the reference is held until the next step)."""
    return 0.5 * sample_period_s + latency_s + 0.5 * step_period_s


# The X2 loop's timing: 100 Hz window samples (mean age half a period), a step every 7 of
# the 333 Hz sensor samples (held 21 ms: mean age half of it), ~2 ms compute.
STEP_EVERY_SAMPLES = 7
DEFAULT_LOOKAHEAD_S = hold_delay_s(1.0 / SAMPLE_RATE_HZ, STEP_EVERY_SAMPLES / SENSOR_RATE_HZ,
                                   0.002)
MAX_LOOKAHEAD_S = 0.5
# The stride time from the features (l / v) is trusted within the pipeline's stride range.
STRIDE_TIME_RANGE_S = (EventConfig.min_stride_s, EventConfig.max_stride_s)


class Reference(NamedTuple):
    """What one controller step gives the impedance law (all physical units)."""

    mu_f: Array  # (12,) feature means after the therapist command (m, m/s, cos/sin)
    sigma_f: Array  # (12,) feature stds over the FEM ensemble
    theta_d: Array  # (4,) joint angle references [rad], JOINTS order
    dtheta_d: Array  # (4,) joint velocity references [rad/s]
    K: Array  # (4,) stiffness [Nm/rad], in [0, K_S]
    D: Array  # (4,) damping [Nm s/rad], in [0, D_S]


@dataclass(frozen=True)
class StepConfig:
    """Static configuration of :func:`step` (hashable: it is a ``jit`` static argument).

    Attributes:
        mode: ``"mc"`` (the paper's Monte-Carlo, default) or ``"sigma"`` (sigma points).
        n_samples: Monte-Carlo sample count N (ignored in ``"sigma"`` mode).
        unscented: sigma-point parameters (``"sigma"`` mode).
        propagation: what is sampled: ``"terrain"`` (default) the members' terrain mixture
            (:mod:`jexo.propagate.terrain`: stairs a discrete alternative to level ground,
            the same normal as the paper's when all members vote for one terrain), or
            ``"gaussian"`` the paper's one normal over all members.
        fem, cpm: head configs; only their speed knobs (e.g. ``fem.unroll``) are read,
            every shape comes from the params.
        lookahead_s: how far after the window's last sample the reference is applied, on
            average [s]: the newest sample's age, the step's latency and half the interval
            it is held for (:data:`DEFAULT_LOOKAHEAD_S`: the X2's 100 Hz window, a step every
            7 sensor samples, 2 ms compute). The step advances each leg's phase by this
            times the leg's phase rate, so the reference is for the moment it acts rather
            than for the window's end. 0 gives the paper's reference (at the window's end).
        impl: how the ensembles are evaluated (:data:`jexo.models.fused.IMPLS`):
            ``"reference"`` (plain ``vmap(vmap(head))``), ``"xla"`` (fused GEMMs, any
            backend), ``"kernel"`` (C++ CPU kernels through the XLA FFI) or ``"auto"``
            (kernel on CPU when it builds, else xla). All agree to float32 tolerance.
    """

    mode: str = "mc"
    n_samples: int = 256
    unscented: UnscentedConfig = field(default_factory=UnscentedConfig)
    fem: FEMConfig = DEFAULT_FEM_CONFIG
    cpm: CPMConfig = DEFAULT_CPM_CONFIG
    impl: str = "auto"
    lookahead_s: float = DEFAULT_LOOKAHEAD_S
    propagation: str = "terrain"

    def __post_init__(self):
        if self.propagation not in PROPAGATIONS:
            raise ConfigError(f"propagation must be one of {PROPAGATIONS}, got "
                              f"{self.propagation!r}")
        if not 0.0 <= float(self.lookahead_s) <= MAX_LOOKAHEAD_S:
            raise ConfigError(f"lookahead_s must lie in [0, {MAX_LOOKAHEAD_S}] s, got "
                              f"{self.lookahead_s}")
        if self.impl not in fused.IMPLS:
            raise ConfigError(f"ensemble impl must be one of {fused.IMPLS}, got {self.impl!r}")
        if self.mode not in MODES:
            raise ConfigError(f"step mode must be one of {MODES}, got {self.mode!r}")
        if int(self.n_samples) < 2:
            raise ConfigError(f"n_samples must be >= 2, got {self.n_samples}")


DEFAULT_STEP_CONFIG = StepConfig()


def feature_gaussian(params: ControllerParams, window: Array,
                     config: StepConfig = DEFAULT_STEP_CONFIG) -> tuple[Array, Array]:
    """The FEM ensemble's feature Gaussian (mu_f, sigma_f) (12,) for a physical window.

    sigma_f is the members' spread times the artefact's calibrated ``feature_sigma_scale``
    (beyond the paper: six members alone under-state the error; ones leave it as is).
    """
    mu_f, sigma_f = fit_normal(feature_members(params, window, config), axis=0)
    return mu_f, sigma_f * params.feature_sigma_scale


def feature_members(params: ControllerParams, window: Array,
                    config: StepConfig = DEFAULT_STEP_CONFIG) -> Array:
    """Every FEM member's physical features (M, 12) for a physical window (30, 15)."""
    fem_apply, _ = fused.ensemble_fns(config.impl)  # every impl takes either FEM design
    normalised = fem_apply(params.fem, params.channel_norm.normalize(window), config.fem)
    return params.feature_scale.denormalize(normalised)


def feature_belief(params: ControllerParams, window: Array,
                   config: StepConfig = DEFAULT_STEP_CONFIG) -> FeatureBelief:
    """What the FEM ensemble believes of the features: ``config.propagation``'s mixture."""
    if config.propagation == "gaussian":
        return single(*feature_gaussian(params, window, config))
    return member_belief(feature_members(params, window, config), params.feature_sigma_scale)


def cpm_ensemble_physical(params: ControllerParams, features: Array,
                          config: StepConfig = DEFAULT_STEP_CONFIG) -> Array:
    """All CPM nets on physical features (N, 12) -> physical outputs (M, 8, N)."""
    _, cpm_apply = fused.ensemble_fns(config.impl)
    normalised = cpm_apply(params.cpm, params.feature_scale.normalize(features), config.cpm)
    scale = params.output_scale
    return normalised * scale.half_range[:, None] + scale.center[:, None]


def phase_rate_pct_s(mu_f: Array) -> Array:
    """Each leg's gait-phase rate [% of the cycle / s] (2,) from its step features: the
    stride time is the step length over the step velocity (the paper's v = l / T)."""
    length = mu_f[jnp.asarray([FEATURES.index(f"step_length_{s}") for s in SIDES])]
    velocity = mu_f[jnp.asarray([FEATURES.index(f"step_velocity_{s}") for s in SIDES])]
    stride = jnp.abs(length) / jnp.maximum(jnp.abs(velocity), 1e-3)
    return 100.0 / jnp.clip(stride, *STRIDE_TIME_RANGE_S)


def look_ahead(mu_f: Array, sigma_f: Array, seconds: float) -> tuple[Array, Array]:
    """The feature Gaussian ``seconds`` later: each leg's phase advanced at its rate."""
    if not seconds:
        return mu_f, sigma_f
    return rotate_phase(mu_f, sigma_f, seconds * phase_rate_pct_s(mu_f))


def command_belief_ahead(belief: FeatureBelief, command: CommandArrays,
                         config: StepConfig = DEFAULT_STEP_CONFIG) -> FeatureBelief:
    """Each component looked ahead (``config.lookahead_s``, at its own phase rate), then
    the command (:func:`jexo.propagate.terrain.command_belief`)."""
    means, sigmas = jax.vmap(look_ahead, in_axes=(0, 0, None))(belief.means, belief.sigmas,
                                                               config.lookahead_s)
    return command_belief(belief._replace(means=means, sigmas=sigmas), command)


def commanded_belief(params: ControllerParams, window: Array, command: CommandArrays,
                     config: StepConfig = DEFAULT_STEP_CONFIG) -> tuple[FeatureBelief, Array]:
    """The first half of :func:`step`: the FEM's belief, looked ahead, then commanded; and
    the FEM's own feature means (12,) before both."""
    belief = feature_belief(params, window, config)
    return command_belief_ahead(belief, command, config), moments(belief)[0]


def step(params: ControllerParams, window: Array, command: CommandArrays, key: Array, *,
         config: StepConfig = DEFAULT_STEP_CONFIG) -> Reference:
    """One controller step: a raw physical window (30, 15) -> :class:`Reference`.

    Args:
        params: the controller's arrays (an artefact's ``ControllerParams``).
        window: (30, 15) last 300 ms of robot state at 100 Hz, :data:`jexo.CHANNELS` order,
            physical units (normalised inside).
        command: the therapist's command as arrays (``Command(...).arrays()``).
        key: PRNG key for the Monte-Carlo samples (unused in ``"sigma"`` mode).
        config: static step configuration.
    """
    belief, _ = commanded_belief(params, window, command, config)
    return reference_from_belief(params, belief, key, config=config)


def reference_from_features(params: ControllerParams, mu_f: Array, sigma_f: Array, key: Array,
                            *, config: StepConfig = DEFAULT_STEP_CONFIG) -> Reference:
    """The second half of :func:`step` for one feature normal: -> CPM ensemble (Monte-Carlo
    or sigma points) -> references, K and D."""
    return reference_from_belief(params, single(mu_f, sigma_f), key, config=config)


def reference_from_belief(params: ControllerParams, belief: FeatureBelief, key: Array, *,
                          config: StepConfig = DEFAULT_STEP_CONFIG) -> Reference:
    """The second half of :func:`step`: the (commanded) feature belief -> CPM ensemble
    (Monte-Carlo or sigma points) -> references, K and D; ``mu_f``, ``sigma_f`` of the
    reference are the belief's moments."""
    ensemble = partial(cpm_ensemble_physical, params, config=config)
    if config.mode == "mc":
        mean, std = propagate_belief_monte_carlo(ensemble, belief, key, config.n_samples)
    else:
        mean, std = propagate_belief_unscented(ensemble, belief, config.unscented)
    joints = params.k_s.shape[-1]
    k, d = impedance_gains(std[:joints], std[joints:], params.sigma_max, params.k_s,
                           params.d_s)
    mu_f, sigma_f = moments(belief)
    return Reference(mu_f, sigma_f, mean[:joints], mean[joints:], k, d)


def jit_step(config: StepConfig = DEFAULT_STEP_CONFIG):
    """``step`` jitted for one static config: ``(params, window, command, key) -> Reference``."""
    return jax.jit(partial(step, config=config))


def batched_step(config: StepConfig = DEFAULT_STEP_CONFIG):
    """``step`` vmapped over windows (B, 30, 15), commands (leading B) and keys (B,), jitted."""
    return jax.jit(jax.vmap(partial(step, config=config), in_axes=(None, 0, 0, 0)))
