"""The C client's keyed protocol: its own SHA-256 + HMAC against RFC 4231 and Python's hmac,
its checks of the replies, and a keyed round trip against the Python server."""

import hashlib
import hmac
import math
import os
import random
import shutil
import socket
import struct
import subprocess
import threading
from pathlib import Path

import pytest
from _serve import c_client_input, generated_log, log_samples, parse_c_line, small_artefact

from jexo.names import STATUS_CODES
from jexo.serve.protocol import REFERENCE_FORMAT, SENSOR_FIELDS, SENSOR_FORMAT
from jexo.serve.session import Session

C_CLIENT = Path(__file__).resolve().parents[1] / "examples" / "c_client.c"
KEY = bytes(range(100, 132))

# RFC 4231, section 4: HMAC-SHA-256 test cases 1-7 (key, data, tag; case 5 is truncated
# to 128 bits by the RFC: its first 16 bytes are compared).
RFC_4231 = [
    (b"\x0b" * 20, b"Hi There",
     "b0344c61d8db38535ca8afceaf0bf12b881dc200c9833da726e9376c2e32cff7"),
    (b"Jefe", b"what do ya want for nothing?",
     "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"),
    (b"\xaa" * 20, b"\xdd" * 50,
     "773ea91e36800e46854db8ebd09181a72959098b3ef8c122d9635514ced565fe"),
    (bytes(range(1, 26)), b"\xcd" * 50,
     "82558a389a443c0ea4cc819899f2083a85f0faa3e578f8077a2e3ff46729665b"),
    (b"\x0c" * 20, b"Test With Truncation", "a3b6167473100ee06e0c796c2955552b"),
    (b"\xaa" * 131, b"Test Using Larger Than Block-Size Key - Hash Key First",
     "60e431591ee0b67f0d8a26aacbf5b77f8e0bc6213728c5140546040f0ee37f54"),
    (b"\xaa" * 131, b"This is a test using a larger than block-size key and a larger than "
     b"block-size data. The key needs to be hashed before being used by the HMAC algorithm.",
     "9b09ffa71b942fcb27635fbcd5b0e944bfdc63644f0713938a7f51535c3a35e2"),
]


@pytest.fixture(scope="module")
def c_client(tmp_path_factory):
    compiler = shutil.which("gcc") or shutil.which("cc")
    if compiler is None:
        pytest.skip("no system C compiler (gcc or cc) on PATH")
    binary = tmp_path_factory.mktemp("c") / "c_client"
    subprocess.run([compiler, "-O2", "-Wall", "-Wextra", "-Werror", "-std=c11",
                    "-D_POSIX_C_SOURCE=200809L", "-o", binary, C_CLIENT], check=True)
    return binary


def c_hmac(binary, key: bytes, data: bytes) -> str:
    done = subprocess.run([binary, "--hmac", key.hex(), data.hex()], capture_output=True,
                          text=True, check=True)
    return done.stdout.strip()


@pytest.mark.parametrize("case", range(len(RFC_4231)), ids=lambda i: f"rfc4231_case{i + 1}")
def test_the_c_hmac_sha256_gives_rfc_4231s_tags(c_client, case):
    key, data, tag = RFC_4231[case]
    assert c_hmac(c_client, key, data)[:len(tag)] == tag


def test_the_c_hmac_sha256_agrees_with_pythons_hmac_at_every_padding_length(c_client):
    """Every message length across SHA-256's padding boundaries (55, 56, 63, 64 bytes, two
    blocks), keys shorter than, equal to and longer than the 64-byte block."""
    rng = random.Random(0)
    lengths = [*range(0, 130), 196 - 32, 408 - 32, 1000]
    for n in lengths:
        key = rng.randbytes(rng.choice((1, 32, 63, 64, 65, 200)))
        data = rng.randbytes(n)
        assert c_hmac(c_client, key, data) == hmac.new(key, data, hashlib.sha256).hexdigest(), n


def test_the_c_client_refuses_a_bad_key(c_client):
    done = subprocess.run([c_client, "127.0.0.1", "9"], input="", text=True,
                          capture_output=True, env={**os.environ, "JEXO_SERVE_KEY": "ab" * 31})
    assert done.returncode == 2 and "64 hex digits" in done.stderr


