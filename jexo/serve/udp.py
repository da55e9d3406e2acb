"""The UDP server: a thin Python loop around the real-time controller.

Per datagram: check the sender (address pinning, below) -> validate -> ramp the applied
therapist command one tick toward the target -> push the sample into the controller ->
reply the latest Reference to the sender -> hand the tick to the session recorder. Invalid
datagrams (wrong sender, truncated, malformed, wrong magic or version, out of order) are
counted by reason and dropped without a reply: they change nothing. A controller exception
is counted and answered with the safe fallback (K = D = 0). Nothing a client sends stops the
loop. NaN samples are passed on: the controller's own fallback handles them.

Peer: the loop accepts samples only from the configured peer address (``peer="HOST"`` or
``"HOST:PORT"``); without one it accepts loopback senders only, and a server bound beyond
loopback refuses to start without a peer (docs/protocol.md, "Who may send samples").

One server drives one exoskeleton: each sender's sequence numbers are checked separately
(serial-number arithmetic, so the uint32 counter may wrap). Seq 0 starts a new stream: the
controller is reset (empty window, no previous sample time), so a client that restarts
with its clock at 0 is not refused as "time going backwards".
"""

from __future__ import annotations

import ipaddress
import logging
import os
import socket
import threading
import time
from collections import OrderedDict
from collections.abc import Callable

import numpy as np

from jexo import names
from jexo.errors import ConfigError
from jexo.names import STATUS_CODES
from jexo.propagate.driver import RealtimeController
from jexo.serve.metrics import Metrics
from jexo.serve.protocol import ProtocolError, pack_reference_values, unpack_sensor
from jexo.serve.ramp import CommandRamp
from jexo.serve.session import Published, Session

logger = logging.getLogger("jexo.serve")

MAX_DATAGRAM = 65535  # read whole datagrams so an oversized one is seen as such
MAX_SENDERS = 64  # sequence state kept for this many recent senders
N_OUTPUTS = 4 * len(names.JOINTS) + 2 * len(names.FEATURES)  # 40 numbers per reference
_ZEROS = [0.0] * N_OUTPUTS


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


