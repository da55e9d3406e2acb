"""The UDP server end to end: the C client round trip, input checks, fallbacks, /health."""

import json
import math
import re
import shutil
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from _serve import SteppedClient, c_client_input, generated_log, parse_c_line, small_artefact
from _serve import log_samples as read_samples

from jexo.cli import main
from jexo.names import FEATURES, STATUS_CODES
from jexo.serve.client import Client
from jexo.serve.protocol import (
    SENSOR_FIELDS,
    SensorMessage,
    pack_sensor,
    unpack_reference,
)
from jexo.serve.server import JexoServer, load_realtime
from jexo.serve.session import Session
from jexo.serve.udp import SequenceTracker

C_CLIENT = Path(__file__).resolve().parents[1] / "examples" / "c_client.c"


class RecordingSession(Session):
    """Keeps every reference the loop published, in order."""

    def __init__(self):
        super().__init__()
        self.published = []

    def publish(self, published):
        self.published.append(published)
        super().publish(published)


class RecordingController:
    """Passes samples to the real driver and keeps what it was given (and when)."""

    def __init__(self, realtime):
        self.__dict__.update(realtime=realtime, samples=[])

    def __getattr__(self, name):
        return getattr(self.realtime, name)

    def __setattr__(self, name, value):
        setattr(self.realtime, name, value)

    def push_after(self, sample, dt, **options):
        self.samples.append({"dt": dt, **dict(zip(SENSOR_FIELDS, sample, strict=True))})
        return self.realtime.push_after(sample, dt, **options)


@pytest.fixture(scope="module")
def log_path(tmp_path_factory):
    return generated_log(tmp_path_factory.mktemp("log"))


@pytest.fixture
def log_samples(log_path):
    """The generated log's samples: ``log_samples(repeat=1)``."""
    return lambda repeat=1: read_samples(log_path, repeat)


@pytest.fixture(scope="module")
def realtime(tmp_path_factory):
    # A generous deadline: these tests are about behaviour, not about this machine's speed.
    return load_realtime(small_artefact(tmp_path_factory.mktemp("run")), deadline_s=5.0)


@pytest.fixture
def server(realtime):
    realtime.reset()  # a fresh stream for every test
    controller = RecordingController(realtime)
    server = JexoServer(controller, session=RecordingSession(),
                        )
    server.start()
    yield server
    server.stop()


def health(server, settled=lambda body: True) -> dict:
    """GET /health, again until ``settled(body)`` (the loop counts a reply after sending it)."""
    for _ in range(50):
        with urllib.request.urlopen(f"{server.url}health", timeout=5) as response:
            body = json.load(response)
        if settled(body):
            break
        time.sleep(0.02)
    return body


def test_c_client_round_trip(server, tmp_path, log_samples):
    compiler = shutil.which("cc")
    if compiler is None:
        pytest.skip("no system C compiler (cc) on PATH")
    binary = tmp_path / "c_client"
    subprocess.run([compiler, "-O2", "-Wall", "-Werror", "-o", binary, C_CLIENT], check=True)
    samples = list(log_samples())[:400]  # 1.2 s at 333 Hz: fills the 300 ms window
    samples[350]["knee_l"] = math.nan  # one broken sensor reading
    done = subprocess.run([binary, *map(str, server.udp_address), "333"],
                          input=c_client_input(samples), text=True,
                          capture_output=True, timeout=60)
    assert done.returncode == 0, done.stderr

    # The server decoded exactly what C packed (same values, same order, the same times).
    assert server.udp.stepper.wait_idle()
    pushed = server.udp.realtime.samples
    assert len(pushed) == len(samples)
    for got, sent in zip(pushed, samples, strict=True):
        assert np.array_equal([got[k] for k in SENSOR_FIELDS], [sent[k] for k in SENSOR_FIELDS],
                              equal_nan=True)
    assert [got["dt"] for got in pushed] == [0.0] + [b["time"] - a["time"] for a, b in
                                                     zip(samples, samples[1:], strict=False)]

    # C decoded exactly what the server sent (%.17g round-trips a double).
    replies = [parse_c_line(line) for line in done.stdout.splitlines()]
    assert [r["seq"] for r in replies] == list(range(len(samples)))
    for parsed, sent in zip(replies, server.session.published, strict=True):
        assert parsed["status"] == STATUS_CODES[sent.status]
        assert parsed["step"] == sent.step_index
        offsets = {"theta_d": 0, "dtheta_d": 4, "K": 8, "D": 12, "mu_f": 16, "sigma_f": 28}
        for name, start in offsets.items():
            size = 12 if name in ("mu_f", "sigma_f") else 4
            assert parsed[name] == sent.outputs[start:start + size], name
    assert replies[0]["status"] == STATUS_CODES["window_filling"]
    # Whether the step thread kept up at 333 Hz depends on the machine's load (a step that
    # falls behind steps on the newest sample only); the reply's own checks do not.
    assert {r["status"] for r in replies} <= {STATUS_CODES[s] for s in (
        "window_filling", "ok", "bad_sensor")}
    assert replies[350]["status"] == STATUS_CODES["bad_sensor"]
    assert replies[350]["K"] == [0.0] * 4 and replies[350]["D"] == [0.0] * 4


