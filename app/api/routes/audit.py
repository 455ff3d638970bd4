from __future__ import annotations

import csv
import io
from typing import Annotated, Any

from fastapi import APIRouter, Query, Response

from app.api.deps import AdminPrincipal, DatabaseDep
from app.db.session import as_utc
from app.schemas import AuditOut
from app.services import audit
from app.services.profiles import escape_csv_cell

router = APIRouter(prefix="/audit", tags=["audit"])
Limit = Annotated[int, Query(ge=1, le=1000)]
Offset = Annotated[int, Query(ge=0, le=2**31 - 1)]
COLUMNS = ("id", "at", "actor", "action", "target", "outcome", "detail")


def _rows(db: DatabaseDep, clinic_id: int, limit: int, offset: int) -> list[dict[str, Any]]:
    with db.read() as session:
        return [
            {
                "id": e.id,
                "at": as_utc(e.at),
                "actor": e.actor,
                "action": e.action,
                "target": e.target,
                "outcome": e.outcome,
                "detail": e.detail,
            }
            for e in audit.entries(session, clinic_id=clinic_id, limit=limit, offset=offset)
        ]


@router.get("", response_model=list[AuditOut])
def audit_log(
    principal: AdminPrincipal, db: DatabaseDep, limit: Limit = 100, offset: Offset = 0
) -> list[dict[str, Any]]:
    """Your clinic's audit log, newest first (admins only)."""
    return _rows(db, principal.clinic_id, limit, offset)


@router.get(
    ".csv",
    response_class=Response,
    responses={200: {"content": {"text/csv": {"schema": {"type": "string"}}}}},
)
def audit_csv(
    principal: AdminPrincipal, db: DatabaseDep, limit: Limit = 1000, offset: Offset = 0
) -> Response:
    """The audit log as CSV, every cell formula-escaped."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\r\n")
    writer.writerow(COLUMNS)
    for row in _rows(db, principal.clinic_id, limit, offset):
        writer.writerow([escape_csv_cell(row[c]) for c in COLUMNS])
    return Response(buffer.getvalue(), media_type="text/csv; charset=utf-8")
