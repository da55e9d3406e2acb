"""The controller step: one pure, jittable function from a window to impedance references.

    window (30, 15) physical --normalise--> FEM ensemble (M x 12 nets) --> (M, 12)
      --denormalise, fit a normal over members--> mu_f, sigma_f (12,) physical
      --therapist command (overrides, phase advance)--> mu_f, sigma_f
      --Monte-Carlo N samples (or sigma points) through all M x 8 CPMs in one call-->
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
from jax import Array

from jexo.errors import ConfigError
from jexo.models import fused
from jexo.models.artefact import ControllerParams
from jexo.models.cpm import DEFAULT_CPM_CONFIG, CPMConfig
from jexo.models.fem import DEFAULT_FEM_CONFIG, FEMConfig
from jexo.propagate.command import CommandArrays, apply_command
from jexo.propagate.gaussian import fit_normal
from jexo.propagate.impedance import impedance_gains
from jexo.propagate.montecarlo import propagate_monte_carlo
from jexo.propagate.unscented import UnscentedConfig, propagate_unscented

MODES = ("mc", "sigma")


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
        fem, cpm: head configs; only their speed knobs (e.g. ``fem.unroll``) are read,
            every shape comes from the params.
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

    def __post_init__(self):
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
    fem_apply, _ = fused.ensemble_fns(config.impl)  # every impl takes either FEM design
    normalised = fem_apply(params.fem, params.channel_norm.normalize(window), config.fem)
    mu_f, sigma_f = fit_normal(params.feature_scale.denormalize(normalised), axis=0)
    return mu_f, sigma_f * params.feature_sigma_scale


def cpm_ensemble_physical(params: ControllerParams, features: Array,
                          config: StepConfig = DEFAULT_STEP_CONFIG) -> Array:
    """All CPM nets on physical features (N, 12) -> physical outputs (M, 8, N)."""
    _, cpm_apply = fused.ensemble_fns(config.impl)
    normalised = cpm_apply(params.cpm, params.feature_scale.normalize(features), config.cpm)
    scale = params.output_scale
    return normalised * scale.half_range[:, None] + scale.center[:, None]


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
    mu_f, sigma_f = apply_command(*feature_gaussian(params, window, config), command)
    return reference_from_features(params, mu_f, sigma_f, key, config=config)


def reference_from_features(params: ControllerParams, mu_f: Array, sigma_f: Array, key: Array,
                            *, config: StepConfig = DEFAULT_STEP_CONFIG) -> Reference:
    """The second half of :func:`step`: the (commanded) feature Gaussian -> CPM ensemble
    (Monte-Carlo or sigma points) -> references, K and D."""
    ensemble = partial(cpm_ensemble_physical, params, config=config)
    if config.mode == "mc":
        mean, std = propagate_monte_carlo(ensemble, mu_f, sigma_f, key, config.n_samples)
    else:
        mean, std = propagate_unscented(ensemble, mu_f, sigma_f, config.unscented)
    joints = params.k_s.shape[-1]
    k, d = impedance_gains(std[:joints], std[joints:], params.sigma_max, params.k_s,
                           params.d_s)
    return Reference(mu_f, sigma_f, mean[:joints], mean[joints:], k, d)


def jit_step(config: StepConfig = DEFAULT_STEP_CONFIG):
    """``step`` jitted for one static config: ``(params, window, command, key) -> Reference``."""
    return jax.jit(partial(step, config=config))


def batched_step(config: StepConfig = DEFAULT_STEP_CONFIG):
    """``step`` vmapped over windows (B, 30, 15), commands (leading B) and keys (B,), jitted."""
    return jax.jit(jax.vmap(partial(step, config=config), in_axes=(None, 0, 0, 0)))
