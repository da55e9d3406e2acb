"""The therapist's command: feature overrides and a gait-phase advance (paper Sec. II-D).

The paper's therapist may replace the mean mu_f of any feature (in an rqt GUI) and add a
delta to the gait phase to anticipate the user. Here a command is built with names and
physical units::

    Command(overrides={"step_length_l": 0.34, "step_clearance_r": 0.12}, phase_advance=2.0)

and travels into the jitted ``step`` as :class:`CommandArrays` (mask (12,), values (12,),
phase_advance ()), a pytree that jits and vmaps.

Phase overrides. The phase is the pair (cos, sin) of one angle, so overriding ``phase_cos_l``
alone could leave the unit circle; those names are refused. Set the phase itself instead with
``phase_l`` / ``phase_r`` in % of the gait cycle, in [0, 100]: it overrides both cos and sin.
The phase advance is applied after the overrides, as a rotation of each leg's (cos, sin) by
2 pi delta / 100, so the phase never leaves the circle and needs no clipping.

Only the mean changes: sigma_f stays what the FEM ensemble said (the paper replaces mu_f
only), except that the phase rotation rotates the diagonal of its covariance too.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

from jexo.errors import ConfigError
from jexo.names import FEATURE_UNITS, FEATURES, SIDES

N_FEATURES = len(FEATURES)
PHASE_COS = tuple(FEATURES.index(f"phase_cos_{s}") for s in SIDES)
PHASE_SIN = tuple(FEATURES.index(f"phase_sin_{s}") for s in SIDES)
PHASE_NAMES = tuple(f"phase_{s}" for s in SIDES)  # override names, % of the gait cycle

# Plausible ranges per feature kind, in the feature's unit: catches cm or cm/s given for m
# or m/s (a 34 m step) without limiting any real gait (stairs ~0.18 m, walking <= ~2 m/s).
PLAUSIBLE_RANGE = {
    "step_height": (-0.5, 0.5),
    "step_length": (-1.5, 1.5),
    "step_clearance": (-0.5, 0.6),
    "step_velocity": (-3.0, 3.0),
}


class CommandArrays(NamedTuple):
    """A command as arrays: the form ``step`` takes (a pytree; add a leading axis to batch)."""

    mask: Array  # (12,) bool: True where the therapist overrides mu_f
    values: Array  # (12,) float32: override values in physical units (ignored where ~mask)
    phase_advance: Array  # () float32: gait-phase advance delta, % of the cycle


def neutral_command() -> CommandArrays:
    """No overrides, no phase advance: the self-selected features drive the controller."""
    return CommandArrays(jnp.zeros(N_FEATURES, bool), jnp.zeros(N_FEATURES, jnp.float32),
                         jnp.zeros((), jnp.float32))


@dataclass(frozen=True)
class Command:
    """A therapist command with feature names and physical units (m, m/s, % of cycle).

    Args:
        overrides: feature name -> value replacing that feature's mean. Names from
            :data:`jexo.FEATURES` (except the phase cos/sin) or ``phase_l`` / ``phase_r``
            (% of the gait cycle, in [0, 100]).
        phase_advance: delta added to both legs' gait phase, % of the cycle.

    Raises:
        ConfigError: an unknown name, a phase cos/sin name, a NaN/inf value, or a value
            outside the plausible range of its feature (e.g. centimetres given as metres).
    """

    overrides: Mapping[str, float] = field(default_factory=dict)
    phase_advance: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "overrides", dict(self.overrides))
        for name, value in self.overrides.items():
            _check_override(name, value)
        if not _is_finite_number(self.phase_advance):
            raise ConfigError(f"phase_advance must be a finite number (% of the gait cycle), "
                              f"got {self.phase_advance!r}")

    def arrays(self) -> CommandArrays:
        """The array form that ``step`` takes."""
        mask = np.zeros(N_FEATURES, bool)
        values = np.zeros(N_FEATURES, np.float32)
        for name, value in self.overrides.items():
            if name in PHASE_NAMES:
                leg = PHASE_NAMES.index(name)
                angle = 2.0 * math.pi * float(value) / 100.0
                mask[[PHASE_COS[leg], PHASE_SIN[leg]]] = True
                values[PHASE_COS[leg]], values[PHASE_SIN[leg]] = math.cos(angle), math.sin(angle)
            else:
                mask[FEATURES.index(name)] = True
                values[FEATURES.index(name)] = float(value)
        return CommandArrays(jnp.asarray(mask), jnp.asarray(values),
                             jnp.asarray(self.phase_advance, jnp.float32))


def as_command_arrays(command: Command | CommandArrays | None) -> CommandArrays:
    """``None`` -> neutral, :class:`Command` -> its arrays, :class:`CommandArrays` as is."""
    if command is None:
        return neutral_command()
    if isinstance(command, Command):
        return command.arrays()
    if isinstance(command, CommandArrays):
        return command
    raise ConfigError(f"a command must be a jexo.Command, CommandArrays or None, "
                      f"got {type(command).__name__}")


def stack_commands(commands) -> CommandArrays:
    """A batch of commands (any of the forms above) as one CommandArrays with a leading axis."""
    arrays = [as_command_arrays(c) for c in commands]
    return CommandArrays(*(jnp.stack(leaves) for leaves in zip(*arrays, strict=True)))


def apply_command(mu_f: Array, sigma_f: Array, command: CommandArrays) -> tuple[Array, Array]:
    """Apply overrides, then rotate each leg's phase (cos, sin) by 2 pi delta / 100.

    Args:
        mu_f, sigma_f: (12,) feature mean and std, physical units.
        command: the command's arrays.

    Returns:
        (mu_f, sigma_f) after the command. Overridden means equal the override exactly
        (unless a phase advance then rotates them); sigma_f is kept, its phase pair's
        diagonal covariance rotated with the mean.
    """
    mu = jnp.where(command.mask, command.values.astype(mu_f.dtype), mu_f)
    delta = jnp.broadcast_to(command.phase_advance.astype(mu_f.dtype), (len(PHASE_COS),))
    return rotate_phase(mu, sigma_f, delta)


def rotate_phase(mu_f: Array, sigma_f: Array, delta_pct: Array) -> tuple[Array, Array]:
    """Rotate each leg's phase (cos, sin) by ``2 pi delta / 100`` (``delta_pct`` (2,), % of
    the cycle, legs in SIDES order), and the diagonal of its covariance with it."""
    angle = 2.0 * jnp.pi * delta_pct.astype(mu_f.dtype) / 100.0
    c, s = jnp.cos(angle), jnp.sin(angle)
    cos_i, sin_i = jnp.asarray(PHASE_COS), jnp.asarray(PHASE_SIN)
    pc, ps = mu_f[cos_i], mu_f[sin_i]
    mu = mu_f.at[cos_i].set(c * pc - s * ps).at[sin_i].set(s * pc + c * ps)
    vc, vs = sigma_f[cos_i] ** 2, sigma_f[sin_i] ** 2
    sigma = sigma_f.at[cos_i].set(jnp.sqrt(c * c * vc + s * s * vs))
    sigma = sigma.at[sin_i].set(jnp.sqrt(s * s * vc + c * c * vs))
    return mu, sigma


def _check_override(name: str, value) -> None:
    if name in PHASE_NAMES:
        if not _is_finite_number(value) or not 0.0 <= float(value) <= 100.0:
            raise ConfigError(f"override {name} must be a gait phase in [0, 100] % of the "
                              f"cycle, got {value!r}")
        return
    if name.startswith(("phase_cos_", "phase_sin_")) and name in FEATURES:
        leg = name.rsplit("_", 1)[1]
        raise ConfigError(f"override {name}: the phase cos/sin cannot be set one at a time "
                          f"(it would leave the unit circle); set phase_{leg} in % of the "
                          f"gait cycle, or use phase_advance")
    if name not in FEATURES:
        known = ", ".join([f for f in FEATURES if not f.startswith("phase_")] + list(PHASE_NAMES))
        raise ConfigError(f"unknown feature {name!r} in overrides; known: {known}")
    if not _is_finite_number(value):
        raise ConfigError(f"override {name} must be a finite number, got {value!r}")
    kind = name.rsplit("_", 1)[0]
    low, high = PLAUSIBLE_RANGE[kind]
    if not low <= float(value) <= high:
        unit = FEATURE_UNITS[kind]
        raise ConfigError(f"override {name} = {value} {unit} is outside the plausible range "
                          f"[{low}, {high}] {unit}; values are in SI units ({unit})")


def _is_finite_number(value) -> bool:
    try:
        return math.isfinite(float(value)) and not isinstance(value, bool)
    except (TypeError, ValueError):
        return False