def test_invalid_datagrams_are_counted_dropped_and_survived(server, log_samples):
    first, second = list(log_samples())[:2]
    valid = pack_sensor(SensorMessage.from_columns(1, 0, first))
    bad = {
        "truncated": [b"", b"JX", valid[:100]],
        "malformed": [valid + b"\0\0"],
        "wrong_magic": [b"GET / HTTP/1.1\r\n\r\n" + bytes(130), b"JXRF" + valid[4:]],
        "wrong_version": [valid[:4] + (2).to_bytes(2, "little") + valid[6:]],
    }
    with SteppedClient(server) as client:
        client.seq = 10
        assert client.exchange(first).seq_answered == 10
        for datagrams in bad.values():
            for datagram in datagrams:
                client.send_raw(datagram)
        for seq in (5, 10):  # older than 10, and a duplicate of 10
            client.send_raw(pack_sensor(SensorMessage.from_columns(seq, 0, second)))
        reply = client.exchange(second)  # seq 11: the server is still answering
    assert reply.seq_answered == 11
    body = health(server, lambda b: b["messages_out"] == 2)
    expected = {reason: len(d) for reason, d in bad.items()} | {
        "out_of_order": 2, "wrong_peer": 0, "bad_tag": 0, "replayed": 0, "reordered": 0}
    assert body["drops"] == expected
    assert body["messages_in"] == 2 + sum(expected.values())
    assert body["messages_out"] == 2 and body["samples_handled"] == 2
    assert body["fallbacks"] == {"window_filling": 2}
    assert set(body["step_latency"]) == {"p50_ms", "p90_ms", "p99_ms", "max_ms"}
    assert body["whole_run"]["server_path_latency"]["count"] == 2
    assert "udp" not in body and "command" not in body  # /health reveals nothing that steers


def test_nan_sample_gives_the_safe_fallback(server, log_samples):
    with SteppedClient(server) as client:
        samples = list(log_samples())[:201]
        statuses = [client.exchange(s).status_name for s in samples[:200]]
        assert statuses[-1] == "ok"  # 0.6 s of samples fill the window
        broken = dict(samples[200], tau_hip_r=math.nan)
        reply = client.exchange(broken)
    assert reply.status_name == "bad_sensor"
    assert reply.K == (0.0,) * 4 and reply.D == (0.0,) * 4
    assert health(server)["fallbacks"]["bad_sensor"] == 1


def test_a_restarted_client_starts_a_new_stream(server, log_samples):
    samples = list(log_samples())[:200]
    for _ in range(2):  # the second client restarts seq and clock at 0
        with SteppedClient(server) as client:
            statuses = [client.exchange(s).status_name for s in samples]
        assert statuses[0] == "window_filling" and statuses[-1] == "ok"
        assert "bad_sensor" not in statuses


def test_controller_exception_answers_transparent_and_keeps_serving(realtime, log_samples):
    class Flaky(RecordingController):
        def push_after(self, sample, dt, **options):
            raise RuntimeError("boom")

    realtime.reset()
    server = JexoServer(Flaky(realtime))
    server.start()
    try:
        with SteppedClient(server) as client:
            replies = [client.exchange(s) for s in list(log_samples())[:4]]
    finally:
        server.stop()
    # The first reply is answered before any step (window_filling); from the first failed
    # push on, "error".
    assert [r.status_name for r in replies] == ["window_filling"] + ["error"] * 3
    assert all(r.K == (0.0,) * 4 and r.D == (0.0,) * 4 for r in replies)
    assert server.metrics.snapshot()["fallbacks"] == {"window_filling": 1, "error": 3}


