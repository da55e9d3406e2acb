"""Nothing lost: sessions recorded while they run, readable after kill -9, replayable.

The SIGKILL test runs ``jexo serve`` as a lab would, streams a log at 333 Hz, changes a
command, kills the server with SIGKILL and then checks the recording against what the
client sent: ``jexo inspect`` accepts it, it holds every sample sent more than a second
before the kill (exactly, to the logged precision), and ``jexo replay`` reproduces the
references the client received.
"""

import contextlib
import io
import json
import math
import re
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from _serve import generated_log, log_samples, small_artefact

from jexo.cli import main
from jexo.data.dataset import load_dataset
from jexo.data.log import read_trial
from jexo.errors import ConfigError
from jexo.serve import record
from jexo.serve.client import Client
from jexo.serve.protocol import SENSOR_FIELDS
from jexo.serve.record import STREAM_COLUMNS, STREAM_DTYPE, SessionRecorder
from jexo.serve.replay import list_sessions, read_stream, replay_session

TOKEN = "record-test-token-0123456789"
RATE_HZ = 333.0


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return small_artefact(tmp_path_factory.mktemp("run"))


@pytest.fixture(scope="module")
def log_path(tmp_path_factory):
    return generated_log(tmp_path_factory.mktemp("log"), seconds=6.0)


