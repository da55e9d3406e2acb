"""Soak test of ``jexo serve``: stream samples at 333 Hz from the Python client for minutes.

Starts ``jexo serve`` in a child process as a clinic would run it (page token, session
recording on, a therapist page streaming and changing a command every ``--change-every``
seconds), streams a log in a loop at a fixed rate with absolute-time pacing (the stream's
own clock stamps the samples), and reports, for the whole run, separately: the client's
round trips (sample sent -> its reply received), the controller's step latency (arrival ->
result, from the replies), the server's own path (from its /health whole-run histogram:
receive -> reply handed to sendto, the step excluded: it runs on its own thread) and the
sendto call on its own; deadline misses, lost replies, late replies, the statuses, the
recording's counters, JIT compilations and garbage collections after the warm-up, and the
server's stalls with their wall-clock time and what the server was doing (the phase of
the datagram, the step queue, the events of the second before: collections,
compilations, therapist changes, recorder flushes). The 1-minute load average is sampled
every 10 s. Writes ``OUT/soak.json`` and two figures, ``OUT/soak_latency.png``
(distributions) and ``OUT/soak_timeline.png`` (per second, stalls marked).

The two goal runs, one command each (``--preset`` builds a random-init model of that
training preset into OUT/model first: latency does not depend on the weights)::

    # paper-size model, step every 7th sample (~50 Hz), recording on, the page changing
    # commands: 30 minutes
    python scripts/soak.py --preset paper --step-every 7 --seconds 1800 --out runs/soak_paper
    # the default model in sigma-point mode, stepping on every sample: 30 minutes
    python scripts/soak.py --preset default --mode sigma --step-every 1 --seconds 1800 \\
        --out runs/soak_sigma

    python scripts/soak.py --small --seconds 60 --keyed   # a tiny model, keyed protocol

Deadline: ``--deadline-ms`` (default: the server's, step_every sensor periods = 21 ms at
step 7). A server-side miss is a sample whose push (ingest + step) took longer than that
(its reference went out older than the bound; the server answers it transparent); a
client-side late reply is one whose round trip (sample sent -> its reference received) took
longer than that. A lost reply is one that never came within 0.5 s. How far the client fell
behind its 333 Hz schedule is reported too (``client_behind_schedule_ms``).
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
MAX_STALLS = 300  # the longest stalls written to soak.json


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_health(url: str, process: subprocess.Popen, timeout_s: float = 600.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise SystemExit(f"jexo serve exited with {process.returncode} before it was up")
        try:
            with urllib.request.urlopen(url, timeout=2) as response:
                return json.load(response)
        except OSError:
            time.sleep(0.2)
    raise SystemExit(f"jexo serve did not answer {url} within {timeout_s} s")


def build_preset_model(out: Path, name: str = "paper") -> Path:
    """A controller of training preset ``name`` at random init (paper: 6 x 12 bi-LSTM h=32,
    6 x 8 MLP 128-64-32-16), saved with the project's artefact API; channel normaliser
    fitted on a generated walk so the inputs the nets see are unit-scale, as a trained
    model's are."""
    from functools import partial

    import jax

    sys.path.insert(0, str(ROOT / "tests"))
    from _serve import generated_log

    from jexo.data.log import read_trial
    from jexo.data.pipeline import process_trial
    from jexo.models import ArtefactMeta, fit_channel_normalizer, init_controller_params
    from jexo.models.artefact import save_artefact
    from jexo.train.config import preset

    config = preset(name)
    init = jax.jit(partial(init_controller_params, fem_cfg=config.fem, cpm_cfg=config.cpm,
                           members=config.members))
    params = init(jax.random.key(0))
    with tempfile.TemporaryDirectory() as tmp:
        channels = process_trial(read_trial(generated_log(Path(tmp), seconds=30.0))).channels
    params = params._replace(channel_norm=fit_channel_normalizer(channels))
    meta = ArtefactMeta(fem=config.fem, cpm=config.cpm, members=config.members, provenance={
        "built_by": f"scripts/soak.py --preset {name}",
        "weights": f"random init of the {name} preset (untrained): for latency soaks only"})
    save_artefact(out, params, meta)
    print(f"wrote a {name}-preset model (random init, untrained) to {out}", flush=True)
    return out


