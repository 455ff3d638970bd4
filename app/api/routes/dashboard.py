"""The live dashboard's REST routes (``app.state.dashboard_manager``, set by
``app.dashboard.mount_dashboard``): the caller's own sessions, a session's fault log and its
report. Without a mounted dashboard there are no sessions (404 for a session's routes)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Request, Response
from starlette.concurrency import run_in_threadpool

from app.api.deps import CurrentPrincipal, DatabaseDep
from app.services import audit
from app.services.errors import NotFound

router = APIRouter(prefix="/dashboard", tags=["dashboard"])
SessionId = Annotated[str, Path(pattern=r"^[A-Za-z0-9_-]{1,64}$")]


def _manager(request: Request) -> Any:
    return getattr(request.app.state, "dashboard_manager", None)


@router.get("/sessions", response_model=list[dict[str, Any]])
def dashboard_sessions(request: Request, principal: CurrentPrincipal) -> list[dict[str, Any]]:
    """Your own live dashboard sessions (one per tab; same clinic and user)."""
    manager = _manager(request)
    return [] if manager is None else list(manager.sessions_for(principal))


@router.get("/sessions/{session_id}/faults", response_model=list[dict[str, Any]])
def dashboard_faults(
    session_id: SessionId, request: Request, principal: CurrentPrincipal
) -> list[dict[str, Any]]:
    """The safety supervisor's fault log of one of your live sessions, plus its errors."""
    manager = _manager(request)
    log = None if manager is None else manager.fault_log(principal, session_id)
    if log is None:
        raise NotFound("no such dashboard session")
    return list(log)


@router.get(
    "/sessions/{session_id}/report.zip",
    response_class=Response,
    responses={200: {"content": {"application/zip": {"schema": {"type": "string"}}}}},
)
async def dashboard_report(
    session_id: SessionId, request: Request, principal: CurrentPrincipal, db: DatabaseDep
) -> Response:
    """Report of one of your live sessions: CSV time series, PNG plots, JSON summary.

    Built in the server's worker processes (429 with ``Retry-After`` when they are busy) and
    audited as ``dashboard.report``."""
    from app.dashboard.session import build_report

    manager = _manager(request)
    session = None if manager is None else manager.session_for(principal, session_id)
    if session is None:
        raise NotFound("no such dashboard session")
    inputs = await run_in_threadpool(session.report_inputs)
    workers = request.app.state.workers
    data = await workers.run(principal.clinic_id, build_report, *inputs)
    patient = session.patient_code
    await run_in_threadpool(_audit_report, db, principal, patient, len(data))
    return Response(
        data,
        media_type="application/zip",
        headers={
            "content-disposition": f'attachment; filename="kneebrace_report_{session_id}.zip"'
        },
    )


@router.get(
    "/sessions/{session_id}/report.pdf",
    response_class=Response,
    responses={200: {"content": {"application/pdf": {"schema": {"type": "string"}}}}},
)
async def dashboard_report_pdf(
    session_id: SessionId, request: Request, principal: CurrentPrincipal, db: DatabaseDep
) -> Response:
    """Clinical report of one of your live sessions (PDF): patient, date, software version,
    clinician, settings history, recovery per cycle, motion plots, data sources.

    Built in the server's worker processes and audited as ``dashboard.report``."""
    from app.dashboard.report import build_pdf_for

    manager = _manager(request)
    session = None if manager is None else manager.session_for(principal, session_id)
    if session is None:
        raise NotFound("no such dashboard session")
    inputs = await run_in_threadpool(session.report_inputs)
    workers = request.app.state.workers
    data = await workers.run(principal.clinic_id, build_pdf_for, principal.display_name, *inputs)
    await run_in_threadpool(_audit_report, db, principal, session.patient_code, len(data))
    return Response(
        data,
        media_type="application/pdf",
        headers={
            "content-disposition": f'attachment; filename="kneebrace_report_{session_id}.pdf"'
        },
    )


def _audit_report(db: Any, principal: Any, patient: str, size: int) -> None:
    with db.write() as session:
        audit.record(
            session,
            actor=principal.actor,
            action="dashboard.report",
            outcome="ok",
            clinic_id=principal.clinic_id,
            target=f"patient:{patient}",
            detail=f"bytes={size}",
        )
