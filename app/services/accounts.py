"""Clinics, clinician accounts, login/lockout, browser sessions and API keys."""

from __future__ import annotations

import re
import threading
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.db.models import ApiKey, BrowserSession, Clinic, LoginFailure, User
from app.db.session import Database, as_utc
from app.security import (
    ROLES,
    SCOPES,
    Principal,
    generate_password,
    hash_password,
    new_api_key,
    new_session_token,
    sha256_hex,
    verify_password,
)
from app.services import audit

USERNAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.@-]{1,63}$")
MIN_PASSWORD_LENGTH = 12


class AccountError(ValueError):
    """A refused account operation (unknown clinic, duplicate name, weak password ...)."""


@dataclass(frozen=True)
class LoginResult:
    """``token`` is set on success; ``locked`` tells a lockout (429, ``retry_after_s``) from a
    wrong password."""

    token: str | None
    principal: Principal | None
    locked: bool = False
    retry_after_s: float = 0.0


def _now() -> datetime:
    return datetime.now(UTC)


def get_or_create_clinic(db: Database, name: str) -> int:
    name = name.strip()
    if not 1 <= len(name) <= 100:
        raise AccountError("clinic name must have 1-100 characters")
    with db.write() as session:
        clinic = session.scalars(select(Clinic).where(Clinic.name == name)).first()
        if clinic is None:
            clinic = Clinic(name=name)
            session.add(clinic)
            session.flush()
        return clinic.id


def clinic_id_by_name(db: Database, name: str) -> int:
    with db.read() as session:
        clinic = session.scalars(select(Clinic).where(Clinic.name == name)).first()
        if clinic is None:
            raise AccountError(f"no clinic named {name!r}")
        return clinic.id


def list_clinics(db: Database) -> list[tuple[int, str]]:
    with db.read() as session:
        return [(c.id, c.name) for c in session.scalars(select(Clinic).order_by(Clinic.id))]


def user_count(db: Database) -> int:
    with db.read() as session:
        return int(session.scalar(select(func.count()).select_from(User)) or 0)


def create_user(
    db: Database,
    *,
    username: str,
    password: str,
    role: str,
    clinic_id: int,
    actor: str = "cli",
    must_change_password: bool = False,
) -> int:
    if not USERNAME_PATTERN.match(username):
        raise AccountError("username: 2-64 characters, letters, digits and _ . @ -")
    if role not in ROLES:
        raise AccountError(f"role must be one of {ROLES}")
    if len(password) < MIN_PASSWORD_LENGTH:
        raise AccountError(f"password needs at least {MIN_PASSWORD_LENGTH} characters")
    with db.write() as session:
        if session.get(Clinic, clinic_id) is None:
            raise AccountError(f"no clinic with id {clinic_id}")
        if session.scalars(select(User).where(User.username == username)).first() is not None:
            raise AccountError(f"user {username!r} exists")
        user = User(
            username=username,
            password_hash=hash_password(password),
            role=role,
            clinic_id=clinic_id,
            must_change_password=must_change_password,
        )
        session.add(user)
        session.flush()
        audit.record(
            session,
            actor=actor,
            action="user.create",
            outcome="ok",
            clinic_id=clinic_id,
            target=f"user:{username}",
            detail=f"role={role}",
        )
        return user.id


def list_users(db: Database) -> list[dict[str, object]]:
    with db.read() as session:
        rows = session.execute(
            select(User, Clinic.name).join(Clinic, Clinic.id == User.clinic_id).order_by(User.id)
        ).all()
        return [
            {
                "id": u.id,
                "username": u.username,
                "role": u.role,
                "clinic": clinic,
                "disabled": u.disabled,
            }
            for u, clinic in rows
        ]


def _user(session: object, username: str) -> User:
    from sqlalchemy.orm import Session

    assert isinstance(session, Session)
    user = session.scalars(select(User).where(User.username == username)).first()
    if user is None:
        raise AccountError(f"no user {username!r}")
    return user


def set_password(db: Database, username: str, password: str, *, actor: str = "cli") -> None:
    if len(password) < MIN_PASSWORD_LENGTH:
        raise AccountError(f"password needs at least {MIN_PASSWORD_LENGTH} characters")
    with db.write() as session:
        user = _user(session, username)
        user.password_hash = hash_password(password)
        user.must_change_password = False
        user.failed_logins = 0
        user.locked_until = None
        # A new password ends every open session of that user.
        for row in session.scalars(select(BrowserSession).where(BrowserSession.user_id == user.id)):
            session.delete(row)
        audit.record(
            session,
            actor=actor,
            action="user.set_password",
            outcome="ok",
            clinic_id=user.clinic_id,
            target=f"user:{username}",
        )


def set_disabled(db: Database, username: str, disabled: bool, *, actor: str = "cli") -> None:
    with db.write() as session:
        user = _user(session, username)
        user.disabled = disabled
        if disabled:
            for row in session.scalars(
                select(BrowserSession).where(BrowserSession.user_id == user.id)
            ):
                session.delete(row)
        audit.record(
            session,
            actor=actor,
            action="user.disable" if disabled else "user.enable",
            outcome="ok",
            clinic_id=user.clinic_id,
            target=f"user:{username}",
        )