def test_sequence_numbers_are_serial_per_sender():
    tracker = SequenceTracker()
    top = 2**32 - 1
    decisions = [tracker.accept("a", s) for s in (top - 1, top, 1, 1, top)]
    assert decisions == [True, True, True, False, False]  # wraps; duplicate and old refused
    assert tracker.accept("b", 7) and tracker.accept("a", 0)  # other sender; 0 restarts
    assert tracker.accept("a", 1)


def test_reference_datagram_is_what_the_client_decodes(server, log_samples):
    """A raw socket sees the same 360-byte layout the Python client decodes."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.settimeout(5)
        raw.sendto(pack_sensor(SensorMessage.from_columns(3, 123456789, next(log_samples()))),
                   server.udp_address)
        datagram = raw.recv(65535)
    reply = unpack_reference(datagram)
    assert len(datagram) == 360 and reply.seq_answered == 3
    assert reply.client_time_ns == 123456789
    assert reply.step_latency_s == 0.0 and reply.step_index == 0  # no step computed it yet


def test_serve_command_announces_loopback_and_stops_on_sigterm(tmp_path, log_samples):
    run_dir = small_artefact(tmp_path / "run")
    process = subprocess.Popen(
        [sys.executable, "-m", "jexo.cli", "serve", "--model", str(run_dir), "--port", "0",
         "--ui-port", "0", "--sessions", str(tmp_path / "sessions")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        announce = process.stdout.readline()
        assert "loopback only" in announce, (announce, process.stderr.read())
        port = int(re.search(r"UDP references on 127\.0\.0\.1:(\d+)", announce)[1])
        with Client(("127.0.0.1", port), timeout_s=10) as client:
            assert client.exchange(next(log_samples())).status_name == "window_filling"
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=20) == 0
        (session,) = (tmp_path / "sessions").iterdir()  # recorded, and closed cleanly
        info = json.loads((session / "session.json").read_text())
        assert info["rows"] == 1 and "ended_utc" in info
    finally:
        process.kill()
        process.communicate()


def test_serve_command_names_a_missing_model(tmp_path, capsys):
    assert main(["serve", "--model", str(tmp_path / "no_such_run")]) == 2
    assert "no_such_run" in capsys.readouterr().err


def post(server, path: str, body) -> tuple[int, dict]:
    request = urllib.request.Request(f"{server.url}{path}", data=json.dumps(body).encode(),
                                     headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(request, timeout=5) as response:
            return response.status, json.load(response)
    except urllib.error.HTTPError as err:
        return err.code, json.load(err)


def test_therapist_change_starts_on_the_next_sample_and_is_logged(server, log_samples):
    index = FEATURES.index("step_clearance_r")
    with SteppedClient(server) as client:
        samples = log_samples(repeat=2)
        for _ in range(200):
            before = client.exchange(next(samples))
        assert before.status_name == "ok" and before.mu_f[index] != np.float32(0.12)
        assert post(server, "api/override", {"feature": "step_clearance_r", "value": 0.12}) == (
            200, {"command": {"overrides": {"step_clearance_r": 0.12}, "phase_advance": 0.0}})
        client.exchange(next(samples))  # the next sample's step ramps toward it; the reply
        after = client.exchange(next(samples))  # to the one after carries that step
        assert abs(after.mu_f[index] - 0.12) < abs(before.mu_f[index] - 0.12)
        assert post(server, "api/reset", {})[0] == 200
    changes = server.session.changes
    assert [c["action"] for c in changes] == ["override", "reset"]
    assert all(abs(c["time_unix_s"] - time.time()) < 60 and "T" in c["time_utc"]
               for c in changes)


@pytest.mark.parametrize("path, body, message", [
    ("api/override", {"feature": "step_lenght_l", "value": 0.3}, "feature must be one of"),
    ("api/override", {"feature": "phase_cos_l", "value": 0.3}, "feature must be one of"),
    ("api/override", {"feature": "step_length_l", "value": 34}, "outside its range"),
    ("api/override", {"feature": "step_length_l", "value": 0.75}, "10 to 70 cm"),
    ("api/override", {"feature": "step_length_l", "value": "0.3"}, "must be a finite number"),
    ("api/phase_advance", {"delta": None}, "delta must be a finite number"),
    ("api/phase_advance", {"delta": 30}, "outside its range [-25, 25]"),
    ("api/phase_advance", [], "delta must be a finite number"),
])
def test_bad_therapist_requests_are_refused_with_a_reason(server, path, body, message):
    status, answer = post(server, path, body)
    assert status == 400 and message in answer["error"]
    assert server.session.command["overrides"] == {} and server.session.changes == []
