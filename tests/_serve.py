"""Helpers for the serving tests: a small random-weight artefact and a generated log."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np

from jexo.data.log import read_trial, write_trial
from jexo.data.synthetic.generate import TrialSpec, generate_trial
from jexo.data.synthetic.plan import Segment
from jexo.data.synthetic.subjects import sample_subjects
from jexo.data.synthetic.terrain import LEVEL
from jexo.models import (
    ArtefactMeta,
    ControllerParams,
    CPMConfig,
    FEMConfig,
    init_controller_params,
    save_artefact,
)
from jexo.models.normalization import identity_channel_normalizer, identity_range_scaler
from jexo.names import CHANNELS, FEATURES, OUTPUTS
from jexo.serve.client import Client
from jexo.serve.protocol import SENSOR_FIELDS
from jexo.x2_constants import D_S, K_S

SMALL_FEM = FEMConfig(hidden=4, dense=8)  # tiny heads: steps take ~1 ms on 2 cores
SMALL_CPM = CPMConfig(widths=(8, 4))
SMALL_MEMBERS = 2


def small_artefact(run_dir: Path, seed: int = 0, channels: tuple[str, ...] = CHANNELS) -> Path:
    """Save a random-weight controller with tiny heads to ``run_dir``; returns ``run_dir``.

    ``channels``: the FEM's input channels (e.g. with ``MEMORY_CHANNELS``, the stride memory).

    The weights are drawn with numpy into the shapes ``init_controller_params`` gives
    (``eval_shape``, which skips its slow eager init); normalisers and gains are the ones
    it sets (identity, sigma_max 1, the paper's K_S and D_S).
    """
    fem = dataclasses.replace(SMALL_FEM, channels=len(channels))

    def init(key):
        return init_controller_params(key, fem, SMALL_CPM, SMALL_MEMBERS)

    shapes = jax.eval_shape(init, jax.random.key(seed))
    rng = np.random.default_rng(seed)

    def draw(tree):
        return jax.tree.map(lambda s: (0.3 * rng.standard_normal(s.shape)).astype(s.dtype), tree)

    params = ControllerParams(
        fem=draw(shapes.fem), cpm=draw(shapes.cpm),
        channel_norm=identity_channel_normalizer(fem.channels),
        feature_scale=identity_range_scaler(len(FEATURES)),
        output_scale=identity_range_scaler(len(OUTPUTS)),
        sigma_max=np.ones(len(OUTPUTS), np.float32),
        k_s=np.asarray(K_S, np.float32), d_s=np.asarray(D_S, np.float32))
    save_artefact(run_dir, params, ArtefactMeta(fem=fem, cpm=SMALL_CPM, members=SMALL_MEMBERS,
                                                channels=tuple(channels)))
    return run_dir


def generated_log(directory: Path, seconds: float = 6.0, seed: int = 0) -> Path:
    """Write a synthetic level walk logged like the X2 (333 Hz, jittery); returns the CSV."""
    subject = sample_subjects(1, seed)[0]
    spec = TrialSpec("serve_walk", "level", (Segment(seconds, LEVEL, 1.0),))
    columns, meta, _ = generate_trial(subject, spec, "transparent", np.random.default_rng(seed))
    return write_trial(directory / "serve_walk.csv", columns, meta)


def log_samples(csv_path: Path, repeat: int = 1):
    """A log as sample dicts (``time`` + sensor columns), read with ``read_trial``,
    ``repeat`` times end to end with the time base continued."""
    columns = read_trial(csv_path).columns
    time = columns["time"]
    period = time[-1] - time[0] + np.median(np.diff(time))
    for r in range(repeat):
        for i in range(len(time)):
            yield {"time": float(time[i] + r * period),
                   **{name: float(columns[name][i]) for name in SENSOR_FIELDS}}


class SteppedClient(Client):
    """A client of an in-process server whose every exchange waits, after its reply, until
    the server's step thread has processed the sample: the replies are then deterministic
    (each carries the reference after the sample before it), as at 333 Hz with a step that
    keeps up."""

    def __init__(self, server, timeout_s: float = 5.0):
        super().__init__(server.udp_address, timeout_s)
        self.stepper = server.udp.stepper

    def exchange(self, sample: dict):
        reply = super().exchange(sample)
        # (generous: a recompilation on a loaded 2-core machine takes tens of seconds)
        assert self.stepper.wait_idle(timeout_s=120), "the step thread did not catch up"
        return reply


def c_client_input(samples) -> str:
    """Samples as the C client reads them on stdin: time then SENSOR_FIELDS, one per line."""
    return "".join(" ".join(repr(s[k]) for k in ("time", *SENSOR_FIELDS)) + "\n"
                   for s in samples)


def parse_c_line(line: str) -> dict:
    """One ``ref name=value ...`` line the C client prints for a reply."""
    head, *fields = line.split()
    assert head == "ref"
    parsed = {}
    for field in fields:
        name, value = field.split("=")
        parsed[name] = ([float(v) for v in value.split(",")] if "," in value
                        else float(value) if "." in value else int(value))
    return parsed
