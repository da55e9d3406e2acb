"""The keyed protocol (version 2, docs/protocol.md): its key, its tag, its replay guard.

A keyed datagram is the version-1 message with version 2, then its stream id and counter
(:data:`jexo.serve.protocol.KEYED_SUFFIX_FORMAT`), then an HMAC-SHA256 tag (RFC 2104,
:class:`HmacSha256` over :mod:`hashlib`) over every byte before the tag, under a 256-bit
key the server and the exoskeleton's loop share. A sensor datagram's stream id is random,
chosen by the client when it starts; its counter increases with every datagram of that
stream. A reference echoes the stream id and carries the server's own counter (one per
server, increasing with every reply). The magic differs by direction, so a datagram
reflected back to its sender is never valid there.

The server accepts a datagram only if its tag is right and its (stream, counter) is new: a
datagram with a wrong tag is ``bad_tag``, one seen before ``replayed``, one older than the
newest accepted of its stream (never seen, but late) ``reordered``. A replay of a whole
earlier stream is ``replayed`` too: the guard remembers the streams it has seen
(:data:`MAX_STREAMS`). It remembers them for one server run: a key kept in a file across
runs lets a stream recorded in an earlier run be replayed to a new one, so the default key
is a fresh one per run.

The key, like the page token: ``--key-file FILE`` (64 hex digits), ``$JEXO_SERVE_KEY``
(with ``--keyed``), or generated per run and printed once at start (``--keyed``).
"""

from __future__ import annotations

import hmac
import os
import secrets
import struct
from hashlib import sha256
from pathlib import Path

from jexo.errors import ConfigError
from jexo.serve.protocol import (
    KEYED_SUFFIX_FORMAT,
    KEYED_SUFFIX_SIZE,
    KEYED_VERSION,
    TAG_SIZE,
    ProtocolError,
    check_preamble,
)

KEY_ENV = "JEXO_SERVE_KEY"
KEY_BYTES = 32  # HMAC-SHA256 with a key of the hash's own size (RFC 2104, section 3)
WINDOW = 64  # counters this far below a stream's newest are told apart: replayed, reordered
MAX_STREAMS = 4096  # client restarts a key outlives before the oldest stream is forgotten


def generate_key() -> bytes:
    """A fresh random 256-bit key."""
    return secrets.token_bytes(KEY_BYTES)


def parse_key(text: str, source: str) -> bytes:
    """A key from its 64 hex digits; ConfigError naming ``source`` otherwise."""
    text = text.strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise ConfigError(f"the key from {source} must be {2 * KEY_BYTES} hex digits "
                          f"({KEY_BYTES} bytes), got {len(text)} characters")
    return key


def resolve_key(keyed: bool = False, key_file: str | os.PathLike | None = None,
                environ=os.environ) -> tuple[bytes | None, str | None]:
    """The key and where it came from: ``--key-file`` (keyed whatever ``keyed`` says), else
    with ``keyed`` :data:`KEY_ENV` or a generated one; ``(None, None)``: unkeyed (protocol
    version 1)."""
    if key_file is not None:
        path = Path(key_file)
        try:
            text = path.read_text()
        except OSError as err:
            raise ConfigError(f"cannot read the key file {path}: {err.strerror}") from None
        return parse_key(text, f"file {path}"), f"file {path}"
    if not keyed:
        return None, None
    if environ.get(KEY_ENV):
        return parse_key(environ[KEY_ENV], f"${KEY_ENV}"), f"${KEY_ENV}"
    return generate_key(), "generated"


_SUFFIX = struct.Struct(KEYED_SUFFIX_FORMAT)
_BLOCK = 64  # SHA-256's block size


class HmacSha256:
    """HMAC-SHA256 (RFC 2104) under one key, its padded-key blocks hashed once: per tag two
    hash copies and updates, no key set-up (on this project's 2-core machine about 0.4 of
    what ``hmac.digest`` costs per call, which sets the key up each time)."""

    def __init__(self, key: bytes):
        if len(key) > _BLOCK:
            key = sha256(key).digest()
        key = key.ljust(_BLOCK, b"\0")
        self._inner = sha256(bytes(b ^ 0x36 for b in key))
        self._outer = sha256(bytes(b ^ 0x5C for b in key))

    def tag(self, data: bytes) -> bytes:
        inner = self._inner.copy()
        inner.update(data)
        outer = self._outer.copy()
        outer.update(inner.digest())
        return outer.digest()


def _mac(key: bytes | HmacSha256) -> HmacSha256:
    return key if isinstance(key, HmacSha256) else HmacSha256(key)


def seal(key: bytes | HmacSha256, body: bytes, stream: int, counter: int) -> bytes:
    """A keyed datagram: ``body`` (a version-2 message), stream id, counter, tag."""
    signed = body + _SUFFIX.pack(stream, counter)
    return signed + _mac(key).tag(signed)


def open_datagram(key: bytes | HmacSha256, datagram: bytes, magic: bytes, body_size: int,
                  kind: str) -> tuple[bytes, int, int]:
    """A keyed datagram's ``(body, stream, counter)`` once its tag is checked (in constant
    time); ProtocolError ``bad_tag`` for a wrong one, as for a wrong magic, version, size."""
    check_preamble(datagram, magic, body_size + KEYED_SUFFIX_SIZE + TAG_SIZE, kind,
                   KEYED_VERSION)
    signed = datagram[:-TAG_SIZE]
    if not hmac.compare_digest(_mac(key).tag(signed), datagram[-TAG_SIZE:]):
        raise ProtocolError("bad_tag", f"{kind} datagram's tag does not match: another key, "
                            f"or bytes changed on the way")
    stream, counter = _SUFFIX.unpack_from(signed, body_size)
    return signed[:body_size], stream, counter


class ReplayGuard:
    """Which (stream, counter) pairs are new: per stream the newest counter accepted and a
    bitmap of the :data:`WINDOW` below it (as IPsec's and DTLS's anti-replay windows).
    Beyond ``max_streams`` the stream seen first is forgotten (streams start when a client
    does; only a key holder can start one)."""

    def __init__(self, max_streams: int = MAX_STREAMS):
        self._streams: dict[int, tuple[int, int]] = {}
        self._max = max_streams

    def check(self, stream: int, counter: int) -> str | None:
        """None if new (and remembered), else the drop reason: ``replayed``, ``reordered``
        (remembered too: the same datagram once more is ``replayed``)."""
        seen = self._streams.get(stream)
        if seen is None:
            self._streams[stream] = (counter, 1)
            if len(self._streams) > self._max:
                del self._streams[next(iter(self._streams))]
            return None
        newest, bitmap = seen  # bit i: counter newest - i seen
        if counter > newest:
            shift = counter - newest
            bitmap = ((bitmap << shift) | 1) & ((1 << WINDOW) - 1) if shift < WINDOW else 1
            self._streams[stream] = (counter, bitmap)
            return None
        behind = newest - counter
        if behind >= WINDOW or bitmap >> behind & 1:
            return "replayed"  # (or too old to tell: late by WINDOW datagrams or more)
        self._streams[stream] = (newest, bitmap | 1 << behind)
        return "reordered"
