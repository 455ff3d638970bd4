"""Who is calling: password hashes, browser sessions, API keys, the Origin check.

This is also the seam the dashboard (``app.dashboard``) uses: :class:`Principal`,
:func:`principal_from_connection` and :func:`origin_allowed` work for HTTP requests and
WebSockets alike.
"""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import TYPE_CHECKING, Literal
from urllib.parse import urlsplit

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError
from sqlalchemy import select
from starlette.concurrency import run_in_threadpool
from starlette.requests import HTTPConnection

from app.db.models import ApiKey, BrowserSession, Clinic, User
from app.db.session import Database, as_utc
from app.services import audit

if TYPE_CHECKING:
    from app.core.config import Settings

_hasher = PasswordHasher()
#: Hash checked when the user does not exist, so that timing does not reveal usernames.
_DUMMY_HASH = _hasher.hash("not-a-password")
API_KEY_PREFIX = "kb_"
ROLES = ("admin", "clinician")
SCOPES = ("read", "read-write")


@dataclass(frozen=True)
class Principal:
    """An authenticated caller. ``user_id`` is None for API keys (clinic software)."""

    user_id: int | None
    clinic_id: int
    role: str
    via: Literal["session", "apikey"]
    scope: Literal["read", "read-write"]
    display_name: str
    must_change_password: bool = False
    """True while the user still has the one-time first-start password."""

    @property
    def actor(self) -> str:
        """How the audit log names this caller."""
        return f"user:{self.display_name}" if self.via == "session" else self.display_name

    @property
    def can_write(self) -> bool:
        return self.scope == "read-write"

    @property
    def is_admin(self) -> bool:
        return self.role == "admin" and self.via == "session"


def hash_password(password: str) -> str:
    return _hasher.hash(password)


def verify_password(password_hash: str | None, password: str) -> bool:
    """Constant-effort check; a missing hash still costs one argon2 verification."""
    try:
        return _hasher.verify(password_hash or _DUMMY_HASH, password) and password_hash is not None
    except (VerifyMismatchError, VerificationError, InvalidHashError):
        return False


def sha256_hex(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def new_session_token() -> str:
    return secrets.token_urlsafe(32)


def new_api_key() -> str:
    """A high-entropy key (256 bits); only its sha256 is stored."""
    return API_KEY_PREFIX + secrets.token_urlsafe(32)


def generate_password() -> str:
    return secrets.token_urlsafe(18)


def _now() -> datetime:
    return datetime.now(UTC)


def _origin_of(value: str) -> str | None:
    parts = urlsplit(value)
    if not parts.scheme or not parts.netloc:
        return None
    return f"{parts.scheme}://{parts.netloc}".lower()


def origin_allowed(conn: HTTPConnection) -> bool:
    """True if the request's Origin (or, lacking it, its Referer) is a configured origin."""
    settings: Settings = conn.app.state.settings
    allowed = {o.lower().rstrip("/") for o in settings.resolved_allowed_origins}
    origin = conn.headers.get("origin")
    if origin is not None:
        return origin.lower().rstrip("/") in allowed
    referer = conn.headers.get("referer")
    return referer is not None and _origin_of(referer) in allowed


def bearer_token(conn: HTTPConnection) -> str | None:
    header = conn.headers.get("authorization", "")
    scheme, _, value = header.partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip()
    key = conn.headers.get("x-api-key")
    return key.strip() if key else None


def principal_for_api_key(db: Database, key: str) -> Principal | None:
    """The clinic-software principal of a live API key, or None. Records key use (throttled)."""
    digest = sha256_hex(key)
    now = _now()
    with db.read() as session:
        row = session.scalars(select(ApiKey).where(ApiKey.key_sha256 == digest)).first()
        if row is None or row.revoked_at is not None:
            return None
        principal = Principal(
            user_id=None,
            clinic_id=row.clinic_id,
            role="clinician",
            via="apikey",
            scope="read-write" if row.scope == "read-write" else "read",
            display_name=f"apikey:{row.id}:{row.name}",
        )
        stale = row.last_used_at is None or now - as_utc(row.last_used_at) > timedelta(seconds=60)
    if stale:
        with db.write() as session:
            live = session.get(ApiKey, row.id)
            if live is not None:
                live.last_used_at = now
                audit.record(
                    session,
                    actor=principal.actor,
                    action="apikey.use",
                    outcome="ok",
                    clinic_id=row.clinic_id,
                )
    return principal


def principal_for_session_token(
    db: Database,
    token: str,
    *,
    idle_timeout_s: float,
    max_age_s: float = float("inf"),
    touch: bool = True,
) -> Principal | None:
    """The user behind a session cookie, or None if unknown, idle too long, older than
    ``max_age_s`` (absolute lifetime since sign-in) or disabled.

    ``touch`` (a request, a dashboard action) restarts the idle timeout, at most once per
    second; a check without it (an open dashboard tab being re-validated) does not, so a tab
    left open does not keep its session alive.
    """
    digest = sha256_hex(token)
    now = _now()
    with db.read() as session:
        row = session.scalars(
            select(BrowserSession).where(BrowserSession.token_sha256 == digest)
        ).first()
        if row is None:
            return None
        user = session.get(User, row.user_id)
        idle = now - as_utc(row.last_seen_at) > timedelta(seconds=idle_timeout_s)
        too_old = now - as_utc(row.created_at) > timedelta(seconds=max_age_s)
        if user is None or user.disabled or idle or too_old:
            expired = True
        else:
            expired = False
            principal = Principal(
                user_id=user.id,
                clinic_id=user.clinic_id,
                role=user.role,
                via="session",
                scope="read-write",
                display_name=user.username,
                must_change_password=user.must_change_password,
            )
        needs_touch = touch and now - as_utc(row.last_seen_at) > timedelta(seconds=1)
        session_id = row.id
    if expired:
        with db.write() as session:
            stale = session.get(BrowserSession, session_id)
            if stale is not None:
                session.delete(stale)
        return None
    if needs_touch:
        with db.write() as session:
            live = session.get(BrowserSession, session_id)
            if live is not None:
                live.last_seen_at = now
    return principal


def resolve_principal(
    db: Database, settings: Settings, conn: HTTPConnection, *, touch: bool = True
) -> Principal | None:
    key = bearer_token(conn)
    if key is not None:
        return principal_for_api_key(db, key)
    token = conn.cookies.get(settings.session_cookie_name)
    if token:
        return principal_for_session_token(
            db,
            token,
            idle_timeout_s=settings.session_idle_timeout_s,
            max_age_s=settings.session_max_age_s,
            touch=touch,
        )
    return None


async def principal_from_connection(
    conn: HTTPConnection, *, touch: bool = True
) -> Principal | None:
    """The caller of a Request or WebSocket (API key first, then session cookie), or None.

    Called again on a WebSocket (its handshake's cookie), it re-checks the caller against the
    store: the dashboard does so on every action and twice a second (``touch=False``)."""
    db: Database = conn.app.state.db
    settings: Settings = conn.app.state.settings
    return await run_in_threadpool(resolve_principal, db, settings, conn, touch=touch)


def clinic_name(db: Database, clinic_id: int) -> str:
    with db.read() as session:
        clinic = session.get(Clinic, clinic_id)
        return clinic.name if clinic is not None else ""
