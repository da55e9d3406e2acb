"""The keyed protocol (version 2): tags and counters against a reference implementation, and
forged, replayed and reordered datagrams that change no reference and are all counted."""

import hashlib
import hmac
import json
import os
import random
import shutil
import struct
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from _serve import generated_log, log_samples, small_artefact

from jexo.errors import ConfigError
from jexo.serve import keyed
from jexo.serve.client import Client
from jexo.serve.protocol import (
    KEYED_VERSION,
    SENSOR_FIELDS,
    SENSOR_FORMAT,
    SensorMessage,
    pack_sensor,
)

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
N_FORGED = 10_000


def reference_tag(key: bytes, signed: bytes) -> bytes:
    """HMAC-SHA256 from the `cryptography` package when present (another implementation
    than the one the server uses), else hmac.new."""
    try:
        from cryptography.hazmat.primitives import hashes
        from cryptography.hazmat.primitives.hmac import HMAC
    except ImportError:
        return hmac.new(key, signed, hashlib.sha256).digest()
    mac = HMAC(key, hashes.SHA256())
    mac.update(signed)
    return mac.finalize()


def sample(n: int) -> dict:
    return {"time": n / 333.0, **{name: 0.01 * (i + 1) for i, name in enumerate(SENSOR_FIELDS)}}


def test_a_keyed_datagram_is_the_message_then_stream_counter_and_an_hmac_over_them():
    client = Client(("127.0.0.1", 9), key=KEY)
    for n in range(3):
        datagram = client.pack(sample(n))
        assert len(datagram) == struct.calcsize(SENSOR_FORMAT) + 16 + 32 == 196
        body, suffix, tag = datagram[:148], datagram[148:164], datagram[164:]
        # The version-1 layout with version 2, built independently with struct.
        fields = struct.unpack(SENSOR_FORMAT, body)
        assert fields[:2] == (b"JXSN", 2) and fields[3] == n
        assert fields[5] == sample(n)["time"]
        assert fields[6:] == tuple(sample(n)[f] for f in SENSOR_FIELDS)
        assert struct.unpack("<QQ", suffix) == (client.stream, n)  # the counter counts
        assert tag == reference_tag(KEY, datagram[:164])
        assert tag == hmac.new(KEY, datagram[:164], hashlib.sha256).digest()
    client.close()
    assert Client(("127.0.0.1", 9), key=KEY).stream != client.stream  # a new stream each run


def test_the_servers_hmac_sha256_is_pythons_hmac_and_the_cryptography_packages():
    rng = random.Random(3)
    for n in (0, 1, 55, 56, 63, 64, 65, 164, 376, 1000):
        for key in (b"k", KEY, rng.randbytes(64), rng.randbytes(65), rng.randbytes(200)):
            data = rng.randbytes(n)
            tag = keyed.HmacSha256(key).tag(data)
            assert tag == hmac.new(key, data, hashlib.sha256).digest() == reference_tag(
                key, data), (n, len(key))


def test_open_datagram_refuses_a_changed_byte_a_wrong_key_and_an_unkeyed_message():
    client = Client(("127.0.0.1", 9), key=KEY)
    datagram = client.pack(sample(0))
    body, stream, counter = keyed.open_datagram(KEY, datagram, b"JXSN", 148, "sensor")
    assert (body, stream, counter) == (datagram[:148], client.stream, 0)
    for i in (0, 10, 147, 150, 163, 164, 195):  # magic, seq, value, stream, counter, tag
        changed = bytearray(datagram)
        changed[i] ^= 0x01
        with pytest.raises(keyed.ProtocolError) as err:
            keyed.open_datagram(KEY, bytes(changed), b"JXSN", 148, "sensor")
        assert err.value.reason in ("bad_tag", "wrong_magic"), i
    with pytest.raises(keyed.ProtocolError, match="tag does not match") as err:
        keyed.open_datagram(OTHER_KEY, datagram, b"JXSN", 148, "sensor")
    assert err.value.reason == "bad_tag"
    unkeyed = pack_sensor(SensorMessage(0, 0, 0.0, (0.0,) * 15))
    with pytest.raises(keyed.ProtocolError, match="version 1 .unkeyed., expected 2") as err:
        keyed.open_datagram(KEY, unkeyed, b"JXSN", 148, "sensor")
    assert err.value.reason == "wrong_version"
    client.close()


