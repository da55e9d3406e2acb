"""The keyed protocol's cost on the server path: keyed and unkeyed servers side by side.

Two servers in one process (the tests' small model, step every 7th sample, no page, no
recording), one keyed and one not, each fed by its own client; samples alternate between
them at ``--rate`` per server, so both see the same machine load at the same moments. Each
server's own path (receive -> reply handed to sendto: checks and tag, ramp, hand-over,
reply and its tag) comes from its whole-run histogram, as in ``/health``. That is wall
time, which a loaded machine stretches by pre-empting the thread mid-datagram; so the
same datagrams' ``UdpServer.handle`` is then also timed in CPU time of the calling thread
(``time.thread_time_ns``), which the scheduler does not stretch.

    python scripts/keyed_server_path.py --samples 20000 --out benchmarks/soak_keyed_path.json
"""

from __future__ import annotations

import argparse
import json
import secrets
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "scripts"))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=20_000, help="per server")
    parser.add_argument("--rate", type=float, default=333.0, help="samples per second each")
    parser.add_argument("--out", default=None, help="JSON file (default: printed only)")
    parser.add_argument("--note", default=None, help="a line kept in the JSON")
    args = parser.parse_args()

    from _serve import generated_log, log_samples, small_artefact
    from soak import loadavg, machine

    from jexo.serve.client import Client
    from jexo.serve.server import JexoServer, load_realtime

    tmp = Path(tempfile.mkdtemp())
    run = small_artefact(tmp / "run")
    key = secrets.token_bytes(32)
    servers = {"unkeyed": JexoServer(load_realtime(run, step_every=7)),
               "keyed": JexoServer(load_realtime(run, step_every=7), key=key)}
    clients = {name: Client(server.udp_address, timeout_s=1.0,
                            key=key if name == "keyed" else None)
               for name, server in servers.items()}
    samples = log_samples(generated_log(tmp, seconds=30.0), repeat=10**6)
    for server in servers.values():
        server.start()
    load = [loadavg()]
    lost = dict.fromkeys(servers, 0)
    try:
        start = time.monotonic()
        for n in range(args.samples):
            time.sleep(max(0.0, start + n / args.rate - time.monotonic()))
            sample = next(samples)
            sample["time"] = n / args.rate
            order = ("keyed", "unkeyed") if n % 2 else ("unkeyed", "keyed")
            for name in order:
                try:
                    clients[name].exchange(sample)
                except TimeoutError:
                    lost[name] += 1
            if n % 3000 == 0:
                load.append(loadavg())
        load.append(loadavg())
        report = {name: server.metrics.whole_run_percentiles("server")
                  for name, server in servers.items()}
        cpu_us = {name: [] for name in servers}
        packers = {name: Client(server.udp_address, key=clients[name].key)
                   for name, server in servers.items()}
        for n in range(args.samples):
            time.sleep(0.001)
            sample = next(samples)
            sample["time"] = n / args.rate
            for name in (("keyed", "unkeyed") if n % 2 else ("unkeyed", "keyed")):
                datagram = packers[name].pack(sample)
                started = time.thread_time_ns()
                servers[name].udp.handle(datagram, ("127.0.0.1", 9))
                cpu_us[name].append((time.thread_time_ns() - started) / 1e3)
        load.append(loadavg())
    finally:
        for server in servers.values():
            server.stop()
    report = {
        "what": "server path (receive -> reply handed to sendto), keyed vs unkeyed, "
                "interleaved sample by sample in one process",
        "samples_per_server": args.samples, "rate_hz_each": args.rate,
        "model": "tests' small model, step every 7th sample", "lost": lost,
        "server_path_ms": report,
        "keyed_minus_unkeyed_us": {q: round((report["keyed"][q] - report["unkeyed"][q]) * 1e3, 2)
                                   for q in ("p50_ms", "p99_ms", "p999_ms")},
        "handle_cpu_us": {name: {q: float(np.percentile(values, p)) for q, p in (
            ("p50", 50), ("p99", 99), ("p999", 99.9))} for name, values in cpu_us.items()},
        "loadavg_1min": load, "machine": machine(), "note": args.note,
        "command": " ".join(["python", "scripts/keyed_server_path.py", *sys.argv[1:]]),
    }
    text = json.dumps(report, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
