"""The asynchronous step: a reply never waits for a step, and says ``late`` when it is due."""

import time

import numpy as np
import pytest
from _serve import generated_log, log_samples, small_artefact

from jexo.serve.client import Client
from jexo.serve.protocol import SENSOR_FIELDS
from jexo.serve.server import JexoServer, load_realtime

RATE_HZ = 333.0
SLOW_STEP_S = 0.06  # 20 sensor periods


class SlowSteps:
    """The real driver, but every push that may step first sleeps ``SLOW_STEP_S`` (as a step
    stuck in XLA: the sleep releases the GIL, as XLA does)."""

    def __init__(self, realtime):
        self.__dict__.update(realtime=realtime, slow_pushes=0)

    def __getattr__(self, name):
        return getattr(self.realtime, name)

    def __setattr__(self, name, value):
        setattr(self.realtime, name, value)

    def push_after(self, sample, dt, step=True, **options):
        if step:
            self.__dict__["slow_pushes"] += 1
            time.sleep(SLOW_STEP_S)
        return self.realtime.push_after(sample, dt, step=step, **options)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return small_artefact(tmp_path_factory.mktemp("run"))


@pytest.fixture(scope="module")
def log_path(tmp_path_factory):
    return generated_log(tmp_path_factory.mktemp("log"), seconds=3.0)


def paced_replies(server, samples):
    """Send at 333 Hz on the monotonic clock (absolute schedule); each reply and its round
    trip."""
    out = []
    with Client(server.udp_address, timeout_s=2) as client:
        start = time.monotonic()
        for n, sample in enumerate(samples):
            time.sleep(max(0.0, start + n / RATE_HZ - time.monotonic()))
            reply = client.exchange(sample)
            out.append((reply, client.round_trip_s))
    return out


def test_a_slow_step_never_delays_a_reply(run_dir, log_path):
    realtime = load_realtime(run_dir, step_every=7)  # deadline: 7 periods = 21 ms
    slow = SlowSteps(realtime)
    server = JexoServer(slow)
    server.start()
    try:
        out = paced_replies(server, list(log_samples(log_path))[:500])  # 1.5 s
        assert server.udp.stepper.wait_idle()
    finally:
        server.stop()
    replies, rtt = zip(*out, strict=True)
    rtt = np.asarray(rtt)
    # Every push that may step sleeps 60 ms: a reply that waited for one would take >= 60 ms
    # (a synchronous loop: every 7th reply, and those queued behind it). On a shared
    # machine the scheduler may hold up a reply now and then, never one in a hundred.
    assert np.mean(rtt >= SLOW_STEP_S) <= 0.01, np.sort(rtt)[-10:]
    assert np.median(rtt) < SLOW_STEP_S / 10
    statuses = [r.status_name for r in replies]
    steps = np.array([r.step_index for r in replies])
    # The step thread fell behind: it stepped on the newest sample only, and the steps it
    # made are counted on the replies (each carries the step that computed it, held).
    assert slow.slow_pushes > 0 and steps[-1] >= 1 and np.all(np.diff(steps) >= 0)
    assert slow.slow_pushes < len(replies) / 5  # not one step per sample: skipped
    assert server.udp.stepper.skipped_steps > len(replies) / 2
    # A held reference older than one step period plus the deadline (42 ms) is late:
    # transparent, never a stale reference with its gains.
    assert "late" in statuses
    for reply in replies:
        if reply.status_name != "ok":
            assert reply.K == (0.0,) * 4 and reply.D == (0.0,) * 4


def test_replies_hold_the_latest_step_and_go_late_when_it_is_overdue(run_dir, log_path):
    """The rule, step by step: a reply carries the latest step's reference as computed;
    once that reference is older than hold_s it is answered late (K = D = 0)."""
    realtime = load_realtime(run_dir, step_every=7, deadline_s=5.0)
    server = JexoServer(realtime)
    stepper = server.udp.stepper
    server.start()
    samples = list(log_samples(log_path))
    try:
        with Client(server.udp_address, timeout_s=2) as client:
            for sample in samples[:150]:  # fill the window, step a few times
                client.exchange(sample)
                assert stepper.wait_idle()
            ok = client.exchange(samples[150])
            assert stepper.wait_idle()
            latest = stepper.latest
            assert ok.status_name == "ok" and ok.step_index >= 1
            # The next reply holds exactly what the step thread published.
            held = client.exchange(samples[151])
            assert held.step_index == latest.step_index and held.status_name == "ok"
            assert list((*held.theta_d, *held.dtheta_d, *held.K, *held.D, *held.mu_f,
                         *held.sigma_f)) == latest.values
            assert stepper.wait_idle()
            # No step replaces it for longer than hold_s (one step period + the deadline,
            # 21 ms + 1 ms here): late.
            realtime.deadline_s = 0.001
            time.sleep(stepper.hold_s + 0.05)
            late = client.exchange(samples[152])
    finally:
        server.stop()
    assert late.status_name == "late" and late.K == (0.0,) * 4 and late.D == (0.0,) * 4
    assert np.all(np.isfinite(late.theta_d)) and late.step_index >= held.step_index


class SlowPushes(SlowSteps):
    """Every push sleeps 10 ms, ingest included: slower than the 3 ms between samples, as
    on an overloaded machine. Keeps each pushed sample and its dt."""

    def push_after(self, sample, dt, step=True, **options):
        self.__dict__.setdefault("pushed", []).append((tuple(sample), dt))
        time.sleep(0.01)
        return self.realtime.push_after(sample, dt, step=step, **options)


class Rows:
    def __init__(self):
        self.rows = []

    def record(self, row):
        self.rows.append(row)


def test_a_step_thread_too_far_behind_drops_the_oldest_and_pushes_the_true_intervals(
        run_dir, log_path):
    realtime = load_realtime(run_dir, step_every=7, deadline_s=5.0)
    slow = SlowPushes(realtime)
    server = JexoServer(slow)
    stepper = server.udp.stepper
    stepper.max_backlog, stepper.keep_after_drop = 40, 10
    rows = Rows()
    server.udp.recorder = rows
    server.start()
    samples = list(log_samples(log_path))[:400]
    try:
        out = paced_replies(server, samples)
        assert stepper.wait_idle(timeout_s=60)
        body_dropped = server._health_extra()["step_thread"]["dropped_behind"]
    finally:
        server.stop()
    assert len(out) == len(samples)  # every sample answered at once, whatever the step does
    time_of = {tuple(s[f] for f in SENSOR_FIELDS): s["time"] for s in samples}
    pushed_times = [time_of[values] for values, _ in slow.pushed]
    assert stepper.dropped > 0 and body_dropped == stepper.dropped
    assert len(slow.pushed) + stepper.dropped == len(samples)
    assert pushed_times == sorted(pushed_times) and pushed_times[-1] == samples[-1]["time"]
    # Each pushed interval is the time since the previous pushed sample: over a drop, the
    # dropped samples' intervals together (as replay measures it from the recorded times).
    dts = [dt for _, dt in slow.pushed]
    assert dts[0] == 0.0
    assert dts[1:] == [b - a for a, b in zip(pushed_times, pushed_times[1:], strict=False)]
    assert max(dts) > 5 / RATE_HZ  # at least one interval spans dropped samples
    # The recording holds exactly the pushed samples, in order; the dropped are not in it.
    assert [row[3] for row in rows.rows] == pushed_times
