"""Stride memory: the labels' previous stride, causally, the same in training, serving and
simulation; no look-ahead (a leaky memory fails the same check); "no stride yet" first."""

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _logs import jittery_time, walk_columns
from _serve import small_artefact

from jexo import names
from jexo.data import stride_memory, window
from jexo.data.dataset import load_dataset
from jexo.data.log import make_trial
from jexo.data.pipeline import PipelineConfig, process_trial
from jexo.errors import ConfigError, JexoError
from jexo.models.artefact import load_artefact
from jexo.propagate.command import neutral_command
from jexo.propagate.controller import Controller, load
from jexo.propagate.driver import RealtimeController
from jexo.propagate.realtime import RealtimeConfig, Sample, init_state, serve_step
from jexo.propagate.step import Reference

META = {"subject_id": "s01", "trial_condition": "level", "controller_condition": "transparent",
        "nominal_rate_hz": 333.0}
MEMORY = PipelineConfig(stride_memory=True)
WINDOW = MEMORY.window_config()
M = len(names.MEMORY_CHANNELS)
STRIDE_S = 1.1


def walk_log(seconds=10.0, seed=0, standing_s=0.0, amplitude=None):
    """The constructed walk (loads crossing 20 % exactly at the strikes), jittery 333 Hz, its
    hip amplitude slowly changing so that every stride has its own step length; optionally
    standing still with noisy loads for the first ``standing_s``."""
    time = jittery_time(seconds, seed=seed)
    amplitude = 0.25 + 0.08 * np.sin(2 * np.pi * time / 4.7) if amplitude is None else amplitude
    cols = walk_columns(time, stride_s=STRIDE_S, first_strike_s=standing_s + 0.3,
                        amplitude=amplitude, knee_swing=0.0 if standing_s else 0.4)
    if standing_s:
        still = time < standing_s
        rng = np.random.default_rng(seed)
        for leg in names.SIDES:
            cols[f"hip_{leg}"][still] = 0.0
            cols[f"fsr_{leg}"][still] = 100.0 + rng.normal(0.0, 2.0, still.sum())
    cols |= {"d" + j: np.gradient(cols[j], time) for j in names.JOINTS}
    trial = make_trial({c: cols[c] for c in ("time", *names.RAW_COLUMNS)}, META, name="walk")
    return trial, np.column_stack([cols[c] for c in names.RAW_COLUMNS])


@pytest.fixture(scope="module")
def walk():
    trial, values = walk_log()
    return trial, values, process_trial(trial, MEMORY)


def memory_of(processed, leg):
    """(T, 5) one leg's memory channels: valid, h, l, c, v."""
    j = names.SIDES.index(leg) * 5
    return processed.memory[:, j:j + 5]


def test_the_memory_holds_the_labels_last_completed_stride(walk):
    # Independent reference: the offline pipeline's strides (whole-trial heel strikes, 101
    # path points in float64). Between a stride's landing and the next one of that leg, the
    # memory holds that stride's features.
    # The left foot is in swing when the log begins: its first load rise is the one that
    # shows its load range, and a rise before the range is known is no strike (it could be
    # a weight shift), so its first offline stride is "no stride yet" here. The right foot
    # begins in stance: its range is known before its first strike.
    _, _, processed = walk
    step_lengths = set()
    for leg in names.SIDES:
        strides = [s for s in processed.strides if s.leg == leg]
        assert len(strides) >= 6
        memory = memory_of(processed, leg)
        for i, (stride, following) in enumerate(zip(strides, strides[1:], strict=False)):
            inside = ((processed.time > stride.end_s + 0.011)
                      & (processed.time < following.end_s - 0.011))
            assert inside.sum() > 50
            if leg == "l" and i == 0:
                assert np.all(memory[inside] == 0.0)
                continue
            assert np.all(memory[inside, 0] == 1.0)
            h, length, clearance, velocity = stride.features()
            np.testing.assert_allclose(memory[inside][:, [1, 2, 4]], np.broadcast_to(
                (h, length, velocity), (inside.sum(), 3)), rtol=0, atol=1e-6)
            # Clearance: the highest sample vs the highest of 101 interpolated path points.
            assert np.all((memory[inside, 3] >= clearance - 1e-6)
                          & (memory[inside, 3] <= clearance + 1e-4))
            step_lengths.add(round(stride.step_length_m, 3))
    assert len(step_lengths) >= 8  # every stride its own: the memory is the most recent one


