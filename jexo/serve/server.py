"""``jexo serve``: the UDP loop and the therapist's page together, with a clean shutdown.

The UDP loop runs in its own thread and the step in another (:mod:`jexo.serve.stepper`:
XLA releases the GIL while the step runs, so replies go out meanwhile); the page runs on
uvicorn. SIGINT / SIGTERM stop both: the page's streams close, the loop finishes the
datagram in hand, sockets close, and :meth:`JexoServer.run` returns.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import signal
import socket
import threading

import numpy as np
import uvicorn

from jexo.errors import ConfigError
from jexo.names import RAW_COLUMNS, SENSOR_RATE_HZ
from jexo.propagate.controller import load
from jexo.propagate.driver import RealtimeController
from jexo.propagate.realtime import RealtimeConfig
from jexo.serve.metrics import SENSOR_PERIOD_S, Metrics
from jexo.serve.ramp import CommandRamp
from jexo.serve.session import Session
from jexo.serve.udp import UdpServer, is_loopback
from jexo.serve.watch import Watch
from jexo.serve.web import create_app

logger = logging.getLogger("jexo.serve")


def load_realtime(run_dir, *, seed: int = 0, step_every: int = 1,
                  deadline_s: float | None = None, **step_options) -> RealtimeController:
    """The real-time controller of a trained run, compiled and ready for :class:`JexoServer`.

    Args:
        run_dir: a training run directory (or its ``controller/`` artefact).
        seed: PRNG seed of the Monte-Carlo propagation.
        step_every: run the step every k-th sample (``RealtimeConfig.step_every``).
        deadline_s: a slower step is ``late`` (None: ``step_every`` sensor periods).
        **step_options: :class:`jexo.propagate.step.StepConfig` fields (``mode``,
            ``n_samples``).
    """
    realtime = RealtimeController(load(run_dir, **step_options),
                                  RealtimeConfig(step_every=step_every), seed=seed,
                                  deadline_s=deadline_s)
    warm_up(realtime)
    return realtime


def warm_up(realtime, seconds: float = 0.4) -> None:
    """Run every path of the loop once (filling, stepping, skipping a step, late, on time,
    a therapist command), then reset.

    Each path can hand the next push arguments of another type (a committed array, a weak
    type), which jit compiles once more: seconds on a small CPU. Doing it here keeps those
    compilations off the exoskeleton's first real samples; the server counts any that
    happen after it (``/health``, ``compilations_after_warm_up``).
    """
    deadline_s = realtime.deadline_s
    n = int(seconds * SENSOR_RATE_HZ)  # more than the 300 ms window: the step runs
    commands = (None, CommandRamp().arrays)  # the ramp's numpy arrays, as the server sends
    for i in range(2 * n):
        realtime.deadline_s = 0.0 if i < n else math.inf  # late steps, then on-time ones
        realtime.command = commands[i % 2]
        realtime.push_after(np.zeros(len(RAW_COLUMNS)), 0.0 if i == 0 else 1 / SENSOR_RATE_HZ,
                            step=i % 3 != 1)
    realtime.deadline_s = deadline_s
    realtime.command = None
    realtime.reset()


class _Uvicorn(uvicorn.Server):
    """uvicorn without its own signal handling: :class:`JexoServer` owns the signals."""

    @contextlib.contextmanager
    def capture_signals(self):
        yield


class JexoServer:
    """One exoskeleton's server: UDP references on ``port``, the page on ``ui_port``.

    Ports 0 pick free ones; :attr:`udp_address` and :attr:`ui_address` say which. A
    client's seq 0 starts a new stream on the controller.

    Access: ``token`` guards the page, its websocket and its API (None is allowed on
    loopback only); ``peer`` pins the UDP sender (required beyond loopback). ``recorder``:
    a :class:`jexo.serve.record.SessionRecorder` (or None: nothing recorded). ``ramp``:
    the :class:`jexo.serve.ramp.CommandRamp` (default rates). ``realtime_priority``: run the
    UDP loop's thread at this SCHED_FIFO priority (Linux, needs CAP_SYS_NICE). ``key``
    (32 bytes): the keyed protocol, version 2 (:mod:`jexo.serve.keyed`), for a shared
    network; None: version 1, for loopback or a point-to-point cable.
    ``collect_after_reply``: garbage collection only right after a reply
    (:class:`jexo.serve.watch.CollectAfterReply`; process-wide: ``jexo serve`` turns it on).
    """

    def __init__(self, realtime: RealtimeController, host: str = "127.0.0.1", port: int = 0,
                 ui_port: int = 0, session: Session | None = None, token: str | None = None,
                 peer: str | None = None, ramp: CommandRamp | None = None, recorder=None,
                 realtime_priority: int | None = None, key: bytes | None = None,
                 collect_after_reply: bool = False):
        if token is None and not is_loopback(host):
            raise ConfigError(f"binding beyond loopback ({host}) needs a page token")
        self.token = token
        self.session = session or Session()
        self.recorder = None
        # Count deadline misses against the loop's own deadline, where it has one.
        self.metrics = Metrics(deadline_s=getattr(realtime, "deadline_s", SENSOR_PERIOD_S))
        self.ramp = ramp or CommandRamp()
        # Stalls: a server path over 1 ms (the round trip's budget), a push over its deadline.
        self.watch = Watch(push_s=self.metrics.deadline_s)
        self.session.listeners.append(lambda entry: self.watch.note("session", entry["action"]))
        self.udp = UdpServer(realtime, self.session, self.metrics, host, port, peer=peer,
                             ramp=self.ramp, realtime_priority=realtime_priority,
                             watch=self.watch, key=key,
                             collect_after_reply=collect_after_reply)
        self.udp_address = self.udp.address
        self._ui_socket = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._ui_socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._ui_socket.bind((host, ui_port))
        except OSError:
            self.udp.socket.close()
            self._ui_socket.close()
            raise
        self._ui_socket.listen(128)  # connections queue from now on, before uvicorn runs
        self.ui_address = self._ui_socket.getsockname()
        self._closing = threading.Event()
        app = create_app(self.session, self.metrics, token=token,
                         cookie_name=f"jexo_token_{self.ui_address[1]}",
                         closing=self._closing, ramp_rates=self.ramp.rate_by_kind,
                         phase_rate=self.ramp.phase_rate, extra_health=self._health_extra)
        config = uvicorn.Config(app, log_level="warning", timeout_graceful_shutdown=2,
                                lifespan="off", access_log=False)  # URLs may carry the token
        self._web = _Uvicorn(config)
        self._web_thread: threading.Thread | None = None
        if recorder is not None:
            self.attach_recorder(recorder)

    def attach_recorder(self, recorder) -> None:
        """Record this server's session (before :meth:`start`): every handled sample and
        every change goes to ``recorder`` (:class:`jexo.serve.record.SessionRecorder`)."""
        self.recorder = recorder
        self.udp.recorder = recorder
        self.session.listeners.append(recorder.change)
        recorder.flushed = lambda seconds, rows: self.watch.note(
            "recorder_flush", f"{rows} rows", seconds)

    def _health_extra(self) -> dict:
        stepper = self.udp.stepper
        watch = self.watch.snapshot()
        watch["gc"]["policy"] = "after_reply" if self.udp.collector else "automatic"
        body = {"protocol": {"version": self.udp.version, "keyed": self.udp.key is not None},
                "watch": watch,
                "step_thread": {"backlog": stepper.backlog, "skipped_steps": stepper.skipped_steps,
                                "dropped_behind": stepper.dropped,
                                "errors": stepper.errors, "hold_ms": stepper.hold_s * 1e3}}
        if self.recorder is None:
            return {**body, "recording": None}
        stats = self.recorder.stats()
        return {**body, "recording": {k: stats[k] for k in ("rows", "queued", "overflow",
                                                            "segments", "flush_max_ms")}}

    @property
    def url(self) -> str:
        """The page's address, without the token."""
        return f"http://{self.ui_address[0]}:{self.ui_address[1]}/"

    @property
    def login_url(self) -> str:
        """The page's address with the token (print it on the terminal, never log it)."""
        return self.url if self.token is None else f"{self.url}?token={self.token}"

    def announce(self) -> str:
        """The start-up lines for the terminal (the page URL carries the token)."""
        host = self.udp_address[0]
        scope = ("loopback only (this machine); pass --host 0.0.0.0 --peer EXO_HOST (or "
                 "--keyed) to listen on the network" if host.startswith("127.")
                 else "all interfaces: reachable from the network" if host == "0.0.0.0"
                 else f"interface {host}")
        protocol = ("keyed protocol (version 2, HMAC-SHA256)" if self.udp.key is not None
                    else "unkeyed protocol (version 1)")
        lines = [f"jexo serve: UDP references on {host}:{self.udp_address[1]} ({scope}); "
                 f"{protocol}; {self.udp.peer.describe()}",
                 f"therapist page: {self.login_url}"]
        if self.recorder is not None:
            lines.append(f"recording this session to {self.recorder.directory}")
        return "\n".join(lines)

    def start(self) -> None:
        """Start the UDP loop and the page in background threads (tests, embedding)."""
        self.watch.warmed_up()
        self.udp.start()
        self._web_thread = threading.Thread(target=self._serve_web, name="jexo-web",
                                            daemon=True)
        self._web_thread.start()

    def stop(self) -> None:
        """Stop both and close every socket; safe to call twice."""
        self._closing.set()
        self._web.should_exit = True
        if self._web_thread is not None:
            self._web_thread.join(timeout=5)
        self.udp.stop()
        self._ui_socket.close()
        self.watch.close()
        if self.recorder is not None:
            self.recorder.close()

    def run(self) -> int:
        """Serve in the foreground until SIGINT or SIGTERM; returns the exit code 0."""
        def on_signal(signum, frame):
            logger.info("jexo serve: %s received, shutting down", signal.Signals(signum).name)
            self._closing.set()
            self._web.should_exit = True

        previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            self.watch.warmed_up()
            self.udp.start()
            self._serve_web()
        finally:
            self.stop()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        return 0

    def _serve_web(self) -> None:
        asyncio.run(self._web.serve(sockets=[self._ui_socket]))
