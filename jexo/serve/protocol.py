"""The jexo UDP wire format: one sensor sample in, the latest Reference out.

Little-endian, fixed layout, no padding; every datagram starts with a 4-byte magic and a
uint16 version. The layouts below are the only definition in code; ``docs/protocol.md`` is
the table for humans (and for ``examples/c_client.c``). A change of layout bumps
:data:`VERSION`.

Sensor datagram (client -> server), :data:`SENSOR_FORMAT`, 148 bytes::

    magic "JXSN" | version u16 | flags u16 (reserved, 0) | seq u32 | client_time_ns u64
    | sample_time_s f64 | 15 x f64 in SENSOR_FIELDS order

Reference datagram (server -> client), :data:`REFERENCE_FORMAT`, 360 bytes::

    magic "JXRF" | version u16 | status u16 | seq_answered u32 | step_index u32
    | client_time_ns u64 (echoed) | server_time_ns u64 | step_latency_s f64
    | theta_d 4 x f64 | dtheta_d 4 x f64 | K 4 x f64 | D 4 x f64
    | mu_f 12 x f64 | sigma_f 12 x f64

Units are jexo's (SI, radians, flexion positive; see :mod:`jexo.names`); joint order is
:data:`jexo.names.JOINTS`, feature order :data:`jexo.names.FEATURES`.

Two versions: :data:`VERSION` 1, unkeyed (loopback, a point-to-point cable), and
:data:`KEYED_VERSION` 2 for shared networks: the same message with version 2, followed by
:data:`KEYED_SUFFIX_FORMAT` (stream id u64, counter u64) and a 32-byte HMAC-SHA256 tag over
every byte before it (:mod:`jexo.serve.keyed`).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import NamedTuple

from jexo import names
from jexo.errors import JexoError
from jexo.names import RAW_COLUMNS, status_name

VERSION = 1  # unkeyed
KEYED_VERSION = 2  # the version-1 message, a stream id, a counter and an HMAC-SHA256 tag
SENSOR_MAGIC = b"JXSN"
REFERENCE_MAGIC = b"JXRF"
MAX_SEQ = 2**32 - 1  # uint32 sequence numbers wrap to 0

# The sensor values of one sample, in wire order: the real-time loop's raw columns.
SENSOR_FIELDS = RAW_COLUMNS

# Every datagram begins with magic (4 bytes) and version (uint16).
PREAMBLE_FORMAT = "<4sH"
SENSOR_FORMAT = "<4sHHIQd15d"  # 15 = len(SENSOR_FIELDS)
REFERENCE_FORMAT = "<4sHHIIQQd4d4d4d4d12d12d"  # theta_d, dtheta_d, K, D (4); mu_f, sigma_f (12)
KEYED_SUFFIX_FORMAT = "<QQ"  # version 2: stream id, counter; then the 32-byte tag
TAG_SIZE = 32  # HMAC-SHA256, untruncated
assert len(SENSOR_FIELDS) == 15 and len(names.JOINTS) == 4 and len(names.FEATURES) == 12

_PREAMBLE = struct.Struct(PREAMBLE_FORMAT)
_SENSOR = struct.Struct(SENSOR_FORMAT)
_REFERENCE = struct.Struct(REFERENCE_FORMAT)
SENSOR_SIZE = _SENSOR.size
REFERENCE_SIZE = _REFERENCE.size
KEYED_SUFFIX_SIZE = struct.calcsize(KEYED_SUFFIX_FORMAT)
KEYED_SENSOR_SIZE = SENSOR_SIZE + KEYED_SUFFIX_SIZE + TAG_SIZE  # 196
KEYED_REFERENCE_SIZE = REFERENCE_SIZE + KEYED_SUFFIX_SIZE + TAG_SIZE  # 408

# Reference status on the wire: jexo.names.STATUS_CODES (the loop's codes, the server's
# "error", 255 "other"); docs/protocol.md says what each means.

# Why a datagram was dropped (the server's counters use these names).
DROP_REASONS = ("truncated", "malformed", "wrong_magic", "wrong_version", "out_of_order",
                "wrong_peer", "bad_tag", "replayed", "reordered")


class ProtocolError(JexoError, ValueError):
    """A datagram that is not a valid message; ``reason`` is one of :data:`DROP_REASONS`."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


class SensorMessage(NamedTuple):
    """One sensor sample: ``values`` in :data:`SENSOR_FIELDS` order (SI units). A named
    tuple, not a frozen dataclass: the server builds one per datagram, and a frozen
    dataclass's ``__init__`` costs a few microseconds of the server path's budget."""

    seq: int
    client_time_ns: int
    sample_time_s: float
    values: tuple[float, ...]

    @classmethod
    def from_columns(cls, seq: int, client_time_ns: int, sample: dict) -> SensorMessage:
        """Build from a dict holding ``time`` and every name of :data:`SENSOR_FIELDS`."""
        return cls(seq, client_time_ns, float(sample["time"]),
                   tuple(float(sample[name]) for name in SENSOR_FIELDS))

    def as_columns(self) -> dict[str, float]:
        """The sample as log columns: ``time`` plus :data:`SENSOR_FIELDS`."""
        return {"time": self.sample_time_s, **dict(zip(SENSOR_FIELDS, self.values, strict=True))}


