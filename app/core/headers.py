"""Security headers on every response (pure ASGI middleware) and the Content-Security-Policies.

Every response gets ``X-Content-Type-Options: nosniff``, ``X-Frame-Options: DENY``, a
``Referrer-Policy``, a ``Permissions-Policy`` and a CSP chosen by path:

* the API, ``/health`` and everything else: ``default-src 'none'`` (JSON needs nothing);
* ``/docs``, ``/redoc`` and their packaged assets (``app.api.docs``): scripts and styles from
  this origin only (the init scripts are files, not inline);
* ``/viser/`` (the dashboard page and its sign-in page): viser's one inline bootstrap script
  and the sign-in page's script by their sha256 (read from the installed viser at start), the
  scripts those create (``'strict-dynamic'``), its zstd WebAssembly (``'wasm-unsafe-eval'``),
  inline styles (viser's CSS-in-JS), images and workers from ``blob:``/``data:``, and
  websockets to this origin.

Every policy has ``frame-ancestors 'none'`` (no page can frame the dashboard or the API).
"""

from __future__ import annotations

import base64
import hashlib
import re
from collections.abc import Iterable

from starlette.types import ASGIApp, Message, Receive, Scope, Send

#: Paths (prefixes) served with the documentation policy.
DOCS_PREFIXES = ("/docs", "/redoc", "/static-docs/")
#: Paths (prefixes) served with the dashboard policy.
DASHBOARD_PREFIXES = ("/viser",)

COMMON_HEADERS = (
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"referrer-policy", b"same-origin"),
    (b"cross-origin-opener-policy", b"same-origin"),
    (b"permissions-policy", b"camera=(), microphone=(), geolocation=(), usb=(), payment=()"),
)

API_POLICY = "default-src 'none'; frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
DOCS_POLICY = (
    "default-src 'none'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data: blob:; font-src 'self' data:; connect-src 'self'; "
    "worker-src 'self' blob:; frame-ancestors 'none'; base-uri 'none'; form-action 'self'"
)


def script_hash(source: str) -> str:
    """The CSP source expression ``'sha256-...'`` of an inline script's text."""
    digest = hashlib.sha256(source.encode("utf-8")).digest()
    return f"'sha256-{base64.b64encode(digest).decode('ascii')}'"


def inline_script_hashes(html: str) -> list[str]:
    """CSP hashes of every inline ``<script>`` (one without ``src``) of an HTML page."""
    return [
        script_hash(body)
        for attributes, body in re.findall(r"<script([^>]*)>(.*?)</script>", html, re.S)
        if "src=" not in attributes
    ]


def dashboard_policy(script_hashes: Iterable[str]) -> str:
    """The dashboard page's policy, allowing the given inline scripts and what they load."""
    hashes = " ".join(sorted(set(script_hashes)))
    return (
        f"default-src 'none'; script-src {hashes} 'strict-dynamic' 'wasm-unsafe-eval'; "
        "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; font-src 'self' data:; "
        "connect-src 'self' data: blob:; worker-src 'self' blob:; frame-ancestors 'none'; "
        "base-uri 'none'; form-action 'self'"
    )


class SecurityHeaders:
    """Adds :data:`COMMON_HEADERS` and the path's CSP to every HTTP response (an app or route
    that set its own ``content-security-policy`` keeps it)."""

    def __init__(self, app: ASGIApp, *, dashboard_csp: str | None = None) -> None:
        self.app = app
        self.dashboard_csp = (dashboard_csp or API_POLICY).encode("ascii")

    def policy_for(self, path: str) -> bytes:
        if path.startswith(DASHBOARD_PREFIXES):
            return self.dashboard_csp
        if path.startswith(DOCS_PREFIXES):
            return DOCS_POLICY.encode("ascii")
        return API_POLICY.encode("ascii")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path = str(scope.get("path", ""))
        policy = self.policy_for(path)
        api = path.startswith("/api/")

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers") or [])
                present = {k.lower() for k, _ in headers}
                headers += [(k, v) for k, v in COMMON_HEADERS if k not in present]
                if b"content-security-policy" not in present:
                    headers.append((b"content-security-policy", policy))
                if api and b"cache-control" not in present:
                    headers.append((b"cache-control", b"no-store"))  # health data
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, with_headers)
