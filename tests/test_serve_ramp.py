"""Safe changes: overrides and the phase advance reach the controller as bounded ramps.

The ramp is checked against a plain closed-form reference (start + sign * min(k * rate * dt,
|gap|)), then end to end: a slider jump posted to the page's API must arrive in the
references the UDP client receives as a ramp within the bound, and "all back to
self-selected" and the dead-man must ramp too.
"""

import json
import math
import time

import numpy as np
import pytest
from _serve import SteppedClient, generated_log, log_samples, small_artefact
from websockets.sync.client import connect

from jexo.names import FEATURES
from jexo.serve.ramp import MAX_TICK_S, RAMP_RATES, CommandRamp, Target, mask_from_bits
from jexo.serve.server import JexoServer, load_realtime
from jexo.serve.session import Session

TOKEN = "ramp-test-token-0123456789"
LENGTH_L = FEATURES.index("step_length_l")
F32_EPS = 1e-6  # the controller computes in float32


def target(**overrides) -> Target:
    phase = overrides.pop("phase_advance", 0.0)
    mask, values = np.zeros(12, bool), np.zeros(12)
    for name, value in overrides.items():
        mask[FEATURES.index(name)], values[FEATURES.index(name)] = True, value
    return Target(mask, values, phase)


def closed_form(start, goal, rate, dt, k):
    """Where a ramp from start to goal at rate is after k ticks of dt."""
    return start + math.copysign(min(k * rate * dt, abs(goal - start)), goal - start)


def test_override_ramps_from_the_live_mean_to_the_target_at_the_rate():
    ramp, dt = CommandRamp(), 0.003
    live = np.full(12, 0.5)
    goal = target(step_length_l=0.34, step_clearance_r=0.45)
    rate = RAMP_RATES["step_length"]
    got = [ramp.tick(goal, live, dt) for _ in range(3000)]
    length = np.array([g.values[LENGTH_L] for g in got], np.float64)
    expected = np.array([closed_form(0.5, 0.34, rate, dt, k + 1) for k in range(3000)])
    assert np.allclose(length, expected, atol=1e-6)
    assert np.all(np.abs(np.diff(length)) <= rate * dt + F32_EPS)
    assert got[-1].values[LENGTH_L] == np.float32(0.34)  # reached exactly
    assert all(g.mask[LENGTH_L] for g in got)
    assert ramp.settled(goal) and ramp.tick(goal, live, dt) is got[-1]


def test_release_ramps_to_the_moving_self_selected_mean_then_unmasks():
    ramp, dt = CommandRamp(), 0.003
    on = target(step_length_l=0.34)
    for _ in range(3000):
        ramp.tick(on, np.full(12, 0.34), dt)
    off = target()
    rate = RAMP_RATES["step_length"]
    values, masks = [], []
    for k in range(2000):
        live = np.full(12, 0.40 + 0.01 * math.sin(k / 50))  # the wearer's gait moves
        arrays = ramp.tick(off, live, dt)
        values.append(float(arrays.values[LENGTH_L]))
        masks.append(bool(arrays.mask[LENGTH_L]))
        if not masks[-1]:
            gap_at_release = abs(values[-2] - live[LENGTH_L])
            break
    assert not masks[-1] and all(masks[:-1])  # released once, at the end
    assert gap_at_release <= rate * dt + F32_EPS  # within one tick's move: no jump
    assert np.all(np.abs(np.diff(values[:-1])) <= rate * dt + F32_EPS)


def test_phase_advance_ramps_and_long_pauses_do_not_jump():
    ramp = CommandRamp()
    goal = target(phase_advance=10.0)
    ramp.tick(goal, None, 1.0)  # a 1 s pause in the stream counts as MAX_TICK_S at most
    assert float(ramp.arrays.phase_advance) == pytest.approx(2.0 * MAX_TICK_S)
    for _ in range(10):
        ramp.tick(goal, None, 0.003)
    assert float(ramp.arrays.phase_advance) == pytest.approx(2.0 * (MAX_TICK_S + 0.03))
    ramp.tick(goal, None, math.nan)  # a NaN time moves nothing
    assert float(ramp.arrays.phase_advance) == pytest.approx(2.0 * (MAX_TICK_S + 0.03))


def test_record_fields_round_trip_the_mask():
    ramp = CommandRamp()
    ramp.tick(target(step_length_l=0.3, step_velocity_r=0.5), np.full(12, 0.3), 0.003)
    bits, *values, phase = ramp.record_fields
    assert np.array_equal(mask_from_bits(bits), np.asarray(ramp.arrays.mask))
    assert values == ramp.arrays.values.tolist() and phase == 0.0


@pytest.fixture(scope="module")
def realtime(tmp_path_factory):
    return load_realtime(small_artefact(tmp_path_factory.mktemp("run")), deadline_s=5.0)


@pytest.fixture(scope="module")
def log_path(tmp_path_factory):
    return generated_log(tmp_path_factory.mktemp("log"), seconds=6.0)


FAST = {kind: 0.5 for kind in RAMP_RATES}  # 50 cm/s: the test's ramps take ~1 s of samples


def serve(realtime, **kwargs):
    realtime.reset()
    server = JexoServer(realtime, token=TOKEN,
                        ramp=CommandRamp(FAST, 20.0), **kwargs)
    server.start()
    return server