def test_first_strides_have_no_stride_yet_not_a_strike_from_standing():
    # Standing still first (noisy loads, both feet loaded): the range that a foot's load
    # establishes when walking starts is no strike; each leg's memory is "no stride yet"
    # (valid 0, features 0) until its first complete stride, as in the offline labels.
    trial, _ = walk_log(standing_s=2.0, seed=1)
    processed = process_trial(trial, MEMORY)
    for leg in names.SIDES:
        first = min((s for s in processed.strides if s.leg == leg), key=lambda s: s.end_s)
        assert first.start_s > 2.0
        memory = memory_of(processed, leg)
        before = processed.time < first.end_s - 0.011
        after = processed.time > first.end_s + 0.011
        assert before.sum() > 300 and np.all(memory[before] == 0.0)
        assert np.all(memory[after, 0] == 1.0)
        h, length, clearance, velocity = first.features()
        np.testing.assert_allclose(memory[after, 1:4][0], (h, length, clearance), rtol=0,
                                   atol=1e-4)
        # The stride's start: while a foot's full load is not yet seen (here the left foot's
        # first rise after standing), its 20 % comes a little early (~3 ms).
        np.testing.assert_allclose(memory[after, 4][0], velocity, rtol=5e-3)


@jax.jit
def served_fem_windows(dt, values):
    """serve_step over the samples with the memory on: the FEM's input after each."""
    config = RealtimeConfig(window=WINDOW)

    def recording_step(w, command, key):
        zeros = jnp.zeros(12)
        return Reference(zeros, zeros, w[-1, :4], w[0, :4], jnp.ones(4), jnp.ones(4))

    serve = partial(serve_step, step_fn=recording_step, config=config)

    def body(state, sample):
        state, _ = serve(state, Sample(*sample), neutral_command(), jax.random.key(0))
        return state, window.fem_window(state.window, config.window)

    return jax.lax.scan(body, init_state(config), (dt, values))[1]


def test_the_real_time_loop_has_the_training_windows_memory(walk):
    trial, values, processed = walk
    data = load_dataset([processed], MEMORY)
    assert data.channels == names.CHANNELS + names.MEMORY_CHANNELS
    assert data.windows.shape[1:] == (names.WINDOW_LENGTH, len(names.CHANNELS) + M)
    memory = data.windows[:, :, -M:]
    assert np.all(memory == memory[:, :1])  # constant over each window
    assert 0.5 < memory[:, 0, 0].mean() < 1.0  # "no stride yet" first, then strides
    grid = window.run_log(trial.time, values, WINDOW)
    ends = np.searchsorted(processed.time, data.time)
    after = grid.sample[ends]  # the sample whose push completed each training window
    dt = np.diff(trial.time, prepend=trial.time[0]).astype(np.float32)
    served = np.asarray(served_fem_windows(dt, values.astype(np.float32)))[after]
    channels = len(names.CHANNELS)
    np.testing.assert_array_equal(data.windows[..., :channels], served[..., :channels])
    # The same float32 arithmetic, compiled in two programs: the memory to 1-2 ulps.
    np.testing.assert_allclose(data.windows[..., channels:], served[..., channels:],
                               rtol=3e-7, atol=1e-9)
    assert np.array_equal(data.windows[..., channels] > 0, served[..., channels] > 0)


# --- No look-ahead ---------------------------------------------------------------------

def perturbed_after(trial, k):
    """The log with every sample after index k changed: longer steps, heavier loads."""
    columns = dict(trial.columns)
    later = np.arange(len(trial.time)) > k
    for leg in names.SIDES:
        columns[f"hip_{leg}"] = np.where(later, 1.3 * columns[f"hip_{leg}"],
                                         columns[f"hip_{leg}"])
        columns[f"fsr_{leg}"] = np.where(later, 1.8 * columns[f"fsr_{leg}"] + 5.0,
                                         columns[f"fsr_{leg}"])
    return make_trial({"time": trial.time, **columns}, trial.meta, name=trial.name)


def causal_memory(trial):
    """jexo's memory at each 100 Hz point, and the raw sample whose push completed it."""
    processed = process_trial(trial, MEMORY)
    grid = window.run_log(trial.time, np.column_stack(
        [trial.columns[c] for c in names.RAW_COLUMNS]), WINDOW)
    assert np.array_equal(grid.memory, processed.memory)
    return processed.memory, grid.sample


def labels_as_memory(trial):
    """Leaky: the labels' features at each point (those of the stride in progress, known
    only at its landing)."""
    memory, sample = causal_memory(trial)
    features = process_trial(trial, MEMORY).features
    kinds = [names.FEATURES.index(f"{k}_{s}") for s in names.SIDES
             for k in ("step_height", "step_length", "step_clearance", "step_velocity")]
    return features[:, kinds], sample


def offline_strides_as_memory(trial):
    """Leaky, subtly: only landings before the point, but detected offline with the whole
    trial's load percentiles (which later samples move)."""
    processed = process_trial(trial, MEMORY)
    _, sample = causal_memory(trial)
    memory = np.zeros((len(processed.time), 8))
    for stride in processed.strides:
        j = names.SIDES.index(stride.leg) * 4
        memory[trial.time[sample] >= stride.end_s, j:j + 4] = stride.features()
    return memory, sample


