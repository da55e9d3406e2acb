"""The therapist's page as an ASGI app (Starlette): live state over a websocket, commands.

Routes (all but ``/health``, ``/login`` and the script and style sheet need the token: the
cookie set at login, ``Authorization: Bearer TOKEN``, or ``?token=TOKEN``):

    GET  /                  the page (static/index.html); without the token, the login page
                            (401); ``/?token=...`` sets the cookie and redirects to ``/``
    POST /login             {"token": "..."} -> the cookie (204) or 401
    GET  /health            liveness and counters: messages, drops, latencies, fallbacks;
                            nothing that steers (no command, no addresses)
    GET  /api/config        the override ranges (jexo.names.COMMAND_RANGES), ramp rates
    GET  /api/state         the latest reference, gait phase, target and applied command
    GET  /api/changes       the therapist's changes, each with its timestamp
    POST /api/override      {"feature": "step_length_l", "value": 0.34}  (SI; null = off)
    POST /api/phase_advance {"delta": 2.0}  (% of the gait cycle)
    POST /api/reset         all back to self-selected (ramped)
    WS   /ws                /api/state at ``stream_hz``; the page sends a heartbeat every
                            second, a page silent for ``heartbeat_timeout_s`` counts as gone
    GET  /static/app.js, /static/style.css   the page's code and style (no data)

A change sets the therapist's target; the UDP loop ramps the applied command toward it
(:mod:`jexo.serve.ramp`). Commands must be ``application/json`` POSTs (a cross-site form
cannot send one without the browser asking first), and a websocket from another origin is
refused.
"""

from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path
from urllib.parse import urlsplit

from starlette.applications import Starlette
from starlette.requests import HTTPConnection, Request
from starlette.responses import FileResponse, JSONResponse, RedirectResponse, Response
from starlette.routing import Route, WebSocketRoute
from starlette.websockets import WebSocket, WebSocketDisconnect

from jexo import names
from jexo.errors import ConfigError
from jexo.serve.auth import token_matches
from jexo.serve.metrics import Metrics
from jexo.serve.ramp import PHASE_ADVANCE_RATE, RAMP_RATES
from jexo.serve.session import CLINICAL_SCALE, OVERRIDABLE, Session

STATIC_DIR = Path(__file__).parent / "static"
STREAM_HZ = 25.0  # page refresh: smooth to the eye, cheap for the loop's CPU
HEARTBEAT_TIMEOUT_S = 3.0  # a page that has not said "alive" for this long is gone


