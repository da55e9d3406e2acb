"""The therapist's page as an ASGI app (Starlette): live state over a websocket, commands.

Routes:
    GET  /                  the page (static/index.html; plain JS, no build step)
    GET  /health            messages in/out, drops by reason, step latency, fallbacks
    GET  /api/state         the latest reference, gait phase and command (what /ws streams)
    GET  /api/changes       the therapist's changes, each with its timestamp
    POST /api/override      {"feature": "step_length_l", "value": 0.34}  (SI; null = off)
    POST /api/phase_advance {"delta": 2.0}  (% of the gait cycle)
    POST /api/reset         return to the self-selected gait
    WS   /ws                /api/state at ``stream_hz``

A change takes effect on the next sensor sample the UDP loop handles.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from pathlib import Path

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from jexo.errors import ConfigError
from jexo.serve.metrics import Metrics
from jexo.serve.session import OVERRIDABLE, Session, command_as_dict

STATIC_DIR = Path(__file__).parent / "static"
STREAM_HZ = 25.0  # page refresh: smooth to the eye, cheap for the loop's CPU


def create_app(session: Session, metrics: Metrics, *, udp_address=None,
               stream_hz: float = STREAM_HZ, closing: threading.Event | None = None) -> Starlette:
    """The page and its API over a shared :class:`Session` and :class:`Metrics`.

    ``closing`` (set at shutdown) ends the websocket streams so the server can stop.
    """
    started = time.time()
    closing = closing or threading.Event()

    async def index(request: Request):
        return FileResponse(STATIC_DIR / "index.html")

    async def favicon(request: Request):
        return Response(status_code=204)

    async def health(request: Request):
        body = {"status": "ok", "uptime_s": time.time() - started, **metrics.snapshot()}
        if udp_address is not None:
            body["udp"] = {"host": udp_address[0], "port": udp_address[1]}
        return JSONResponse(body)

    async def state(request: Request):
        return JSONResponse(session.live_state())

    async def changes(request: Request):
        return JSONResponse(session.changes[-200:])

    async def override(request: Request):
        body = await _json_body(request)
        feature = body.get("feature")
        if feature not in OVERRIDABLE:
            return _bad_request(f"feature must be one of {', '.join(OVERRIDABLE)}, "
                                f"got {feature!r}")
        value = body.get("value")
        if value is not None and not _is_number(value):
            return _bad_request(f"value must be a number in SI units or null, got {value!r}")
        return _apply(lambda: session.set_override(feature, value))

    async def phase_advance(request: Request):
        delta = (await _json_body(request)).get("delta")
        if not _is_number(delta):
            return _bad_request(f"delta must be a number (% of the gait cycle), got {delta!r}")
        return _apply(lambda: session.set_phase_advance(float(delta)))

    async def reset(request: Request):
        return _apply(session.reset)

    async def stream(websocket: WebSocket):
        await websocket.accept()
        try:
            while not closing.is_set():
                await websocket.send_json(session.live_state())
                await asyncio.sleep(1.0 / stream_hz)
            await websocket.close()
        except (WebSocketDisconnect, RuntimeError, OSError):
            pass  # the page went away

    return Starlette(routes=[
        Route("/", index),
        Route("/favicon.ico", favicon),
        Route("/health", health),
        Route("/api/state", state),
        Route("/api/changes", changes),
        Route("/api/override", override, methods=["POST"]),
        Route("/api/phase_advance", phase_advance, methods=["POST"]),
        Route("/api/reset", reset, methods=["POST"]),
        WebSocketRoute("/ws", stream),
        Mount("/static", StaticFiles(directory=STATIC_DIR), name="static"),
    ])


async def _json_body(request: Request) -> dict:
    try:
        body = await request.json()
    except ValueError:
        return {}
    return body if isinstance(body, dict) else {}


def _apply(change) -> JSONResponse:
    try:
        command = change()
    except ConfigError as err:
        return _bad_request(str(err))
    return JSONResponse({"command": command_as_dict(command)})


def _bad_request(message: str) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=400)


def _is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
