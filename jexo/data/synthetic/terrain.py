"""Terrain of a synthetic trial: level ground (or a treadmill), ramps and stairs.

A trial is a list of :class:`Segment` s (duration, terrain, speed, optional overrides of the
walker's step length, clearance and step velocity); consecutive segments make transitions
(level -> stairs -> landing -> ...). The ground itself is built from the footholds the
planner places (:mod:`jexo.data.synthetic.gait`), so any sequence of segments is continuous.

Stair geometry within building-code ranges: risers 15-18 cm, treads about 28 cm (e.g. the
18 x 28 cm staircase of Protopapadaki et al. 2007); ramp inclines of 5-10 deg as studied by
McIntosh et al. 2006 (0, 5, 8, 10 deg).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

KINDS = ("level", "ramp", "stairs")
STAIR_RISERS_M = (0.15, 0.16, 0.17, 0.18)
STAIR_TREAD_M = 0.28
RAMP_INCLINES_DEG = (5.0, 8.0, 10.0)


@dataclass(frozen=True)
class Terrain:
    """Ground under one segment.

    ``incline_deg``: ramps, positive uphill. ``riser_m``: stairs, positive ascending,
    negative descending; ``tread_m`` the horizontal depth of one stair.
    """

    kind: str = "level"
    incline_deg: float = 0.0
    riser_m: float = 0.0
    tread_m: float = STAIR_TREAD_M

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"unknown terrain {self.kind!r}; known: {', '.join(KINDS)}")

    @property
    def condition(self) -> str:
        """The log's trial condition (:data:`jexo.names.TRIAL_CONDITIONS`)."""
        if self.kind == "ramp":
            return "ramp_up" if self.incline_deg > 0 else "ramp_down"
        if self.kind == "stairs":
            return "stairs_up" if self.riser_m > 0 else "stairs_down"
        return "level"

    @property
    def slope_rad(self) -> float:
        return math.radians(self.incline_deg) if self.kind == "ramp" else 0.0


LEVEL = Terrain()


def ramp(incline_deg: float) -> Terrain:
    """A ramp; positive inclines go up."""
    return Terrain("ramp", incline_deg=incline_deg)


def stairs(riser_m: float, tread_m: float = STAIR_TREAD_M) -> Terrain:
    """A staircase; a positive riser goes up, a negative one down."""
    return Terrain("stairs", riser_m=riser_m, tread_m=tread_m)


@dataclass(frozen=True)
class Segment:
    """A stretch of one trial: walk ``duration_s`` on ``terrain`` at ``speed_m_s``.

    The overrides replace the walker's own choice (the therapist's settings in the paper):
    landing step length [m], clearance [m, ankle above the stance ankle; on stairs the lift
    above the riser] and step velocity [m/s, step length / stride duration]. ``speed_m_s``
    is the treadmill or walking speed. ``instruction`` names what the walker was told
    (:mod:`~jexo.data.synthetic.instructed`); it is recorded, the overrides are what acts.
    """

    duration_s: float
    terrain: Terrain = LEVEL
    speed_m_s: float = 1.0
    step_length_m: float | None = None
    clearance_m: float | None = None
    step_velocity_m_s: float | None = None
    instruction: str | None = None  # what the walker was told (None: self-selected), for logs

    def __post_init__(self):
        if not self.duration_s > 0 or not self.speed_m_s > 0:
            raise ValueError(f"segment needs a positive duration and speed, got {self}")
