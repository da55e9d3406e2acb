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
           "subject": 0, "mc": 0}
SCALARS = {"duration": 4.0, "seed": 0, "random": 0}
OVERRIDES = {"clearance": "step_clearance", "step_length": "step_length",
             "step_velocity": "step_velocity"}
INTENT_PAD_S = 0.5  # intent beyond the rollout's end (the plan is interpolated up to it)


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
            elif name in SCALARS:
                scalars[name] = type(SCALARS[name])(float(values))
            elif ":" in values:
                lo, hi = (float(v) for v in values.split(":"))
                factors[name] = ("range", lo, hi)
            else:
                factors[name] = tuple(float(v) for v in values.split(","))
        except ValueError:
            raise ConfigError(f"sweep spec item {item!r}: values must be numbers") from None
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


@functools.cache
def _intent(seed: int, subject: int, speed: float, duration_s: float):
    from jexo.data.synthetic.terrain import Segment
    from jexo.sim.plan import intent_plan

    who = _cohort(seed, max(subject + 1, 8))[subject]
    return intent_plan(who, [Segment(duration_s + INTENT_PAD_S, speed_m_s=speed)], seed=seed)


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
        body, plan, terrain = _intent(spec.seed, row["subject"], row["speed"], spec.duration_s)
        out.append(make_condition(body, plan, terrain, config=config,
                                  commands=command_for(row), closed_loop=row["closed"],
                                  k_scale=row["k_scale"], d_scale=row["d_scale"],
                                  seed=spec.seed * 100_003 + row["mc"]))
    return out


def run_sweep(model, params, controller, spec: SweepSpec, *, config=None, chunk: int = 64,
              mesh=None, progress: bool = True):
    """Run every condition of ``spec``; returns (rows with metrics, stacked Result).

    Conditions run ``chunk`` at a time (the last chunk padded, so one compiled shape serves
    all); ``mesh`` shards each chunk over its devices (:func:`jexo.sim.rollout.device_mesh`).
    """
    import jax
    from tqdm import tqdm

    from jexo.sim.metrics import finalize
    from jexo.sim.plan import stack_conditions
    from jexo.sim.rollout import RolloutConfig, batch_rollout

    config = config or RolloutConfig(duration_s=spec.duration_s)
    rows = design(spec)
    conds = conditions(rows, spec, config)
    chunk = max(1, min(chunk, len(conds)))
    results = []
    starts = range(0, len(conds), chunk)
    for start in tqdm(starts, desc="sweep", unit="chunk", disable=not progress):
        part = conds[start:start + chunk]
        part = part + [part[-1]] * (chunk - len(part))
        result = batch_rollout(model, params, stack_conditions(part), controller=controller,
                               config=config, mesh=mesh)
        results.append(jax.tree.map(np.asarray, result))
    result = jax.tree.map(lambda *xs: np.concatenate(xs)[:len(conds)], *results)
    values = finalize(result.acc)
    table = [row | {k: _plain(v[i]) for k, v in values.items()} for i, row in enumerate(rows)]
    return table, result


def _plain(x):
    x = np.asarray(x)
    return bool(x) if x.dtype == bool else float(x)


def write_table(rows: list[dict], out_dir: str | Path) -> dict[str, Path]:
    """Write ``results.json`` and ``results.csv`` into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "results.json", "csv": out / "results.csv"}
    paths["json"].write_text(json.dumps(rows, indent=1) + "\n")
    columns = list(rows[0])
    lines = [",".join(columns)]
    lines += [",".join("" if r[c] is None else str(r[c]) for c in columns) for r in rows]
    paths["csv"].write_text("\n".join(lines) + "\n")
    return paths
