"""Sweeps: a grid or random design over conditions, run in fixed-shape chunks, as a table.

The SPEC of ``jexo sweep --grid SPEC`` is ``;``-separated ``factor=values`` items; values are
``,``-separated (a grid takes every combination) or, with ``random=N``, ``lo:hi`` ranges
sampled uniformly (lists are sampled from) for N conditions. Factors (defaults in brackets):

- ``speed`` belt speed and the wearer's intended speed, m/s [0.14]
- ``clearance``, ``step_length``, ``step_velocity``: operator-set feature, both legs,
  m or m/s [self-selected: no override]
- ``phase_advance``: % of the gait cycle [0]
- ``k_scale``, ``d_scale``: multipliers of the controller's K and D [1]
- ``closed``: 1 impedance on, 0 transparent [1]
- ``strength``: share of the healthy joint torque the wearer produces, 0..1 [1]
- ``guidance``: the wearer's per-stride learning rate toward the exo, 0..1 [0]
  (:mod:`jexo.sim.human`; 1, 0 is the healthy wearer who ignores the exo)
- ``terrain``: ``level``, ``ramp_up``, ``ramp_down`` (5 deg), ``stairs_up``,
  ``stairs_down`` (16 cm risers, 28 cm treads, after a level approach) [level]
- ``subject``: index into the cohort drawn with ``seed`` [0]; ``subjects=N`` is shorthand for
  ``subject=0,...,N-1``
- ``mc``: Monte-Carlo replicate (the PRNG key) [0]
- scalars: ``duration`` (s) [4], ``seed`` [0], ``random`` [grid]

Example: ``clearance=0.06,0.10,0.14;speed=0.14,0.19;subjects=4;duration=6``.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import json
from pathlib import Path

import numpy as np

from jexo.errors import ConfigError
from jexo.propagate.command import Command

FACTORS = {"speed": 0.14, "clearance": None, "step_length": None, "step_velocity": None,
           "phase_advance": 0.0, "k_scale": 1.0, "d_scale": 1.0, "closed": 1.0,
           "strength": 1.0, "guidance": 0.0, "terrain": "level", "subject": 0, "mc": 0}
TERRAINS = ("level", "ramp_up", "ramp_down", "stairs_up", "stairs_down")
RAMP_DEG = 5.0
STAIR_RISE_M = 0.16
APPROACH_S = 2.0  # level walking before a ramp or stairs
STAIR_STEPS = 4  # stairs: this many risers, then a landing (the model has 6 boxes)
TRACKING_SHOWN = ("realized_step_length", "error_step_length", "realized_step_clearance",
                  "error_step_clearance", "stair_height_error_max")
SCALARS = {"duration": 4.0, "seed": 0, "random": 0}
OVERRIDES = {"clearance": "step_clearance", "step_length": "step_length",
             "step_velocity": "step_velocity"}
INTENT_PAD_S = 0.5  # intent beyond the rollout's end (the plan is interpolated up to it)
GUIDED_PAD = 1.0  # a guided wearer's clock may run up to 2x: plan this share more


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A parsed SPEC: factor -> values (tuple) or (lo, hi) range, plus the scalars."""

    factors: dict
    duration_s: float = SCALARS["duration"]
    seed: int = SCALARS["seed"]
    random: int = SCALARS["random"]


def parse_spec(text: str) -> SweepSpec:
    """Parse a SPEC string (module docstring); raises ConfigError naming the bad item."""
    factors, scalars = {}, dict(SCALARS)
    for item in filter(None, (part.strip() for part in text.split(";"))):
        name, sep, values = item.partition("=")
        name = name.strip()
        if not sep or not values.strip():
            raise ConfigError(f"sweep spec item {item!r} is not factor=values")
        if name not in FACTORS and name not in SCALARS and name != "subjects":
            known = ", ".join([*FACTORS, "subjects", *SCALARS])
            raise ConfigError(f"unknown sweep factor {name!r}; known: {known}")
        try:
            if name == "subjects":
                factors["subject"] = tuple(range(int(values)))
            elif name == "terrain":
                kinds = tuple(v.strip() for v in values.split(","))
                unknown = [k for k in kinds if k not in TERRAINS]
                if unknown:
                    raise ConfigError(f"unknown terrain {unknown[0]!r}; known: "
                                      f"{', '.join(TERRAINS)}")
                factors[name] = kinds
            elif name in SCALARS:
                scalars[name] = type(SCALARS[name])(float(values))
            elif ":" in values:
                lo, hi = (float(v) for v in values.split(":"))
                factors[name] = ("range", lo, hi)
            else:
                factors[name] = tuple(float(v) for v in values.split(","))
        except ValueError:
            raise ConfigError(f"sweep spec item {item!r}: values must be numbers") from None
    for name in ("strength", "guidance"):
        values = factors.get(name, ())
        bounds = values[1:] if values and values[0] == "range" else values
        if any(not 0.0 <= v <= 1.0 for v in bounds):
            raise ConfigError(f"sweep factor {name} must lie in [0, 1], got {values}")
    ranges = [n for n, v in factors.items() if v and v[0] == "range"]
    if ranges and not scalars["random"]:
        raise ConfigError(f"ranges ({', '.join(ranges)}) need random=N")
    return SweepSpec(factors, float(scalars["duration"]), int(scalars["seed"]),
                     int(scalars["random"]))


