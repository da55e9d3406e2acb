"""Training configuration: frozen dataclasses with the paper's defaults, and named presets.

Paper Sec. II-C/D: Adam, MSE, batch 256, 100 epochs with early stopping, 6 members each on a
random subset of users, 7 training + 2 validation users. What the paper leaves open (the
learning rate, the patience, the subset size, the layer widths) is chosen here and says so.

Presets (:func:`preset`):
- ``default``: the FEM design beyond the paper (one temporal-convolution net per member, all
  12 features as outputs; ``jexo.models.fem_conv``) trained to convergence on 2 CPU cores
  (``jexo train``'s and the demo's default).
- ``paper``: the paper's design (one bi-LSTM per feature, 72 nets) at full size and
  schedule (a GPU, or patience).
- ``cpu``: the paper's design at a toy size (hidden 8) with a short schedule, the default
  before ``default`` existed; kept for comparison.
- ``tiny``: seconds, for tests (the default design, small).
"""

from __future__ import annotations

import dataclasses

from jexo.errors import ConfigError
from jexo.models.cpm import CPMConfig
from jexo.models.fem import FEMConfig
from jexo.train.augment import AugmentConfig


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """Optimisation of one ensemble (FEM or CPM)."""

    learning_rate: float = 1e-3  # Adam; the paper names Adam, not its rate (Keras default)
    batch_size: int = 256  # paper Sec. II-C
    max_epochs: int = 100  # paper Sec. II-C
    patience: int = 10  # early stopping patience [epochs]; the paper does not give it
    min_delta: float = 0.0  # a validation improvement must exceed this
    max_steps_per_epoch: int | None = None  # cap (small presets): an epoch = a random part
    # Cosine decay of the rate over max_epochs down to this fraction (1: constant, as Keras'
    # Adam; short CPU schedules converge further with a decay).
    final_lr_fraction: float = 1.0
    # Training loss: None = MSE (the paper); a threshold = Huber, closer to the MAE the
    # features are judged by where a label cannot be seen from the window (heavy tails).
    huber_delta: float | None = None
    # Learning rate on a plateau: every this many epochs without a validation improvement a
    # net's rate is multiplied by plateau_factor (None: never; Keras ReduceLROnPlateau).
    plateau_patience: int | None = None
    plateau_factor: float = 0.3
    # Wall-clock bound of the stage [s] (None: none): a guard for a slow machine, reported
    # as the stage's stop reason when it is what ended the stage.
    max_seconds: float | None = None

    def __post_init__(self):
        if self.learning_rate <= 0 or self.batch_size < 1 or self.max_epochs < 1:
            raise ConfigError(f"invalid optimisation config {self}")
        if not 0.0 < self.final_lr_fraction <= 1.0:
            raise ConfigError(f"final_lr_fraction must be in (0, 1], got {self.final_lr_fraction}")
        if self.patience < 1:
            raise ConfigError(f"patience must be >= 1 epoch, got {self.patience}")
        if self.plateau_patience is not None and not 1 <= self.plateau_patience < self.patience:
            raise ConfigError(f"plateau_patience must be in [1, patience={self.patience}), "
                              f"got {self.plateau_patience}")
        if not 0.0 < self.plateau_factor < 1.0:
            raise ConfigError(f"plateau_factor must be in (0, 1), got {self.plateau_factor}")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything `jexo train` needs besides the data."""

    name: str = "paper"
    seed: int = 0  # the only source of randomness (jax.random keys)
    members: int = 6  # ensemble size (paper Sec. II-D)
    subset_fraction: float = 5 / 7  # share of training users per member (5 of 7; not given)
    validation_subjects: int = 2  # paper: 7 training + 2 validation users
    fem: FEMConfig = FEMConfig()
    cpm: CPMConfig = CPMConfig()
    fem_optim: OptimConfig = OptimConfig()
    cpm_optim: OptimConfig = OptimConfig()
    augment: AugmentConfig = AugmentConfig()
    max_validation_samples: int | None = None  # subsample validation windows (speed only)
    sigma_max_samples: int = 256  # Monte-Carlo feature samples per window for sigma_max
    # The FEM also sees each leg's last completed stride (jexo.data.stride_memory): the
    # dataset is built with PipelineConfig(stride_memory=True) and the FEM's input is wider.
    stride_memory: bool = False

    def __post_init__(self):
        if self.members < 1:
            raise ConfigError(f"members must be >= 1, got {self.members}")
        if not 0.0 < self.subset_fraction <= 1.0:
            raise ConfigError(f"subset_fraction must be in (0, 1], got {self.subset_fraction}")
        if self.validation_subjects < 1:
            raise ConfigError("validation_subjects must be >= 1 (early stopping needs them)")

    def to_dict(self) -> dict:
        """Plain JSON-able dict (for the artefact's metadata and the training report)."""
        return dataclasses.asdict(self)


_DEFAULT = TrainConfig(
    name="default",
    # One temporal-convolution net per member, all 12 features as outputs: ~1.6 MFLOP per
    # window and member forward, GEMMs only, so full epochs fit the CPU budget.
    fem=FEMConfig(arch="conv", conv_widths=(64, 64, 64), conv_kernel=5,
                  conv_dilations=(1, 2, 2), dense=128),
    # Huber, not MSE: where the labelled landing lies beyond the window the error has heavy
    # tails; Huber lowered every feature's unseen-subject MAE by ~15 % (4-epoch A/B).
    # Trained to convergence on the validation users: an "epoch" is a check every 80 steps
    # (~1/3 of a member's data), the rate falls 0.3x after 2 checks without improvement and a
    # member stops after 5; max_epochs only bounds a run that never settles, max_seconds (with
    # the CPM's) keeps a slow machine within 15 minutes (fem.stopped_by says what ended it).
    fem_optim=OptimConfig(learning_rate=2e-3, batch_size=256, max_epochs=80, patience=5,
                          max_steps_per_epoch=80, plateau_patience=2, plateau_factor=0.3,
                          huber_delta=0.03, max_seconds=600.0),
    # The CPM underfits with the paper's regularisation and 1000 steps (joint-velocity R2
    # 0.5-0.65 on TRAINING users, while a 10-nearest-neighbour regression on the same
    # features reaches 0.82-0.90 on unseen ones): no dropout, light L2, 3.6x the steps.
    cpm=CPMConfig(dropout=0.0, l2=1e-5),
    cpm_optim=OptimConfig(learning_rate=3e-3, max_epochs=80, patience=6,
                          max_steps_per_epoch=120, plateau_patience=2, plateau_factor=0.3,
                          max_seconds=180.0),
    max_validation_samples=2000,
    sigma_max_samples=64,
)

_CPU = TrainConfig(
    name="cpu",
    fem=FEMConfig(hidden=8, dense=16),
    # 72 bi-LSTMs dominate: ~0.6 MFLOP per window and net for a training step at hidden=8,
    # ~11-16 ms CPU per window on 2 cores, dominated by the gates' elementwise work (it
    # scales with windows x hidden x 72 nets, hardly with the batch), so the demo's budget
    # (~5 min of training) buys ~20k windows. Under-trained, more updates beat bigger
    # batches (80 x 256 beat 42 x 512 and 56 x 512 on unseen subjects), with a high rate
    # and a cosine decay.
    fem_optim=OptimConfig(learning_rate=5e-3, batch_size=256, max_epochs=8, patience=3,
                          max_steps_per_epoch=10, final_lr_fraction=0.1),
    cpm_optim=OptimConfig(learning_rate=3e-3, max_epochs=25, patience=4,
                          max_steps_per_epoch=40, final_lr_fraction=0.1),
    max_validation_samples=1000,
    sigma_max_samples=64,
)

_TINY = TrainConfig(
    name="tiny",
    members=3,
    fem=FEMConfig(arch="conv", conv_widths=(8, 8), conv_kernel=3, conv_dilations=(1, 2),
                  dense=16),
    cpm=CPMConfig(widths=(16, 12, 8, 4)),
    fem_optim=OptimConfig(learning_rate=3e-3, batch_size=64, max_epochs=3, patience=2,
                          max_steps_per_epoch=4),
    cpm_optim=OptimConfig(learning_rate=3e-3, batch_size=64, max_epochs=5, patience=2,
                          max_steps_per_epoch=8),
    augment=AugmentConfig(ratio=0.25),
    max_validation_samples=300,
    sigma_max_samples=16,
)

PRESETS = {"default": _DEFAULT, "paper": TrainConfig(), "cpu": _CPU, "tiny": _TINY}


def preset(name: str, **overrides) -> TrainConfig:
    """A named preset (``default``, ``paper``, ``cpu``, ``tiny``), optionally with top-level
    overrides."""
    try:
        config = PRESETS[name]
    except KeyError:
        raise ConfigError(f"unknown training config {name!r}; known: {', '.join(PRESETS)}") \
            from None
    return dataclasses.replace(config, **overrides)