def start_server(run_dir, sessions: Path, token_file: Path) -> tuple[subprocess.Popen, dict]:
    process = subprocess.Popen(
        [sys.executable, "-m", "jexo.cli", "serve", "--model", str(run_dir), "--port", "0",
         "--ui-port", "0", "--sessions", str(sessions), "--token-file", str(token_file),
         "--subject", "P07"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = [process.stdout.readline() for _ in range(4)]
    text = "".join(lines)
    found = {"udp": re.search(r"UDP references on 127\.0\.0\.1:(\d+)", text),
             "page": re.search(r"therapist page: (http://\S+)/\?token=(\S+)", text),
             "dir": re.search(r"recording this session to (\S+)", text)}
    if not all(found.values()):
        process.kill()
        raise AssertionError(f"unexpected start-up lines {lines!r}: {process.stderr.read()}")
    assert found["page"][2] == TOKEN
    return process, {"udp": int(found["udp"][1]), "page": found["page"][1],
                     "dir": Path(found["dir"][1])}


def post_override(page: str, feature: str, value: float) -> None:
    request = urllib.request.Request(
        f"{page}/api/override", data=json.dumps({"feature": feature, "value": value}).encode(),
        headers={"Content-Type": "application/json", "Authorization": f"Bearer {TOKEN}"})
    with urllib.request.urlopen(request, timeout=10) as response:
        assert response.status == 200


@pytest.mark.slow  # ~15-30 s: a real `jexo serve` process starts, streams 4 s, is killed
def test_sigkill_mid_session_leaves_a_readable_recording_missing_at_most_a_second(
        run_dir, log_path, tmp_path):
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN)
    process, where = start_server(run_dir, tmp_path / "sessions", token_file)
    sent, sent_at, replies = [], [], []
    try:
        # The sidecar exists from the start: the session is readable before any sample.
        assert (where["dir"] / "samples_000.json").is_file()
        with Client(("127.0.0.1", where["udp"]), timeout_s=10) as client:
            samples = log_samples(log_path, repeat=2)
            start = time.monotonic()
            for n in range(1300):  # ~3.9 s at 333 Hz
                if n == 400:
                    post_override(where["page"], "step_length_l", 0.4)
                due = start + n / RATE_HZ
                time.sleep(max(0.0, due - time.monotonic()))
                sample = next(samples)
                replies.append(client.exchange(sample))
                sent.append(sample)
                sent_at.append(time.monotonic())
        process.send_signal(signal.SIGKILL)
        killed_at = time.monotonic()
        process.wait(timeout=10)
    finally:
        process.kill()
        _, log = process.communicate()
    assert process.returncode == -signal.SIGKILL
    assert "therapist override" in log and TOKEN not in log  # changes logged, token never

    csv = where["dir"] / "samples_000.csv"
    assert main(["inspect", str(csv)]) == 0  # jexo inspect accepts the killed session
    trial = read_trial(csv)
    assert trial.meta["subject_id"] == "P07" and trial.meta["nominal_rate_hz"] == 333.0
    kept = len(trial.time)
    must_keep = sum(t < killed_at - 1.0 for t in sent_at)
    assert must_keep <= kept <= len(sent), (must_keep, kept, len(sent))
    for name in ("time", *SENSOR_FIELDS):  # what the client sent, in order, to 9 digits
        np.testing.assert_allclose(trial.columns[name], [s[name] for s in sent[:kept]],
                                   rtol=1e-8, atol=1e-9, err_msg=name)
    changes = [json.loads(line) for line in (where["dir"] / "changes.jsonl").open()]
    assert [c["action"] for c in changes] == ["override"]
    assert changes[0]["feature"] == "step_length_l" and changes[0]["value"] == 0.4
    assert all(TOKEN.encode() not in p.read_bytes() for p in where["dir"].iterdir())

    assert len(load_dataset(where["dir"])) > 0  # clinic sessions are training data

    (listed,) = list_sessions(tmp_path / "sessions")
    assert not listed["closed"] and listed["samples"] >= must_keep

    # Replay reproduces the references the client received (the recorded ones).
    stream = read_stream(where["dir"])
    assert len(stream) >= must_keep
    report = replay_session(where["dir"], progress=False)
    assert report["reproduced"], report
    assert report["compared"] == len(stream) and report["status_mismatches"] == 0
    # Each reply carried, held, the reference of the step it names (computed, recorded and
    # replayed before that sample: the reply never waited for this sample's own step).
    column = STREAM_COLUMNS.index
    outputs = stream[:, column("theta_d_hip_l"):column("sigma_step_velocity_r") + 1]
    stepped = stream[:, column("stepped")] == 1
    computed = dict(zip(stream[stepped, column("step_index")].astype(int), outputs[stepped],
                        strict=True))
    for n, reply in enumerate(replies[:len(stream)]):
        assert stream[n, column("reply_step_index")] == reply.step_index
        assert stream[n, column("reply_status")] == reply.status
        received = np.array((*reply.theta_d, *reply.dtheta_d, *reply.K, *reply.D,
                             *reply.mu_f, *reply.sigma_f))
        if reply.step_index == 0:
            assert not np.any(received[8:16]), n  # no step yet: transparent
            continue
        want = computed[reply.step_index].copy()
        assert np.flatnonzero(stepped)[reply.step_index - 1] < n  # computed before sample n
        if reply.status_name != "ok":
            want[8:16] = 0.0
        np.testing.assert_allclose(received, want, rtol=1e-6, atol=1e-7, err_msg=str(n))


def test_replay_notices_a_reference_that_was_not_what_the_controller_gives(
        run_dir, log_path, tmp_path):
    from jexo.serve.server import JexoServer, load_realtime

    realtime = load_realtime(run_dir, deadline_s=5.0)
    recorder = SessionRecorder(tmp_path, {"model": str(run_dir), "step_every": 1, "seed": 0})
    server = JexoServer(realtime, recorder=recorder)
    server.start()
    try:
        with Client(server.udp_address, timeout_s=5) as client:
            samples = list(log_samples(log_path))[:260]
            samples[230]["knee_r"] = math.nan  # a bad sample: in the stream, not in the log
            for sample in samples:
                client.exchange(sample)
    finally:
        server.stop()  # a clean stop: session.json gets the end
    directory = recorder.directory
    assert list_sessions(tmp_path)[0]["closed"]
    assert len(read_trial(directory / "samples_000.csv").time) == 259
    assert replay_session(directory, progress=False)["reproduced"]
    # Tamper with one recorded reference: replay must say so.
    tampered = tmp_path / "tampered"
    shutil.copytree(directory, tampered)
    records = np.fromfile(tampered / "stream.bin", STREAM_DTYPE)
    records["theta_d_knee_l"][250] += np.float32(1e-3)
    records.tofile(tampered / "stream.bin")
    report = replay_session(tampered, progress=False)
    assert not report["reproduced"]
    assert report["max_abs_diff"]["theta_d"] == pytest.approx(1e-3, rel=1e-3)
    assert report["worst_row"]["theta_d"] == 250
    assert main(["replay", str(tampered), "--quiet"]) == 1
    listing = io.StringIO()
    with contextlib.redirect_stdout(listing):
        assert main(["replay", "--list", str(tmp_path)]) == 0
    assert directory.name in listing.getvalue() and " 260 " in listing.getvalue()


def row(seq, t, values, restart=False):
    return (time.time(), seq, int(restart), t, *values, 0, *([0.0] * 13), 0, 1, seq,
            *([0.0] * 40), 1e-3, 0, seq, 0)


def test_recorder_segments_where_the_log_format_needs_them(tmp_path, monkeypatch):
    recorder = SessionRecorder(tmp_path, {"model": "none"}, {"subject_id": "S1"},
                               label="unit", flush_s=0.05)
    good = [0.1] * 15
    t = 0.0
    for seq in range(50):
        t += 0.003
        recorder.record(row(seq, t, good, restart=seq == 0))
    recorder.record(row(50, t + 0.003, [math.nan] + good[1:]))  # left out of the log
    recorder.record(row(51, t + 0.5, good))  # a 0.5 s gap: a new log
    recorder.record(row(52, t + 0.503, good))
    recorder.record(row(0, 0.0, good, restart=True))  # a client restart: a new log
    recorder.record(row(1, 0.003, good))
    time.sleep(0.2)
    recorder.close()
    directory = recorder.directory
    assert directory.name.endswith("_unit")
    lengths = [len(read_trial(directory / f"samples_00{k}.csv").time) for k in range(3)]
    assert lengths == [50, 2, 2]
    assert len(read_stream(directory)) == 55
    info = json.loads((directory / "session.json").read_text())
    assert info["samples_left_out"] == 1 and info["segments"] == 3 and info["overflow"] == 0
    monkeypatch.setattr(record, "session_name", lambda label=None: directory.name)
    with pytest.raises(ConfigError, match="never overwritten"):
        SessionRecorder(tmp_path)  # the same name again: refused, nothing touched
    assert len(read_trial(directory / "samples_000.csv").time) == 50


def test_serve_refuses_before_recording_anything(run_dir, tmp_path):
    sessions = tmp_path / "sessions"
    for extra, message in ((["--host", "0.0.0.0"], "needs a peer"),
                           (["--trial-condition", "jogging"], "trial_condition")):
        done = subprocess.run(
            [sys.executable, "-m", "jexo.cli", "serve", "--model", str(run_dir), "--port", "0",
             "--ui-port", "0", "--sessions", str(sessions), *extra],
            capture_output=True, text=True, timeout=300)
        assert done.returncode == 2 and message in done.stderr, done.stderr
    assert not sessions.exists() or not any(sessions.iterdir())


def test_a_full_queue_counts_rows_instead_of_blocking(tmp_path):
    recorder = SessionRecorder(tmp_path, flush_s=60.0, max_rows=10)
    for seq in range(25):
        recorder.record(row(seq, 0.003 * (seq + 1), [0.1] * 15))
    assert recorder.overflow == 15
    recorder.close()
    assert len(read_stream(recorder.directory)) == 10