def post(server, path, body):
    import urllib.request

    request = urllib.request.Request(
        f"{server.url}{path}", data=json.dumps(body).encode(),
        headers={"Content-Type": "application/json", "Authorization": f"Bearer {TOKEN}"})
    with urllib.request.urlopen(request, timeout=5) as response:
        return json.load(response)


def test_a_slider_jump_arrives_as_a_ramp_within_the_bound(realtime, log_path):
    server = serve(realtime)
    try:
        with SteppedClient(server) as client:
            samples = log_samples(log_path, repeat=3)
            for _ in range(200):
                sample = next(samples)
                before = client.exchange(sample)
            assert before.status_name == "ok"
            post(server, "api/override", {"feature": "step_length_l", "value": 0.34})
            # Each reply carries the step of the sample before it: trace by that one's time.
            computed_at, sample = sample["time"], next(samples)
            trace = [(computed_at, client.exchange(sample).mu_f[LENGTH_L])]
            for _ in range(800):
                computed_at, sample = sample["time"], next(samples)
                reply = client.exchange(sample)
                assert reply.status_name == "ok"
                trace.append((computed_at, reply.mu_f[LENGTH_L]))
            post(server, "api/reset", {})
            back = []
            for _ in range(800):
                computed_at, sample = sample["time"], next(samples)
                reply = client.exchange(sample)
                masked = bool(server.session.live_state()["applied"]["overrides"])
                back.append((computed_at, reply.mu_f[LENGTH_L], masked))
            live_after = server.session.live_state()
    finally:
        server.stop()
    t, value = np.array(trace).T
    bound = FAST["step_length"] * np.minimum(np.diff(t), MAX_TICK_S) + F32_EPS
    assert np.all(np.abs(np.diff(value)) <= bound)  # never faster than the ramp
    gap = abs(0.34 - value[0])
    assert gap > 0.1  # a real jump was asked for
    assert value[-1] == np.float32(0.34)  # and reached exactly
    ramp_time = t[np.argmax(value == np.float32(0.34))] - t[0]
    assert ramp_time == pytest.approx(gap / FAST["step_length"], abs=0.02)
    # All back to self-selected: ramped while the override is still applied, then released
    # (from there on the FEM's own estimate drives the reference).
    t_back, v_back, masked = np.array([(*trace[-1], True)] + back).T
    ramping = masked.astype(bool)
    assert 50 < ramping.sum() < len(ramping)  # it took a while, and it ended
    t_r, v_r = t_back[ramping], v_back[ramping]
    assert np.all(np.abs(np.diff(v_r)) <=
                  FAST["step_length"] * np.minimum(np.diff(t_r), MAX_TICK_S) + F32_EPS)
    assert live_after["applied"]["overrides"] == {} and live_after["command"]["overrides"] == {}


def test_dead_man_release_ramps_back_when_the_page_goes(realtime, log_path):
    server = serve(realtime, session=Session(on_disconnect="release"))
    cookie = {"Cookie": f"jexo_token_{server.ui_address[1]}={TOKEN}"}
    url = f"ws://{server.ui_address[0]}:{server.ui_address[1]}/ws"
    try:
        with SteppedClient(server) as client:
            samples = log_samples(log_path, repeat=3)
            for _ in range(200):
                client.exchange(next(samples))
            with connect(url, additional_headers=cookie, open_timeout=5, close_timeout=1) as ws:
                ws.recv(timeout=5)
                post(server, "api/override", {"feature": "step_length_l", "value": 0.34})
                for i in range(600):
                    reply = client.exchange(next(samples))
                    if i % 50 == 0:  # the page's heartbeat (a busy machine: 600 take seconds)
                        ws.send("alive")
            assert reply.mu_f[LENGTH_L] == np.float32(0.34)
            for _ in range(100):  # the server notices the page is gone
                if server.session.command["overrides"] == {}:
                    break
                time.sleep(0.02)
            assert server.session.command["overrides"] == {}
            first = client.exchange(next(samples)).mu_f[LENGTH_L]
            assert abs(first - 0.34) <= FAST["step_length"] * MAX_TICK_S + F32_EPS  # no jump
    finally:
        server.stop()
    actions = [c["action"] for c in server.session.changes]
    assert actions == ["page_connected", "override", "page_disconnected", "reset"]
    assert server.session.changes[-1]["by"] == "page_disconnected"


def test_dead_man_hold_keeps_the_commands_and_a_silent_page_counts_as_gone(realtime):
    server = serve(realtime, session=Session(on_disconnect="hold"))
    cookie = {"Cookie": f"jexo_token_{server.ui_address[1]}={TOKEN}"}
    url = f"ws://{server.ui_address[0]}:{server.ui_address[1]}/ws"
    try:
        with connect(url, additional_headers=cookie, open_timeout=5, close_timeout=1) as ws:
            ws.recv(timeout=5)
            post(server, "api/override", {"feature": "step_length_l", "value": 0.34})
            # No heartbeat from this "page": the server drops it after 3 s.
            deadline = time.monotonic() + 10
            while server.session.pages and time.monotonic() < deadline:
                time.sleep(0.1)
        assert server.session.pages == 0
        assert server.session.command["overrides"] == {"step_length_l": 0.34}  # held
    finally:
        server.stop()
    assert [c["action"] for c in server.session.changes] == [
        "page_connected", "override", "page_disconnected"]