def design(spec: SweepSpec) -> list[dict]:
    """One dict of factor values per condition (defaults filled in)."""
    if spec.random:
        rng = np.random.default_rng(spec.seed)
        rows = []
        for _ in range(spec.random):
            row = dict(FACTORS)
            for name, values in spec.factors.items():
                if values[0] == "range":
                    row[name] = float(rng.uniform(values[1], values[2]))
                else:
                    row[name] = values[int(rng.integers(len(values)))]
            rows.append(row)
    else:
        names = list(spec.factors)
        rows = [dict(FACTORS) | dict(zip(names, combo, strict=True))
                for combo in itertools.product(*(spec.factors[n] for n in names))]
    for row in rows:
        row["subject"], row["mc"] = int(row["subject"]), int(row["mc"])
    return rows


@functools.cache
def _cohort(seed: int, n: int):
    from jexo.data.synthetic.subjects import sample_subjects

    return sample_subjects(n, seed)


def terrain_segments(terrain: str, speed: float, duration_s: float) -> list:
    """The wearer's segments for a terrain factor value (a level approach before slopes)."""
    from jexo.data.synthetic import terrain as ground
    from jexo.data.synthetic.terrain import Segment

    if terrain == "level":
        return [Segment(duration_s, speed_m_s=speed)]
    if terrain in ("ramp_up", "ramp_down"):
        incline = RAMP_DEG if terrain == "ramp_up" else -RAMP_DEG
        return [Segment(APPROACH_S, speed_m_s=speed),
                Segment(duration_s - APPROACH_S, terrain=ground.ramp(incline),
                        speed_m_s=speed)]
    rise = STAIR_RISE_M if terrain == "stairs_up" else -STAIR_RISE_M
    stair = ground.stairs(rise)
    # STAIR_STEPS risers: the stairs segment lasts as long as that many steps take.
    stairs_s = min(duration_s - APPROACH_S, STAIR_STEPS * stair.tread_m / speed)
    rest = duration_s - APPROACH_S - stairs_s
    segments = [Segment(APPROACH_S, speed_m_s=speed),
                Segment(stairs_s, terrain=stair, speed_m_s=speed)]
    return segments + ([Segment(rest, speed_m_s=speed)] if rest > 0 else [])


@functools.cache
def _intent(seed: int, subject: int, speed: float, duration_s: float, terrain: str = "level",
            guided: bool = False):
    import dataclasses

    from jexo.sim.plan import intent_plan

    who = _cohort(seed, max(subject + 1, 8))[subject]
    pad = INTENT_PAD_S + (GUIDED_PAD * duration_s if guided else 0.0)
    segments = terrain_segments(terrain, speed, duration_s)
    segments[-1] = dataclasses.replace(segments[-1],
                                       duration_s=segments[-1].duration_s + pad)
    return intent_plan(who, segments, seed=seed)


def command_for(row: dict) -> Command:
    """The therapist command of a design row (overrides on both legs)."""
    overrides = {f"{OVERRIDES[k]}_{side}": row[k] for k in OVERRIDES if row[k] is not None
                 for side in ("l", "r")}
    return Command(overrides, phase_advance=row["phase_advance"])


def conditions(rows: list[dict], spec: SweepSpec, config) -> list:
    """Rollout conditions for design rows (level ground; intents cached per subject/speed)."""
    from jexo.sim.plan import make_condition

    out = []
    for row in rows:
        body, plan, terrain = _intent(spec.seed, row["subject"], row["speed"], spec.duration_s,
                                      row["terrain"], row["guidance"] > 0)
        out.append(make_condition(body, plan, terrain, config=config,
                                  commands=command_for(row), closed_loop=row["closed"],
                                  k_scale=row["k_scale"], d_scale=row["d_scale"],
                                  strength=row["strength"], guidance=row["guidance"],
                                  seed=spec.seed * 100_003 + row["mc"]))
    return out


