"""jexo.serve: the controller over UDP for a C/C++ exoskeleton loop, and the therapist's page.

    jexo serve --model RUN_DIR [--host 127.0.0.1 --peer HOST] [--port 9333] [--ui-port 8333]
    jexo replay SESSION_DIR | --list SESSIONS_DIR

Modules, one idea each:
    protocol.py   the versioned binary wire format (docs/protocol.md), pack/unpack
    client.py     a Python client (users, tests, scripts/soak.py)
    udp.py        the UDP loop: peer check, validate -> ramp -> reply at once -> hand over
    stepper.py    the step on its own thread; the reply rule (held reference, late)
    auth.py       the page's token: generated or given, constant-time check
    ramp.py       bounded-rate therapist commands (never a step)
    session.py    the therapist's target, change log, dead-man, the latest reference
    record.py     the session on disk as it runs (X2 logs, stream, changes)
    replay.py     listing sessions, replaying one through the controller
    metrics.py    counters and latency percentiles, recent and whole-run (/health)
    web.py        the page's ASGI app: /, /login, /ws, /health, /api/*
    server.py     both together, warm-up, clean shutdown on SIGINT/SIGTERM

The client side (protocol, client) needs neither jax nor the web stack; the server side
loads on first use.
"""

from __future__ import annotations

import importlib

from jexo.serve.client import Client as Client
from jexo.serve.protocol import ProtocolError as ProtocolError
from jexo.serve.protocol import ReferenceMessage as ReferenceMessage
from jexo.serve.protocol import SensorMessage as SensorMessage

_LAZY = {
    "JexoServer": "jexo.serve.server",
    "load_realtime": "jexo.serve.server",
    "warm_up": "jexo.serve.server",
    "UdpServer": "jexo.serve.udp",
    "Session": "jexo.serve.session",
    "Metrics": "jexo.serve.metrics",
    "create_app": "jexo.serve.web",
    "CommandRamp": "jexo.serve.ramp",
    "SessionRecorder": "jexo.serve.record",
    "replay_session": "jexo.serve.replay",
    "list_sessions": "jexo.serve.replay",
}

__all__ = ["Client", "ProtocolError", "ReferenceMessage", "SensorMessage", *_LAZY]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'jexo.serve' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
