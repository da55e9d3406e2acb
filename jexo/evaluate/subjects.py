"""What the logs' sidecars say about each subject: height and the X2's segment lengths."""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

from jexo.x2_constants import SHANK_LENGTH_M, THIGH_LENGTH_M


class Subject(NamedTuple):
    """One subject's sidecar facts (``height_m`` None where the sidecar does not give it)."""

    height_m: float | None
    thigh_length_m: float
    shank_length_m: float


def subjects_from_logs(directory: str | Path) -> dict[str, Subject]:
    """Subject id -> :class:`Subject` from the JSON sidecars of the logs in ``directory``
    (the X2's segment lengths where a sidecar gives none; of a subject's sidecars, the last
    in path order)."""
    subjects = {}
    for sidecar in sorted(Path(directory).rglob("*.json")):
        try:
            meta = json.loads(sidecar.read_text())
        except (OSError, ValueError):
            continue
        if not isinstance(meta, dict) or "subject_id" not in meta:
            continue
        height = meta.get("height_m")
        subjects[str(meta["subject_id"])] = Subject(
            height_m=None if height is None else float(height),
            thigh_length_m=float(meta.get("thigh_length_m", THIGH_LENGTH_M)),
            shank_length_m=float(meta.get("shank_length_m", SHANK_LENGTH_M)))
    return subjects


def segment_lengths_from_logs(directory: str | Path) -> dict[str, tuple[float, float]]:
    """Subject id -> (thigh, shank) [m] from the JSON sidecars of the logs in ``directory``."""
    return {name: (s.thigh_length_m, s.shank_length_m)
            for name, s in subjects_from_logs(directory).items()}
