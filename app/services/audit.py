"""The append-only audit log: this module only ever INSERTs (triggers refuse UPDATE/DELETE)."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import AuditEntry


def record(
    session: Session,
    *,
    actor: str,
    action: str,
    outcome: str,
    clinic_id: int | None,
    target: str = "",
    detail: str = "",
) -> None:
    """Add one entry to the caller's transaction (it lands or vanishes with the change)."""
    session.add(
        AuditEntry(
            clinic_id=clinic_id,
            actor=actor[:120],
            action=action[:64],
            target=target[:200],
            outcome=outcome[:32],
            detail=detail[:4000],
        )
    )


def entries(session: Session, *, clinic_id: int, limit: int, offset: int) -> list[AuditEntry]:
    stmt = (
        select(AuditEntry)
        .where(AuditEntry.clinic_id == clinic_id)
        .order_by(AuditEntry.id.desc())
        .limit(limit)
        .offset(offset)
    )
    return list(session.scalars(stmt))
