"""Access to a serving controller: the page token (HTTP, websocket, commands) and the UDP peer.

Garbage and spoofed datagrams are checked against an undisturbed run of the same samples:
the references the real client receives must be identical, sample for sample.
"""

import json
import socket
import urllib.error
import urllib.request
from dataclasses import replace

import pytest
import websockets.exceptions
from _serve import SteppedClient, generated_log, log_samples, small_artefact
from websockets.sync.client import connect

from jexo.errors import ConfigError
from jexo.serve.auth import resolve_token, token_matches
from jexo.serve.protocol import SensorMessage, pack_sensor
from jexo.serve.server import JexoServer, load_realtime

TOKEN = "t0ken-for-the-tests-0123456789"


@pytest.fixture(scope="module")
def realtime(tmp_path_factory):
    return load_realtime(small_artefact(tmp_path_factory.mktemp("run")), deadline_s=5.0)


@pytest.fixture(scope="module")
def log_path(tmp_path_factory):
    return generated_log(tmp_path_factory.mktemp("log"), seconds=3.0)


@pytest.fixture
def server(realtime):
    realtime.reset()
    server = JexoServer(realtime, token=TOKEN)
    server.start()
    yield server
    server.stop()


def request(server, path, body=None, headers=None, method=None):
    """(status, parsed JSON or text, response headers) without following redirects."""
    class NoRedirect(urllib.request.HTTPRedirectHandler):
        def redirect_request(self, *args, **kwargs):
            return None

    data = None if body is None else json.dumps(body).encode()
    headers = {"Content-Type": "application/json", **(headers or {})}
    req = urllib.request.Request(f"{server.url}{path}", data=data, headers=headers,
                                 method=method)
    opener = urllib.request.build_opener(NoRedirect)
    try:
        with opener.open(req, timeout=5) as response:
            status, raw, got = response.status, response.read(), response.headers
    except urllib.error.HTTPError as err:
        status, raw, got = err.code, err.read(), err.headers
    try:
        return status, json.loads(raw), got
    except ValueError:
        return status, raw.decode(), got


COMMANDS = [("api/override", {"feature": "step_length_l", "value": 0.4}),
            ("api/phase_advance", {"delta": 5.0}), ("api/reset", {})]
READS = ["api/state", "api/changes", "api/config"]
WRONG = [None, {"Authorization": "Bearer wrong-token-0123456789"},
         {"Cookie": "jexo_token=wrong"}, {"Authorization": f"Bearer {TOKEN[:-1]}"}]


@pytest.mark.parametrize("headers", WRONG)
def test_commands_and_reads_without_the_right_token_are_refused(server, headers):
    for path, body in COMMANDS:
        status, answer, _ = request(server, path, body, headers)
        assert status == 401 and "token" in answer["error"], path
    for path in READS:
        assert request(server, path, headers=headers)[0] == 401, path
    assert server.session.command == {"overrides": {}, "phase_advance": 0.0}
    assert server.session.changes == []  # nothing reached the session


def test_the_right_token_is_accepted_by_header_query_and_cookie(server):
    bearer = {"Authorization": f"Bearer {TOKEN}"}
    status, answer, _ = request(server, "api/override",
                                {"feature": "step_length_l", "value": 0.4}, bearer)
    assert status == 200 and answer["command"]["overrides"] == {"step_length_l": 0.4}
    assert request(server, f"api/state?token={TOKEN}")[0] == 200
    cookie = {"Cookie": f"jexo_token_{server.ui_address[1]}={TOKEN}"}
    status, config, _ = request(server, "api/config", headers=cookie)
    assert status == 200 and config["ranges"]["step_length"] == {
        "min": 0.10, "max": 0.70, "unit": "m", "clinical_scale": 100.0, "clinical_unit": "cm"}
    assert config["phase_advance_range"] == [-25.0, 25.0]


def test_page_asks_for_the_token_and_login_sets_a_strict_cookie(server):
    status, page, _ = request(server, "")
    assert status == 401 and "needs its token" in page  # the login page, not the controls
    assert request(server, "", headers={"Authorization": "Bearer nope-nope-nope-nope"})[0] \
        == 401
    status, _, headers = request(server, f"?token={TOKEN}")
    assert status == 303 and headers["location"] == "/"  # the token leaves the address bar
    cookie = headers["set-cookie"]
    assert f"jexo_token_{server.ui_address[1]}={TOKEN}" in cookie
    assert "HttpOnly" in cookie and "SameSite=strict" in cookie.replace("Strict", "strict")
    assert request(server, "login", {"token": "wrong-wrong-wrong-wrong"})[0] == 401
    status, _, headers = request(server, "login", {"token": TOKEN})
    assert status == 204 and "HttpOnly" in headers["set-cookie"]
    status, page, _ = request(server, "", headers={"Cookie": cookie.split(";")[0]})
    assert status == 200 and 'id="overrides"' in page


