"""The UDP server end to end: the C client round trip, input checks, fallbacks, /health."""

import json
import math
import shutil
import subprocess
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from _serve import log_samples, small_artefact

from jexo.serve.client import Client
from jexo.serve.protocol import (
    SENSOR_FIELDS,
    STATUS_CODES,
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

    def publish(self, reference, sample_time_s):
        self.published.append(reference)
        super().publish(reference, sample_time_s)


class RecordingController:
    """Passes samples to the real controller and keeps what it was given."""

    def __init__(self, controller):
        self.controller, self.samples = controller, []

    def push(self, sample, command):
        self.samples.append(dict(sample))
        return self.controller.push(sample, command)


@pytest.fixture(scope="module")
def realtime(tmp_path_factory):
    return load_realtime(small_artefact(tmp_path_factory.mktemp("run")), seed=0)


@pytest.fixture
def server(realtime):
    realtime.reset()
    controller = RecordingController(realtime)
    server = JexoServer(controller, session=RecordingSession())
    server.start()
    yield server
    server.stop()


def health(server) -> dict:
    with urllib.request.urlopen(f"{server.url}health", timeout=5) as response:
        return json.load(response)


def test_c_client_round_trip(server, tmp_path):
    compiler = shutil.which("cc")
    if compiler is None:
        pytest.skip("no system C compiler (cc) on PATH")
    binary = tmp_path / "c_client"
    subprocess.run([compiler, "-O2", "-Wall", "-Werror", "-o", binary, C_CLIENT], check=True)
    samples = list(log_samples())[:400]  # 0.8 s at 500 Hz: fills the 300 ms window
    samples[350]["knee_l"] = math.nan  # one broken sensor reading
    lines = "".join(" ".join(repr(s[k]) for k in ("time", *SENSOR_FIELDS)) + "\n"
                    for s in samples)
    done = subprocess.run([binary, *map(str, server.udp_address)], input=lines, text=True,
                          capture_output=True, timeout=60)
    assert done.returncode == 0, done.stderr

    # The server decoded exactly what C packed (same values, same order).
    pushed = server.udp.controller.samples
    assert len(pushed) == len(samples)
    for got, sent in zip(pushed, samples, strict=True):
        assert np.array_equal(list(got.values()), [sent[k] for k in got], equal_nan=True)

    # C decoded exactly what the server sent (%.17g round-trips a double).
    replies = [_parse_c_line(line) for line in done.stdout.splitlines()]
    assert [r["seq"] for r in replies] == list(range(len(samples)))
    for parsed, sent in zip(replies, server.session.published, strict=True):
        assert parsed["status"] == sent.status and parsed["step"] == sent.step_index
        for name in ("theta_d", "dtheta_d", "K", "D", "mu_f", "sigma_f"):
            assert parsed[name] == list(getattr(sent, name)), name
    assert replies[0]["status"] == STATUS_CODES["warming_up"]
    assert replies[349]["status"] == STATUS_CODES["ok"]
    assert replies[350]["status"] == STATUS_CODES["invalid_sample"]
    assert replies[350]["K"] == [0.0] * 4 and replies[350]["D"] == [0.0] * 4


def _parse_c_line(line: str) -> dict:
    head, *fields = line.split()
    assert head == "ref"
    parsed = {}
    for field in fields:
        key, value = field.split("=")
        parsed[key] = ([float(v) for v in value.split(",")] if "," in value
                       else float(value) if "." in value else int(value))
    return parsed


def test_invalid_datagrams_are_counted_dropped_and_survived(server):
    good = next(log_samples())
    valid = pack_sensor(SensorMessage.from_columns(1, 0, good))
    bad = {
        "truncated": [b"", b"JX", valid[:100]],
        "malformed": [valid + b"\0\0"],
        "wrong_magic": [b"GET / HTTP/1.1\r\n\r\n" + bytes(130), b"JXRF" + valid[4:]],
        "wrong_version": [valid[:4] + (2).to_bytes(2, "little") + valid[6:]],
    }
    with Client(server.udp_address, timeout_s=5) as client:
        client.seq = 10
        assert client.exchange(good).seq_answered == 10
        for datagrams in bad.values():
            for datagram in datagrams:
                client.send_raw(datagram)
        for seq in (5, 10):  # older than 10, and a duplicate of 10
            client.send_raw(pack_sensor(SensorMessage.from_columns(seq, 0, good)))
        reply = client.exchange(good)  # seq 11: the server is still answering
    assert reply.seq_answered == 11
    body = health(server)
    expected = {reason: len(d) for reason, d in bad.items()} | {"out_of_order": 2}
    assert body["drops"] == expected
    assert body["messages_in"] == 2 + sum(expected.values())
    assert body["messages_out"] == 2 and body["steps"] == 2
    assert body["fallbacks"] == {"warming_up": 2}
    assert set(body["step_latency"]) == {"p50_ms", "p90_ms", "p99_ms", "max_ms"}
    assert body["udp"]["port"] == server.udp_address[1]


def test_nan_sample_gives_the_safe_fallback(server):
    with Client(server.udp_address, timeout_s=5) as client:
        statuses = [client.exchange(s).status_name for s in list(log_samples())[:200]]
        assert statuses[-1] == "ok"  # 0.4 s of samples fill the window
        broken = dict(next(log_samples()), time=1.0, tau_hip_r=math.nan)
        reply = client.exchange(broken)
    assert reply.status_name == "invalid_sample"
    assert reply.K == (0.0,) * 4 and reply.D == (0.0,) * 4
    assert health(server)["fallbacks"]["invalid_sample"] == 1


def test_controller_exception_answers_transparent_and_keeps_serving():
    class Flaky:
        def push(self, sample, command):
            raise RuntimeError("boom")

    server = JexoServer(Flaky())
    server.start()
    try:
        with Client(server.udp_address, timeout_s=5) as client:
            replies = [client.exchange(s) for s in list(log_samples())[:3]]
    finally:
        server.stop()
    assert [r.status_name for r in replies] == ["error"] * 3
    assert all(r.K == (0.0,) * 4 and r.D == (0.0,) * 4 for r in replies)
    assert server.metrics.snapshot()["fallbacks"] == {"error": 3}


def test_sequence_numbers_are_serial_per_sender():
    tracker = SequenceTracker()
    top = 2**32 - 1
    decisions = [tracker.accept("a", s) for s in (top - 1, top, 1, 1, top)]
    assert decisions == [True, True, True, False, False]  # wraps; duplicate and old refused
    assert tracker.accept("b", 7) and tracker.accept("a", 0)  # other sender; 0 restarts
    assert tracker.accept("a", 1)


def test_reference_datagram_is_what_the_client_decodes(server):
    """A raw socket sees the same 360-byte layout the Python client decodes."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.settimeout(5)
        raw.sendto(pack_sensor(SensorMessage.from_columns(3, 123456789, next(log_samples()))),
                   server.udp_address)
        datagram = raw.recv(65535)
    reply = unpack_reference(datagram)
    assert len(datagram) == 360 and reply.seq_answered == 3
    assert reply.client_time_ns == 123456789 and reply.step_latency_s > 0