def test_the_replay_guard_agrees_with_a_plain_set_of_seen_counters():
    """Against the rule written plainly: new if above every counter seen on the stream;
    replayed if seen before or WINDOW or more below the newest; else reordered."""
    rng = random.Random(0)
    guard = keyed.ReplayGuard()
    seen: dict[int, set] = {}
    verdicts = set()
    for _ in range(20_000):
        stream = rng.choice((7, 8, 2**64 - 1))
        counters = seen.setdefault(stream, set())
        newest = max(counters, default=-1)
        counter = max(0, newest + rng.choice((1, 1, 1, 2, 70, 0, -1, -3, -63, -64, -200)))
        if not counters or counter > newest:
            expected = None
        elif counter in counters or newest - counter >= keyed.WINDOW:
            expected = "replayed"
        else:
            expected = "reordered"
        counters.add(counter)
        verdicts.add(expected)
        assert guard.check(stream, counter) == expected, (stream, counter, newest)
    assert verdicts == {None, "replayed", "reordered"}


def test_the_guard_forgets_the_oldest_stream_beyond_its_bound():
    guard = keyed.ReplayGuard(max_streams=2)
    for stream in (1, 2, 3):
        assert guard.check(stream, 5) is None
    assert guard.check(3, 5) == guard.check(2, 5) == "replayed"
    assert guard.check(1, 5) is None  # forgotten: why the default key is one per run


def test_the_key_is_read_like_the_page_token(tmp_path):
    assert keyed.resolve_key(False, None, environ={}) == (None, None)
    key, source = keyed.resolve_key(True, None, environ={})
    assert len(key) == 32 and source == "generated"
    assert keyed.resolve_key(True, None, environ={keyed.KEY_ENV: KEY.hex()}) == (
        KEY, "$JEXO_SERVE_KEY")
    path = tmp_path / "key.hex"
    path.write_text(KEY.hex().upper() + "\n")
    assert keyed.resolve_key(False, path, environ={}) == (KEY, f"file {path}")
    path.write_text("abc")
    with pytest.raises(ConfigError, match="64 hex digits"):
        keyed.resolve_key(False, path)
    with pytest.raises(ConfigError, match="cannot read the key file"):
        keyed.resolve_key(False, tmp_path / "missing")


# --- against the server ------------------------------------------------------------------
@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return small_artefact(tmp_path_factory.mktemp("run"))


@pytest.fixture(scope="module")
def realtime(run_dir):
    from jexo.serve.server import load_realtime

    return load_realtime(run_dir, deadline_s=5.0)  # behaviour, not this machine's speed


@pytest.fixture(scope="module")
def samples(tmp_path_factory):
    return list(log_samples(generated_log(tmp_path_factory.mktemp("log"), seconds=2.0)))


def health(server) -> dict:
    with urllib.request.urlopen(f"{server.url}health", timeout=5) as response:
        return json.load(response)


def reply_fields(reply):
    """What a reference says, less the step's measured latency and the clocks."""
    return (reply.seq_answered, reply.status, reply.step_index, reply.theta_d, reply.dtheta_d,
            reply.K, reply.D, reply.mu_f, reply.sigma_f)


def stream_through(server, samples, attack=None, key=KEY):
    """A keyed stream, each exchange waiting for the step thread (deterministic replies);
    ``attack(n, datagram, client)`` runs after the n-th exchange with its datagram."""
    replies = []
    stepper = server.udp.stepper
    with Client(server.udp_address, timeout_s=5, key=key) as client:
        for n, s in enumerate(samples):
            datagram = client.pack(s)
            client.send_raw(datagram)
            while True:
                reply = client.receive()
                if reply.seq_answered == n:
                    break
            assert stepper.wait_idle()
            replies.append(reply_fields(reply))
            if attack is not None:
                attack(n, datagram, client)
        assert not client.rejected
    return replies