def commanded_kinds(row: dict) -> dict:
    """The row's therapist settings by feature kind (jexo.sim.tracking.KINDS), or None."""
    return {OVERRIDES[k]: row[k] for k in OVERRIDES}


def add_tracking(rows: list[dict], spec: SweepSpec, trace, *,
                 settle_strides: int | None = None) -> None:
    """Add the realized-vs-commanded columns of :mod:`jexo.sim.tracking` to each row."""
    from jexo.evaluate import timing
    from jexo.sim import tracking

    settle = tracking.SETTLE_STRIDES if settle_strides is None else settle_strides
    for i, row in enumerate(rows):
        body, plan, _ = _intent(spec.seed, row["subject"], row["speed"], spec.duration_s,
                                row["terrain"], row["guidance"] > 0)
        time = np.asarray(trace.time[i])
        walked, landed = tracking.realized_strides(
            time, trace.q[i], np.asarray(trace.root[i])[:, 2], trace.foot_load[i],
            body.thigh_m, body.shank_m)
        own, own_landed = tracking.intended_strides(plan, body.thigh_m, body.shank_m)
        reference = tracking.reference_strides(time, trace.theta_d[i],
                                               np.asarray(trace.root[i])[:, 2], walked,
                                               body.thigh_m, body.shank_m)
        row.update(tracking.tracking_summary(walked, own, commanded_kinds(row), 0.0,
                                             float(time[-1]), settle, reference))
        settle_s = walked[min(settle, len(walked) - 1)].start_s if walked else 0.0
        row.update(timing.closed_loop_lags(time, trace.theta_d[i], trace.q[i], trace.q_own[i],
                                           trace.q_intent[i], trace.phase[i], settle_s))
        if row["terrain"].startswith("stairs"):
            errors = tracking.step_height_errors(landed, own_landed, 0.5 * STAIR_RISE_M)
            row["stair_landings"] = float(len(errors))
            row["stair_height_error_max"] = (float(np.max(np.abs(errors))) if len(errors)
                                             else float("nan"))
            row["stair_height_error_median"] = (float(np.median(errors)) if len(errors)
                                                else float("nan"))


def run_sweep(model, params, step_fn, spec: SweepSpec, *, config=None, chunk: int = 64,
              mesh=None, progress: bool = True):
    """Run every condition of ``spec``; returns (rows with metrics, stacked Result).

    Conditions run ``chunk`` at a time (the last chunk padded, so one compiled shape serves
    all); ``mesh`` shards each chunk over its devices (:func:`jexo.sim.batch.device_mesh`),
    of one process or, after :func:`jexo.sim.distributed.initialize`, of all of them.
    """
    return run_rows(model, params, step_fn, design(spec), spec, config=config, chunk=chunk,
                    mesh=mesh, progress=progress)


def run_rows(model, params, step_fn, rows: list[dict], spec: SweepSpec, *, config=None,
             chunk: int = 64, mesh=None, progress: bool = True):
    """:func:`run_sweep` for design rows made elsewhere (``spec`` gives seed and duration).

    With a mesh, ``chunk`` is rounded up to a multiple of its devices and each process builds
    and places only its own rows of each chunk (:func:`jexo.sim.batch.local_rows`); the
    results are gathered onto every process. Over several processes only process 0 computes
    the table (the others get ``None`` for it) and each process logs its share and progress.
    """
    import time

    import jax

    from jexo.sim import batch as batching
    from jexo.sim.metrics import finalize
    from jexo.sim.plan import stack_conditions
    from jexo.sim.types import RolloutConfig

    config = config or RolloutConfig(duration_s=spec.duration_s)
    n = len(rows)
    chunk = max(1, min(chunk, n))
    if mesh is not None:
        chunk = batching.padded_batch(chunk, mesh)
    share = np.arange(chunk) if mesh is None else batching.local_rows(mesh, chunk)
    log = _Progress(n, chunk, share, progress)
    results = []
    for start in range(0, n, chunk):
        index = np.minimum(start + share, n - 1)  # a last, short chunk repeats the last row
        local = conditions([rows[i] for i in index], spec, config)
        length = _agreed_max(max(c.plan.q.shape[0] for c in local))
        stacked = stack_conditions(local, length=length)
        if mesh is None:
            result = batching.batch_rollout(model, params, stacked, step_fn=step_fn,
                                            config=config)
        else:
            level = all(rows[i]["terrain"] == "level" for i in range(start, min(start + chunk, n)))
            result = batching.sharded_rollout(model, params, stacked, batch=chunk,
                                              step_fn=step_fn, config=config, mesh=mesh,
                                              level=level)
        results.append(jax.tree.map(np.asarray, result))
        log.chunk_done(start)
    result = jax.tree.map(lambda *xs: np.concatenate(xs)[:n], *results)
    log.close()
    if jax.process_index() != 0:
        return None, result
    started = time.perf_counter()
    values = finalize(result.acc)
    table = [row | {k: _plain(v[i]) for k, v in values.items()} for i, row in enumerate(rows)]
    if result.trace is not None:
        add_tracking(table, spec, result.trace)
    log.note(f"table of {n} rows in {time.perf_counter() - started:.1f} s")
    return table, result


