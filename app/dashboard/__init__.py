"""The clinician dashboard: a viser 3D knee + GUI per browser tab, behind FastAPI.

``mount_dashboard(app, settings)`` starts viser on 127.0.0.1 (a free port), adds the
authenticated reverse proxy at ``/viser/`` and puts the :class:`DashboardManager` on
``app.state.dashboard_manager``; the dashboard's REST routes (sessions, faults, report) are
``app.api.routes.dashboard``. See ``docs/dashboard.md``.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI

from app.dashboard.manager import DashboardManager, PatientSource
from app.dashboard.proxy import OriginCheck, PrincipalProvider, build_router
from app.security import origin_allowed, principal_from_connection

__all__ = ["DashboardManager", "mount_dashboard"]


def mount_dashboard(
    app: FastAPI,
    settings: Any = None,
    *,
    principal_provider: PrincipalProvider = principal_from_connection,
    origin_check: OriginCheck = origin_allowed,
    profile_service: PatientSource | None = None,
    push_rate_hz: float = 30.0,
    viser_port: int = 0,
) -> DashboardManager:
    """Start viser and mount the proxy on ``app``.

    Parameters
    ----------
    settings:
        The app's ``Settings`` (unused fields are ignored; kept for the ``create_app`` call).
    principal_provider, origin_check:
        Who is calling and whether its Origin is allowed: ``app.security``'s by default (a
        benchmark or test may pass its own).
    profile_service:
        Patient store; default ``app.state.profiles`` if the app sets one, else every tab runs
        the built-in demo patient.
    viser_port:
        0 picks a free loopback port; a fixed port that is taken raises RuntimeError.
    """

    def patients() -> PatientSource | None:
        if profile_service is not None:
            return profile_service
        return getattr(app.state, "profiles", None)

    manager = DashboardManager(
        patients=patients,
        tuning=lambda: getattr(app.state, "tuning", None),
        push_rate_hz=push_rate_hz,
        viser_port=viser_port,
    )
    app.state.dashboard_manager = manager
    app.include_router(
        build_router(manager, principal_provider=principal_provider, origin_check=origin_check)
    )
    # viser stops at interpreter exit (its own atexit hook); an app lifespan may call
    # app.state.dashboard_manager.close() earlier.
    return manager
