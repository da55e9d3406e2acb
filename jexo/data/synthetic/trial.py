"""One trial to generate: its name, the log's condition label and its segments."""

from __future__ import annotations

from dataclasses import dataclass

from jexo.data.synthetic.terrain import Segment


@dataclass(frozen=True)
class TrialSpec:
    """One trial to generate: its name, condition label and segments.

    ``instructed``: the walker follows instructions (:mod:`~jexo.data.synthetic.instructed`)
    in at least one segment; self-selected trials are the ones realism is checked on.
    """

    name: str
    trial_condition: str
    segments: tuple[Segment, ...]
    speed_m_s: float | None = None
    incline_deg: float | None = None
    stair_riser_m: float | None = None
    instructed: bool = False

    @property
    def duration_s(self) -> float:
        return float(sum(s.duration_s for s in self.segments))

    def segment_table(self) -> list[dict]:
        """The segments as the sidecar records them (start, duration, terrain, instruction)."""
        rows, start = [], 0.0
        for s in self.segments:
            rows.append({"start_s": round(start, 4), "duration_s": round(s.duration_s, 4),
                         "condition": s.terrain.condition,
                         "incline_deg": s.terrain.incline_deg if s.terrain.kind == "ramp"
                         else None,
                         "riser_m": s.terrain.riser_m if s.terrain.kind == "stairs" else None,
                         "speed_m_s": round(s.speed_m_s, 4),
                         "step_length_m": _opt(s.step_length_m),
                         "clearance_m": _opt(s.clearance_m),
                         "step_velocity_m_s": _opt(s.step_velocity_m_s),
                         "instruction": s.instruction})
            start += s.duration_s
        return rows


def _opt(value: float | None) -> float | None:
    return None if value is None else round(float(value), 4)