def test_the_server_answers_keyed_samples_with_tagged_numbered_replies(realtime, samples):
    from jexo.serve.server import JexoServer

    realtime.reset()
    server = JexoServer(realtime, key=KEY)
    server.start()
    try:
        with Client(server.udp_address, timeout_s=5, key=KEY) as client:
            counters = []
            for n, s in enumerate(samples[:120]):
                client.send(s)
                datagram = client.socket.recv(65535)
                assert len(datagram) == 408
                signed, tag = datagram[:-32], datagram[-32:]
                assert tag == reference_tag(KEY, signed)
                stream, counter = struct.unpack_from("<QQ", signed, 360)
                assert stream == client.stream
                counters.append(counter)
                reply = client.unpack(datagram)
                assert reply.seq_answered == n
            # An unkeyed client gets nothing and is counted.
            with Client(server.udp_address, timeout_s=0.2) as unkeyed:
                unkeyed.send(samples[0])
                with pytest.raises(TimeoutError):
                    unkeyed.receive()
        body = health(server)
    finally:
        server.stop()
    assert counters == list(range(counters[0], counters[0] + 120))  # one per reply
    assert body["protocol"] == {"version": KEYED_VERSION, "keyed": True}
    assert body["drops"]["wrong_version"] == 1 and body["messages_out"] == 120


def test_forged_replayed_and_reordered_datagrams_change_no_reference_and_are_counted(
        realtime, samples):
    """10,000 forged datagrams (the right format under another key, replays of valid ones,
    single changed bytes) among a stream, and reordered ones: the controller gets exactly
    the stream's samples and every reply is the one an unattacked stream gets."""
    from jexo.serve.server import JexoServer

    stream = samples[:300]
    realtime.reset()
    server = JexoServer(realtime, key=KEY)
    server.start()
    try:
        clean = stream_through(server, stream)
        clean_pushed = server.udp.stepper.processed
    finally:
        server.stop()

    rng = random.Random(1)
    sent = {"bad_tag": 0, "replayed": 0, "reordered": 0}
    captured = []
    forger = Client(("127.0.0.1", 9), key=OTHER_KEY)

    realtime.reset()
    server = JexoServer(realtime, key=KEY)
    server.start()
    attacker = Client(server.udp_address, timeout_s=0.05)
    per_sample = N_FORGED // len(stream) + 1

    def attack(n, datagram, client):
        captured.append(datagram)
        for _ in range(per_sample):
            if sum(sent.values()) - sent["reordered"] >= N_FORGED:
                return
            kind = rng.choice(("other_key", "replay", "changed_byte"))
            if kind == "other_key":  # the right format, its counter new, another key
                forger.stream, forger.counter, forger.seq = client.stream, client.counter, n + 1
                attacker.send_raw(forger.pack(stream[min(n + 1, len(stream) - 1)]))
                sent["bad_tag"] += 1
            elif kind == "replay":
                attacker.send_raw(rng.choice(captured))
                sent["replayed"] += 1
            else:
                changed = bytearray(datagram)
                changed[rng.randrange(8, len(changed))] ^= 1 << rng.randrange(8)
                attacker.send_raw(bytes(changed))
                sent["bad_tag"] += 1
        # The client's counters skip one each time: a valid datagram under the counter the
        # previous exchange skipped, never sent before, arrives after a newer one
        # (reordered on the way). Here: sent = counter - 2, skipped before it = counter - 3.
        client.counter += 1
        if n % 10 == 9:
            late = SensorMessage(n + 1, 0, stream[n]["time"], tuple(stream[n][f] for f in
                                                                    SENSOR_FIELDS))
            attacker.send_raw(keyed.seal(KEY, pack_sensor(late, KEYED_VERSION), client.stream,
                                         client.counter - 3))
            sent["reordered"] += 1

    try:
        attacked = stream_through(server, stream, attack)
        expected_in = len(stream) + sum(sent.values())
        deadline = time.monotonic() + 30
        while health(server)["messages_in"] < expected_in and time.monotonic() < deadline:
            time.sleep(0.05)
        body = health(server)
        pushed = server.udp.stepper.processed
        with pytest.raises(TimeoutError):  # not one of them was answered
            attacker.socket.recv(65535)
    finally:
        attacker.close()
        forger.close()
        server.stop()
    assert attacked == clean
    assert pushed == clean_pushed == len(stream)
    assert body["messages_in"] == expected_in and body["messages_out"] == len(stream)
    assert sent["bad_tag"] + sent["replayed"] == N_FORGED
    assert body["drops"]["bad_tag"] == sent["bad_tag"]
    assert body["drops"]["replayed"] == sent["replayed"]
    assert body["drops"]["reordered"] == sent["reordered"]