def changes_before(memory_fn, trial, k):
    """Whether changing the samples after index k changes any memory completed by a sample
    up to k."""
    memory, sample = memory_fn(trial)
    changed, sample_changed = memory_fn(perturbed_after(trial, k))
    np.testing.assert_array_equal(sample, sample_changed)
    done = sample <= k
    assert done.sum() > 400 and (~done).sum() > 300
    return not np.array_equal(memory[done], changed[done], equal_nan=True)


def test_the_memory_never_uses_a_sample_after_the_windows_last(walk):
    trial, _, _ = walk
    for k in (1700, 1789, 2200):  # anywhere in a stride (a strike at ~1.76 s * 333 Hz)
        assert not changes_before(causal_memory, trial, k)
        # The same check catches a memory that looks ahead, grossly or subtly.
        assert changes_before(labels_as_memory, trial, k)
        assert changes_before(offline_strides_as_memory, trial, k)
    # ... and so do the whole training windows (channels and memory) that end by then.
    k = 1789
    data = load_dataset([trial], MEMORY)
    changed = load_dataset([perturbed_after(trial, k)], MEMORY)
    done = data.time <= trial.time[k]
    assert done.sum() > 50
    np.testing.assert_array_equal(data.windows[done], changed.windows[: done.sum()])


# --- The simulation's function: the memory alone, jitted, vmapped ---------------------

TICK_S = 0.003


def test_push_alone_in_a_vmapped_scan_is_the_windows_memory():
    # The MJX rollout's window stage: stride_memory.push in its scan with the fixed tick,
    # one stream per wearer (traced segment lengths), vmapped.
    time = np.arange(int(8.0 / TICK_S)) * TICK_S
    trial, values = walk_log(amplitude=0.3)
    values = np.column_stack([np.interp(time, trial.time, values[:, j])
                              for j in range(values.shape[1])]).astype(np.float32)
    lengths = np.array([[0.40, 0.41], [0.46, 0.44]], np.float32)

    @jax.jit
    @partial(jax.vmap, in_axes=(0, None))
    def memories(segment_lengths, values):
        def body(memory, raw):
            memory = stride_memory.push(memory, TICK_S, raw, segment_lengths)
            return memory, stride_memory.channels(memory)

        return jax.lax.scan(body, stride_memory.init(), values)[1]

    got = np.asarray(memories(jnp.asarray(lengths), jnp.asarray(values)))
    for b in range(2):
        grid = window.run_log(time, values, WINDOW, segment_lengths=tuple(lengths[b]))
        np.testing.assert_allclose(got[b][grid.sample], grid.memory, rtol=0, atol=1e-5)
        assert grid.memory[-1, 0] == 1.0
    # Longer segments, longer steps: the wearer's geometry reaches the memory.
    assert got[1, -1, 2] > 1.05 * got[0, -1, 2]


# --- An option of the artefact: serving with and without it, mismatches refused --------

def test_a_memory_controller_serves_and_a_mismatch_is_refused(tmp_path, walk):
    trial, values, _ = walk
    run = small_artefact(tmp_path / "memory", channels=names.CHANNELS + names.MEMORY_CHANNELS)
    params, meta = load_artefact(run)
    assert meta.channels[-M:] == names.MEMORY_CHANNELS and meta.fem.channels == 25
    assert PipelineConfig.for_controller(meta.channels) == MEMORY
    realtime = RealtimeController(load(run))
    assert realtime.config.window.memory
    plain = RealtimeController(load(small_artefact(tmp_path / "plain")))
    assert not plain.config.window.memory
    grid = window.run_log(trial.time, values, WINDOW)
    k = grid.sample[np.searchsorted(grid.sample, 1200)]  # a sample that completes a point
    for controller in (realtime, plain):
        for i in range(k + 1):
            tick = controller.push(values[i], float(trial.time[i]))
        assert np.all(np.isfinite(tick.reference.theta_d))
    # The controller's memory is the training windows' (grid point written by sample k).
    np.testing.assert_allclose(
        np.asarray(stride_memory.channels(realtime.state.window.memory)),
        grid.memory[np.flatnonzero(grid.sample == k)[-1]], rtol=3e-7, atol=1e-9)
    assert grid.memory[np.flatnonzero(grid.sample == k)[-1]][0] == 1.0

    partial_memory = dataclasses.replace(meta, channels=names.CHANNELS
                                         + names.MEMORY_CHANNELS[:5])
    with pytest.raises(ConfigError, match="stride memory"):
        RealtimeController(Controller.from_params(params, partial_memory))
    with pytest.raises(ConfigError, match="stride memory"):
        PipelineConfig.for_controller(partial_memory.channels)


def test_training_refuses_a_dataset_without_the_configured_memory(walk):
    from jexo.train.config import preset
    from jexo.train.fit import train_controller

    _, _, processed = walk
    data = load_dataset([processed], MEMORY)
    with pytest.raises(JexoError, match="stride memory"):
        train_controller(data, preset("tiny"), progress=False)
    with pytest.raises(JexoError, match="processed with the stride memory"):
        load_dataset([processed])
