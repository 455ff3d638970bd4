"""The append-only audit log: this module only ever INSERTs (triggers refuse UPDATE/DELETE).

Tamper evidence: every row stores ``prev_hash`` (the previous row's ``row_hash``; "" for the
first) and ``row_hash = sha256(prev_hash | at | clinic | actor | action | target | outcome |
detail)``. :func:`verify` walks the table in id order and reports the first row whose link or
content does not match, so a row deleted, inserted or edited behind the application's back (with
the triggers dropped, on a copy of the database) is found. Writers are serialised where the
chain is extended (SQLite: every write transaction is ``BEGIN IMMEDIATE``; PostgreSQL: a
transaction-scoped advisory lock), so two servers never fork it. Deleting the newest rows is
detected only against a remembered head hash: ``kneebrace audit verify`` prints it.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime

from sqlalchemy import select, text
from sqlalchemy.orm import Session

from app.db.models import AuditEntry
from app.db.session import as_utc

#: PostgreSQL advisory lock key held while a transaction extends the chain.
CHAIN_LOCK_KEY = 4_201_010
_HEAD = "audit_chain_head"


def chain_hash(
    prev_hash: str,
    *,
    at: datetime,
    clinic_id: int | None,
    actor: str,
    action: str,
    target: str,
    outcome: str,
    detail: str,
) -> str:
    """The ``row_hash`` of one entry (fields joined by U+001F, which the fields never hold)."""
    fields = [
        prev_hash,
        as_utc(at).astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%S.%f"),
        "" if clinic_id is None else str(clinic_id),
        actor,
        action,
        target,
        outcome,
        detail,
    ]
    return hashlib.sha256("\x1f".join(fields).encode("utf-8")).hexdigest()


def _clean(value: str, limit: int) -> str:
    """Cut to ``limit`` characters and replace the unit separator (used by the hash)."""
    return value[:limit].replace("\x1f", "\ufffd")


def _head(session: Session) -> str:
    """The newest row's hash, read once per transaction (and locked on PostgreSQL)."""
    if _HEAD not in session.info:
        if session.get_bind().dialect.name == "postgresql":
            session.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": CHAIN_LOCK_KEY})
        last = session.scalars(
            select(AuditEntry.row_hash).order_by(AuditEntry.id.desc()).limit(1)
        ).first()
        session.info[_HEAD] = last or ""
    return str(session.info[_HEAD])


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
    """Add one entry to the caller's write transaction (it lands or vanishes with the change)."""
    entry = AuditEntry(
        at=datetime.now(UTC),
        clinic_id=clinic_id,
        actor=_clean(actor, 120),
        action=_clean(action, 64),
        target=_clean(target, 200),
        outcome=_clean(outcome, 32),
        detail=_clean(detail, 4000),
        prev_hash=_head(session),
    )
    entry.row_hash = chain_hash(
        entry.prev_hash,
        at=entry.at,
        clinic_id=entry.clinic_id,
        actor=entry.actor,
        action=entry.action,
        target=entry.target,
        outcome=entry.outcome,
        detail=entry.detail,
    )
    row_hash = entry.row_hash
    session.add(entry)
    session.flush()  # ids follow the chain's order
    session.info[_HEAD] = row_hash


def entries(session: Session, *, clinic_id: int, limit: int, offset: int) -> list[AuditEntry]:
    stmt = (
        select(AuditEntry)
        .where(AuditEntry.clinic_id == clinic_id)
        .order_by(AuditEntry.id.desc())
        .limit(limit)
        .offset(offset)
    )
    return list(session.scalars(stmt))


@dataclass(frozen=True)
class ChainReport:
    """Result of :func:`verify`: rows checked, the head hash, the first broken row if any."""

    rows: int
    head: str
    broken_id: int | None = None
    problem: str = ""

    @property
    def ok(self) -> bool:
        return self.broken_id is None


def _walk(session: Session, batch: int = 1000) -> Iterator[AuditEntry]:
    last_id = 0
    while True:
        rows = list(
            session.scalars(
                select(AuditEntry)
                .where(AuditEntry.id > last_id)
                .order_by(AuditEntry.id)
                .limit(batch)
            )
        )
        if not rows:
            return
        yield from rows
        last_id = rows[-1].id


def verify(session: Session) -> ChainReport:
    """Check every link and row hash in id order; stop at the first broken row."""
    prev, count = "", 0
    for entry in _walk(session):
        if entry.prev_hash != prev:
            return ChainReport(
                count, prev, entry.id, "its prev_hash is not the previous row's hash "
                "(a row before it was removed, inserted or changed)",
            )  # fmt: skip
        expected = chain_hash(
            prev,
            at=entry.at,
            clinic_id=entry.clinic_id,
            actor=entry.actor,
            action=entry.action,
            target=entry.target,
            outcome=entry.outcome,
            detail=entry.detail,
        )
        if entry.row_hash != expected:
            return ChainReport(count, prev, entry.id, "its content does not match its hash")
        prev, count = entry.row_hash, count + 1
    return ChainReport(count, prev)