# --- from a second address, in a network namespace the test makes -------------------------
NETNS_SERVER, NETNS_ATTACKER = "10.77.0.1", "10.77.0.2"


def _netns_refusal() -> str | None:
    for tool in ("unshare", "nsenter", "ip"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed"
    done = subprocess.run(["unshare", "-rn", "ip", "link", "set", "lo", "up"],
                          capture_output=True, text=True)
    if done.returncode != 0:
        return ("this sandbox does not let an unprivileged user make a network namespace "
                f"(unshare -rn: {done.stderr.strip()})")
    return None


def test_a_second_address_in_another_network_namespace_cannot_steer(tmp_path, samples,
                                                                    run_dir):
    """The server on 10.77.0.1 in a namespace of its own; 10,000 datagrams from 10.77.0.2,
    another namespace behind a veth pair (another key, replays of the valid stream's
    datagrams): the stream's replies are those of an unattacked one, every datagram is
    counted, none is answered."""
    refusal = _netns_refusal()
    if refusal is not None:
        pytest.skip(refusal)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "netns.json"
    done = subprocess.run(["unshare", "-rn", sys.executable, __file__, "--netns-child",
                           str(run_dir), str(out)], env=env, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    result = json.loads(out.read_text())
    assert result["attacker_address"] == NETNS_ATTACKER
    assert result["attacked_replies"] == result["clean_replies"]
    assert result["sent"]["bad_tag"] + result["sent"]["replayed"] == N_FORGED
    assert result["sent"]["replayed"] > N_FORGED / 4
    assert result["drops"]["bad_tag"] == result["sent"]["bad_tag"]
    assert result["drops"]["replayed"] == result["sent"]["replayed"]
    assert result["attacked_pushed"] == result["clean_pushed"]
    assert result["answers_to_attacker"] == 0


def _netns_child(run_dir: str, out: str) -> None:
    """Runs inside ``unshare -rn``: this namespace holds the server; a second one (a
    sleeping ``unshare -n``) holds the attacker, linked by a veth pair. Each run has a key
    of its own (the default: one per server run); the attacker gets every valid datagram
    of the attacked run as it is answered (as one who listens on the network)."""
    from jexo.serve.server import JexoServer, load_realtime

    def sh(*args):
        subprocess.run(args, check=True)

    sh("ip", "link", "set", "lo", "up")
    holder = subprocess.Popen(["unshare", "-n", "sleep", "600"])
    try:
        for _ in range(100):  # until the child has its own namespace
            if os.readlink(f"/proc/{holder.pid}/ns/net") != os.readlink("/proc/self/ns/net"):
                break
            time.sleep(0.02)
        sh("ip", "link", "add", "jx0", "type", "veth", "peer", "name", "jx1", "netns",
           str(holder.pid))
        sh("ip", "addr", "add", f"{NETNS_SERVER}/24", "dev", "jx0")
        sh("ip", "link", "set", "jx0", "up")
        sh("nsenter", "-t", str(holder.pid), "-n", "ip", "addr", "add",
           f"{NETNS_ATTACKER}/24", "dev", "jx1")
        sh("nsenter", "-t", str(holder.pid), "-n", "ip", "link", "set", "jx1", "up")

        realtime = load_realtime(run_dir, deadline_s=5.0)
        stream = list(log_samples(generated_log(Path(out).parent, seconds=2.0)))[:300]
        results = {}
        for run in ("clean", "attacked"):
            key = keyed.generate_key()
            realtime.reset()
            server = JexoServer(realtime, host=NETNS_SERVER, key=key, token="t" * 32)
            server.start()
            attacker = None
            try:
                if run == "attacked":
                    attacker = subprocess.Popen(
                        ["nsenter", "-t", str(holder.pid), "-n", sys.executable, __file__,
                         "--attacker", f"{server.udp_address[0]}:{server.udp_address[1]}",
                         out + ".attacker"], env=os.environ, stdin=subprocess.PIPE)
                    time.sleep(0.5)  # the attacker is sending

                def forward(n, datagram, client, attacker=attacker):
                    if attacker is not None:
                        attacker.stdin.write(datagram)
                        attacker.stdin.flush()

                replies = [[list(x) if isinstance(x, tuple) else x for x in fields]
                           for fields in stream_through(server, stream, forward, key=key)]
                stepper = server.udp.stepper
                if attacker is not None:
                    attacker.stdin.close()
                    assert attacker.wait(timeout=300) == 0
                    with urllib.request.urlopen(f"{server.url}health", timeout=5) as response:
                        results["drops"] = json.load(response)["drops"]
                results[f"{run}_replies"] = replies
                results[f"{run}_pushed"] = stepper.processed
            finally:
                server.stop()
        attack = json.loads(Path(out + ".attacker").read_text())
        Path(out).write_text(json.dumps({
            "clean_replies": results["clean_replies"],
            "attacked_replies": results["attacked_replies"],
            "clean_pushed": results["clean_pushed"], "attacked_pushed": results["attacked_pushed"],
            "drops": results["drops"], **attack}))
    finally:
        holder.kill()


def _attacker(address: str, out: str) -> None:
    """In the second namespace: 10,000 datagrams at the server, under another key (the
    right format) or replays of the valid datagrams it is given on stdin; it then listens
    for any answer."""
    import socket
    import threading

    host, port = address.split(":")
    captured: list[bytes] = []

    def listen():  # the valid datagrams, as the stream's exchanges finish
        while datagram := sys.stdin.buffer.read(196):
            captured.append(datagram)

    listener = threading.Thread(target=listen, daemon=True)
    listener.start()
    rng = np.random.default_rng(2)
    forger = Client((host, int(port)), key=OTHER_KEY)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((NETNS_ATTACKER, 0))  # the only address this namespace has
    sock.settimeout(0.5)
    sent = {"bad_tag": 0, "replayed": 0}
    for i in range(N_FORGED):
        if i % 2 and captured:
            sock.sendto(captured[rng.integers(len(captured))], (host, int(port)))
            sent["replayed"] += 1
        else:
            sock.sendto(forger.pack(sample(i)), (host, int(port)))
            sent["bad_tag"] += 1
        if i % 4 == 0:  # at most ~4000 a second: the server's socket buffer keeps them all
            time.sleep(0.001)
    listener.join()
    answers = 0
    try:
        while True:
            sock.recv(65535)
            answers += 1
    except TimeoutError:
        pass
    Path(out).write_text(json.dumps({"sent": sent, "answers_to_attacker": answers,
                                     "attacker_address": sock.getsockname()[0]}))


if __name__ == "__main__":
    if sys.argv[1] == "--netns-child":
        _netns_child(*sys.argv[2:4])
    elif sys.argv[1] == "--attacker":
        _attacker(*sys.argv[2:4])
