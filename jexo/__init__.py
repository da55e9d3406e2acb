"""jexo: data-driven control of lower-limb exoskeletons in JAX.

Window of robot state -> FEM ensemble (72 bi-LSTMs) -> feature Gaussian -> therapist
command -> Monte-Carlo through the CPM ensemble (48 MLPs) -> joint references, stiffness
and damping, as one jitted pure function (Vianello et al., Sec. II).

Public names are re-exported here one by one; heavy modules load on first use.
"""

from __future__ import annotations

import importlib

from jexo.names import CHANNELS as CHANNELS
from jexo.names import FEATURES as FEATURES
from jexo.names import JOINTS as JOINTS
from jexo.names import OUTPUTS as OUTPUTS

__version__ = "0.1.0"

_LAZY = {
    # controller: load a trained artefact, step it, command it
    "load": "jexo.propagate.controller",
    "Controller": "jexo.propagate.controller",
    "Command": "jexo.propagate.command",
    "Reference": "jexo.propagate.step",
    "StepConfig": "jexo.propagate.step",
    "step": "jexo.propagate.step",
    "RealtimeController": "jexo.propagate.driver",
    # data: the X2 log format and the pipeline
    "Trial": "jexo.data.log",
    "read_trial": "jexo.data.log",
    "write_trial": "jexo.data.log",
    "process_trial": "jexo.data.pipeline",
    "load_dataset": "jexo.data.dataset",
    "Dataset": "jexo.data.dataset",
    "compute_channels": "jexo.data.channels",
    "generate_cohort": "jexo.data.synthetic.generate",
    "intended_gait": "jexo.data.synthetic.intent",
    # models and the artefact
    "FEMConfig": "jexo.models.fem",
    "CPMConfig": "jexo.models.cpm",
    "ControllerParams": "jexo.models.artefact",
    "ArtefactMeta": "jexo.models.artefact",
    "init_controller_params": "jexo.models.artefact",
    "save_artefact": "jexo.models.artefact",
    "load_artefact": "jexo.models.artefact",
    "model_cost": "jexo.models.flops",
}

__all__ = ["CHANNELS", "FEATURES", "JOINTS", "OUTPUTS", "__version__", *_LAZY]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'jexo' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
