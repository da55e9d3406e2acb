"""A synthetic cohort as X2 logs: subjects x controller conditions x trials, CSV + JSON.

Per subject and controller condition the protocol mirrors the paper's (Sec. II-B: level
walking, stairs and ramps, ascending and descending, in transparency and with assistance),
scaled to ``minutes`` of walking per subject: treadmill walking at the exoskeleton speeds
(0.14, 0.19 m/s), level walking at self-selected speeds up to 1.3 m/s, ramps up and down
(5, 8, 10 deg), stairs up and down (risers 15-18 cm, 28 cm treads) with level approach
and landing, and mixed trials with transitions (level -> stairs -> landing -> stairs ->
level, level -> ramp -> level). On top of these self-selected trials come instructed ones
(:mod:`~jexo.data.synthetic.instructed`): longer/shorter steps, higher/lower lift,
quicker/slower, alone and combined, at 0.1-1.7 m/s, on level belts, ramps and stairs, so
that the gait features vary on their own. Everything derives from ``seed``: the same seed
gives byte-identical files, another seed another cohort.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from jexo import names
from jexo.data.log import write_trial
from jexo.data.synthetic.instructed import instructed_protocol
from jexo.data.synthetic.intent import gait_events, simulate
from jexo.data.synthetic.sensors import SensorConfig, log_columns, sample_times
from jexo.data.synthetic.subjects import Subject, sample_cohort, sample_subjects
from jexo.data.synthetic.terrain import (
    LEVEL,
    RAMP_INCLINES_DEG,
    STAIR_RISERS_M,
    STAIR_TREAD_M,
    Segment,
    ramp,
    stairs,
)
from jexo.data.synthetic.trial import TrialSpec

__all__ = ["TrialSpec", "generate_cohort", "generate_trial", "protocol", "write_example"]

TREADMILL_SPEEDS_M_S = (0.14, 0.19)  # the paper's online test (Sec. III)
OVERGROUND_SPEEDS_M_S = (0.35, 0.6, 0.85, 1.1, 1.3)
TRIAL_KINDS = ("treadmill", "level", "ramp", "stairs", "mixed")
TRIAL_SHARE = (0.25, 0.25, 0.2, 0.2, 0.1)  # of each condition's walking time
MIN_TRIALS = (2, 1, 2, 2, 1)  # both treadmill speeds; ramps and stairs up and down
INSTRUCTED_FRACTION = 2.0 / 3.0  # instructed minutes per self-selected minute (default)


def _stairs_trial(rng, riser, approach_speed):
    flight = float(rng.integers(8, 15)) * STAIR_TREAD_M / 0.5  # 8-14 steps
    return [Segment(float(rng.uniform(3, 5)), LEVEL, approach_speed),
            Segment(flight, stairs(riser), 0.5 * (1 if riser > 0 else 1.1)),
            Segment(float(rng.uniform(3, 5)), LEVEL, approach_speed)]


def protocol(rng: np.random.Generator, seconds: float) -> list[TrialSpec]:
    """The trials of one subject in one controller condition, about ``seconds`` long."""
    specs: list[TrialSpec] = []
    for kind, share, least in zip(TRIAL_KINDS, TRIAL_SHARE, MIN_TRIALS, strict=True):
        budget = share * seconds
        used, n = 0.0, 0
        while used < budget - 5.0 or n < least:
            n += 1
            name = f"{kind}{n:02d}"
            if kind == "treadmill":
                speed = float(TREADMILL_SPEEDS_M_S[(n - 1) % 2])
                duration = float(np.clip(budget / least, 12.0, 60.0))  # >= 4 slow strides
                spec = TrialSpec(name, "level", (Segment(duration, LEVEL, speed),),
                                 speed_m_s=speed)
            elif kind == "level":
                speed = float(rng.choice(OVERGROUND_SPEEDS_M_S) * rng.uniform(0.95, 1.05))
                spec = TrialSpec(name, "level", (Segment(min(30.0, budget), LEVEL, speed),),
                                 speed_m_s=speed)
            elif kind == "ramp":
                incline = float(rng.choice(RAMP_INCLINES_DEG)) * (1 if n % 2 else -1)
                speed = float(rng.uniform(0.5, 1.0))
                spec = TrialSpec(name, "ramp_up" if incline > 0 else "ramp_down",
                                 (Segment(3.0, LEVEL, speed),
                                  Segment(min(20.0, budget / least), ramp(incline), speed),
                                  Segment(3.0, LEVEL, speed)), speed_m_s=speed,
                                 incline_deg=incline)
            elif kind == "stairs":
                riser = float(rng.choice(STAIR_RISERS_M)) * (1 if n % 2 else -1)
                spec = TrialSpec(name, "stairs_up" if riser > 0 else "stairs_down",
                                 tuple(_stairs_trial(rng, riser, float(rng.uniform(0.6, 1.0)))),
                                 stair_riser_m=riser)
            else:
                riser = float(rng.choice(STAIR_RISERS_M))
                up = _stairs_trial(rng, riser, 0.8)
                down = _stairs_trial(rng, -riser, 0.8)
                incline = float(rng.choice(RAMP_INCLINES_DEG))
                spec = TrialSpec(name, "mixed", (*up, *down[1:], Segment(8.0, ramp(incline), 0.8),
                                                 Segment(4.0, LEVEL, 0.8)), stair_riser_m=riser,
                                 incline_deg=incline)
            specs.append(spec)
            used += spec.duration_s
    return specs


def generate_trial(subject: Subject, spec: TrialSpec, controller: str,
                   rng: np.random.Generator, config: SensorConfig | None = None):
    """One trial's log columns, sidecar and the truth behind it (intended strides).

    Returns ``(columns, meta, truth)``; ``truth`` holds ``heel_strikes``, ``toe_offs`` and
    the plan, for tests that compare what the pipeline recovers with what was intended.
    """
    config = config or SensorConfig()
    plan, motion_at = simulate(subject, list(spec.segments), rng)
    t = sample_times(spec.duration_s, rng, config)
    motion = motion_at(t)
    events = gait_events(plan, 0.0, float(t[-1]))
    stride_time = np.interp(t, plan.strike, plan.stride_time)
    cols = log_columns(t, motion, events, subject.mass_kg, stride_time, controller, rng, config)
    meta = {"subject_id": subject.id, "trial_condition": spec.trial_condition,
            "controller_condition": controller, "nominal_rate_hz": config.rate_hz,
            "thigh_length_m": round(subject.thigh_length_m, 4),
            "shank_length_m": round(subject.shank_length_m, 4),
            "body_mass_kg": round(subject.mass_kg, 1), "height_m": round(subject.height_m, 3),
            "age_years": round(subject.age_years), "sex": subject.sex,
            "device": "synthetic Fourier ExoMotus X2 (jexo.data.synthetic)",
            "speed_m_s": spec.speed_m_s, "incline_deg": spec.incline_deg,
            "stair_riser_m": spec.stair_riser_m, "instructed": spec.instructed,
            "segments": spec.segment_table(),
            "notes": "synthetic: " + "; ".join(
                f"{s.duration_s:.1f} s {s.terrain.condition} at {s.speed_m_s:.2f} m/s"
                for s in spec.segments),
            "source": "jexo generate"}
    return cols, meta, {"plan": plan, "motion_at": motion_at, **events}


def generate_cohort(out_dir: str | Path, n_subjects: int = 9, seed: int = 0,
                    minutes: float = 3.0, conditions=names.CONTROLLER_CONDITIONS,
                    workers: int = 1, progress=None,
                    instructed_minutes: float | None = None) -> list[Path]:
    """Write ``n_subjects`` x ``conditions`` x protocol trials under ``out_dir/<subject>/``.

    The subjects span every size and gait (:func:`~jexo.data.synthetic.subjects.sample_cohort`:
    1.50-1.95 m, the styles' tails, every 4th subject hemiparetic).

    ``minutes`` of self-selected walking per subject and ``instructed_minutes`` of
    instructed walking (:mod:`~jexo.data.synthetic.instructed`; default
    :data:`INSTRUCTED_FRACTION` x ``minutes``, 0 for none), each shared between the
    conditions; ``workers`` processes share the work (the files do not depend on it).
    ``progress`` is called with the list of paths of each finished (subject, condition).
    Returns the CSV paths, sorted.
    """
    for controller in conditions:
        if controller not in names.CONTROLLER_CONDITIONS:
            raise ValueError(f"unknown controller condition {controller!r}; known: "
                             f"{', '.join(names.CONTROLLER_CONDITIONS)}")
    if instructed_minutes is None:
        instructed_minutes = INSTRUCTED_FRACTION * minutes
    if instructed_minutes < 0:
        raise ValueError(f"instructed_minutes must be >= 0, got {instructed_minutes}")
    seconds = 60.0 * minutes / len(conditions)
    instructed_s = 60.0 * instructed_minutes / len(conditions)
    jobs = [(Path(out_dir), subject, (seed, s, names.CONTROLLER_CONDITIONS.index(c)), c, seconds,
             instructed_s)
            for s, subject in enumerate(sample_cohort(n_subjects, seed)) for c in conditions]
    paths: list[Path] = []
    if workers <= 1:
        results = map(_generate_block, jobs)
    else:
        # spawn, not fork: forking a process that has imported jax can deadlock.
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"))
        results = pool.map(_generate_block, jobs)
    for written in results:
        paths.extend(written)
        if progress is not None:
            progress(written)
    if workers > 1:
        pool.shutdown()
    return sorted(paths)


def _generate_block(job) -> list[Path]:
    """All trials of one subject in one controller condition (one worker task)."""
    out, subject, rng_key, controller, seconds, instructed_s = job
    rng = np.random.default_rng(rng_key)
    specs = protocol(rng, seconds)
    # Its own stream: the self-selected trials do not change with the instructed share.
    specs += instructed_protocol(subject, np.random.default_rng((*rng_key, 1)), instructed_s)
    paths = []
    for spec in specs:
        cols, meta, _ = generate_trial(subject, spec, controller, rng)
        path = out / subject.id / f"{subject.id}_{controller}_{spec.name}.csv"
        paths.append(write_trial(path, cols, meta))
    return paths


EXAMPLE_NAME = "synthetic_level_and_stairs"
EXAMPLE_RATE_HZ = 100.0  # the bundled example is logged at 100 Hz to stay small


def example_spec() -> TrialSpec:
    """The bundled example: level walking, 17 cm stairs up, a landing, stairs down, level."""
    return TrialSpec(EXAMPLE_NAME, "mixed", (
        Segment(5.0, LEVEL, 1.0), Segment(4.5, stairs(0.17), 0.5), Segment(3.5, LEVEL, 0.8),
        Segment(4.5, stairs(-0.17), 0.55), Segment(5.0, LEVEL, 1.0)), stair_riser_m=0.17)


def write_example(directory: str | Path, seed: int = 0) -> Path:
    """Write the small bundled example log (CSV + JSON) into ``directory``."""
    subject = sample_subjects(1, seed)[0]
    cols, meta, _ = generate_trial(subject, example_spec(), "transparent",
                                   np.random.default_rng(seed),
                                   SensorConfig(rate_hz=EXAMPLE_RATE_HZ))
    meta["notes"] += "; logged at 100 Hz (the X2 logs at 333 Hz) to keep the example small"
    return write_trial(Path(directory) / f"{EXAMPLE_NAME}.csv", cols, meta)
