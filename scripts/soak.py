"""Soak test of ``jexo serve``: stream samples at 333 Hz from the Python client for minutes.

Starts ``jexo serve`` in a child process (as a lab would run it beside its control loop),
streams a log in a loop at a fixed rate with absolute-time pacing (the stream's own clock
stamps the samples), and reports the step latency of every sample (from the replies'
``step_latency_s``), the client's round trips, deadline misses, lost replies and the
server's /health counters. Not part of the test run::

    python scripts/soak.py --model RUN_DIR --seconds 600 --json soak.json
    python scripts/soak.py --small --seconds 60        # a tiny random-weight controller

Deadline: the X2 loop's 3 ms period (333 Hz). A server-side miss is a sample whose push
(ingest + step) took longer than that; a client-side late reply is one that arrived after
the next sample was due (the client has fallen behind its schedule).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_health(url: str, process: subprocess.Popen, timeout_s: float = 300.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise SystemExit(f"jexo serve exited with {process.returncode} before it was up")
        try:
            with urllib.request.urlopen(url, timeout=1) as response:
                return json.load(response)
        except OSError:
            time.sleep(0.2)
    raise SystemExit(f"jexo serve did not answer {url} within {timeout_s} s")


def stream(address, log: Path, seconds: float, rate_hz: float, warmup_s: float) -> dict:
    """Send the log's samples at ``rate_hz`` for ``seconds``; round trips and statuses."""
    from _serve import log_samples

    from jexo.serve.client import Client

    period = 1.0 / rate_hz
    rtts, steps, statuses, lost, late = [], [], {}, 0, 0
    with Client(address, timeout_s=0.5) as client:
        start = time.monotonic()
        n = 0
        for sample in log_samples(log, repeat=10**6):
            due = start + n * period
            now = time.monotonic()
            if now < due:
                time.sleep(due - now)
            sample["time"] = n * period  # the stream's own clock at 333 Hz
            try:
                reference = client.exchange(sample)
            except TimeoutError:
                lost += 1
            else:
                if n * period >= warmup_s:
                    rtts.append(client.round_trip_s)
                    steps.append(reference.step_latency_s)
                    late += time.monotonic() > due + period
                statuses[reference.status_name] = statuses.get(reference.status_name, 0) + 1
            n += 1
            if n * period >= seconds + warmup_s:
                break
    return {"samples": n, "lost_replies": lost, "statuses": statuses,
            "client_late_replies": late, "client_rtt_ms": percentiles(rtts),
            "step_latency_ms": percentiles(steps),  # every step after warm-up, from replies
            "step_deadline_misses": int(np.sum(np.asarray(steps) > period))}


def percentiles(seconds: list[float]) -> dict[str, float]:
    ms = np.asarray(seconds) * 1e3
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
            "p999": float(np.percentile(ms, 99.9)), "max": float(ms.max())}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--model", help="a trained run directory")
    source.add_argument("--small", action="store_true",
                        help="a tiny random-weight controller (the tests' size)")
    parser.add_argument("--log", help="an X2 log to stream in a loop (default: a generated "
                        "30 s level walk at 333 Hz)")
    parser.add_argument("--seconds", type=float, default=600.0)
    parser.add_argument("--rate", type=float, default=333.0, help="samples per second")
    parser.add_argument("--warmup", type=float, default=2.0,
                        help="seconds excluded from the client statistics (compilation)")
    parser.add_argument("--step-every", type=int, default=1,
                        help="passed to jexo serve: run the step every K-th sample")
    parser.add_argument("--json", help="write the report as JSON here")
    args = parser.parse_args()

    sys.path.insert(0, str(ROOT / "tests"))
    from _serve import generated_log, small_artefact

    tmp = tempfile.TemporaryDirectory()
    model = args.model or str(small_artefact(Path(tmp.name) / "run"))
    log = Path(args.log) if args.log else generated_log(Path(tmp.name), seconds=30.0)
    port, ui_port = free_port(), free_port()
    process = subprocess.Popen(
        [sys.executable, "-m", "jexo.cli", "serve", "--model", model, "--port", str(port),
         "--ui-port", str(ui_port), "--step-every", str(args.step_every)], cwd=ROOT,
        env=os.environ.copy())
    try:
        health_url = f"http://127.0.0.1:{ui_port}/health"
        wait_for_health(health_url, process)
        client = stream(("127.0.0.1", port), log, args.seconds, args.rate, args.warmup)
        server = wait_for_health(health_url, process)
    finally:
        process.terminate()
        process.wait(timeout=30)
    report = {"seconds": args.seconds, "rate_hz": args.rate, "model": args.model or "small",
              "step_every": args.step_every,
              "server": {k: server[k] for k in ("messages_in", "messages_out", "drops",
                                                "fallbacks", "samples_handled",
                                                "controller_steps", "deadline_misses",
                                                "step_latency")},
              "client": client, "server_exit_code": process.returncode}
    print(f"{args.seconds:.0f} s at {args.rate:.0f} Hz: {client['samples']} samples, "
          f"{client['lost_replies']} replies lost")
    for label, key in (("server step latency", "step_latency_ms"),
                       ("client round trip  ", "client_rtt_ms")):
        p = client[key]
        print(f"{label}  p50 {p['p50']:.3f} ms  p99 {p['p99']:.3f} ms  "
              f"p99.9 {p['p999']:.3f} ms  max {p['max']:.3f} ms")
    print(f"deadline misses (> {server['deadline_s'] * 1e3:.1f} ms): server "
          f"{server['deadline_misses']} of {server['samples_handled']} samples (whole run, "
          f"warm-up included), {client['step_deadline_misses']} after warm-up; client late "
          f"replies {client['client_late_replies']}")
    print(f"statuses {client['statuses']};  server exit code {process.returncode}")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