def create_app(session: Session, metrics: Metrics, *, token: str | None,
               cookie_name: str = "jexo_token", stream_hz: float = STREAM_HZ,
               closing: threading.Event | None = None, ramp_rates: dict | None = None,
               phase_rate: float = PHASE_ADVANCE_RATE,
               heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S, extra_health=None
               ) -> Starlette:
    """The page and its API over a shared :class:`Session` and :class:`Metrics`.

    ``token`` None: no authentication (tests of a loopback server only; the server refuses
    it beyond loopback). ``closing`` (set at shutdown) ends the websocket streams.
    ``extra_health()``: more non-steering counters for /health (the recorder's).
    """
    started = time.time()
    closing = closing or threading.Event()
    ramp_rates = dict(RAMP_RATES if ramp_rates is None else ramp_rates)

    def authorised(connection: HTTPConnection) -> bool:
        if token is None:
            return True
        header = connection.headers.get("authorization", "")
        given = (header[7:] if header.lower().startswith("bearer ") else None) \
            or connection.cookies.get(cookie_name) or connection.query_params.get("token")
        return token_matches(given, token)

    def with_cookie(response: Response) -> Response:
        if token is not None:
            response.set_cookie(cookie_name, token, httponly=True, samesite="strict", path="/")
        return response

    def guarded(handler):
        async def endpoint(request: Request):
            if not authorised(request):
                return JSONResponse({"error": "not authorised: open the page's URL with its "
                                     "token (printed by jexo serve) or log in"},
                                    status_code=401)
            if request.method == "POST" and request.headers.get(
                    "content-type", "").split(";")[0].strip() != "application/json":
                return JSONResponse({"error": "commands must be sent as application/json"},
                                    status_code=415)
            return await handler(request)
        return endpoint

    async def index(request: Request):
        if token is not None and token_matches(request.query_params.get("token"), token):
            return with_cookie(RedirectResponse("/", status_code=303))  # token off the URL
        if not authorised(request):
            return FileResponse(STATIC_DIR / "login.html", status_code=401)
        return FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-store"})

    async def login(request: Request):
        body = await _json_body(request)
        if token is None or token_matches(body.get("token"), token):
            return with_cookie(Response(status_code=204))
        return JSONResponse({"error": "wrong token"}, status_code=401)

    async def favicon(request: Request):
        return Response(status_code=204)

    def static(name: str, media_type: str):
        async def endpoint(request: Request):
            return FileResponse(STATIC_DIR / name, media_type=media_type)
        return endpoint

    async def health(request: Request):
        body = {"status": "ok", "uptime_s": time.time() - started, **metrics.snapshot()}
        if extra_health is not None:
            body.update(extra_health())
        return JSONResponse(body)

    async def config(request: Request):
        return JSONResponse({
            "features": list(names.FEATURES), "overridable": list(OVERRIDABLE),
            "ranges": {kind: {"min": low, "max": high, "unit": names.FEATURE_UNITS[kind],
                              "clinical_scale": CLINICAL_SCALE,
                              "clinical_unit": "cm/s" if kind == "step_velocity" else "cm"}
                       for kind, (low, high) in names.COMMAND_RANGES.items()},
            "phase_advance_range": list(names.PHASE_ADVANCE_RANGE),
            "ramp": {"rates_si_per_s": ramp_rates, "phase_advance_pct_per_s": phase_rate},
            "on_disconnect": session.on_disconnect,
            "heartbeat_timeout_s": heartbeat_timeout_s})

    async def state(request: Request):
        return JSONResponse(session.live_state())

    async def changes(request: Request):
        return JSONResponse(session.changes[-200:])

    async def override(request: Request):
        body = await _json_body(request)
        feature, value = body.get("feature"), body.get("value")
        return _apply(lambda: session.set_override(feature, value))

    async def phase_advance(request: Request):
        delta = (await _json_body(request)).get("delta")
        return _apply(lambda: session.set_phase_advance(delta))

    async def reset(request: Request):
        return _apply(session.reset)

    async def stream(websocket: WebSocket):
        origin = websocket.headers.get("origin")
        if not authorised(websocket) or (
                origin is not None and urlsplit(origin).netloc != websocket.headers.get("host")):
            await websocket.close(code=1008)  # policy violation: before accept, an HTTP 403
            return
        await websocket.accept()
        session.page_connected()
        last_seen = [time.monotonic()]

        async def listen():
            while True:
                await websocket.receive_text()
                last_seen[0] = time.monotonic()

        listener = asyncio.create_task(listen())
        try:
            while not closing.is_set() and not listener.done():
                if time.monotonic() - last_seen[0] > heartbeat_timeout_s:
                    break  # the page froze or the network went: treat it as gone
                await websocket.send_json(session.live_state())
                await asyncio.sleep(1.0 / stream_hz)
            await websocket.close()
        except (WebSocketDisconnect, RuntimeError, OSError):
            pass  # the page went away
        finally:
            listener.cancel()
            if not closing.is_set():
                session.page_disconnected()

    return Starlette(routes=[
        Route("/", index),
        Route("/login", login, methods=["POST"]),
        Route("/favicon.ico", favicon),
        Route("/health", health),
        Route("/api/config", guarded(config)),
        Route("/api/state", guarded(state)),
        Route("/api/changes", guarded(changes)),
        Route("/api/override", guarded(override), methods=["POST"]),
        Route("/api/phase_advance", guarded(phase_advance), methods=["POST"]),
        Route("/api/reset", guarded(reset), methods=["POST"]),
        WebSocketRoute("/ws", stream),
        # Only the script and the style sheet: the pages themselves go through "/".
        Route("/static/app.js", static("app.js", "text/javascript")),
        Route("/static/style.css", static("style.css", "text/css")),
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
        return JSONResponse({"error": str(err)}, status_code=400)
    return JSONResponse({"command": command})
