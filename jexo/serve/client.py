"""A Python client for ``jexo serve``: send sensor samples, receive references.

    client = Client(("127.0.0.1", 9333))
    reference = client.exchange({"time": 0.0, "hip_l": 0.1, ...})   # one round trip
    print(reference.K, reference.status_name, client.round_trip_s)
"""

from __future__ import annotations

import socket
import time

from jexo.serve.protocol import (
    MAX_SEQ,
    ReferenceMessage,
    SensorMessage,
    pack_sensor,
    unpack_reference,
)


class Client:
    """One sensor stream: numbers its samples and matches each reply to its sample."""

    def __init__(self, address: tuple[str, int], timeout_s: float = 1.0):
        self.address = address
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.settimeout(timeout_s)
        self.seq = 0
        self.round_trip_s = float("nan")  # of the last exchange

    def send(self, sample: dict) -> int:
        """Send one sample (``time`` + the sensor columns); returns its sequence number."""
        seq = self.seq
        self.seq = (self.seq + 1) % (MAX_SEQ + 1)
        message = SensorMessage.from_columns(seq, time.monotonic_ns(), sample)
        self.socket.sendto(pack_sensor(message), self.address)
        return seq

    def receive(self) -> ReferenceMessage:
        """The next reference datagram; raises TimeoutError, or ProtocolError if invalid."""
        datagram = self.socket.recv(65535)
        reference = unpack_reference(datagram)
        self.round_trip_s = (time.monotonic_ns() - reference.client_time_ns) * 1e-9
        return reference

    def exchange(self, sample: dict) -> ReferenceMessage:
        """Send a sample and wait for the reply that answers it (older replies are skipped)."""
        seq = self.send(sample)
        while True:
            reference = self.receive()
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
