"""Reverse proxy from FastAPI's ``/viser/`` to the in-process viser server on 127.0.0.1.

HTTP (the viser page) goes through ``httpx``; the websocket through the ``websockets`` client.
Both require an authenticated principal; the websocket also requires an allowed Origin (browsers
send one on every websocket handshake, so a foreign page cannot ride the session cookie).

Browser -> viser frames are checked before they reach viser (:class:`ClientFilter`): binary
msgpack only, size-capped, and only the message types the dashboard's GUI uses
(:data:`ALLOWED_CLIENT_MESSAGES`), each with exactly viser's fields. Everything else (form
dirty/submit signals that viser re-broadcasts to every tab, command-palette triggers, the share
tunnel, scene clicks, ...) is dropped, so a tab cannot message another tab or grow viser's
persistent buffer. Uploads are counted: a declared size above the dashboard's limit is refused
at the first message, parts must belong to a transfer the filter accepted, stay inside its
declared size and part count, and at most :data:`MAX_OPEN_UPLOADS` transfers are open per tab
(viser itself frees a half-finished upload when its tab disconnects). Every action (any message
but the camera) is forwarded only after the tab's principal passed a re-check against the store
(``TabGrant.allowed``); a revoked tab is closed with ``REVOKED_CLOSE_CODE``.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
from collections.abc import Awaitable, Callable
from functools import cache
from pathlib import Path
from typing import Any, Protocol

import httpx
import msgspec
import viser
import websockets
from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from starlette.requests import HTTPConnection
from starlette.websockets import WebSocketDisconnect
from viser import _messages

from app.core.headers import inline_script_hashes
from app.dashboard.manager import REVOKED_CLOSE_CODE, TICKET_HEADER, DashboardManager
from app.dashboard.session import MAX_UPLOAD_BYTES
from app.dashboard.signin import sign_in_page

log = logging.getLogger("kneebrace.dashboard")


class PrincipalProvider(Protocol):
    """``app.security.principal_from_connection``: the caller, or None; ``touch=False`` for a
    re-check that must not count as activity."""

    def __call__(self, conn: HTTPConnection, *, touch: bool = True) -> Awaitable[Any]: ...


OriginCheck = Callable[[HTTPConnection], bool]

#: Largest browser -> server message forwarded (uploads arrive in parts of viser's chunk size).
MAX_CLIENT_MESSAGE_BYTES = 2 * 1024 * 1024
#: The client messages the dashboard uses: the camera (viser starts a tab on it), GUI values and
#: button clicks, and uploads. Their fields are viser 1.1's dataclass fields.
ALLOWED_CLIENT_MESSAGES: dict[str, frozenset[str]] = {
    cls.__name__: frozenset(f.name for f in dataclasses.fields(cls)) | {"type"}
    for cls in (
        _messages.ViewerCameraMessage,
        _messages.GuiUpdateMessage,
        _messages.FileTransferStartUpload,
        _messages.FileTransferPart,
    )
}
#: Upload transfers a tab may have open at once.
MAX_OPEN_UPLOADS = 2
#: Smallest part size the filter accepts a declared part count for (viser's client sends parts
#: of 512 kB; a small file is one part).
MIN_PART_BYTES = 16 * 1024
_decoder = msgspec.msgpack.Decoder()

#: The browser tab's title of the dashboard page (viser's page says "Viser").
PAGE_TITLE = "kneebrace"


#: Where WebGL runs in software (no GPU: SwiftShader, llvmpipe; the renderers viser's own
#: "Software WebGL" notice names) the 3D view is drawn at a reduced resolution: device pixels
#: per CSS pixel such that the browser window would hold this many device pixels, at most
#: :data:`SOFTWARE_GL_MAX_PIXEL_RATIO`. A software renderer's frame time grows with the pixels
#: drawn (docs/dashboard.md, "Rendering cost"): 512 x 512 gives 0.5 at 1366x768 (26-28 fps
#: running on a 2-core machine) and 0.36 at 1920x1080. With a GPU the page is left as viser
#: serves it (its adaptive resolution).
SOFTWARE_GL_PIXEL_BUDGET = 512 * 512
SOFTWARE_GL_MAX_PIXEL_RATIO = 0.5

#: Runs before viser's client reads its URL parameters: on a software renderer it sets viser's
#: ``fixedDpr`` parameter (unless the address already gives one).
SOFTWARE_GL_SCRIPT = f"""(function () {{
  var query = new URLSearchParams(window.location.search);
  if (query.has("fixedDpr")) return;
  var renderer = "";
  try {{
    var canvas = document.createElement("canvas");
    var gl = canvas.getContext("webgl2") || canvas.getContext("webgl");
    var info = gl && gl.getExtension("WEBGL_debug_renderer_info");
    renderer = info ? String(gl.getParameter(info.UNMASKED_RENDERER_WEBGL)) : "";
    var lose = gl && gl.getExtension("WEBGL_lose_context");
    if (lose) lose.loseContext();
  }} catch (e) {{}}
  if (/swiftshader|llvmpipe|softpipe|software/i.test(renderer)) {{
    var area = Math.max(1, window.innerWidth * window.innerHeight);
    var ratio = Math.min(
      {SOFTWARE_GL_MAX_PIXEL_RATIO:g}, Math.sqrt({SOFTWARE_GL_PIXEL_BUDGET} / area));
    query.set("fixedDpr", ratio.toFixed(2).replace(/0+$/, ""));
    window.history.replaceState(null, "", window.location.pathname + "?" + query.toString() +
      window.location.hash);
  }}
}})();"""


def dashboard_page(page: bytes) -> bytes:
    """Viser's ``index.html`` as the dashboard serves it: the dashboard's title, and
    :data:`SOFTWARE_GL_SCRIPT` first in the head (viser's own scripts are unchanged; the CSP
    allows the page's inline scripts by hash, :func:`page_script_hashes`)."""
    page = page.replace(b"<title>Viser</title>", f"<title>{PAGE_TITLE}</title>".encode(), 1)
    return page.replace(b"<head>", f"<head>\n<script>{SOFTWARE_GL_SCRIPT}</script>".encode(), 1)


@cache
def page_script_hashes() -> tuple[str, ...]:
    """CSP hashes of the inline scripts of the pages served under ``/viser/``: viser's client
    bootstrap (read from the installed package, so a viser update keeps its page working)
    and the sign-in page."""
    index = Path(viser.__file__).parent / "client" / "build" / "index.html"
    return tuple(
        inline_script_hashes(dashboard_page(index.read_bytes()).decode("utf-8"))
        + [*inline_script_hashes(sign_in_page())]
    )


def _decode(raw: bytes) -> dict[str, Any] | None:
    if len(raw) > MAX_CLIENT_MESSAGE_BYTES:
        return None
    try:
        message = _decoder.decode(raw)
    except msgspec.DecodeError:
        return None
    if not isinstance(message, dict):
        return None
    fields = ALLOWED_CLIENT_MESSAGES.get(message.get("type"))  # type: ignore[arg-type]
    if fields is None or set(message) != fields:
        return None
    return message


def client_message_allowed(raw: bytes) -> bool:
    """True if a browser -> viser frame has an allowed type and shape (uploads also need a
    :class:`ClientFilter` to be counted)."""
    message = _decode(raw)
    if message is None:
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


@dataclasses.dataclass
class _Upload:
    size_bytes: int
    part_count: int
    parts: set[int] = dataclasses.field(default_factory=set)
    received_bytes: int = 0


class ClientFilter:
    """One tab's browser -> viser filter: message shapes plus upload accounting.

    :meth:`check` returns the frame to forward (possibly a replacement) or None to drop it.
    An upload declared larger than ``max_upload_bytes`` is replaced by a zero-byte upload whose
    file name says why, so the GUI shows the refusal while viser buffers nothing of it.
    """

    def __init__(self, *, max_upload_bytes: int = MAX_UPLOAD_BYTES) -> None:
        self.max_upload_bytes = max_upload_bytes
        self.uploads: dict[str, _Upload] = {}
        self.dropped = 0

    def check(self, raw: bytes) -> bytes | None:
        if not client_message_allowed(raw):
            self.dropped += 1
            return None
        message = _decode(raw)
        assert message is not None
        if message["type"] == "FileTransferStartUpload":
            return self._start(raw, message)
        if message["type"] == "FileTransferPart":
            return raw if self._part(message) else None
        return raw

    def _start(self, raw: bytes, message: dict[str, Any]) -> bytes | None:
        size, parts, uid = message["size_bytes"], message["part_count"], message["transfer_uuid"]
        if not (isinstance(size, int) and isinstance(parts, int) and isinstance(uid, str)):
            return None
        if uid in self.uploads or len(self.uploads) >= MAX_OPEN_UPLOADS:
            return None
        if size > self.max_upload_bytes or size < 0:
            name = str(message["filename"])[:80]
            refused = dict(
                message,
                filename=f"{name} (refused: larger than {self.max_upload_bytes} bytes)",
                part_count=0,
                size_bytes=0,
            )
            log.warning("dashboard upload of %s bytes refused at its first message", size)
            return msgspec.msgpack.encode(refused)
        if not 0 <= parts <= max(1, math.ceil(size / MIN_PART_BYTES)) or (size > 0) != (parts > 0):
            return None
        if parts > 0:
            self.uploads[uid] = _Upload(size_bytes=size, part_count=parts)
        return raw

    def _part(self, message: dict[str, Any]) -> bool:
        upload = self.uploads.get(message["transfer_uuid"])
        index, content = message["part_index"], message["content"]
        if upload is None or not isinstance(index, int) or not isinstance(content, bytes):
            return False
        if index in upload.parts or not 0 <= index < upload.part_count:
            return False
        if upload.received_bytes + len(content) > upload.size_bytes:
            self.uploads.pop(message["transfer_uuid"])  # lies about its size: forget it
            return False
        upload.parts.add(index)
        upload.received_bytes += len(content)
        if len(upload.parts) == upload.part_count:
            self.uploads.pop(message["transfer_uuid"])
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
            return HTMLResponse(sign_in_page(), status_code=401)
        if getattr(principal, "must_change_password", False):
            return HTMLResponse(sign_in_page("change"), status_code=403)
        if ".." in path.split("/"):
            return Response(status_code=404)
        page = path in ("", "index.html")
        gzip_ok = "gzip" in request.headers.get("accept-encoding", "")
        accept = "gzip" if gzip_ok and not page else "identity"  # the page is rewritten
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
        if page and headers.get("content-encoding", "identity") == "identity":
            body = dashboard_page(body)
        return Response(body, status_code=upstream.status_code, headers=headers)

    async def viser_ws(websocket: WebSocket) -> None:
        if not origin_check(websocket):
            await websocket.close(code=1008, reason="origin not allowed")
            return
        principal = await principal_provider(websocket)
        if principal is None or getattr(principal, "must_change_password", False):
            await websocket.close(code=1008, reason="sign in first")
            return
        offered = [
            p.strip()
            for p in websocket.headers.get("sec-websocket-protocol", "").split(",")
            if p.strip().startswith("viser-v")
        ]

        async def recheck(touch: bool) -> Any:
            return await principal_provider(websocket, touch=touch)

        grant = manager.grant(principal, recheck)
        try:
            upstream = await websockets.connect(
                upstream_ws,
                subprotocols=[websockets.Subprotocol(p) for p in offered] or None,
                additional_headers={TICKET_HEADER: grant.ticket},
                max_size=64 * 1024 * 1024,
                compression=None,
                open_timeout=10,
            )
        except (OSError, websockets.WebSocketException) as error:
            log.error("viser upstream unavailable: %s", error)
            await websocket.close(code=1011, reason="dashboard unavailable")
            return
        await websocket.accept(subprotocol=upstream.subprotocol)
        checks = ClientFilter()
        close: dict[str, Any] = {"code": 1000, "reason": ""}

        async def browser_to_viser() -> None:
            while True:
                message = await websocket.receive()
                if message["type"] == "websocket.disconnect":
                    return
                raw = message.get("bytes")
                forward = None if raw is None else checks.check(raw)
                if forward is None:
                    continue
                if _decoder.decode(forward)["type"] != "ViewerCameraMessage" and not (
                    await grant.allowed()
                ):
                    close.update(code=REVOKED_CLOSE_CODE, reason="signed out")
                    return  # an action of a revoked principal: never reaches viser
                await upstream.send(forward)

        async def viser_to_browser() -> None:
            try:
                async for raw in upstream:
                    if isinstance(raw, bytes):
                        await websocket.send_bytes(raw)
                    else:
                        await websocket.send_text(raw)
            except websockets.ConnectionClosed:
                pass  # e.g. closed with an application code (below)
            if upstream.close_code == REVOKED_CLOSE_CODE:  # the manager closed a revoked tab
                close.update(code=REVOKED_CLOSE_CODE, reason=upstream.close_reason or "")

        tasks = [asyncio.create_task(browser_to_viser()), asyncio.create_task(viser_to_browser())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            await upstream.close()
            try:
                await websocket.close(code=close["code"], reason=close["reason"])
            except (RuntimeError, WebSocketDisconnect):
                pass

    router.add_api_websocket_route("/viser", viser_ws)
    router.add_api_websocket_route("/viser/", viser_ws)
    return router
