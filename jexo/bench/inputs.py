"""What every benchmark runs on: random-weight controllers of a named architecture.

``"paper"``: the paper's FEM, 72 bi-LSTM heads (6 members x 12 features) of ``h`` units,
dense 64 after the flatten; ``"default"``: the FEM design of the ``default`` training preset
(one temporal-convolution net per member, 12 outputs). Both with 48 CPMs (128, 64, 32, 16).
Speed does not depend on the weight values, so random weights (identity normalisers) do.
"""

from __future__ import annotations

import jax

from jexo.models.artefact import ControllerParams, init_controller_params
from jexo.models.cpm import CPMConfig
from jexo.models.fem import FEMConfig
from jexo.names import CHANNELS, WINDOW_LENGTH
from jexo.propagate.command import neutral_command

ARCHS = ("paper", "default")


def fem_config(arch: str = "paper", h: int = 32, unroll: int = 1) -> FEMConfig:
    """The FEM config of ``arch`` (``h`` and ``unroll`` apply to the paper's bi-LSTMs)."""
    if arch == "paper":
        return FEMConfig(hidden=h, unroll=unroll)
    if arch == "default":
        from jexo.train.config import preset

        return preset("default").fem
    raise ValueError(f"bench architecture must be one of {ARCHS}, got {arch!r}")


def bench_inputs(h: int = 32, seed: int = 0, arch: str = "paper"
                 ) -> tuple[ControllerParams, jax.Array, object, jax.Array]:
    """Random controller of ``arch``, a plausible window, the neutral command, a key."""
    key_params, key_window, key = jax.random.split(jax.random.PRNGKey(seed), 3)
    params = init_controller_params(key_params, fem_config(arch, h), CPMConfig())
    window = 0.3 * jax.random.normal(key_window, (WINDOW_LENGTH, len(CHANNELS)))
    return params, window, neutral_command(), key
