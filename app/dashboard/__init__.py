"""The clinician dashboard: a viser 3D knee + GUI per browser tab, behind FastAPI.

``mount_dashboard(app, settings)`` starts viser on 127.0.0.1 (a free port), adds the
authenticated reverse proxy at ``/viser/`` and the dashboard's REST routes under
``/api/dashboard/``, and puts the :class:`DashboardManager` on ``app.state.dashboard_manager``.
See ``docs/dashboard.md``.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, HTTPException, Request
from fastapi.responses import JSONResponse, Response
from fastapi.routing import iter_route_contexts
from starlette.requests import HTTPConnection

from app.dashboard.manager import DashboardManager, PatientSource
from app.dashboard.proxy import OriginCheck, PrincipalProvider, build_router

__all__ = ["DashboardManager", "mount_dashboard"]

log = logging.getLogger("kneebrace.dashboard")


async def _refuse_everyone(conn: HTTPConnection) -> None:
    return None


def _default_seam() -> tuple[PrincipalProvider, OriginCheck]:
    try:
        from app.security import origin_allowed, principal_from_connection
    except ImportError:  # no auth in this checkout: fail closed
        log.error("app.security not available: the dashboard refuses every connection")
        return _refuse_everyone, lambda conn: False
    return principal_from_connection, origin_allowed


def mount_dashboard(
    app: FastAPI,
    settings: Any = None,
    *,
    principal_provider: PrincipalProvider | None = None,
    origin_check: OriginCheck | None = None,
    profile_service: PatientSource | None = None,
    push_rate_hz: float = 30.0,
    viser_port: int = 0,
) -> DashboardManager:
    """Start viser and mount the proxy and REST routes on ``app``.

    Parameters
    ----------
    settings:
        The app's ``Settings`` (unused fields are ignored; kept for the ``create_app`` seam).
    principal_provider, origin_check:
        The auth seam; default ``app.security.principal_from_connection`` / ``origin_allowed``.
    profile_service:
        Patient store; default ``app.state.profiles`` or ``app.state.profile_service`` if the
        app sets one, else every tab runs the built-in demo patient.
    viser_port:
        0 picks a free loopback port; a fixed port that is taken raises RuntimeError.
    """
    default_principal, default_origin = _default_seam()
    principal_provider = principal_provider or default_principal
    origin_check = origin_check or default_origin

    def patients() -> PatientSource | None:
        if profile_service is not None:
            return profile_service
        state = app.state
        return getattr(state, "profiles", None) or getattr(state, "profile_service", None)

    manager = DashboardManager(patients=patients, push_rate_hz=push_rate_hz, viser_port=viser_port)
    app.state.dashboard_manager = manager
    app.include_router(
        build_router(manager, principal_provider=principal_provider, origin_check=origin_check)
    )

    async def _principal(request: Request) -> Any:
        principal = await principal_provider(request)
        if principal is None:
            raise HTTPException(status_code=401, detail="sign in first")
        return principal

    # FastAPI keeps included routers lazily; iter_route_contexts sees their routes too.
    existing = {context.path for context in iter_route_contexts(app.router.routes)}
    if "/api/dashboard/sessions" not in existing:

        @app.get("/api/dashboard/sessions", tags=["dashboard"])
        async def dashboard_sessions(request: Request) -> JSONResponse:
            """The caller's own live dashboard sessions."""
            return JSONResponse(manager.sessions_for(await _principal(request)))

    if "/api/dashboard/sessions/{session_id}/faults" not in existing:

        @app.get("/api/dashboard/sessions/{session_id}/faults", tags=["dashboard"])
        async def dashboard_faults(session_id: str, request: Request) -> JSONResponse:
            """Safety supervisor fault log of one live session, plus the session's errors."""
            faults = manager.fault_log(await _principal(request), session_id)
            if faults is None:
                raise HTTPException(status_code=404, detail="no such session")
            return JSONResponse(faults)

    @app.get("/api/dashboard/sessions/{session_id}/report.zip", tags=["dashboard"])
    async def dashboard_report(session_id: str, request: Request) -> Response:
        """Report of one live session: CSV time series, PNG plots, JSON summary."""
        session = manager.session_for(await _principal(request), session_id)
        if session is None:
            raise HTTPException(status_code=404, detail="no such session")
        return Response(
            session.export_report(),
            media_type="application/zip",
            headers={
                "content-disposition": f'attachment; filename="kneebrace_report_{session_id}.zip"'
            },
        )

    # viser stops at interpreter exit (its own atexit hook); an app lifespan may call
    # app.state.dashboard_manager.close() earlier.
    return manager
