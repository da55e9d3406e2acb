"""jexo.train: vmapped ensemble training with per-net early stopping.

``train_controller(dataset, preset("cpu"))`` -> ``(ControllerParams, ArtefactMeta, report)``;
evaluation of the result is :mod:`jexo.evaluate`.
The generic piece, :func:`make_ensemble_trainer`, trains any stacked (member, head) ensemble
of single-example heads on per-member sample subsets in one jitted step.
"""

from jexo.train.augment import AugmentConfig as AugmentConfig
from jexo.train.augment import interpolate_pairs as interpolate_pairs
from jexo.train.config import PRESETS as PRESETS
from jexo.train.config import OptimConfig as OptimConfig
from jexo.train.config import TrainConfig as TrainConfig
from jexo.train.config import preset as preset
from jexo.train.ensemble_trainer import EnsembleTrainer as EnsembleTrainer
from jexo.train.ensemble_trainer import EnsembleTrainState as EnsembleTrainState
from jexo.train.ensemble_trainer import make_ensemble_trainer as make_ensemble_trainer
from jexo.train.fit import train_controller as train_controller
from jexo.train.subsets import member_sample_mask as member_sample_mask
from jexo.train.subsets import member_subjects as member_subjects
from jexo.train.subsets import split_subjects as split_subjects

__all__ = [
    "PRESETS",
    "AugmentConfig",
    "EnsembleTrainState",
    "EnsembleTrainer",
    "OptimConfig",
    "TrainConfig",
    "interpolate_pairs",
    "make_ensemble_trainer",
    "member_sample_mask",
    "member_subjects",
    "preset",
    "split_subjects",
    "train_controller",
]