@dataclass(frozen=True)
class ReferenceMessage:
    """The latest Reference and what it answers; arrays as tuples in jexo's orders."""

    status: int
    seq_answered: int
    step_index: int
    client_time_ns: int
    server_time_ns: int
    step_latency_s: float
    theta_d: tuple[float, ...]
    dtheta_d: tuple[float, ...]
    K: tuple[float, ...]
    D: tuple[float, ...]
    mu_f: tuple[float, ...]
    sigma_f: tuple[float, ...]

    @property
    def status_name(self) -> str:
        return status_name(self.status)


def pack_sensor(message: SensorMessage, version: int = VERSION) -> bytes:
    """Encode a sensor sample (``version`` 2: the body a keyed datagram's tag covers);
    raises ProtocolError for a wrong number of values."""
    if len(message.values) != len(SENSOR_FIELDS):
        raise ProtocolError("malformed", f"sensor message needs {len(SENSOR_FIELDS)} values "
                            f"({', '.join(SENSOR_FIELDS)}), got {len(message.values)}")
    return _SENSOR.pack(SENSOR_MAGIC, version, 0, message.seq, message.client_time_ns,
                        message.sample_time_s, *message.values)


def unpack_sensor(datagram: bytes, version: int = VERSION) -> SensorMessage:
    """Decode a sensor datagram (``version`` 2: a keyed one's body, its tag checked);
    raises ProtocolError naming the reason it is invalid."""
    check_preamble(datagram, SENSOR_MAGIC, SENSOR_SIZE, "sensor", version)
    fields = _SENSOR.unpack(datagram)
    return SensorMessage(fields[3], fields[4], fields[5], fields[6:])


def pack_reference(message: ReferenceMessage, version: int = VERSION) -> bytes:
    """Encode a reference; raises ProtocolError for arrays of the wrong length."""
    arrays = (message.theta_d, message.dtheta_d, message.K, message.D)
    features = (message.mu_f, message.sigma_f)
    if any(len(a) != len(names.JOINTS) for a in arrays) or any(
            len(f) != len(names.FEATURES) for f in features):
        raise ProtocolError("malformed", "reference needs theta_d, dtheta_d, K, D of "
                            f"{len(names.JOINTS)} and mu_f, sigma_f of {len(names.FEATURES)}")
    return _REFERENCE.pack(
        REFERENCE_MAGIC, version, message.status, message.seq_answered, message.step_index,
        message.client_time_ns, message.server_time_ns, message.step_latency_s,
        *message.theta_d, *message.dtheta_d, *message.K, *message.D,
        *message.mu_f, *message.sigma_f)


def pack_reference_values(status: int, seq_answered: int, step_index: int,
                          client_time_ns: int, server_time_ns: int, step_latency_s: float,
                          outputs, version: int = VERSION) -> bytes:
    """Encode a reference from its 40 numbers in wire order (theta_d, dtheta_d, K, D, mu_f,
    sigma_f): the server's hot path, without building a :class:`ReferenceMessage`."""
    return _REFERENCE.pack(REFERENCE_MAGIC, version, status, seq_answered, step_index,
                           client_time_ns, server_time_ns, step_latency_s, *outputs)


def unpack_reference(datagram: bytes, version: int = VERSION) -> ReferenceMessage:
    """Decode a reference datagram (``version`` 2: a keyed one's body, its tag checked);
    raises ProtocolError naming the reason it is invalid."""
    check_preamble(datagram, REFERENCE_MAGIC, REFERENCE_SIZE, "reference", version)
    fields = _REFERENCE.unpack(datagram)
    j, f = len(names.JOINTS), len(names.FEATURES)
    arrays = fields[8:]
    return ReferenceMessage(
        *fields[2:8],
        theta_d=arrays[0:j], dtheta_d=arrays[j:2 * j], K=arrays[2 * j:3 * j],
        D=arrays[3 * j:4 * j], mu_f=arrays[4 * j:4 * j + f], sigma_f=arrays[4 * j + f:])


def check_preamble(datagram: bytes, magic: bytes, size: int, kind: str,
                   version: int = VERSION) -> None:
    """ProtocolError unless ``datagram`` has ``magic``, ``version`` and exactly ``size``
    bytes."""
    if len(datagram) < _PREAMBLE.size:
        raise ProtocolError("truncated", f"{kind} datagram of {len(datagram)} bytes is shorter "
                            f"than the {_PREAMBLE.size}-byte magic + version")
    got_magic, got_version = _PREAMBLE.unpack_from(datagram)
    if got_magic != magic:
        raise ProtocolError("wrong_magic", f"{kind} datagram starts with {got_magic!r}, "
                            f"expected {magic!r}")
    if got_version != version:
        keyed = {VERSION: " (unkeyed)", KEYED_VERSION: " (keyed)"}
        raise ProtocolError("wrong_version", f"{kind} datagram has protocol version "
                            f"{got_version}{keyed.get(got_version, '')}, expected {version}"
                            f"{keyed.get(version, '')}")
    if len(datagram) < size:
        raise ProtocolError("truncated", f"{kind} datagram of {len(datagram)} bytes, "
                            f"version {version} needs {size}")
    if len(datagram) > size:
        raise ProtocolError("malformed", f"{kind} datagram of {len(datagram)} bytes, "
                            f"version {version} needs exactly {size}")
