"""Example logs shipped with jexo (CSV + JSON sidecar each), for quickstarts and tests.

- ``real_walk_1p35ms``: real human level walking at 1.35 m/s (LocoMuJoCo, MIT licence, see
  ``LICENSE-loco-mujoco.txt``), converted by ``scripts/convert_locomujoco.py``.
"""

from __future__ import annotations

from pathlib import Path

from jexo.errors import JexoError

DIRECTORY = Path(__file__).parent


def available() -> tuple[str, ...]:
    """Names of the bundled example logs."""
    return tuple(sorted(p.stem for p in DIRECTORY.glob("*.csv")))


def example_log(name: str) -> Path:
    """Path of a bundled example log's CSV (its sidecar lies beside it)."""
    path = DIRECTORY / f"{Path(name).stem}.csv"
    if not path.is_file():
        raise JexoError(f"no example log {name!r}; available: {', '.join(available())}")
    return path
