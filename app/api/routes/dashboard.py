from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Request

from app.api.deps import CurrentPrincipal
from app.services.errors import NotFound

router = APIRouter(prefix="/dashboard", tags=["dashboard"])


def _manager(request: Request) -> Any:
    return getattr(request.app.state, "dashboard_manager", None)


@router.get("/sessions", response_model=list[dict[str, Any]])
def dashboard_sessions(request: Request, principal: CurrentPrincipal) -> list[dict[str, Any]]:
    """Live dashboard sessions of your clinic (see app.services.dashboard)."""
    manager = _manager(request)
    return [] if manager is None else list(manager.sessions_for(principal))


@router.get("/sessions/{session_id}/faults", response_model=list[dict[str, Any]])
def dashboard_faults(
    session_id: Annotated[str, Path(pattern=r"^[A-Za-z0-9_-]{1,64}$")],
    request: Request,
    principal: CurrentPrincipal,
) -> list[dict[str, Any]]:
    """The safety supervisor's fault log of one live session."""
    manager = _manager(request)
    log = None if manager is None else manager.fault_log(principal, session_id)
    if log is None:
        raise NotFound("no such dashboard session")
    return list(log)
