"""The UDP server: a thin Python loop around the real-time controller.

Per datagram: validate -> push the sample into the controller -> reply the latest Reference
to the sender. Invalid datagrams (truncated, malformed, wrong magic or version, out of
order) are counted by reason and dropped without a reply; a controller exception is counted
and answered with the safe fallback (K = D = 0). Nothing a client sends stops the loop.
NaN samples are passed on: the controller's own fallback handles them.

One server drives one exoskeleton: every sender's samples feed the same controller, and
each sender's sequence numbers are checked separately (serial-number arithmetic, so the
uint32 counter may wrap). Seq 0 starts a new stream: the controller is reset (empty window,
no previous sample time), so a client that restarts with its clock at 0 is not refused as
"time going backwards".
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import replace
from typing import Protocol

import numpy as np

from jexo import names
from jexo.serve.metrics import Metrics
from jexo.serve.protocol import (
    STATUS_CODES,
    ProtocolError,
    ReferenceMessage,
    SensorMessage,
    pack_reference,
    unpack_sensor,
)
from jexo.serve.session import Session

logger = logging.getLogger("jexo.serve")

MAX_DATAGRAM = 65535  # read whole datagrams so an oversized one is seen as such
MAX_SENDERS = 64  # sequence state kept for this many recent senders


class RealtimeLike(Protocol):
    """What the loop uses of :class:`jexo.propagate.realtime.RealtimeController`."""

    command: object  # the therapist command (CommandArrays) the next push uses

    def push(self, sample, t: float):
        """Ingest one raw sample (15 values, SENSOR_FIELDS order) taken at time ``t`` [s];
        return a Tick (``reference``, ``status`` name, ``stepped``, ``latency_s``)."""
        ...


class SequenceTracker:
    """Accepts a sender's datagram only if its seq is newer than the last one accepted."""

    def __init__(self, max_senders: int = MAX_SENDERS):
        self._last: OrderedDict[object, int] = OrderedDict()
        self._max = max_senders

    def accept(self, sender, seq: int) -> bool:
        last = self._last.get(sender)
        # Newer in serial-number arithmetic (RFC 1982): ahead by less than half the space.
        if last is not None and seq != 0 and not 0 < (seq - last) % 2**32 < 2**31:
            return False
        self._last[sender] = seq
        self._last.move_to_end(sender)
        if len(self._last) > self._max:
            self._last.popitem(last=False)
        return True


class UdpServer:
    """Serve references over UDP; ``port=0`` picks a free port (see :attr:`address`)."""

    def __init__(self, controller: RealtimeLike, session: Session, metrics: Metrics,
                 host: str = "127.0.0.1", port: int = 0, poll_s: float = 0.1,
                 reset: Callable[[], None] | None = None):
        self.controller, self.session, self.metrics = controller, session, metrics
        self.reset = reset  # called when a stream starts (seq 0)
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind((host, port))
        self.socket.settimeout(poll_s)  # how often the loop looks at the stop flag
        self.address = self.socket.getsockname()
        self._sequences = SequenceTracker()
        self._steps = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def handle(self, datagram: bytes, sender) -> bytes | None:
        """One datagram in -> the reply datagram, or None if it was dropped."""
        self.metrics.received()
        try:
            message = unpack_sensor(datagram)
        except ProtocolError as err:
            self.metrics.dropped(err.reason)
            logger.debug("dropped datagram from %s: %s", sender, err)
            return None
        if not self._sequences.accept(sender, message.seq):
            self.metrics.dropped("out_of_order")
            return None
        start = time.perf_counter()
        try:
            if message.seq == 0 and self.reset is not None:
                self.reset()
            self.controller.command = self.session.command_arrays  # the latest change
            tick = self.controller.push(np.asarray(message.values), message.sample_time_s)
            stepped, status = bool(tick.stepped), tick.status
            self._steps += stepped
            reply = _reference_message(tick.reference, status, message, self._steps)
        except Exception:  # the loop must survive anything; the exo goes transparent
            logger.exception("controller failed on sample seq %d", message.seq)
            stepped, status = False, "error"
            reply = _fallback_message(message, self._steps)
        latency_s = time.perf_counter() - start
        self.metrics.handled(latency_s, status, stepped)
        reply = replace(reply, server_time_ns=time.time_ns(), step_latency_s=latency_s)
        self.session.publish(reply, message.sample_time_s)
        return pack_reference(reply)

    def serve_forever(self) -> None:
        """Receive, handle and answer datagrams until :meth:`stop`."""
        while not self._stop.is_set():
            try:
                datagram, sender = self.socket.recvfrom(MAX_DATAGRAM)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    break
                logger.exception("UDP receive failed")  # e.g. ICMP port unreachable
                continue
            reply = self.handle(datagram, sender)
            if reply is not None:
                try:
                    self.socket.sendto(reply, sender)
                    self.metrics.sent()
                except OSError as err:
                    logger.warning("could not reply to %s: %s", sender, err)

    def start(self) -> threading.Thread:
        """Run :meth:`serve_forever` in a daemon thread."""
        self._thread = threading.Thread(target=self.serve_forever, name="jexo-udp", daemon=True)
        self._thread.start()
        return self._thread

    def stop(self) -> None:
        """Stop the loop (within ``poll_s``), wait for it and close the socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.socket.close()


def _reference_message(reference, status: str, message: SensorMessage,
                       steps: int) -> ReferenceMessage:
    def row(x) -> tuple[float, ...]:
        return tuple(np.asarray(x, np.float64).ravel().tolist())

    return ReferenceMessage(
        status=STATUS_CODES.get(status, STATUS_CODES["other"]), seq_answered=message.seq,
        step_index=steps % 2**32, client_time_ns=message.client_time_ns,
        server_time_ns=0, step_latency_s=0.0,
        theta_d=row(reference.theta_d), dtheta_d=row(reference.dtheta_d),
        K=row(reference.K), D=row(reference.D),
        mu_f=row(reference.mu_f), sigma_f=row(reference.sigma_f))


def _fallback_message(message: SensorMessage, steps: int) -> ReferenceMessage:
    zeros4, zeros12 = (0.0,) * len(names.JOINTS), (0.0,) * len(names.FEATURES)
    return ReferenceMessage(STATUS_CODES["error"], message.seq, steps % 2**32,
                            message.client_time_ns, 0, 0.0, zeros4, zeros4, zeros4, zeros4,
                            zeros12, zeros12)
