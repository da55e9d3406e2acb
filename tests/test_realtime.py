"""The real-time loop: resampling against numpy on the same samples, fallbacks, step rate.

The pure-function tests drive ``serve_step`` with a ``lax.scan`` over samples (as an MJX
rollout does) and a cheap stand-in ``step_fn`` that copies parts of the window it receives
into the Reference, so the test sees exactly which window the controller got.
"""

from functools import cache, partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from propagate_fixtures import random_params

from jexo.data.channels import compute_channels
from jexo.names import RAW_COLUMNS
from jexo.propagate.command import neutral_command
from jexo.propagate.controller import Controller
from jexo.propagate.driver import RealtimeController
from jexo.propagate.realtime import (
    BAD_OUTPUT,
    BAD_SENSOR,
    OK,
    SENSOR_GAP,
    WINDOW_FILLING,
    RealtimeConfig,
    Sample,
    init_state,
    ordered_window,
    serve_step,
)
from jexo.propagate.step import Reference

K_FAKE, D_FAKE = 10.0, 1.0


def fake_step(window, command, key):
    """theta_d = newest grid point's joint angles, dtheta_d = oldest point's; K, D fixed."""
    return Reference(window.mean(0)[:12], jnp.ones(12), window[-1, :4], window[0, :4],
                     jnp.full(4, K_FAKE), jnp.full(4, D_FAKE))


