"""The one causal window: push against a plain float64 loop, and the same windows in training
(the dataset), serving (serve_step) and simulation (a scan with the rollout's fixed tick)."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _logs import jittery_time, walk_columns

from jexo import names
from jexo.data import window
from jexo.data.channels import compute_channels
from jexo.data.dataset import load_dataset
from jexo.data.log import make_trial
from jexo.data.pipeline import process_trial
from jexo.propagate.command import neutral_command
from jexo.propagate.realtime import RealtimeConfig, Sample, init_state, ordered_window, serve_step
from jexo.propagate.step import Reference

CFG = window.WindowConfig()
META = {"subject_id": "s01", "trial_condition": "level", "controller_condition": "transparent",
        "nominal_rate_hz": 333.0}


def x64():
    """float64 on for a block (``jax.enable_x64`` in new jax, ``jax.experimental`` before)."""
    if hasattr(jax, "enable_x64"):
        return jax.enable_x64(True)
    from jax.experimental import enable_x64

    return enable_x64()


def walk_samples(time):
    """A constructed walk (jexo's test walk, with knee swing and torques) in RAW_COLUMNS order."""
    cols = walk_columns(time, stride_s=1.1, first_strike_s=0.2, amplitude=0.3, knee_swing=0.5)
    cols |= {"d" + j: np.gradient(cols[j], time) for j in names.JOINTS}
    cols |= {f"tau_{j}": 3.0 * np.sin(7.0 * time + k) for k, j in enumerate(names.JOINTS)}
    return cols, np.column_stack([cols[c] for c in names.RAW_COLUMNS])


def reference_windows(dt, values, cfg=CFG):
    """The window after each sample by a plain float64 loop over the definition: accepted
    samples (finite, in bounds, time moving forward) joined by straight lines, a grid at
    anchor + k / rate from each restart (first sample, or a gap > max_gap_s), channels of the
    grid points, the last window_length of them. Returns (windows list, emitted (n,))."""
    lower, upper = np.asarray(cfg.lower), np.asarray(cfg.upper)
    t = np.cumsum(np.where(np.isfinite(dt), dt, 0.0))  # the stream's clock
    last = None  # (time, values) of the last accepted sample
    anchor, count, points = 0.0, 0, []
    windows, emitted = [], []
    for k in range(len(dt)):
        v = values[k].astype(np.float64)
        good = (np.all(np.isfinite(v)) and np.all(v >= lower) and np.all(v <= upper)
                and np.isfinite(dt[k]) and (dt[k] > 0 or last is None))
        new = []
        if good and (last is None or t[k] - last[0] > cfg.max_gap_s):
            anchor, count, points = t[k], 1, []
            new = [v]
        elif good:
            while anchor + count / cfg.rate_hz <= t[k] + 1e-12:
                w = (anchor + count / cfg.rate_hz - last[0]) / (t[k] - last[0])
                new.append(last[1] + w * (v - last[1]))
                count += 1
        if good:
            last = (t[k], v)
        for p in new:
            points.append(compute_channels(dict(zip(names.RAW_COLUMNS, p, strict=True))))
        points = points[-cfg.window_length:]
        windows.append(np.array(points).reshape(-1, len(cfg.channels)))
        emitted.append(len(new))
    return windows, np.array(emitted)


@partial(jax.jit, static_argnames="cfg")
def pushed_windows(dt, values, cfg=CFG):
    """push in a scan: the ordered window, its fill and the PushInfo after each sample."""
    def body(state, sample):
        state, info = window.push(state, sample[0], sample[1], cfg)
        return state, (window.ordered(state), state.filled, info)

    return jax.lax.scan(body, window.init(cfg, jnp.asarray(values).dtype), (dt, values))[1]


def assert_matches_reference(dt, values, atol):
    got, filled, info = pushed_windows(jnp.asarray(dt), jnp.asarray(values))
    want, emitted = reference_windows(np.asarray(dt, np.float64), np.asarray(values))
    np.testing.assert_array_equal(info.emitted, emitted)
    for k, w in enumerate(want):
        assert int(filled[k]) == len(w)
        np.testing.assert_allclose(np.asarray(got[k])[len(got[k]) - len(w):], w, atol=atol,
                                   err_msg=f"window after sample {k}")
    return info


def jittery_stream(seconds=2.0, seed=0):
    time = jittery_time(seconds, jitter=0.3, seed=seed) + 5.0
    _, values = walk_samples(time)
    return np.diff(time, prepend=time[0]).astype(np.float32), values.astype(np.float32)


def test_push_follows_the_plain_loop_on_jittery_samples():
    dt, values = jittery_stream()
    info = assert_matches_reference(dt, values, atol=3e-5)
    assert bool(info.restart[0]) and not np.any(np.asarray(info.restart[1:]))


def test_rejected_samples_are_skipped_and_a_long_gap_restarts():
    dt, values = jittery_stream(seed=1)
    values[100, 0] = np.nan  # not finite
    values[200, 4] = 25.0  # dhip_l beyond 20 rad/s: implausible
    dt[300] = 0.0  # time not moving forward
    values[400:412, 2] = np.inf  # 12 bad samples (~36 ms): bridged, under max_gap_s
    values[500:520, 2] = np.inf  # 20 bad samples (~60 ms): the window restarts after them
    info = assert_matches_reference(dt, values, atol=3e-5)
    good, restart, gap = (np.asarray(x) for x in (info.good, info.restart, info.gap))
    assert not good[[100, 200, 300]].any() and not good[400:412].any()
    assert np.flatnonzero(restart).tolist() == [0, 520] and np.flatnonzero(gap).tolist() == [520]


def test_a_dropped_stretch_longer_than_max_gap_restarts():
    dt, values = jittery_stream(seed=2)
    dt[250] += 0.06  # samples dropped by the network: 60 ms without any sample
    info = assert_matches_reference(dt, values, atol=3e-5)
    assert np.flatnonzero(np.asarray(info.gap)).tolist() == [250]


def test_push_in_float64_follows_the_plain_loop_to_float64_precision():
    dt, values = jittery_stream(seed=3)
    with x64():
        assert_matches_reference(dt.astype(np.float64), values.astype(np.float64), atol=1e-12)


def test_push_vmaps_over_streams_in_float32_and_float64():
    streams = [jittery_stream(seed=s) for s in (4, 5)]
    dt = np.stack([s[0] for s in streams])
    values = np.stack([s[1] for s in streams])
    batched = jax.vmap(pushed_windows)(jnp.asarray(dt), jnp.asarray(values))[0]
    for b in range(2):
        np.testing.assert_array_equal(batched[b], pushed_windows(dt[b], values[b])[0])
    with x64():
        batched64 = jax.vmap(pushed_windows)(jnp.asarray(dt, jnp.float64),
                                             jnp.asarray(values, jnp.float64))[0]
        assert batched64.dtype == jnp.float64
    np.testing.assert_allclose(batched64, batched, atol=3e-5)


# --- The same windows in training, serving and simulation ----------------------------------

TICK_S = 0.003  # the rollout's control tick (3 x 1 ms physics steps)


def recording_step(w, command, key):
    """A stand-in controller that does not look at its window (serve_step's state has it)."""
    zeros = jnp.zeros(12)
    return Reference(zeros, zeros, w[-1, :4], w[0, :4], jnp.ones(4), jnp.ones(4))


@jax.jit
def served_windows(dt, values):
    """serve_step over the samples, as the real-time loop runs: the window after each."""
    serve = partial(serve_step, step_fn=recording_step, config=RealtimeConfig())

    def body(state, sample):
        state, _ = serve(state, Sample(*sample), neutral_command(), jax.random.key(0))
        return state, ordered_window(state)

    return jax.lax.scan(body, init_state(RealtimeConfig()), (dt, values))[1]


@pytest.fixture(scope="module")
def fixed_tick_log():
    """A walk sampled at the rollout's fixed tick, as a log (times k * tick)."""
    time = np.arange(int(8.0 / TICK_S)) * TICK_S
    cols, values = walk_samples(time)
    trial = make_trial({"time": time, **{c: cols[c] for c in names.RAW_COLUMNS}},
                       META, name="tick")
    return trial, values


def test_training_serving_and_simulation_windows_are_the_same(fixed_tick_log):
    trial, values = fixed_tick_log
    processed = process_trial(trial)
    data = load_dataset([processed])
    assert len(data) > 100
    grid = window.run_log(trial.time, values)
    ends = np.searchsorted(processed.time, data.time)
    assert np.array_equal(processed.time[ends], data.time)
    after = grid.sample[ends]  # the sample whose push completed each training window

    # (b) serving: the log's samples streamed through serve_step (dt from float64 times).
    dt = np.diff(trial.time, prepend=trial.time[0]).astype(np.float32)
    served = np.asarray(served_windows(dt, values.astype(np.float32)))[after]
    np.testing.assert_array_equal(data.windows, served)  # same arithmetic: bitwise

    # (c) simulation: push in a scan with the fixed tick as dt, as the rollout drives it.
    simulated = np.asarray(pushed_windows(jnp.full(len(values), TICK_S, jnp.float32),
                                          jnp.asarray(values, jnp.float32))[0])[after]
    # dt = float32(0.003) instead of float32(t_k - t_k-1): the grid phase differs by a few
    # float32 ulps of a tick, i.e. ~1e-9 s.
    np.testing.assert_allclose(simulated, data.windows, rtol=0, atol=2e-5)
    # ... and in float64 (as the simulation's float64 test runs): the float64 resampling.
    with x64():
        simulated64 = np.asarray(pushed_windows(jnp.full(len(values), TICK_S, jnp.float64),
                                                jnp.asarray(values, jnp.float64))[0])[after]
    reference = float64_channels(trial, values, processed.time)
    want = np.stack([reference[e - names.WINDOW_LENGTH + 1:e + 1] for e in ends])
    np.testing.assert_allclose(simulated64, want, rtol=0, atol=1e-9)


def float64_channels(trial, values, grid):
    """The pipeline before the window: np.interp onto the grid, channels in float64."""
    raw = {c: np.interp(grid, trial.time, values[:, j]) for j, c in
           enumerate(names.RAW_COLUMNS)}
    return compute_channels(raw)


def test_training_windows_equal_the_float64_resampling_to_float32_precision():
    # Jittery 333 Hz samples, as the X2 streams: the float32 grid phase's round-off (a few
    # ulps of each dt) averages out instead of adding up as with a constant dt.
    time = jittery_time(8.0, seed=9)
    cols, values = walk_samples(time)
    trial = make_trial({"time": time, **{c: cols[c] for c in names.RAW_COLUMNS}}, META,
                       name="jittery")
    processed = process_trial(trial)
    grid = processed.time[0] + np.arange(len(processed.time)) / names.SAMPLE_RATE_HZ
    np.testing.assert_array_equal(processed.time, grid)
    np.testing.assert_allclose(processed.channels, float64_channels(trial, values, grid),
                               rtol=0, atol=1e-6)


def test_a_log_with_a_gap_drops_the_windows_that_span_it():
    time = jittery_time(6.0, seed=7)
    time[1000:] += 0.08  # 80 ms without samples: the real-time window restarts there
    cols, _ = walk_samples(time)
    trial = make_trial({"time": time, **{c: cols[c] for c in names.RAW_COLUMNS}}, META,
                       name="gap")
    processed = process_trial(trial)
    restart = time[1000]
    assert np.sum(processed.since_restart == 0) == 2
    assert processed.time[processed.since_restart == 0][1] == restart
    data = load_dataset([processed])
    starts = data.time - (names.WINDOW_LENGTH - 1) / names.SAMPLE_RATE_HZ
    spans = (starts < restart - 1e-9) & (data.time >= restart)
    assert len(data) > 0 and not spans.any()


def test_run_log_refuses_samples_of_the_wrong_shape():
    with pytest.raises(ValueError, match="RAW_COLUMNS"):
        window.run_log(np.arange(10.0), np.zeros((10, 14)))
