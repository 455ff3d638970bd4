"""Dependencies of the routes, as ``Annotated`` aliases (full-stack-fastapi-template style)."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Header, HTTPException, Request

from app.core.config import Settings
from app.db.session import Database
from app.security import Principal, origin_allowed, principal_from_connection
from app.services.jobs import SimulationService
from app.services.profiles import ProfileService
from app.services.tuning import TuningService

STATE_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
#: What a user with the one-time first-start password may still call.
PASSWORD_CHANGE_PATHS = frozenset(
    {"/api/auth/me", "/api/auth/password", "/api/auth/logout", "/api/auth/sign-out"}
)


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_db(request: Request) -> Database:
    return request.app.state.db


def get_profiles(request: Request) -> ProfileService:
    return request.app.state.profiles


def get_simulations(request: Request) -> SimulationService:
    return request.app.state.simulations


def get_tuning(request: Request) -> TuningService:
    return request.app.state.tuning


async def current_principal(request: Request) -> Principal:
    """The authenticated caller (401 otherwise). Cookie sessions must pass the Origin check on
    state-changing requests (CSRF); API keys carry no ambient credentials and need not."""
    principal = await principal_from_connection(request)
    if principal is None:
        raise HTTPException(
            status_code=401,
            detail="authentication required",
            headers={"WWW-Authenticate": 'Bearer realm="kneebrace"'},
        )
    if (
        principal.via == "session"
        and request.method in STATE_CHANGING
        and not origin_allowed(request)
    ):
        raise HTTPException(status_code=403, detail="request origin not allowed")
    if principal.must_change_password and request.url.path not in PASSWORD_CHANGE_PATHS:
        raise HTTPException(
            status_code=403,
            detail="change the one-time password first (POST /api/auth/password)",
        )
    return principal


async def writing_principal(
    principal: Annotated[Principal, Depends(current_principal)],
) -> Principal:
    if not principal.can_write:
        raise HTTPException(status_code=403, detail="this API key is read-only")
    return principal


async def admin_principal(principal: Annotated[Principal, Depends(current_principal)]) -> Principal:
    if not principal.is_admin:
        raise HTTPException(status_code=403, detail="administrators only")
    return principal


SettingsDep = Annotated[Settings, Depends(get_settings)]
DatabaseDep = Annotated[Database, Depends(get_db)]
ProfilesDep = Annotated[ProfileService, Depends(get_profiles)]
SimulationsDep = Annotated[SimulationService, Depends(get_simulations)]
TuningDep = Annotated[TuningService, Depends(get_tuning)]
CurrentPrincipal = Annotated[Principal, Depends(current_principal)]
WritePrincipal = Annotated[Principal, Depends(writing_principal)]
AdminPrincipal = Annotated[Principal, Depends(admin_principal)]
IfMatch = Annotated[
    str | None,
    Header(alias="If-Match", description='the ETag of the version you edited, e.g. "r3"'),
]
