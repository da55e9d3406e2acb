"""jexo.sim: the X2 and its wearer in MJX, closed-loop batch rollouts of the controller, sweeps.

Modules: ``anthropometry`` (segment inertials), ``x2_model`` (the MJX model per subject),
``terrain`` (level, ramps, stairs), ``human`` (the virtual wearer, from healthy and self-willed
to weak and guided, and the harness), ``types`` (a condition, its plan, the rollout's settings,
trace and result), ``plan`` (conditions: intent, harness path, command schedule), ``stages``
(the loop's per-tick stages: sensors, exo torque, wearer, harness, physics, window, metrics),
``rollout`` (one closed loop as a ``lax.scan`` of the stages), ``batch`` (vmapped and sharded
over conditions), ``metrics``, ``tracking`` (the stride features walked, by the logs'
definitions), ``sweep`` (designs, tables), ``findings`` (the paper's findings per subject),
``plots`` (the paper's Figs. 2, 4, 5; commanded vs realized) and ``scenario`` (the Fig. 2
protocol, stairs).
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

# mujoco.mjx probes for its optional GPU backend (warp) when first imported and prints
# "Failed to import warp" where warp is absent, as on every CPU machine. jexo simulates with
# MJX's JAX backend, so the absence is no error: import mjx once here, before any module of
# the package does, with the probe's output swallowed.
with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx as _mjx  # noqa: F401


def model_path() -> Path:
    """Path of the MJCF (``assets/x2.xml``) that plain MuJoCo loads."""
    return Path(__file__).parent / "assets" / "x2.xml"
