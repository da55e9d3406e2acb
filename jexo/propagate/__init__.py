"""jexo.propagate: from a window of robot state to impedance references (paper Sec. II-D).

- ``gaussian``: normal fits over ensemble members / samples, pooling members.
- ``command``: the therapist's ``Command`` (names, physical units) and its array form.
- ``montecarlo`` / ``unscented``: propagate the feature Gaussian through the CPM ensemble.
- ``impedance``: K, D from uncertainty; the impedance law with the X2's safety limits.
- ``step``: the controller ``step(params, window, command, key, *, config) -> Reference``.
- ``controller``: ``load(run_dir) -> Controller`` with ``.step`` / ``.step_batch`` jitted.
- ``realtime``: ``serve_step`` (333 Hz samples -> 100 Hz window -> step, with fallbacks),
  pure and jittable.
- ``driver``: ``RealtimeController``, its wall-clock driver (sensor clock, deadline,
  latencies, the latest self-selected means).
"""

from jexo.propagate.command import Command as Command
from jexo.propagate.command import CommandArrays as CommandArrays
from jexo.propagate.command import apply_command as apply_command
from jexo.propagate.command import neutral_command as neutral_command
from jexo.propagate.command import stack_commands as stack_commands
from jexo.propagate.controller import Controller as Controller
from jexo.propagate.controller import load as load
from jexo.propagate.driver import RealtimeController as RealtimeController
from jexo.propagate.impedance import SafetyLimits as SafetyLimits
from jexo.propagate.impedance import impedance_gains as impedance_gains
from jexo.propagate.impedance import impedance_torque as impedance_torque
from jexo.propagate.realtime import STATUS_NAMES as STATUS_NAMES
from jexo.propagate.realtime import RealtimeConfig as RealtimeConfig
from jexo.propagate.realtime import RealtimeState as RealtimeState
from jexo.propagate.realtime import Sample as Sample
from jexo.propagate.realtime import init_state as init_state
from jexo.propagate.realtime import make_serve_step as make_serve_step
from jexo.propagate.realtime import serve_step as serve_step
from jexo.propagate.step import Reference as Reference
from jexo.propagate.step import StepConfig as StepConfig
from jexo.propagate.step import step as step
from jexo.propagate.unscented import UnscentedConfig as UnscentedConfig

__all__ = [
    "STATUS_NAMES",
    "Command",
    "CommandArrays",
    "Controller",
    "RealtimeConfig",
    "RealtimeController",
    "RealtimeState",
    "Reference",
    "SafetyLimits",
    "Sample",
    "StepConfig",
    "UnscentedConfig",
    "apply_command",
    "impedance_gains",
    "impedance_torque",
    "init_state",
    "load",
    "make_serve_step",
    "neutral_command",
    "serve_step",
    "stack_commands",
    "step",
]