def test_static_serves_only_code_and_style(server):
    assert request(server, "static/app.js")[0] == 200
    assert request(server, "static/style.css")[0] == 200
    for path in ("static/index.html", "static/login.html", "static/../web.py"):
        assert request(server, path)[0] == 404, path


def test_commands_must_be_json(server):
    status, answer, _ = request(server, "api/reset", {}, {"Authorization": f"Bearer {TOKEN}",
                                                         "Content-Type": "text/plain"})
    assert status == 415 and server.session.changes == []


def test_health_is_open_and_reveals_nothing_that_steers(server):
    status, body, _ = request(server, "health")
    assert status == 200 and body["status"] == "ok"
    text = json.dumps(body)
    assert TOKEN not in text and "command" not in body and "udp" not in body
    assert str(server.udp_address[1]) not in text


def ws_url(server, query=""):
    return f"ws://{server.ui_address[0]}:{server.ui_address[1]}/ws{query}"


@pytest.mark.parametrize("query, headers", [
    ("", {}), ("?token=wrong-token-0123456789", {}),
    ("", {"Cookie": "jexo_token=wrong"}),
    (f"?token={TOKEN}", {"Origin": "http://evil.example"}),  # right token, other site
])
def test_websocket_without_the_right_token_or_origin_is_refused(server, query, headers):
    with pytest.raises(websockets.exceptions.InvalidHandshake):
        with connect(ws_url(server, query), additional_headers=headers, open_timeout=5):
            pass
    assert server.session.pages == 0


def test_websocket_with_the_token_streams_state(server):
    cookie = {"Cookie": f"jexo_token_{server.ui_address[1]}={TOKEN}"}
    with connect(ws_url(server), additional_headers=cookie, open_timeout=5, close_timeout=1) as ws:
        state = json.loads(ws.recv(timeout=5))
        assert state["status"] == "no_data" and state["command"]["overrides"] == {}
        assert server.session.pages == 1


def test_binding_beyond_loopback_needs_a_token_and_a_peer(realtime):
    with pytest.raises(ConfigError, match="needs a page token"):
        JexoServer(realtime, host="0.0.0.0", peer="127.0.0.1")
    with pytest.raises(ConfigError, match="needs a peer"):
        JexoServer(realtime, host="0.0.0.0", token=TOKEN)


def test_realtime_priority_is_checked(realtime):
    with pytest.raises(ConfigError, match="1..99"):
        JexoServer(realtime, token=TOKEN, realtime_priority=0)


def test_token_sources_and_constant_time_comparison(tmp_path):
    generated, source = resolve_token(environ={})
    assert source == "generated" and len(generated) >= 32
    assert resolve_token(environ={})[0] != generated
    path = tmp_path / "token"
    path.write_text(TOKEN + "\n")
    assert resolve_token(token_file=path) == (TOKEN, f"file {path}")
    assert resolve_token(environ={"JEXO_SERVE_TOKEN": TOKEN})[0] == TOKEN
    with pytest.raises(ConfigError, match="at least 16"):
        resolve_token("short")
    assert token_matches(TOKEN, TOKEN) and not token_matches(TOKEN + "x", TOKEN)
    assert not token_matches(None, TOKEN) and not token_matches("", TOKEN)


def replies(server, samples, disturb=None):
    """The real client's replies to ``samples``; ``disturb(i)`` runs before sample i."""
    out = []
    with SteppedClient(server) as client:
        for i, sample in enumerate(samples):
            if disturb is not None:
                disturb(i, sample)
            reference = client.exchange(sample)
            out.append(replace(reference, server_time_ns=0, step_latency_s=0.0,
                               client_time_ns=0))
    first = out[0].step_index  # the server counts steps over its life: count from this stream
    return [replace(r, step_index=r.step_index - first) for r in out]


def test_garbage_and_spoofed_datagrams_change_nothing(realtime, log_path):
    samples = list(log_samples(log_path))[:260]  # fills the window, then ~40 steps
    realtime.reset()
    server = JexoServer(realtime, token=TOKEN, peer="127.0.0.1")
    server.start()
    spoofer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoofer.bind(("127.0.0.2", 0))  # another address: what a spoofed source looks like
    garbage = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        undisturbed = replies(server, samples)

        def disturb(i, sample):
            wild = dict(sample, hip_l=1.0, knee_l=1.5, tau_hip_l=80.0)
            for seq in (0, i, i + 1, 10**6):  # a restart, and seqs the real client will use
                spoofer.sendto(pack_sensor(SensorMessage.from_columns(seq, 0, wild)),
                               server.udp_address)
            garbage.sendto(b"JXSN\x01\x00" + bytes(i % 100), server.udp_address)  # truncated
            garbage.sendto(bytes([i % 256]) * 148, server.udp_address)

        disturbed = replies(server, samples, disturb)
        health = server.metrics.snapshot()
    finally:
        server.stop()
        spoofer.close()
        garbage.close()
    assert disturbed == undisturbed  # every reference, sample for sample
    assert health["drops"]["wrong_peer"] == 4 * len(samples)
    assert health["samples_handled"] == 2 * len(samples)