def set_clinic(db: Database, username: str, clinic_id: int, *, actor: str = "cli") -> None:
    with db.write() as session:
        if session.get(Clinic, clinic_id) is None:
            raise AccountError(f"no clinic with id {clinic_id}")
        user = _user(session, username)
        user.clinic_id = clinic_id
        for row in session.scalars(select(BrowserSession).where(BrowserSession.user_id == user.id)):
            session.delete(row)
        audit.record(
            session,
            actor=actor,
            action="user.set_clinic",
            outcome="ok",
            clinic_id=clinic_id,
            target=f"user:{username}",
        )


#: Password checks running at once (argon2 costs ~50-300 ms of a core each): more logins
#: wait for a slot, so a login flood cannot take every core from the API and the dashboard.
HASH_SLOTS = threading.BoundedSemaphore(2)


def _failure_window(now: datetime, lockout_s: float) -> datetime:
    """Start of the counting window of unknown-name and locked failures (lockout-sized)."""
    width = max(60.0, lockout_s)
    return datetime.fromtimestamp(now.timestamp() // width * width, UTC)


def _count_failure(
    session: Session, *, username: str, address: str, reason: str, window: datetime
) -> None:
    """One more failure in the (name, address, reason, window) counter: an upsert, no new row
    per attempt (so the table grows with distinct names and addresses, not with attempts)."""
    values = {
        "username": username[:64],
        "address": address[:64],
        "reason": reason,
        "window_start": window,
        "count": 1,
        "last_at": _now(),
    }
    keys = ["username", "address", "reason", "window_start"]
    dialect = session.get_bind().dialect.name
    if dialect == "postgresql":
        from sqlalchemy.dialects.postgresql import insert as pg_insert

        pg = pg_insert(LoginFailure).values(**values)
        session.execute(
            pg.on_conflict_do_update(
                index_elements=keys,
                set_={"count": LoginFailure.count + 1, "last_at": pg.excluded.last_at},
            )
        )
    else:
        from sqlalchemy.dialects.sqlite import insert as sqlite_insert

        lite = sqlite_insert(LoginFailure).values(**values)
        session.execute(
            lite.on_conflict_do_update(
                index_elements=keys,
                set_={"count": LoginFailure.count + 1, "last_at": lite.excluded.last_at},
            )
        )


def _unknown_name_failures(
    session: Session, username: str, window: datetime, lockout_s: float
) -> int:
    """Failures of an unknown name in this counting window and the one before it: a run of
    failures that crosses a window boundary still locks the name (counting this window alone
    let the attempt after the boundary through, and up to twice ``max_failures`` attempts)."""
    previous = window - timedelta(seconds=max(60.0, lockout_s))
    total = session.scalar(
        select(func.coalesce(func.sum(LoginFailure.count), 0)).where(
            LoginFailure.username == username[:64],
            LoginFailure.reason == "unknown",
            LoginFailure.window_start >= previous,
        )
    )
    return int(total or 0)


def login(
    db: Database,
    username: str,
    password: str,
    *,
    max_failures: int,
    lockout_s: float,
    address: str = "",
) -> LoginResult:
    """Check a password, count failures, lock a name after ``max_failures`` in a row.

    The same work whatever the outcome, so timing tells nothing: one short read, one argon2
    verification outside any transaction (a dummy hash for unknown names and locked accounts),
    one short write. Unknown names lock like real ones (after ``max_failures`` in a window),
    so a 429 does not reveal that an account exists either. Failures of unknown names and of
    locked accounts are counted in ``login_failures`` (per name, address and window, visible
    with ``kneebrace audit failed-logins``), not written to the audit log one row each.
    """
    now = _now()
    window = _failure_window(now, lockout_s)
    with db.read() as session:
        user = session.scalars(select(User).where(User.username == username)).first()
        unknown_failures = (
            0 if user is not None else _unknown_name_failures(session, username, window, lockout_s)
        )
    locked = (
        user.locked_until is not None and as_utc(user.locked_until) > now
        if user is not None
        else unknown_failures >= max_failures
    )
    retry_after = (
        (as_utc(user.locked_until) - now).total_seconds()
        if user is not None and locked and user.locked_until is not None
        else (window + timedelta(seconds=max(60.0, lockout_s)) - now).total_seconds()
    )
    with HASH_SLOTS:
        ok = verify_password(None if user is None or locked else user.password_hash, password)
    with db.write() as session:
        live = None if user is None else session.get(User, user.id)
        if live is None or locked:
            _count_failure(
                session,
                username=username,
                address=address,
                reason="locked" if locked else "unknown",
                window=window,
            )
            return LoginResult(None, None, locked=locked, retry_after_s=max(1.0, retry_after))
        assert user is not None
        ok = ok and live.password_hash == user.password_hash  # not changed meanwhile
        if live.disabled or not ok:
            live.failed_logins += 1
            lock = live.failed_logins >= max_failures
            if lock:
                live.locked_until = now + timedelta(seconds=lockout_s)
                live.failed_logins = 0
            audit.record(
                session,
                actor=f"user:{username}"[:120],
                action="auth.login",
                outcome="failed",
                clinic_id=live.clinic_id,
                detail="disabled" if live.disabled and ok else "",
            )
            return LoginResult(None, None)
        live.failed_logins = 0
        live.locked_until = None
        token = new_session_token()
        session.add(BrowserSession(token_sha256=sha256_hex(token), user_id=live.id))
        audit.record(
            session,
            actor=f"user:{live.username}",
            action="auth.login",
            outcome="ok",
            clinic_id=live.clinic_id,
        )
        principal = Principal(
            user_id=live.id,
            clinic_id=live.clinic_id,
            role=live.role,
            via="session",
            scope="read-write",
            display_name=live.username,
            must_change_password=live.must_change_password,
        )
        return LoginResult(token, principal)


def failed_logins(db: Database, *, since: datetime | None = None) -> list[dict[str, object]]:
    """The aggregated failures (newest window first): name, address, reason, window, count."""
    with db.read() as session:
        stmt = select(LoginFailure).order_by(
            LoginFailure.window_start.desc(), LoginFailure.count.desc()
        )
        if since is not None:
            stmt = stmt.where(LoginFailure.window_start >= since)
        return [
            {
                "window_start": as_utc(f.window_start).isoformat(),
                "username": f.username,
                "address": f.address,
                "reason": f.reason,
                "count": f.count,
                "last_at": as_utc(f.last_at).isoformat(),
            }
            for f in session.scalars(stmt)
        ]


def logout(db: Database, token: str, principal: Principal) -> None:
    with db.write() as session:
        row = session.scalars(
            select(BrowserSession).where(BrowserSession.token_sha256 == sha256_hex(token))
        ).first()
        if row is not None:
            session.delete(row)
        audit.record(
            session,
            actor=principal.actor,
            action="auth.logout",
            outcome="ok",
            clinic_id=principal.clinic_id,
        )


def create_api_key(
    db: Database, *, clinic_id: int, name: str, scope: str, actor: str = "cli"
) -> tuple[int, str]:
    """Create a key; returns (id, key). The key is shown once and only its sha256 is kept."""
    if scope not in SCOPES:
        raise AccountError(f"scope must be one of {SCOPES}")
    if not 1 <= len(name) <= 100:
        raise AccountError("key name must have 1-100 characters")
    key = new_api_key()
    with db.write() as session:
        if session.get(Clinic, clinic_id) is None:
            raise AccountError(f"no clinic with id {clinic_id}")
        row = ApiKey(
            clinic_id=clinic_id,
            name=name,
            prefix=key[:10],
            key_sha256=sha256_hex(key),
            scope=scope,
        )
        session.add(row)
        session.flush()
        audit.record(
            session,
            actor=actor,
            action="apikey.create",
            outcome="ok",
            clinic_id=clinic_id,
            target=f"apikey:{row.id}",
            detail=f"scope={scope}",
        )
        return row.id, key


def list_api_keys(db: Database) -> list[dict[str, object]]:
    with db.read() as session:
        rows = session.execute(
            select(ApiKey, Clinic.name)
            .join(Clinic, Clinic.id == ApiKey.clinic_id)
            .order_by(ApiKey.id)
        ).all()
        return [
            {
                "id": k.id,
                "name": k.name,
                "prefix": k.prefix,
                "clinic": clinic,
                "scope": k.scope,
                "revoked": k.revoked_at is not None,
                "last_used_at": k.last_used_at.isoformat() if k.last_used_at else None,
            }
            for k, clinic in rows
        ]


def revoke_api_key(db: Database, key_id: int, *, actor: str = "cli") -> None:
    with db.write() as session:
        row = session.get(ApiKey, key_id)
        if row is None:
            raise AccountError(f"no API key with id {key_id}")
        if row.revoked_at is None:
            row.revoked_at = _now()
        audit.record(
            session,
            actor=actor,
            action="apikey.revoke",
            outcome="ok",
            clinic_id=row.clinic_id,
            target=f"apikey:{key_id}",
        )


def bootstrap_admin(db: Database, *, clinic_name: str = "Demo clinic") -> str | None:
    """On an empty user table create ``admin`` with a random one-time password; return it.

    Returns None when users already exist. The password is never stored in plain text.
    """
    if user_count(db) > 0:
        return None
    clinic_id = get_or_create_clinic(db, clinic_name)
    password = generate_password()
    try:
        create_user(
            db,
            username="admin",
            password=password,
            role="admin",
            clinic_id=clinic_id,
            actor="first-start",
            must_change_password=True,
        )
    except AccountError:  # a concurrent first start won the race
        return None
    return password
