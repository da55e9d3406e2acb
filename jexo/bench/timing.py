"""How a benchmark times a call: rounds of repeats after warm-up, first call timed apart."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import jax


@dataclasses.dataclass(frozen=True)
class Timing:
    """How much to time: ``rounds`` x ``repeats`` calls after ``warmup`` untimed ones."""

    repeats: int = 200
    rounds: int = 5
    warmup: int = 10


QUICK = Timing(repeats=20, rounds=2, warmup=2)


def time_calls(fn: Callable, args: tuple, timing: Timing) -> tuple[list[list[float]], float]:
    """(seconds per call, per round), seconds of the first call (compile for a jitted fn).

    Every call is wall-clock up to ``block_until_ready`` of its result.
    """
    start = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - start
    for _ in range(timing.warmup):
        jax.block_until_ready(fn(*args))
    rounds = []
    for _ in range(timing.rounds):
        times = []
        for _ in range(timing.repeats):
            start = time.perf_counter()
            jax.block_until_ready(fn(*args))
            times.append(time.perf_counter() - start)
        rounds.append(times)
    return rounds, first