def stream(n=400, seed=0, drop=0.05):
    """Jittery ~333 Hz samples of smooth signals: times (n,) float64, values (n, 15)."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.0025, 0.0035, n + int(n * drop) + 5)) + 12.345
    t = np.sort(rng.choice(t, n, replace=False))  # drop random samples
    phase = 2 * np.pi * 1.0 * t
    values = np.stack([a * np.sin(phase * f + p) + o for a, f, p, o in
                       rng.uniform([0.1, 0.5, 0, 0.2], [0.5, 1.5, 6, 0.4], (15, 4))], axis=1)
    return t, values.astype(np.float32)


def run_one(dt, values, config, step_fn=fake_step):
    """Feed all samples through serve_step in a scan: final state, per-tick outputs."""
    serve = partial(serve_step, step_fn=step_fn, config=config)

    def body(state, sample):
        state, ref = serve(state, sample, neutral_command(), jax.random.key(0))
        return state, (ref, state.status, state.counters.steps)

    return jax.lax.scan(body, init_state(config), Sample(dt, values))


@cache
def runner(config, step_fn):
    return jax.jit(partial(run_one, config=config, step_fn=step_fn))


def run(t, values, config=None, step_fn=fake_step):
    """run_one, jitted once per config, on float64 times (dt computed in float64)."""
    dt = np.diff(t, prepend=t[0]).astype(np.float32)
    return runner(config or RealtimeConfig(), step_fn)(jnp.asarray(dt), jnp.asarray(values))


def direct_window(t, values, upto=None):
    """numpy: resample the same samples onto the 100 Hz grid, channels, last 30 points."""
    t, values = t[:upto], values[:upto]
    grid = t[0] + np.arange(int(np.floor((t[-1] - t[0]) * 100 + 1e-9)) + 1) / 100
    raw = {c: np.interp(grid, t, values[:, j].astype(np.float64))
           for j, c in enumerate(RAW_COLUMNS)}
    return compute_channels(raw)[-30:], len(grid)


def test_resampling_matches_direct_resampling_of_the_same_samples():
    t, values = stream()
    state, _ = run(t, values)
    want, n_grid = direct_window(t, values)
    np.testing.assert_allclose(ordered_window(state), want, atol=2e-5)
    assert int(state.counters.grid_points) == n_grid


def test_fallback_until_the_window_is_full():
    t, values = stream(seed=1)
    _, (refs, status, steps) = run(t, values)
    first_full = int(np.searchsorted(t, t[0] + 0.29 - 1e-9))  # the sample completing point 30
    assert np.all(np.asarray(status[:first_full]) == WINDOW_FILLING)
    assert np.all(np.asarray(refs.K[:first_full]) == 0) and np.all(refs.D[:first_full] == 0)
    assert np.all(np.asarray(status[first_full:]) == OK)
    assert np.all(np.asarray(refs.K[first_full:]) == K_FAKE)
    assert int(steps[first_full]) == 1


@pytest.mark.parametrize("bad", [np.nan, np.inf, 5.0])  # 5 rad hip: beyond the joint range
def test_bad_sample_falls_back_for_that_tick_only(bad):
    t, values = stream(seed=2)
    values[200, 0] = bad
    state, (refs, status, _) = run(t, values)
    assert int(status[200]) == BAD_SENSOR and np.all(np.asarray(refs.K[200]) == 0)
    assert int(status[199]) == OK and int(status[201]) == OK
    assert int(state.counters.rejected) == 1
    keep = np.arange(len(t)) != 200  # the window is as if that sample had been dropped
    np.testing.assert_allclose(ordered_window(state), direct_window(t[keep], values[keep])[0],
                               atol=2e-5)


def nan_after_half_a_second(window, command, key):
    """A controller that breaks: NaN references once the newest hip_l value exceeds 0.3."""
    ref = fake_step(window, command, key)
    return ref._replace(theta_d=jnp.where(window[-1, 0] > 0.3, jnp.nan, ref.theta_d))


def test_non_finite_step_output_is_dropped_and_held_transparent():
    t, values = stream(seed=8)
    _, (refs, status, _) = run(t, values, step_fn=nan_after_half_a_second)
    status, theta = np.asarray(status), np.asarray(refs.theta_d)
    assert np.all(np.isfinite(theta)) and np.all(np.asarray(refs.K)[status != OK] == 0)
    full = int(np.searchsorted(t, t[0] + 0.29 - 1e-9))
    newest = np.array([direct_window(t, values, i + 1)[0][-1, 0] for i in range(full, len(t))])
    clear = np.abs(newest - 0.3) > 1e-4  # away from the threshold
    broken = (status[full:] == BAD_OUTPUT)[clear]
    np.testing.assert_array_equal(broken, newest[clear] > 0.3)  # step every sample: no hold
    assert broken.any() and not broken.all() and np.all(status[full:][clear][~broken] == OK)


def test_long_gap_restarts_the_window():
    t, values = stream(seed=3, drop=0.0)
    gap = (t > t[0] + 0.6) & (t < t[0] + 0.7)  # 100 ms without samples > max_gap_s
    t, values = t[~gap], values[~gap]
    after = int(np.argmax(t > t[0] + 0.7))
    _, (refs, status, _) = run(t, values)
    assert int(status[after - 1]) == OK and int(status[after]) == SENSOR_GAP
    refill = int(np.searchsorted(t, t[after] + 0.29 - 1e-9))
    assert np.all(np.asarray(status[after + 1:refill]) == WINDOW_FILLING)
    assert np.all(np.asarray(refs.K[after:refill]) == 0)
    assert np.all(np.asarray(status[refill:]) == OK)


@pytest.mark.parametrize("every", [1, 3, 7])
def test_reference_updates_at_the_configured_rate(every):
    t, values = stream(seed=4)
    _, (refs, status, steps) = run(t, values, RealtimeConfig(step_every=every))
    steps = np.asarray(steps)
    stepped = np.flatnonzero(np.diff(steps, prepend=0) > 0)
    assert np.all(np.diff(stepped) == every)
    assert stepped[0] == int(np.searchsorted(t, t[0] + 0.29 - 1e-9))
    # Between steps the reference holds: theta_d only changes on step ticks.
    theta = np.asarray(refs.theta_d)
    changed = np.flatnonzero(np.any(np.diff(theta, axis=0) != 0, axis=1)) + 1
    assert set(changed) <= set(stepped)


def test_realtime_controller_drives_the_real_step():
    controller = Controller.from_params(random_params(0), mode="sigma")
    rt = RealtimeController(controller, RealtimeConfig(step_every=2), deadline_s=10.0)
    t, values = stream(seed=5, n=140)
    ticks, stepped_window = [], None
    for ti, v in zip(t, values, strict=True):
        ticks.append(rt.push(dict(zip(RAW_COLUMNS, v, strict=True)), ti))
        if ticks[-1].stepped:
            stepped_window, stepped_tick = ordered_window(rt.state), ticks[-1]
    statuses = [tick.status for tick in ticks]
    first_ok = statuses.index("ok")
    assert set(statuses[:first_ok]) == {"window_filling"} and ticks[first_ok].stepped
    assert all(np.all(tick.reference.K == 0) for tick in ticks[:first_ok])
    want = controller.step(stepped_window)  # the last step saw exactly this window
    np.testing.assert_allclose(stepped_tick.reference.theta_d, want.theta_d, atol=1e-5)
    np.testing.assert_allclose(stepped_tick.reference.K, want.K, atol=1e-4)
    np.testing.assert_allclose(ticks[-1].reference.K, want.K, atol=1e-4)  # held until next
    # A step slower than the deadline: transparent ("late") from it until the next step.
    rt.deadline_s = 0.0
    late = [rt.push(dict(zip(RAW_COLUMNS, values[-1], strict=True)), t[-1] + 0.003 * (i + 1))
            for i in range(4)]
    first_late = [tick.stepped for tick in late].index(True)
    assert [tick.status for tick in late[first_late:]] == ["late"] * (4 - first_late)
    assert all(np.all(tick.reference.K == 0) for tick in late[first_late:])
    stats = rt.stats()
    assert stats["samples"] == 144 and stats["deadline_misses"] >= 4 and stats["p50_ms"] > 0
    missing = rt.push({"hip_l": 0.1}, t[-1] + 0.02)  # missing columns count as NaN
    assert missing.status == "bad_sensor" and np.all(missing.reference.K == 0)
    rt.reset()
    assert rt.push(values[0], 100.0).status == "window_filling" and rt.stats()["samples"] == 1


def test_serve_step_vmaps_over_streams():
    """Two streams in one vmapped scan (as a batched rollout runs them) = each on its own."""
    streams = [stream(seed=s) for s in (6, 7)]
    dts = jnp.asarray(np.stack([np.diff(t, prepend=t[0]) for t, _ in streams]), jnp.float32)
    values = jnp.asarray(np.stack([v for _, v in streams]))
    _, (refs, status, _) = jax.jit(jax.vmap(partial(run_one, config=RealtimeConfig())))(
        dts, values)
    for b, (t, v) in enumerate(streams):
        _, (want, want_status, _) = run(t, v)
        np.testing.assert_array_equal(status[b], want_status)
        np.testing.assert_allclose(refs.theta_d[b], want.theta_d, atol=1e-6)


def test_step_with_self_selected_is_step_and_reports_the_fem_means():
    """The serving step (:func:`step_with_self_selected`) gives exactly ``step``'s Reference,
    and the FEM's own means before the command, which the override hides."""
    from jexo.names import FEATURES
    from jexo.propagate.command import Command
    from jexo.propagate.realtime import step_with_self_selected
    from jexo.propagate.step import StepConfig, feature_gaussian, step

    params = random_params()
    window = jnp.asarray(np.random.default_rng(3).normal(size=(30, 15)), jnp.float32)
    command = Command({"step_length_l": 0.34}, phase_advance=3.0).arrays()
    key = jax.random.key(5)
    for config in (StepConfig(n_samples=16), StepConfig(mode="sigma")):
        ref, self_selected = jax.jit(partial(step_with_self_selected, config=config))(
            params, window, command, key)
        expected = jax.jit(partial(step, config=config))(params, window, command, key)
        for got, want in zip(ref, expected, strict=True):
            np.testing.assert_array_equal(got, want)
        raw_mu, _ = feature_gaussian(params, window, config)
        np.testing.assert_allclose(self_selected, raw_mu, rtol=1e-6, atol=1e-7)
        i = FEATURES.index("step_length_l")
        assert ref.mu_f[i] == np.float32(0.34) and self_selected[i] != np.float32(0.34)


def test_realtime_controller_reports_the_self_selected_means():
    # No look-ahead: then, with no command, the reference's features are the FEM's own.
    controller = Controller.from_params(random_params(), lookahead_s=0.0)
    realtime = RealtimeController(controller, seed=0, deadline_s=1e9)  # never late here
    t, values = stream(120)
    realtime.command = None
    ticks = [realtime.push(v, float(ti)) for ti, v in zip(t, values, strict=True)]
    last = ticks[-1]
    assert last.stepped and last.status == "ok"
    np.testing.assert_allclose(last.self_selected, last.reference.mu_f, rtol=1e-6)  # no command