def test_the_c_client_tags_its_samples_and_takes_only_replies_that_check_out(c_client):
    """A stand-in server that checks each C datagram with Python's hmac and answers it four
    times: a wrong tag, another stream's id, the previous reply again (an old counter), and
    the right reply. The C client must print the right one only and count the others."""
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    server.settimeout(10)
    checked = []

    def reply(seq, client_time, stream, counter, key=KEY, step=0):
        body = struct.pack(REFERENCE_FORMAT, b"JXRF", 2, 0, seq, step, client_time, 0, 0.0,
                           *([float(seq)] * 40)) + struct.pack("<QQ", stream, counter)
        return body + hmac.new(key, body, hashlib.sha256).digest()

    def serve(n):
        previous = None
        for i in range(n):
            datagram, sender = server.recvfrom(2048)
            signed, tag = datagram[:-32], datagram[-32:]
            fields = struct.unpack(SENSOR_FORMAT, signed[:148])
            stream, counter = struct.unpack("<QQ", signed[148:])
            checked.append((len(datagram), fields[1], fields[3], counter,
                            tag == hmac.new(KEY, signed, hashlib.sha256).digest()))
            good = reply(fields[3], fields[4], stream, 10 + 2 * i)
            server.sendto(reply(fields[3], fields[4], stream, 11 + 2 * i, key=bytes(32)), sender)
            server.sendto(reply(fields[3], fields[4], stream ^ 1, 11 + 2 * i), sender)
            if previous is not None:
                server.sendto(previous, sender)  # right tag and stream, old counter
            server.sendto(good, sender)
            previous = good

    samples = [{"time": i / 333, **dict.fromkeys(SENSOR_FIELDS, 0.1)} for i in range(5)]
    thread = threading.Thread(target=serve, args=(len(samples),))
    thread.start()
    done = subprocess.run([c_client, "127.0.0.1", str(server.getsockname()[1])],
                          input=c_client_input(samples), text=True, capture_output=True,
                          timeout=60, env={**os.environ, "JEXO_SERVE_KEY": KEY.hex()})
    thread.join()
    server.close()
    assert done.returncode == 0, done.stderr
    # 196 bytes, version 2, seq and counter counting from 0, the tag Python's hmac gives.
    assert checked == [(196, 2, i, i, True) for i in range(len(samples))]
    replies = [parse_c_line(line) for line in done.stdout.splitlines()]
    assert [r["seq"] for r in replies] == list(range(len(samples)))
    assert all(r["K"] == [float(r["seq"])] * 4 for r in replies)
    # Wrong key and other stream: 2 per sample; the replayed previous reply: 1 from the 2nd.
    assert f"{3 * len(samples) - 1} replies rejected" in done.stderr


@pytest.fixture(scope="module")
def realtime(tmp_path_factory):
    from jexo.serve.server import load_realtime

    return load_realtime(small_artefact(tmp_path_factory.mktemp("run")), deadline_s=5.0)


class RecordingSession(Session):
    def __init__(self):
        super().__init__()
        self.published = []

    def publish(self, published):
        self.published.append(published)
        super().publish(published)


def test_the_c_clients_keyed_round_trip_with_the_python_server(c_client, realtime, tmp_path):
    from jexo.serve.server import JexoServer

    samples = list(log_samples(generated_log(tmp_path, seconds=2.0)))[:400]
    samples[350]["knee_l"] = math.nan
    realtime.reset()
    server = JexoServer(realtime, session=RecordingSession(), key=KEY)
    server.start()
    try:
        done = subprocess.run([c_client, *map(str, server.udp_address), "333"],
                              input=c_client_input(samples), text=True, capture_output=True,
                              timeout=60, env={**os.environ, "JEXO_SERVE_KEY": KEY.hex()})
        assert server.udp.stepper.wait_idle()
        drops = dict(server.metrics.drops)
        # The same client without the key: every sample dropped, none answered.
        unkeyed = subprocess.run([c_client, *map(str, server.udp_address)],
                                 input=c_client_input(samples[:3]), text=True,
                                 capture_output=True, timeout=60,
                                 env={k: v for k, v in os.environ.items()
                                      if k != "JEXO_SERVE_KEY"})
        wrong_version = server.metrics.drops["wrong_version"]
    finally:
        server.stop()
    assert done.returncode == 0, done.stderr
    assert "0 replies lost, 0 replies rejected" in done.stderr
    assert sum(drops.values()) == 0
    replies = [parse_c_line(line) for line in done.stdout.splitlines()]
    assert [r["seq"] for r in replies] == list(range(len(samples)))
    for parsed, sent in zip(replies, server.session.published, strict=True):
        assert parsed["status"] == STATUS_CODES[sent.status]
        assert parsed["step"] == sent.step_index
        got = [*parsed["theta_d"], *parsed["dtheta_d"], *parsed["K"], *parsed["D"],
               *parsed["mu_f"], *parsed["sigma_f"]]
        assert got == list(sent.outputs)
    assert {r["status"] for r in replies} <= {STATUS_CODES[s] for s in (
        "window_filling", "ok", "bad_sensor")}  # (ok once the step keeps up: the load's)
    assert replies[350]["status"] == STATUS_CODES["bad_sensor"]
    assert unkeyed.returncode == 1 and "3 replies lost" in unkeyed.stderr
    assert wrong_version == 3