class PeerFilter:
    """Address pinning: which senders may feed the controller.

    ``peer`` "HOST" (any port) or "HOST:PORT"; HOST is resolved once, at start. ``None``:
    loopback senders only (the default for a loopback server).
    """

    def __init__(self, peer: str | None):
        self.peer = peer
        self.host: str | None = None
        self.port: int | None = None
        if peer is not None:
            host, _, port = peer.rpartition(":") if peer.count(":") == 1 else (peer, "", "")
            try:
                self.host = socket.gethostbyname(host)
                self.port = int(port) if port else None
            except (OSError, ValueError):
                raise ConfigError(f"peer {peer!r} is not HOST or HOST:PORT of the exoskeleton's "
                                  f"computer") from None

    def allows(self, sender) -> bool:
        if self.host is None:
            return sender[0].startswith("127.")
        return sender[0] == self.host and (self.port is None or sender[1] == self.port)

    def describe(self) -> str:
        if self.host is None:
            return "samples accepted from loopback senders only"
        port = "any port" if self.port is None else f"port {self.port}"
        return f"samples accepted only from {self.host} ({port})"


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
    """Serve references over UDP; ``port=0`` picks a free port (see :attr:`address`).

    ``recorder`` (optional): an object with ``record(row)`` taking one tuple per handled
    sample (see :data:`jexo.serve.record.STREAM_COLUMNS`); it must not block.
    """

    def __init__(self, realtime: RealtimeController, session: Session, metrics: Metrics,
                 host: str = "127.0.0.1", port: int = 0, poll_s: float = 0.1,
                 reset: Callable[[], None] | None = None, peer: str | None = None,
                 ramp: CommandRamp | None = None, recorder=None,
                 realtime_priority: int | None = None):
        if peer is None and not is_loopback(host):
            raise ConfigError(f"binding UDP beyond loopback ({host}) needs a peer: the address "
                              f"of the exoskeleton's computer (--peer HOST[:PORT])")
        self.realtime, self.session, self.metrics = realtime, session, metrics
        self.reset = reset  # called when a stream starts (seq 0)
        self.peer = PeerFilter(peer)
        self.ramp = ramp or CommandRamp()
        self.recorder = recorder
        if realtime_priority is not None and not 1 <= realtime_priority <= 99:
            raise ConfigError(f"realtime priority must be 1..99 (SCHED_FIFO), got "
                              f"{realtime_priority}")
        self.realtime_priority = realtime_priority
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind((host, port))
        self.socket.settimeout(poll_s)  # how often the loop looks at the stop flag
        self.address = self.socket.getsockname()
        self._sequences = SequenceTracker()
        self._steps = 0
        self.last_push_s = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def handle(self, datagram: bytes, sender) -> bytes | None:
        """One datagram in -> the reply datagram, or None if it was dropped.

        Sets :attr:`last_push_s`, the controller's share of the time spent.
        """
        self.last_push_s = 0.0
        self.metrics.received()
        if not self.peer.allows(sender):
            self.metrics.dropped("wrong_peer")
            return None
        try:
            message = unpack_sensor(datagram)
        except ProtocolError as err:
            self.metrics.dropped(err.reason)
            logger.debug("dropped datagram from %s: %s", sender, err)
            return None
        if not self._sequences.accept(sender, message.seq):
            self.metrics.dropped("out_of_order")
            return None
        restart = message.seq == 0
        push_s = 0.0
        try:
            if restart:
                (self.reset or self.realtime.reset)()
            # The driver owns the sensor clock: one dt for the ramp and the loop.
            dt = self.realtime.clock.advance(message.sample_time_s)
            self.realtime.command = self.ramp.tick(self.session.target,
                                                   self.realtime.self_selected,
                                                   dt if dt > 0 else 0.0)
            pushed = time.perf_counter()
            tick = self.realtime.push_after(np.asarray(message.values), dt)
            push_s = time.perf_counter() - pushed
            stepped, status = bool(tick.stepped), tick.status
            self._steps += stepped
            ref = tick.reference  # wire order: theta_d, dtheta_d, K, D, mu_f, sigma_f
            values = (ref.theta_d.tolist() + ref.dtheta_d.tolist() + ref.K.tolist()
                      + ref.D.tolist() + ref.mu_f.tolist() + ref.sigma_f.tolist())
            if len(values) != N_OUTPUTS:
                raise ValueError(f"the controller returned {len(values)} numbers, not "
                                 f"{N_OUTPUTS}")
        except Exception:  # the loop must survive anything; the exo goes transparent
            logger.exception("controller failed on sample seq %d", message.seq)
            stepped, status = False, "error"
            values = _ZEROS
        code = STATUS_CODES.get(status, STATUS_CODES["other"])
        step_index = self._steps % 2**32
        reply = pack_reference_values(code, message.seq, step_index, message.client_time_ns,
                                      time.time_ns(), push_s, values)
        if self.recorder is not None:
            self.recorder.record((time.time(), message.seq, int(restart), message.sample_time_s,
                                  *message.values, *self.ramp.record_fields, code,
                                  int(stepped), step_index, *values, push_s))
        self.session.publish(Published(status, message.seq, step_index, message.sample_time_s,
                                       push_s, values, self.ramp.arrays))
        self.metrics.handled(push_s, status, stepped)
        self.last_push_s = push_s
        return reply

    def serve_forever(self) -> None:
        """Receive, handle and answer datagrams until :meth:`stop`."""
        if self.realtime_priority is not None:
            self._raise_priority()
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
            received = time.perf_counter()
            reply = self.handle(datagram, sender)
            if reply is not None:
                try:
                    # The server's own path: receive -> reply handed to the kernel, the
                    # controller excluded; the sendto call is measured on its own.
                    sending = time.perf_counter()
                    self.socket.sendto(reply, sender)
                    self.metrics.sent(sending - received - self.last_push_s,
                                      time.perf_counter() - sending)
                except OSError as err:
                    logger.warning("could not reply to %s: %s", sender, err)

    def _raise_priority(self) -> None:
        """SCHED_FIFO for this thread only (Linux): other processes no longer pre-empt the
        loop between datagrams. Needs CAP_SYS_NICE (root, or an rtprio limit); without it
        the loop runs at normal priority and says so."""
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.realtime_priority))
            logger.info("UDP loop runs at SCHED_FIFO priority %d", self.realtime_priority)
        except (OSError, AttributeError) as err:
            logger.warning("could not raise the UDP loop to SCHED_FIFO %d (%s); running at "
                           "normal priority", self.realtime_priority, err)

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
