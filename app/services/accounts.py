"""Clinics, clinician accounts, login/lockout, browser sessions and API keys."""

from __future__ import annotations

import re
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

from sqlalchemy import func, select

from app.db.models import ApiKey, BrowserSession, Clinic, User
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
    """``token`` is set on success; ``locked`` tells a lockout from a wrong password."""

    token: str | None
    principal: Principal | None
    locked: bool = False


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
    db: Database, *, username: str, password: str, role: str, clinic_id: int, actor: str = "cli"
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


def login(
    db: Database, username: str, password: str, *, max_failures: int, lockout_s: float
) -> LoginResult:
    """Check a password, count failures, lock the account after ``max_failures`` in a row."""
    now = _now()
    with db.write() as session:
        user = session.scalars(select(User).where(User.username == username)).first()
        if user is not None and user.locked_until is not None and as_utc(user.locked_until) > now:
            audit.record(
                session,
                actor=f"user:{username}"[:120],
                action="auth.login",
                outcome="locked",
                clinic_id=user.clinic_id,
            )
            return LoginResult(None, None, locked=True)
        ok = verify_password(user.password_hash if user else None, password)
        if user is None or user.disabled or not ok:
            if user is not None:
                user.failed_logins += 1
                if user.failed_logins >= max_failures:
                    user.locked_until = now + timedelta(seconds=lockout_s)
                    user.failed_logins = 0
            audit.record(
                session,
                actor=f"user:{username}"[:120],
                action="auth.login",
                outcome="failed",
                clinic_id=user.clinic_id if user else None,
                detail="disabled" if user is not None and user.disabled and ok else "",
            )
            return LoginResult(None, None)
        user.failed_logins = 0
        user.locked_until = None
        token = new_session_token()
        session.add(BrowserSession(token_sha256=sha256_hex(token), user_id=user.id))
        audit.record(
            session,
            actor=f"user:{user.username}",
            action="auth.login",
            outcome="ok",
            clinic_id=user.clinic_id,
        )
        principal = Principal(
            user_id=user.id,
            clinic_id=user.clinic_id,
            role=user.role,
            via="session",
            scope="read-write",
            display_name=user.username,
        )
        return LoginResult(token, principal)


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
        )
    except AccountError:  # a concurrent first start won the race
        return None
    return password