def _agreed_max(value: int) -> int:
    """The largest ``value`` over all processes (plans are padded to one length)."""
    import jax

    if jax.process_count() == 1:
        return value
    from jax.experimental import multihost_utils

    from jexo.sim.distributed import together

    return int(np.max(together("agree on the plan length", multihost_utils.process_allgather,
                               np.int32(value))))


class _Progress:
    """A progress bar on one process; log lines of each process's share over several."""

    def __init__(self, n: int, chunk: int, share: np.ndarray, enabled: bool):
        import time

        import jax
        from tqdm import tqdm

        self.n, self.chunk, self.share, self.enabled = n, chunk, share, enabled
        self.chunks = -(-n // chunk)
        self.start = time.perf_counter()
        self.first = None
        self.process, self.processes = jax.process_index(), jax.process_count()
        self.bar = None
        if self.processes == 1:
            self.bar = tqdm(total=self.chunks, desc="sweep", unit="chunk", disable=not enabled)
        else:
            self.note(f"{n} conditions in {self.chunks} chunks of {chunk} over "
                      f"{jax.device_count()} devices; this process rolls out rows "
                      f"{share[0]}-{share[-1]} of each chunk on {jax.local_device_count()} "
                      f"{jax.local_devices()[0].platform} device(s)")

    def note(self, text: str) -> None:
        if self.processes > 1:
            import sys

            print(f"[process {self.process}/{self.processes}] {text}", file=sys.stderr,
                  flush=True)

    def chunk_done(self, start: int) -> None:
        import time

        elapsed = time.perf_counter() - self.start
        if self.first is None:
            self.first = elapsed
        if self.bar is not None:
            self.bar.update()
            return
        done = min(start + self.chunk, self.n)
        self.note(f"chunk {start // self.chunk + 1}/{self.chunks} gathered: {done} of "
                  f"{self.n} conditions after {elapsed:.1f} s")

    def close(self) -> None:
        import time

        self.total = time.perf_counter() - self.start
        if self.bar is not None:
            self.bar.close()
        summary = f"first rows after {self.first:.1f} s, all {self.n} after {self.total:.1f} s"
        if self.processes > 1:
            self.note(summary)
        elif self.enabled:
            import sys

            print(f"sweep: {summary}", file=sys.stderr, flush=True)


def _plain(x):
    x = np.asarray(x)
    return bool(x) if x.dtype == bool else float(x)


def write_table(rows: list[dict], out_dir: str | Path) -> dict[str, Path]:
    """Write ``results.json`` and ``results.csv`` into ``out_dir`` (atomically); their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "results.json", "csv": out / "results.csv"}
    write_json(rows, paths["json"])
    columns = list(dict.fromkeys(c for r in rows for c in r))  # rows may differ (stairs)
    lines = [",".join(columns)]
    lines += [",".join("" if r.get(c) is None else str(r[c]) for c in columns) for r in rows]
    _write_atomically(paths["csv"], "\n".join(lines) + "\n")
    return paths


def write_json(rows: list[dict], path: str | Path) -> None:
    """The rows as a JSON list (NaN, not measured, as null), written atomically."""
    plain = [{k: None if isinstance(v, float) and v != v else v for k, v in r.items()}
             for r in rows]
    _write_atomically(Path(path), json.dumps(plain, indent=1) + "\n")


def _write_atomically(path: Path, text: str) -> None:
    import os
    import tempfile

    fd, tmp = tempfile.mkstemp(dir=path.parent or ".", prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
