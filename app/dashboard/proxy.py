"""Reverse proxy from FastAPI's ``/viser/`` to the in-process viser server on 127.0.0.1.

HTTP (the viser page) goes through ``httpx``; the websocket through the ``websockets`` client.
Both require an authenticated principal; the websocket also requires an allowed Origin (browsers
send one on every websocket handshake, so a foreign page cannot ride the session cookie).
Messages from the browser are checked before they reach viser: binary msgpack only, size-capped,
and viser's share-URL requests dropped.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from typing import Any

import httpx
import msgspec
import websockets
from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from starlette.requests import HTTPConnection
from starlette.websockets import WebSocketDisconnect

from app.dashboard.manager import TICKET_HEADER, DashboardManager

log = logging.getLogger("kneebrace.dashboard")

PrincipalProvider = Callable[[HTTPConnection], Awaitable[Any]]
OriginCheck = Callable[[HTTPConnection], bool]

#: Largest browser -> server message forwarded (uploads arrive in parts of viser's chunk size).
MAX_CLIENT_MESSAGE_BYTES = 2 * 1024 * 1024
#: viser messages a browser may never trigger (the share tunnel; see manager._disable_share).
BLOCKED_CLIENT_MESSAGES = frozenset({"ShareUrlRequest", "ShareUrlDisconnect"})
_decoder = msgspec.msgpack.Decoder()

#: Shown instead of the dashboard to a browser without a session; posts to the REST login.
SIGN_IN_PAGE = """<!doctype html><html lang="en"><head><meta charset="utf-8">
<title>kneebrace: sign in</title></head><body style="font-family:sans-serif;margin:4em">
<h1>kneebrace dashboard</h1><form id="f"><p><label>User <input id="u" autocomplete="username">
</label></p><p><label>Password <input id="p" type="password" autocomplete="current-password">
</label></p><p><button type="submit">Sign in</button></p><p id="e" role="alert"></p></form>
<script>document.getElementById("f").onsubmit=async(ev)=>{ev.preventDefault();
const r=await fetch("/api/auth/login",{method:"POST",headers:{"content-type":"application/json"},
body:JSON.stringify({username:document.getElementById("u").value,
password:document.getElementById("p").value})});
if(r.ok){location.reload();}else{
document.getElementById("e").textContent="Sign-in failed ("+r.status+")";}};
</script></body></html>"""


def client_message_allowed(raw: bytes) -> bool:
    """True if a browser -> viser frame may be forwarded."""
    if len(raw) > MAX_CLIENT_MESSAGE_BYTES:
        return False
    try:
        message = _decoder.decode(raw)
    except msgspec.DecodeError:
        return False
    if not (
        isinstance(message, dict)
        and isinstance(message.get("type"), str)
        and message["type"] not in BLOCKED_CLIENT_MESSAGES
    ):
        return False
    if message["type"] == "GuiUpdateMessage":
        # The viser client only ever sends {"value": ...}; viser would setattr any other key
        # of the control's state (its callbacks included) straight from the browser.
        updates = message.get("updates")
        return (
            isinstance(message.get("uuid"), str)
            and isinstance(updates, dict)
            and set(updates) == {"value"}
        )
    return True


def build_router(
    manager: DashboardManager,
    *,
    principal_provider: PrincipalProvider,
    origin_check: OriginCheck,
) -> APIRouter:
    router = APIRouter()
    upstream_http = f"http://127.0.0.1:{manager.port}"
    upstream_ws = f"ws://127.0.0.1:{manager.port}"

    @router.get("/viser", include_in_schema=False)
    async def viser_root() -> RedirectResponse:
        return RedirectResponse("/viser/", status_code=307)

    @router.get("/viser/{path:path}", include_in_schema=False)
    async def viser_http(path: str, request: Request) -> Response:
        principal = await principal_provider(request)
        if principal is None:
            return HTMLResponse(SIGN_IN_PAGE, status_code=401)
        if ".." in path.split("/"):
            return Response(status_code=404)
        accept = "gzip" if "gzip" in request.headers.get("accept-encoding", "") else "identity"
        async with httpx.AsyncClient(base_url=upstream_http, timeout=10.0) as client:
            upstream_request = client.build_request(
                "GET", "/" + path, headers={"accept-encoding": accept}
            )
            upstream = await client.send(upstream_request, stream=True)
            body = b"".join([chunk async for chunk in upstream.aiter_raw()])  # still encoded
            await upstream.aclose()
        headers = {
            k: v
            for k, v in upstream.headers.items()
            if k.lower() in ("content-type", "content-encoding", "cache-control")
        }
        headers["cache-control"] = "no-store"
        return Response(body, status_code=upstream.status_code, headers=headers)

    async def viser_ws(websocket: WebSocket) -> None:
        if not origin_check(websocket):
            await websocket.close(code=1008, reason="origin not allowed")
            return
        principal = await principal_provider(websocket)
        if principal is None:
            await websocket.close(code=1008, reason="sign in first")
            return
        offered = [
            p.strip()
            for p in websocket.headers.get("sec-websocket-protocol", "").split(",")
            if p.strip().startswith("viser-v")
        ]
        ticket = manager.issue_ticket(principal)
        try:
            upstream = await websockets.connect(
                upstream_ws,
                subprotocols=[websockets.Subprotocol(p) for p in offered] or None,
                additional_headers={TICKET_HEADER: ticket},
                max_size=64 * 1024 * 1024,
                compression=None,
                open_timeout=10,
            )
        except (OSError, websockets.WebSocketException) as error:
            log.error("viser upstream unavailable: %s", error)
            await websocket.close(code=1011, reason="dashboard unavailable")
            return
        await websocket.accept(subprotocol=upstream.subprotocol)

        async def browser_to_viser() -> None:
            while True:
                message = await websocket.receive()
                if message["type"] == "websocket.disconnect":
                    return
                raw = message.get("bytes")
                if raw is None or not client_message_allowed(raw):
                    continue
                await upstream.send(raw)

        async def viser_to_browser() -> None:
            async for raw in upstream:
                if isinstance(raw, bytes):
                    await websocket.send_bytes(raw)
                else:
                    await websocket.send_text(raw)

        tasks = [asyncio.create_task(browser_to_viser()), asyncio.create_task(viser_to_browser())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            await upstream.close()
            try:
                await websocket.close()
            except (RuntimeError, WebSocketDisconnect):
                pass

    router.add_api_websocket_route("/viser", viser_ws)
    router.add_api_websocket_route("/viser/", viser_ws)
    return router
