"""Helpers for the serving tests: a small random-weight artefact and a bundled log to stream."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from jexo.data.log import read_trial
from jexo.models import (
    ArtefactMeta,
    ControllerParams,
    CPMConfig,
    FEMConfig,
    init_controller_params,
    save_artefact,
)
from jexo.models.normalization import identity_channel_normalizer, identity_range_scaler
from jexo.names import FEATURES, OUTPUTS
from jexo.serve.protocol import SENSOR_FIELDS
from jexo.x2_constants import D_S, K_S

EXAMPLE_LOG = Path(__file__).resolve().parents[1] / "jexo" / "data" / "examples" / (
    "real_walk_1p35ms.csv")
SMALL_FEM = FEMConfig(hidden=4, dense=8)  # tiny heads: steps take ~1 ms on 2 cores
SMALL_CPM = CPMConfig(widths=(8, 4))
SMALL_MEMBERS = 2


def small_artefact(run_dir: Path, seed: int = 0) -> Path:
    """Save a random-weight controller with tiny heads to ``run_dir``; returns ``run_dir``.

    The weights are drawn with numpy into the shapes ``init_controller_params`` gives
    (``eval_shape``, which skips its slow eager init); normalisers and gains are the ones
    it sets (identity, sigma_max 1, the paper's K_S and D_S).
    """
    def init(key):
        return init_controller_params(key, SMALL_FEM, SMALL_CPM, SMALL_MEMBERS)

    shapes = jax.eval_shape(init, jax.random.key(seed))
    rng = np.random.default_rng(seed)

    def draw(tree):
        return jax.tree.map(lambda s: (0.3 * rng.standard_normal(s.shape)).astype(s.dtype), tree)

    params = ControllerParams(
        fem=draw(shapes.fem), cpm=draw(shapes.cpm),
        channel_norm=identity_channel_normalizer(SMALL_FEM.channels),
        feature_scale=identity_range_scaler(len(FEATURES)),
        output_scale=identity_range_scaler(len(OUTPUTS)),
        sigma_max=np.ones(len(OUTPUTS), np.float32),
        k_s=np.asarray(K_S, np.float32), d_s=np.asarray(D_S, np.float32))
    save_artefact(run_dir, params, ArtefactMeta(fem=SMALL_FEM, cpm=SMALL_CPM,
                                                members=SMALL_MEMBERS))
    return run_dir


def log_samples(repeat: int = 1):
    """The bundled example log as sample dicts (``time`` + sensor columns), ``repeat`` times
    end to end with the time base continued."""
    columns = read_trial(EXAMPLE_LOG).columns
    time = columns["time"]
    period = time[-1] - time[0] + np.median(np.diff(time))
    for r in range(repeat):
        for i in range(len(time)):
            yield {"time": float(time[i] + r * period),
                   **{name: float(columns[name][i]) for name in SENSOR_FIELDS}}
