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
    "load": "jexo.propagate.controller",
    "Controller": "jexo.propagate.controller",
    "Command": "jexo.propagate.command",
    "Reference": "jexo.propagate.step",
    "step": "jexo.propagate.step",
    "read_trial": "jexo.data.log",
    "write_trial": "jexo.data.log",
}

__all__ = ["CHANNELS", "FEATURES", "JOINTS", "OUTPUTS", "__version__", *_LAZY]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'jexo' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
