"""A Python client for ``jexo serve``: send sensor samples, receive references.

    client = Client(("127.0.0.1", 9333))
    reference = client.exchange({"time": 0.0, "hip_l": 0.1, ...})   # one round trip
    print(reference.K, reference.status_name, client.round_trip_s)

    keyed = Client(("10.0.0.2", 9333), key=bytes.fromhex(KEY_HEX))  # protocol version 2
"""

from __future__ import annotations

import secrets
import socket
import time
from collections import Counter

from jexo.serve.keyed import HmacSha256, ReplayGuard, open_datagram, seal
from jexo.serve.protocol import (
    KEYED_VERSION,
    MAX_SEQ,
    REFERENCE_MAGIC,
    REFERENCE_SIZE,
    VERSION,
    ProtocolError,
    ReferenceMessage,
    SensorMessage,
    pack_sensor,
    unpack_reference,
)


class Client:
    """One sensor stream: numbers its samples and matches each reply to its sample.

    ``key`` (32 bytes): speak the keyed protocol (version 2): every sample is tagged, and a
    reply counts only if its tag, stream id and counter check out (the others are counted
    in :attr:`rejected` by reason and skipped by :meth:`exchange`).
    """

    def __init__(self, address: tuple[str, int], timeout_s: float = 1.0,
                 key: bytes | None = None, bind: tuple[str, int] | None = None):
        self.address = address
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if bind is not None:
            self.socket.bind(bind)
        self.socket.settimeout(timeout_s)
        self.seq = 0
        self.round_trip_s = float("nan")  # of the last exchange
        self.key = key
        self._mac = None if key is None else HmacSha256(key)
        self.version = VERSION if key is None else KEYED_VERSION
        self.rejected: Counter[str] = Counter()
        if key is not None:
            self.stream = secrets.randbits(64)  # this stream's id, new on every start
            self.counter = 0
            self._replies = ReplayGuard(max_streams=1)

    def pack(self, sample: dict) -> bytes:
        """The next sample's datagram (numbered, tagged if keyed), not sent."""
        seq = self.seq
        self.seq = (self.seq + 1) % (MAX_SEQ + 1)
        message = SensorMessage.from_columns(seq, time.monotonic_ns(), sample)
        body = pack_sensor(message, self.version)
        if self.key is None:
            return body
        datagram = seal(self._mac, body, self.stream, self.counter)
        self.counter += 1
        return datagram

    def send(self, sample: dict) -> int:
        """Send one sample (``time`` + the sensor columns); returns its sequence number."""
        seq = self.seq
        self.socket.sendto(self.pack(sample), self.address)
        return seq

    def receive(self) -> ReferenceMessage:
        """The next reference datagram; raises TimeoutError, or ProtocolError if invalid
        (keyed: also a wrong tag, another stream's reply, a replayed or reordered one)."""
        datagram = self.socket.recv(65535)
        reference = self.unpack(datagram)
        self.round_trip_s = (time.monotonic_ns() - reference.client_time_ns) * 1e-9
        return reference

    def unpack(self, datagram: bytes) -> ReferenceMessage:
        """Decode (keyed: check) one reply datagram; ProtocolError if it does not count."""
        if self.key is None:
            return unpack_reference(datagram)
        body, stream, counter = open_datagram(self._mac, datagram, REFERENCE_MAGIC,
                                              REFERENCE_SIZE, "reference")
        if stream != self.stream:
            raise ProtocolError("replayed", f"reference for stream {stream:#x}, this client's "
                                f"is {self.stream:#x}")
        reason = self._replies.check(0, counter)
        if reason is not None:
            raise ProtocolError(reason, f"reference counter {counter} is {reason}")
        return unpack_reference(body, KEYED_VERSION)

    def exchange(self, sample: dict) -> ReferenceMessage:
        """Send a sample and wait for the reply that answers it (older replies are skipped;
        keyed: so are replies that do not check out, counted in :attr:`rejected`)."""
        seq = self.send(sample)
        while True:
            try:
                reference = self.receive()
            except ProtocolError as err:
                if self.key is None:
                    raise
                self.rejected[err.reason] += 1
                continue
            if reference.seq_answered == seq:
                return reference

    def send_raw(self, datagram: bytes) -> None:
        """Send arbitrary bytes (tests of the server's input checks)."""
        self.socket.sendto(datagram, self.address)

    def close(self) -> None:
        self.socket.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
