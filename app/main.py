"""The FastAPI application: REST API, OpenAPI at /docs, the dashboard."""

from __future__ import annotations

import json
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.api.docs import install_docs
from app.api.errors import error_body, install_error_handlers, status_code_name
from app.api.routes import api_router, health
from app.core.config import Settings
from app.core.headers import SecurityHeaders, dashboard_policy
from app.core.ratelimit import AddressLimiter
from app.db.session import Database
from app.services.bootstrap import first_start
from app.services.jobs import SimulationService
from app.services.profiles import ProfileService
from app.services.tuning import TuningService
from app.services.workers import WorkerPool
from kneebrace import __version__

log = logging.getLogger("kneebrace.app")

#: Request bodies above this many multiples of the upload limit are refused everywhere (an
#: import embeds up to five files plus the profile).
BODY_LIMIT_FACTOR = 6


class BodySizeLimit:
    """Pure ASGI middleware: 413 for a body over ``limit`` bytes, without buffering it."""

    def __init__(self, app: ASGIApp, *, limit: int) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.limit:
            await _too_large(send, self.limit)
            return
        received = 0

        async def limited_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.limit:
                    from fastapi import HTTPException

                    raise HTTPException(413, f"the request body is larger than {self.limit} bytes")
            return message

        await self.app(scope, limited_receive, send)


async def _too_large(send: Send, limit: int) -> None:
    message = f"the request body is larger than {limit} bytes"
    body = json.dumps(error_body(status_code_name(413), message)).encode()
    await send(
        {
            "type": "http.response.start",
            "status": 413,
            "headers": [(b"content-type", b"application/json"), (b"connection", b"close")],
        }
    )
    await send({"type": "http.response.body", "body": body})


class ErrorModelGuard:
    """Pure ASGI middleware: a 4xx/5xx answered with something other than JSON (the dashboard
    proxy's empty 404, an upstream error, its sign-in page) becomes the one error model
    ``{"error": {...}}``, unless the client asked for an HTML page (a browser navigating to
    ``/viser/`` still gets the sign-in page)."""

    #: Headers of the original response that survive the rewrite.
    KEPT_HEADERS = frozenset({b"www-authenticate", b"retry-after", b"etag", b"allow"})

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        accept = dict(scope.get("headers") or []).get(b"accept", b"").decode("latin-1")
        wants_html = "text/html" in accept.lower()
        held: dict[str, Any] = {}

        async def guarded_send(message: Message) -> None:
            if message["type"] == "http.response.start":
                status = int(message["status"])
                headers = list(message.get("headers") or [])
                content_type = dict(headers).get(b"content-type", b"").decode("latin-1").lower()
                is_json = content_type.startswith("application/json")
                is_page = wants_html and content_type.startswith("text/html")
                if status >= 400 and not is_json and not is_page:
                    held["status"] = status
                    held["headers"] = [(k, v) for k, v in headers if k in self.KEPT_HEADERS]
                    return
                await send(message)
                return
            if message["type"] == "http.response.body" and held:
                if message.get("more_body", False):
                    return  # the original body is dropped
                status = held["status"]
                body = json.dumps(
                    error_body(status_code_name(status), _status_message(status))
                ).encode()
                await send(
                    {
                        "type": "http.response.start",
                        "status": status,
                        "headers": [
                            *held["headers"],
                            (b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode()),
                        ],
                    }
                )
                await send({"type": "http.response.body", "body": body})
                return
            await send(message)

        await self.app(scope, receive, guarded_send)


def _status_message(status: int) -> str:
    try:
        return HTTPStatus(status).phrase.lower()
    except ValueError:
        return "error"


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app. Storage is opened, migrated and bootstrapped in the lifespan."""
    settings = settings or Settings()
    db = Database.from_url(
        settings.resolved_database_url, busy_timeout_ms=settings.sqlite_busy_timeout_ms
    )
    profiles = ProfileService(db, max_upload_bytes=settings.max_upload_bytes)
    pool = WorkerPool(
        workers=settings.simulation_workers,
        queue_limit=settings.simulation_queue_limit,
        clinic_quota=settings.simulation_clinic_quota,
    )
    simulations = SimulationService(db, profiles, pool=pool)
    tuning = TuningService(simulations, profiles)

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        first_start(db, settings, profiles)
        simulations.start()
        try:
            yield
        finally:
            manager = getattr(_app.state, "dashboard_manager", None)
            close = getattr(manager, "close", None)
            if callable(close):
                close()
            simulations.shutdown()
            db.dispose()

    app = FastAPI(
        title="kneebrace",
        summary="Patient profiles, uploads and simulations for the soft robotic knee brace",
        version=__version__,
        lifespan=lifespan,
        docs_url=None,  # served from packaged assets by app.api.docs, not a CDN
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.db = db
    app.state.profiles = profiles
    app.state.simulations = simulations
    app.state.tuning = tuning
    app.state.workers = pool
    app.state.login_limiter = AddressLimiter(per_minute=settings.login_rate_per_minute)
    install_error_handlers(app)
    install_docs(app)
    app.include_router(health.router)
    app.include_router(api_router)
    # Added innermost first: SecurityHeaders sees every response, ErrorModelGuard rewrites the
    # Host check's and the body limit's plain-text refusals into the error model.
    app.add_middleware(
        BodySizeLimit,
        limit=BODY_LIMIT_FACTOR * settings.max_upload_bytes,
    )
    app.add_middleware(TrustedHostMiddleware, allowed_hosts=list(settings.resolved_allowed_hosts))
    app.add_middleware(ErrorModelGuard)
    dashboard_csp = None
    if settings.dashboard:
        from app.dashboard import mount_dashboard
        from app.dashboard.proxy import page_script_hashes

        # No try/except: a dashboard that cannot start (e.g. viser cannot bind its loopback
        # port) stops the server loudly instead of leaving a product without its face.
        mount_dashboard(app, settings)
        dashboard_csp = dashboard_policy(page_script_hashes())
    app.add_middleware(SecurityHeaders, dashboard_csp=dashboard_csp)
    return app
