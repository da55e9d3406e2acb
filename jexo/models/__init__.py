"""jexo.models: FEM and CPM heads, stacked ensembles, normalisation, the controller artefact.

API summary (all pure functions over plain dict params; ``cfg`` only sets speed/training
knobs, every shape is read from the params):

Why no nnx Modules: the recurrent core is written for speed (input projection hoisted out
of the scan, gates fused, directions batched), which ``nnx.LSTMCell``/``nnx.RNN`` do not
express; a Module would only hold the same arrays, and ``split``/``merge`` around every call
adds nothing for vmap, orbax or the fused fast path, which all want plain dicts. flax's
``nnx.LSTMCell`` is the reference our LSTM is tested against (tests/test_lstm.py).

Heads, one example and one net (``fem.py``, ``cpm.py``):
    FEMConfig(hidden=32, dense=64, noise_std=0.01, unroll=1, window_length=30, channels=15)
    fem_init(key, cfg) -> params;  fem_apply(params, window (T, C), cfg, *, key, train) -> ()
    CPMConfig(widths=(128, 64, 32, 16), dropout=0.1, l2=1e-4, noise_std=0.01, inputs=12)
    cpm_init(key, cfg) -> params;  cpm_apply(params, features (12,), cfg, *, key, train) -> ()
    cpm_l2_penalty(params, cfg) -> ()   (one head; vmap it for an ensemble)
    Outputs are normalised, in [-1, 1]. ``train=False`` traces no noise/dropout at all.

Ensembles, leaves with leading axes (members, heads) (``ensemble.py``):
    fem_ensemble_init(key, cfg, members=6, heads=12) -> params, leaves (M, F, ...)
    cpm_ensemble_init(key, cfg, members=6, heads=8) -> params, leaves (M, O, ...)
    fem_ensemble_apply(params, window (T, C), cfg, *, key=None, train=False) -> (M, F)
    cpm_ensemble_apply(params, features (N, 12), cfg, *, key=None, train=False) -> (M, O, N)
    ensemble_shape(params) -> (M, heads);  ensemble_head(params, m, h) -> one head's params
    FEM layout: {"lstm1"|"lstm2": {"w_in": (M, F, 2, I, 4H), "w_rec": (M, F, 2, H, 4H),
    "b": (M, F, 2, 4H)}, "dense": {"w": (M, F, T*2H, D), "b": (M, F, D)}, "out": {"w":
    (M, F, D, 1), "b": (M, F, 1)}}; direction axis 2 = (forward, backward); gates (i, f, g, o).
    CPM layout: {"dense_k": {"w": (M, O, in, W_k), "b": (M, O, W_k)}, "out": {...}}, ReLU.

Normalisation (``normalization.py``), NamedTuple pytrees with .normalize / .denormalize:
    ChannelNormalizer(mean (C,), std (C,)), fit_channel_normalizer(train_samples (..., C))
    RangeScaler(center (K,), half_range (K,)), fit_range_scaler(values (n, K), names, margin)

Artefact (``artefact.py``):
    ControllerParams(fem, cpm, channel_norm, feature_scale, output_scale, sigma_max (8,),
                     k_s (4,), d_s (4,), feature_sigma_scale (12,), output_sigma_scale (8,))
    (format version 2: the sigma scales calibrate the predicted Gaussians on the
    validation users, beyond the paper; see jexo.train.calibration)
    ArtefactMeta(fem, cpm, members, channels, features, outputs, provenance, thigh_length_m,
                 shank_length_m, versions, created, format_version)
    init_controller_params(key, fem_cfg, cpm_cfg, members=6) -> ControllerParams
    save_artefact(run_dir, params, meta, *, overwrite=False) -> version dir (atomic)
    load_artefact(run_dir) -> (params, meta); problems raise jexo.errors.CheckpointError

Cost (``flops.py``): model_cost(fem_cfg, cpm_cfg, members, n_samples) -> ModelCost;
    print(format_cost(cost)).
"""

from jexo.models.artefact import ArtefactMeta as ArtefactMeta
from jexo.models.artefact import ControllerParams as ControllerParams
from jexo.models.artefact import init_controller_params as init_controller_params
from jexo.models.artefact import load_artefact as load_artefact
from jexo.models.artefact import save_artefact as save_artefact
from jexo.models.cpm import CPMConfig as CPMConfig
from jexo.models.cpm import cpm_apply as cpm_apply
from jexo.models.cpm import cpm_init as cpm_init
from jexo.models.cpm import cpm_l2_penalty as cpm_l2_penalty
from jexo.models.ensemble import cpm_ensemble_apply as cpm_ensemble_apply
from jexo.models.ensemble import cpm_ensemble_init as cpm_ensemble_init
from jexo.models.ensemble import ensemble_head as ensemble_head
from jexo.models.ensemble import ensemble_shape as ensemble_shape
from jexo.models.ensemble import fem_ensemble_apply as fem_ensemble_apply
from jexo.models.ensemble import fem_ensemble_init as fem_ensemble_init
from jexo.models.fem import FEMConfig as FEMConfig
from jexo.models.fem import fem_apply as fem_apply
from jexo.models.fem import fem_init as fem_init
from jexo.models.flops import ModelCost as ModelCost
from jexo.models.flops import format_cost as format_cost
from jexo.models.flops import model_cost as model_cost
from jexo.models.normalization import ChannelNormalizer as ChannelNormalizer
from jexo.models.normalization import RangeScaler as RangeScaler
from jexo.models.normalization import fit_channel_normalizer as fit_channel_normalizer
from jexo.models.normalization import fit_range_scaler as fit_range_scaler

__all__ = [
    "ArtefactMeta",
    "CPMConfig",
    "ChannelNormalizer",
    "ControllerParams",
    "FEMConfig",
    "ModelCost",
    "RangeScaler",
    "cpm_apply",
    "cpm_ensemble_apply",
    "cpm_ensemble_init",
    "cpm_init",
    "cpm_l2_penalty",
    "ensemble_head",
    "ensemble_shape",
    "fem_apply",
    "fem_ensemble_apply",
    "fem_ensemble_init",
    "fem_init",
    "fit_channel_normalizer",
    "fit_range_scaler",
    "format_cost",
    "init_controller_params",
    "load_artefact",
    "model_cost",
    "save_artefact",
]
