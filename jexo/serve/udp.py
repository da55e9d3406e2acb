"""The UDP server: a thin Python loop in front of the step thread.

Per datagram: check the sender (address pinning, below) -> validate -> ramp the applied
therapist command one tick toward the target -> hand the sample to the step thread and
reply at once with the latest reference (:mod:`jexo.serve.stepper`: a reply never waits
for a step) -> publish it for the page. The step thread pushes the sample into the
controller and hands its row to the session recorder. Invalid datagrams (wrong sender,
truncated, malformed, wrong magic or version, out of order) are counted by reason and
dropped without a reply: they change nothing. A controller exception is counted and
answered with the safe fallback (K = D = 0). Nothing a client sends stops the loop. NaN
samples are answered ``bad_sensor`` and passed on: the controller's own fallback handles
them.

Peer: the loop accepts samples only from the configured peer address (``peer="HOST"`` or
``"HOST:PORT"``); without one it accepts loopback senders only, and a server bound beyond
loopback refuses to start without a peer (docs/protocol.md, "Who may send samples").

Keyed (``key``, protocol version 2, :mod:`jexo.serve.keyed`): a sample counts only if its
HMAC-SHA256 tag is right and its (stream, counter) is new; forged, replayed and reordered
datagrams are dropped and counted (``bad_tag``, ``replayed``, ``reordered``). The key is
what authenticates the sender, so a keyed server accepts any address (a ``peer``, if given,
still pins it); every reply is tagged and numbered in turn.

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

from jexo.errors import ConfigError
from jexo.names import OTHER_STATUS_CODE, STATUS_CODES
from jexo.propagate.driver import RealtimeController
from jexo.serve.keyed import HmacSha256, ReplayGuard, open_datagram, seal
from jexo.serve.metrics import Metrics
from jexo.serve.protocol import (
    KEYED_VERSION,
    SENSOR_MAGIC,
    SENSOR_SIZE,
    VERSION,
    ProtocolError,
    pack_reference_values,
    unpack_sensor,
)
from jexo.serve.ramp import CommandRamp
from jexo.serve.session import Published, Session
from jexo.serve.stepper import N_OUTPUTS, Stepper
from jexo.serve.watch import CollectAfterReply, Watch

logger = logging.getLogger("jexo.serve")

MAX_DATAGRAM = 65535  # read whole datagrams so an oversized one is seen as such
MAX_SENDERS = 64  # sequence state kept for this many recent senders
_ZEROS = [0.0] * N_OUTPUTS


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


class PeerFilter:
    """Address pinning: which senders may feed the controller.

    ``peer`` "HOST" (any port) or "HOST:PORT"; HOST is resolved once, at start. ``None``:
    loopback senders only (the default for a loopback server), or with ``keyed`` any
    sender (the key authenticates it).
    """

    def __init__(self, peer: str | None, keyed: bool = False):
        self.peer = peer
        self.keyed = keyed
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
            return self.keyed or sender[0].startswith("127.")
        return sender[0] == self.host and (self.port is None or sender[1] == self.port)

    def describe(self) -> str:
        if self.host is None:
            return ("samples accepted from any sender holding the key"
                    if self.keyed else "samples accepted from loopback senders only")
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

    ``realtime``: the driver; from now on only this server's step thread pushes into it.
    ``recorder`` (optional): an object with ``record(row)`` taking one tuple per handled
    sample (see :data:`jexo.serve.record.STREAM_COLUMNS`); it must not block. ``key``
    (32 bytes): speak the keyed protocol (version 2) only. ``collect_after_reply``: turn
    the automatic garbage collector off while serving and collect right after each reply
    (:class:`jexo.serve.watch.CollectAfterReply`; process-wide, so ``jexo serve``'s, not a
    library default).
    """

    def __init__(self, realtime: RealtimeController, session: Session, metrics: Metrics,
                 host: str = "127.0.0.1", port: int = 0, poll_s: float = 0.1,
                 peer: str | None = None,
                 ramp: CommandRamp | None = None, recorder=None,
                 realtime_priority: int | None = None, watch: Watch | None = None,
                 key: bytes | None = None, collect_after_reply: bool = False):
        if peer is None and key is None and not is_loopback(host):
            raise ConfigError(f"binding UDP beyond loopback ({host}) needs a peer: the address "
                              f"of the exoskeleton's computer (--peer HOST[:PORT]), or the "
                              f"keyed protocol (--keyed)")
        if key is not None and len(key) != 32:
            raise ConfigError(f"the keyed protocol's key must be 32 bytes, got {len(key)}")
        self.realtime, self.session, self.metrics = realtime, session, metrics
        self.key = key
        self._mac = None if key is None else HmacSha256(key)
        self.version = VERSION if key is None else KEYED_VERSION
        self._streams = ReplayGuard()
        self._reply_counter = 0  # keyed: every reply's number, one count per server
        self.peer = PeerFilter(peer, keyed=key is not None)
        self.ramp = ramp or CommandRamp()
        self._own_watch = watch is None
        self.watch = watch or Watch()
        self.stepper = Stepper(realtime, pushed=metrics.pushed, watch=self.watch)
        self._marks = (0, 0.0, 0.0, 0.0)  # seq, then perf_counter after check, ramp, submit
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
        self.collector = CollectAfterReply() if collect_after_reply else None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def handle(self, datagram: bytes, sender, received: float | None = None) -> bytes | None:
        """One datagram in -> the reply datagram, or None if it was dropped.

        ``received``: ``time.perf_counter()`` when it arrived (now if None). Never waits for
        a step: the reply is the step thread's latest reference (:mod:`jexo.serve.stepper`).
        """
        received = time.perf_counter() if received is None else received
        self.metrics.received()
        if not self.peer.allows(sender):
            self.metrics.dropped("wrong_peer")
            return None
        try:
            if self.key is None:
                message = unpack_sensor(datagram)
            else:
                body, stream, counter = open_datagram(self._mac, datagram, SENSOR_MAGIC,
                                                      SENSOR_SIZE, "sensor")
                replay = self._streams.check(stream, counter)
                if replay is not None:
                    self.metrics.dropped(replay)
                    return None
                message = unpack_sensor(body, KEYED_VERSION)
        except ProtocolError as err:
            self.metrics.dropped(err.reason)
            return None
        if not self._sequences.accept(sender, message.seq):
            self.metrics.dropped("out_of_order")
            return None
        restart = message.seq == 0
        try:
            if restart:
                self.stepper.restart()
            # The driver owns the sensor clock: one dt for the ramp and the loop.
            dt = self.stepper.clock.advance(message.sample_time_s)
            checked = time.perf_counter()
            command = self.ramp.tick(self.session.target, self.stepper.self_selected,
                                     dt if dt > 0 else 0.0)
            ramped = time.perf_counter()
            reply = self.stepper.submit(message.seq, restart, message.sample_time_s,
                                        message.values, dt, command, self.ramp.record_fields,
                                        received)
            self._marks = (message.seq, checked, ramped, time.perf_counter())
            status, step_index, latency, values = reply
        except Exception:  # the loop must survive anything; the exo goes transparent
            logger.exception("server failed on sample seq %d", message.seq)
            status, step_index, latency, values = "error", 0, 0.0, _ZEROS
        code = STATUS_CODES.get(status, OTHER_STATUS_CODE)
        out = pack_reference_values(code, message.seq, step_index, message.client_time_ns,
                                    time.time_ns(), latency, values, self.version)
        if self.key is not None:
            out = seal(self._mac, out, stream, self._reply_counter)
            self._reply_counter += 1
        self.session.publish(Published(status, message.seq, step_index, message.sample_time_s,
                                       latency, values, self.ramp.arrays))
        self.metrics.answered(status)
        return out

    def serve_forever(self) -> None:
        """Receive, handle and answer datagrams until :meth:`stop`."""
        if self.realtime_priority is not None:
            self._raise_priority()
        collector = self.collector
        if collector is not None:
            collector.start()
        try:
            self._serve(collector)
        finally:
            if collector is not None:
                collector.stop()

    def _serve(self, collector) -> None:
        while not self._stop.is_set():
            try:
                datagram, sender = self.socket.recvfrom(MAX_DATAGRAM)
            except TimeoutError:
                if collector is not None:  # idle: the page's and recorder's garbage
                    collector.after_reply()
                continue
            except OSError:
                if self._stop.is_set():
                    break
                logger.exception("UDP receive failed")  # e.g. ICMP port unreachable
                continue
            received = time.perf_counter()
            reply = self.handle(datagram, sender, received)
            if reply is not None:
                try:
                    # The server's own path: receive -> reply handed to the kernel; the
                    # sendto call is measured on its own.
                    sending = time.perf_counter()
                    self.socket.sendto(reply, sender)
                    sent = time.perf_counter()
                    self.metrics.sent(sending - received, sent - sending)
                    if sent - received > self.watch.reply_s:
                        self._stalled(received, sending, sent)
                except OSError as err:
                    logger.warning("could not reply to %s: %s", sender, err)
            if collector is not None:
                collector.after_reply()

    def _stalled(self, received: float, sending: float, sent: float) -> None:
        """Keep a slow reply with where its time went (ms per phase)."""
        seq, checked, ramped, submitted = self._marks
        phases = {"receive_to_checked": checked - received, "ramp": ramped - checked,
                  "submit": submitted - ramped, "pack_and_publish": sending - submitted,
                  "sendto": sent - sending}
        self.watch.stall("reply", sent - received, {
            "seq": seq, "phases_ms": {k: round(v * 1e3, 4) for k, v in phases.items()},
            "step_queue": self.stepper.backlog})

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

    @property
    def recorder(self):
        return self._recorder

    @recorder.setter
    def recorder(self, recorder) -> None:
        """``recorder.record(row)`` gets every processed sample's row, from the step thread."""
        self._recorder = recorder
        self.stepper.record = None if recorder is None else recorder.record

    def stop(self) -> None:
        """Stop the loop (within ``poll_s``) and the step thread; close the socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.stepper.wait_idle(timeout_s=5)
        self.stepper.stop()
        self.socket.close()
        if self._own_watch:
            self.watch.close()