class Therapist:
    """A page on the server, as in a clinic: the websocket stream (with heartbeats) and a
    change every ``every_s`` (step length 40 cm, 55 cm, all back to self-selected, ...), so
    the soak runs with the page streaming and the ramps working."""

    CHANGES = (("api/override", {"feature": "step_length_l", "value": 0.40}),
               ("api/override", {"feature": "step_length_l", "value": 0.55}),
               ("api/phase_advance", {"delta": 5.0}),
               ("api/reset", {}))

    def __init__(self, ui_port: int, token: str, every_s: float = 30.0):
        self.base = f"http://127.0.0.1:{ui_port}/"
        self.ws_url = f"ws://127.0.0.1:{ui_port}/ws"
        self.token, self.every_s = token, every_s
        self.frames, self.changes, self.errors = 0, 0, []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)

    def post(self, path: str, body: dict) -> None:
        request = urllib.request.Request(
            self.base + path, data=json.dumps(body).encode(),
            headers={"Content-Type": "application/json",
                     "Authorization": f"Bearer {self.token}"})
        with urllib.request.urlopen(request, timeout=5) as response:
            response.read()

    def run(self) -> None:
        from websockets.sync.client import connect

        try:
            with connect(self.ws_url, additional_headers={
                    "Authorization": f"Bearer {self.token}"}, open_timeout=10) as ws:
                next_beat = next_change = time.monotonic()
                next_change += self.every_s
                while not self.stop.is_set():
                    try:
                        ws.recv(timeout=0.2)
                        self.frames += 1
                    except TimeoutError:
                        pass
                    now = time.monotonic()
                    if now >= next_beat:
                        ws.send("alive")
                        next_beat += 1.0
                    if now >= next_change:
                        self.post(*self.CHANGES[self.changes % len(self.CHANGES)])
                        self.changes += 1
                        next_change += self.every_s
        except Exception as err:  # reported, never fatal to the soak
            self.errors.append(repr(err))


def machine() -> dict:
    """CPU model with family and model numbers (a VM may say only "AMD EPYC"), its SIMD/AMX
    flags, cores, and the kernels' code path."""
    from jexo.bench.report import cpu_model_and_flags, kernel_info

    model, flags = cpu_model_and_flags()
    return {"cpus": os.cpu_count(), "platform": sys.platform, "cpu_model": model, "isa": flags,
            "kernel_path": (kernel_info() or {}).get("path")}


def loadavg() -> float:
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except OSError:
        return float("nan")


def stream(address, log: Path, seconds: float, rate_hz: float, warmup_s: float,
           deadline_s: float, key: bytes | None = None,
           realtime_priority: int | None = None) -> dict:
    """Send the log's samples at ``rate_hz`` for ``warmup_s + seconds``; per-sample records.

    ``realtime_priority``: this thread (the exoskeleton's loop) at SCHED_FIFO, as a robot's
    real-time loop runs; otherwise the step's kernels pre-empt the measuring client itself."""
    from _serve import log_samples

    from jexo.serve.client import Client

    if realtime_priority is not None:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(realtime_priority))

    period = 1.0 / rate_hz
    n_total = int(round((seconds + warmup_s) * rate_hz))
    step_ms = np.full(n_total, np.nan)
    rtt_ms = np.full(n_total, np.nan)
    age_ms = np.full(n_total, np.nan)  # reply arrival - sample due
    status = np.full(n_total, -1, np.int16)
    last_step = -1
    lost = 0
    started = time.monotonic()
    next_progress = started + 30
    with Client(address, timeout_s=0.5, key=key) as client:
        start = time.monotonic()
        for n, sample in enumerate(log_samples(log, repeat=10**6)):
            if n >= n_total:
                break
            due = start + n * period
            now = time.monotonic()
            if now < due:
                time.sleep(due - now)
            sample["time"] = n * period  # the stream's own clock at 333 Hz
            try:
                reference = client.exchange(sample)
            except TimeoutError:
                lost += 1
                continue
            arrived = time.monotonic()
            if reference.step_index != last_step:  # each step once: the first reply with it
                step_ms[n] = reference.step_latency_s * 1e3
                last_step = reference.step_index
            rtt_ms[n] = client.round_trip_s * 1e3
            age_ms[n] = (arrived - due) * 1e3
            status[n] = reference.status
            if arrived > next_progress:
                done = (n + 1) / n_total
                print(f"  {arrived - started:6.0f} s  {100 * done:5.1f} %  lost {lost}  "
                      f"load {loadavg():.2f}", flush=True)
                next_progress += 30
    measured = slice(int(warmup_s * rate_hz), n_total)
    return {"samples": n_total, "lost_replies": lost, "step_ms": step_ms[measured],
            "rtt_ms": rtt_ms[measured], "age_ms": age_ms[measured],
            "status": status[measured], "rate_hz": rate_hz, "deadline_ms": deadline_s * 1e3}


def percentiles(ms: np.ndarray) -> dict[str, float | None]:
    ms = ms[np.isfinite(ms)]
    if ms.size == 0:
        return dict.fromkeys(("p50", "p99", "p999", "max"))
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
            "p999": float(np.percentile(ms, 99.9)), "max": float(ms.max())}


def per_second(values: np.ndarray, rate_hz: float, fn) -> list[float]:
    n = int(len(values) // rate_hz)
    out = []
    for s in range(n):
        chunk = values[int(s * rate_hz):int((s + 1) * rate_hz)]
        chunk = chunk[np.isfinite(chunk)]
        out.append(float(fn(chunk)) if chunk.size else float("nan"))
    return out


def plot(report: dict, client: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    deadline = client["deadline_ms"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for ax, key, title in ((axes[0], "step_ms", "step (sample arrival -> result)"),
                           (axes[1], "rtt_ms", "client round trip")):
        values = client[key][np.isfinite(client[key])]
        bins = np.logspace(np.log10(max(values.min(), 1e-3)), np.log10(values.max() * 1.1), 80)
        ax.hist(values, bins=bins, color="#1f77b4")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.axvline(deadline, color="#c9412f", label=f"deadline {deadline:.0f} ms")
        p = percentiles(values)
        ax.set_title(f"{title}: p50 {p['p50']:.2f}, p99 {p['p99']:.2f}, max {p['max']:.1f} ms",
                     fontsize=10)
        ax.set_xlabel("ms")
        ax.legend()
    axes[0].set_ylabel("samples")
    fig.suptitle(f"jexo serve soak: {report['seconds']:.0f} s at {report['rate_hz']:.0f} Hz, "
                 f"{report['model']}, step every {report['step_every']}; "
                 f"server path p99 {report['server_path_ms']['p99_ms']:.3f} ms", fontsize=10)
    fig.tight_layout()
    latency_png = out / "soak_latency.png"
    fig.savefig(latency_png, dpi=120)
    plt.close(fig)

    series = report["per_second"]
    fig, ax = plt.subplots(figsize=(12, 3.5))
    t = np.arange(len(series["step_max_ms"]))
    ax.plot(t, series["step_max_ms"], lw=0.8, label="step, max per second")
    ax.plot(t, series["step_p50_ms"], lw=0.8, label="step, median per second")
    ax.plot(t, series["rtt_max_ms"], lw=0.8, alpha=0.8, label="round trip, max per second")
    ax.plot(t, series["rtt_p50_ms"], lw=0.8, alpha=0.8, label="round trip, median per second")
    from datetime import datetime

    for stall in report["stalls"]:  # the server's stalls, at their wall-clock time
        at = datetime.fromisoformat(stall["time_utc"]).timestamp() - report["started_unix_s"]
        ax.axvline(at, color="#999999", lw=0.5, ls="--")
    ax.axhline(deadline, color="#c9412f", lw=0.8, label="deadline")
    ax.set_yscale("log")
    ax.set_xlabel("s")
    ax.set_ylabel("ms")
    ax.legend(fontsize=8, ncol=5, loc="upper left")
    ax2 = ax.twinx()
    load_t, load = zip(*report["loadavg"], strict=True) if report["loadavg"] else ((), ())
    ax2.plot(load_t, load, color="k", lw=0.6, ls=":")
    ax2.set_ylabel("1-min load (dotted)")
    fig.tight_layout()
    timeline_png = out / "soak_timeline.png"
    fig.savefig(timeline_png, dpi=120)
    plt.close(fig)
    return [latency_png, timeline_png]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--model", help="a trained run directory")
    source.add_argument("--small", action="store_true",
                        help="a tiny random-weight controller (the tests' size)")
    source.add_argument("--preset", choices=("paper", "default", "cpu", "tiny"),
                        help="a random-init model of this training preset, built into "
                        "OUT/model (latency does not depend on the weights)")
    source.add_argument("--build-paper-model", metavar="DIR",
                        help="only build the paper-size model (random init) into DIR")
    parser.add_argument("--log", help="an X2 log to stream in a loop (default: a generated "
                        "30 s level walk at 333 Hz)")
    parser.add_argument("--seconds", type=float, default=600.0)
    parser.add_argument("--rate", type=float, default=333.0, help="samples per second")
    parser.add_argument("--warmup", type=float, default=2.0,
                        help="seconds excluded from the client statistics (first steps)")
    parser.add_argument("--step-every", type=int, default=7,
                        help="passed to jexo serve: run the step every K-th sample (default 7)")
    parser.add_argument("--mode", choices=("mc", "sigma"), default="mc",
                        help="passed to jexo serve: Monte-Carlo or sigma-point propagation")
    parser.add_argument("--deadline-ms", type=float, default=None,
                        help="passed to jexo serve (default: K sensor periods)")
    parser.add_argument("--out", default=None,
                        help="directory for soak.json, the figures and the recorded session "
                        "(default: a temporary one, JSON printed)")
    parser.add_argument("--realtime-priority", type=int, default=None, metavar="1-99",
                        help="passed to jexo serve: SCHED_FIFO for its UDP loop (Linux, root)")
    parser.add_argument("--client-realtime-priority", type=int, default=None, metavar="1-99",
                        help="SCHED_FIFO for the streaming client, the exoskeleton's loop "
                        "(Linux, root)")
    parser.add_argument("--no-record", action="store_true",
                        help="run the server without its session recording")
    parser.add_argument("--no-page", action="store_true",
                        help="no therapist page (by default one streams over the websocket "
                        "and changes a command every --change-every seconds)")
    parser.add_argument("--change-every", type=float, default=30.0, metavar="S",
                        help="seconds between the page's command changes (default 30; the "
                        "cycle of 4 changes repeats every 4 x S)")
    parser.add_argument("--note", default=None,
                        help="a line kept in soak.json (e.g. what else ran on the machine)")
    parser.add_argument("--keyed", action="store_true",
                        help="the keyed protocol (version 2): server and client share a key")
    args = parser.parse_args()
    if args.build_paper_model:
        build_preset_model(Path(args.build_paper_model), "paper")
        return 0

    sys.path.insert(0, str(ROOT / "tests"))
    from _serve import generated_log, small_artefact

    tmp = tempfile.TemporaryDirectory()
    out = Path(args.out) if args.out else Path(tmp.name) / "out"
    out.mkdir(parents=True, exist_ok=True)
    if args.preset:
        model = str(out / "model")
        if not (out / "model").exists():
            build_preset_model(out / "model", args.preset)
    else:
        model = args.model or str(small_artefact(Path(tmp.name) / "run"))
    log = Path(args.log) if args.log else generated_log(Path(tmp.name), seconds=30.0)
    port, ui_port = free_port(), free_port()
    token_file = Path(tmp.name) / "token"
    token = secrets.token_urlsafe(32)
    token_file.write_text(token)
    command = [sys.executable, "-m", "jexo.cli", "serve", "--model", model, "--port", str(port),
               "--ui-port", str(ui_port), "--step-every", str(args.step_every),
               "--token-file", str(token_file), "--sessions", str(out / "sessions"),
               "--label", "soak"]
    command += ["--mode", args.mode]
    if args.deadline_ms is not None:
        command += ["--deadline-ms", str(args.deadline_ms)]
    if args.no_record:
        command.append("--no-record")
    if args.realtime_priority is not None:
        command += ["--realtime-priority", str(args.realtime_priority)]
    key = None
    if args.keyed:
        key = secrets.token_bytes(32)
        key_file = Path(tmp.name) / "key.hex"
        key_file.write_text(key.hex())
        command += ["--key-file", str(key_file)]
    process = subprocess.Popen(command, cwd=ROOT, env=os.environ.copy(),
                               stdout=subprocess.DEVNULL)
    load_samples: list[tuple[float, float]] = []
    stalls: dict[tuple, dict] = {}

    def collect_stalls(latest: list[dict]) -> None:
        for stall in latest:
            stalls[(stall["time_utc"], stall["what"], stall["doing"].get("seq"))] = stall

    stop_sampling = threading.Event()
    therapist = None if args.no_page else Therapist(ui_port, token, args.change_every)
    try:
        health_url = f"http://127.0.0.1:{ui_port}/health"
        before = wait_for_health(health_url, process)
        deadline_s = before["deadline_s"]
        started = time.monotonic()

        def sample_load():  # and the server's stalls: it keeps only its latest 100
            while not stop_sampling.is_set():
                load_samples.append((time.monotonic() - started, loadavg()))
                stop_sampling.wait(10)
                try:
                    with urllib.request.urlopen(health_url, timeout=5) as response:
                        collect_stalls(json.load(response)["watch"]["stalls"])
                except OSError:
                    pass

        threading.Thread(target=sample_load, daemon=True).start()
        if therapist is not None:
            therapist.thread.start()
        print(f"soak: {args.seconds:.0f} s at {args.rate:.0f} Hz, step every "
              f"{args.step_every}, deadline {deadline_s * 1e3:.1f} ms, load {loadavg():.2f}",
              flush=True)
        started_unix_s = time.time() + args.warmup  # the measured part starts after warm-up
        client = stream(("127.0.0.1", port), log, args.seconds, args.rate, args.warmup,
                        deadline_s, key, args.client_realtime_priority)
        server = wait_for_health(health_url, process)
        collect_stalls(server["watch"]["stalls"])
    finally:
        stop_sampling.set()
        if therapist is not None:
            therapist.stop.set()
            therapist.thread.join(timeout=5)
        process.terminate()
        process.wait(timeout=60)
    from jexo.names import STATUS_CODES, status_name

    codes, counts = np.unique(client["status"][client["status"] >= 0], return_counts=True)
    watch = server["watch"]
    measured_replies = int(np.sum(client["status"] >= 0))
    late_replies = int(np.sum(client["status"] == STATUS_CODES["late"]))
    measured = int(np.isfinite(client["step_ms"]).sum())
    misses_client = int(np.sum(client["rtt_ms"] > client["deadline_ms"]))
    whole = server["whole_run"]
    report = {
        "seconds": args.seconds, "rate_hz": args.rate, "warmup_s": args.warmup,
        "model": args.model or (f"{args.preset} preset, random init" if args.preset
                                 else "small"),
        "step_every": args.step_every,
        "protocol": server["protocol"], "page_change_every_s": args.change_every,
        "recording": not args.no_record, "page_on": not args.no_page, "note": args.note,
        "command": " ".join(["python", "scripts/soak.py", *sys.argv[1:]]),
        "realtime_priority": args.realtime_priority,
        "client_realtime_priority": args.client_realtime_priority,
        "kernel_threads": os.environ.get("JEXO_KERNEL_THREADS"),
        "deadline_ms": deadline_s * 1e3,
        "samples_sent": client["samples"], "lost_replies": client["lost_replies"],
        "measured_samples": measured,
        "step_latency_ms": percentiles(client["step_ms"]),
        "client_rtt_ms": percentiles(client["rtt_ms"]),
        "client_behind_schedule_ms": percentiles(client["age_ms"]),  # reply - sample due
        "deadline_misses": {
            "server_whole_run": server["deadline_misses"],
            "server_whole_run_fraction": server["deadline_misses"] / max(
                server["samples_handled"], 1),
            "after_warmup": int(np.sum(client["step_ms"] > client["deadline_ms"])),
            "after_warmup_fraction": float(np.mean(client["step_ms"][np.isfinite(
                client["step_ms"])] > client["deadline_ms"])) if measured else None,
            "client_late_replies": misses_client},
        "worst_case_ms": {"push": whole["step_latency"]["max_ms"],
                          "round_trip": percentiles(client["rtt_ms"])["max"],
                          "server_path": whole["server_path_latency"]["max_ms"]},
        "server_path_ms": whole["server_path_latency"],
        "reply_send_ms": whole["send_latency"],
        "server_step_whole_run_ms": whole["step_latency"],
        "statuses": {status_name(int(c)): int(k)
                     for c, k in zip(codes, counts, strict=True)},
        "server": {k: server[k] for k in ("messages_in", "messages_out", "drops", "fallbacks",
                                          "samples_handled", "controller_steps",
                                          "deadline_misses", "recording")},
        "page": None if therapist is None else {
            "frames": therapist.frames, "changes": therapist.changes,
            "errors": therapist.errors},
        "loadavg": load_samples, "loadavg_end": loadavg(),
        "load_1min": {"mean": float(np.mean([v for _, v in load_samples])),
                      "max": float(np.max([v for _, v in load_samples]))},
        "started_unix_s": started_unix_s,
        "server_exit_code": process.returncode,
        "machine": machine(),
        "mode": args.mode,
        "late_replies": late_replies,
        "late_fraction": late_replies / max(measured_replies, 1),
        "compilations_after_warm_up": watch["compilations_after_warm_up"],
        "traces_after_warm_up": watch["traces_after_warm_up"],
        "gc": watch["gc"],
        "stalls_total": watch["stalls_total"],
        "stall_thresholds_ms": watch["stall_thresholds_ms"],
        "stalls": sorted(sorted(stalls.values(), key=lambda stall: -stall["ms"])[:MAX_STALLS],
                         key=lambda stall: stall["time_utc"]),
        "stalls_seen": len(stalls),
        "stalls_note": f"the server keeps its latest 100; the soak reads /health every 10 s, "
                       f"keeps every one it saw (stalls_seen) and writes the {MAX_STALLS} "
                       f"longest (stalls_total counts all)",
        "step_thread": server["step_thread"],
        "per_second": {"step_max_ms": per_second(client["step_ms"], args.rate, np.max),
                       "step_p50_ms": per_second(client["step_ms"], args.rate, np.median),
                       "step_p99_ms": per_second(client["step_ms"], args.rate,
                                                 lambda x: np.percentile(x, 99)),
                       "rtt_max_ms": per_second(client["rtt_ms"], args.rate, np.max),
                       "rtt_p50_ms": per_second(client["rtt_ms"], args.rate, np.median)},
    }
    try:
        import jax

        report["machine"]["jax"] = jax.__version__
    except ImportError:
        pass
    json_path = out / "soak.json"
    json_path.write_text(json.dumps(report, indent=1) + "\n")
    figures = plot(report, client, out)
    s, r, sp = report["step_latency_ms"], report["client_rtt_ms"], report["server_path_ms"]
    dm = report["deadline_misses"]
    print(f"{args.seconds:.0f} s at {args.rate:.0f} Hz: {client['samples']} samples, "
          f"{client['lost_replies']} replies lost")
    print(f"step (arrival->result) p50 {s['p50']:.3f}  p99 {s['p99']:.3f}  p99.9 "
          f"{s['p999']:.3f}  max {s['max']:.3f} ms")
    print(f"client round trip     p50 {r['p50']:.3f}  p99 {r['p99']:.3f}  p99.9 "
          f"{r['p999']:.3f}  max {r['max']:.3f} ms")
    print(f"server's own path     p50 {sp['p50_ms']:.4f}  p99 {sp['p99_ms']:.4f}  p99.9 "
          f"{sp['p999_ms']:.4f}  max {sp['max_ms']:.3f} ms (whole run, {sp['count']} replies)")
    sd = report["reply_send_ms"]
    print(f"sendto call           p50 {sd['p50_ms']:.4f}  p99 {sd['p99_ms']:.4f}  p99.9 "
          f"{sd['p999_ms']:.4f}  max {sd['max_ms']:.3f} ms (the kernel delivers, wakes the "
          f"client)")
    print(f"deadline misses (> {deadline_s * 1e3:.1f} ms): server {dm['server_whole_run']} of "
          f"{server['samples_handled']} ({100 * dm['server_whole_run_fraction']:.3f} %, whole "
          f"run); after warm-up {dm['after_warmup']}; client late replies "
          f"{dm['client_late_replies']}")
    if therapist is not None:
        print(f"page: {therapist.frames} frames, {therapist.changes} changes, errors "
              f"{therapist.errors or 'none'}")
    print(f"late replies {late_replies} of {measured_replies} "
          f"({100 * report['late_fraction']:.3f} %); compilations after warm-up "
          f"{report['compilations_after_warm_up']} (traces {report['traces_after_warm_up']}); "
          f"gc collections {watch['gc']['collections_after_warm_up']}, max pause "
          f"{watch['gc']['max_pause_ms_after_warm_up']:.2f} ms; stalls "
          f"{watch['stalls_total']}; step thread {server['step_thread']}")
    print(f"statuses {report['statuses']}; recording {server['recording']}; load at end "
          f"{report['loadavg_end']:.2f}; server exit code {process.returncode}")
    print(f"wrote {json_path}, {', '.join(str(f) for f in figures)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
