from __future__ import annotations

import math

from fastapi import APIRouter, HTTPException, Request, Response
from fastapi.responses import RedirectResponse
from starlette.concurrency import run_in_threadpool

from app.api.deps import CurrentPrincipal, DatabaseDep, SettingsDep
from app.core.config import Settings
from app.db.session import Database
from app.schemas import LoginIn, MeOut, PasswordChangeIn
from app.security import Principal, clinic_name, origin_allowed
from app.services import accounts

router = APIRouter(prefix="/auth", tags=["auth"])


def _set_session_cookie(response: Response, settings: Settings, token: str) -> None:
    """The browser session cookie: HttpOnly, SameSite=Strict, Secure where configured."""
    response.set_cookie(
        settings.session_cookie_name,
        token,
        httponly=True,
        samesite="strict",
        secure=settings.cookie_secure,
        path="/",
    )


async def _checked_login(
    request: Request, db: Database, settings: Settings, username: str, password: str
) -> accounts.LoginResult:
    """One password check with the per-address limit first (429 with ``Retry-After``): sign-in
    and the password change share it, so neither is a way around the other's limit."""
    address = request.client.host if request.client is not None else ""
    wait_s = request.app.state.login_limiter.hit(address)
    if wait_s is not None:
        raise HTTPException(
            status_code=429,
            detail="too many login attempts from your address; try again later",
            headers={"Retry-After": str(max(1, math.ceil(wait_s)))},
        )
    return await run_in_threadpool(
        accounts.login,
        db,
        username,
        password,
        max_failures=settings.login_max_failures,
        lockout_s=settings.login_lockout_s,
        address=address,
    )


def _me(db: DatabaseDep, principal: Principal) -> dict[str, object]:
    return {
        "user_id": principal.user_id,
        "clinic_id": principal.clinic_id,
        "clinic": clinic_name(db, principal.clinic_id),
        "role": principal.role,
        "via": principal.via,
        "scope": principal.scope,
        "display_name": principal.display_name,
        "must_change_password": principal.must_change_password,
    }


@router.post("/login", response_model=MeOut)
async def login(
    body: LoginIn, request: Request, response: Response, db: DatabaseDep, settings: SettingsDep
) -> dict[str, object]:
    """Password login; sets an HttpOnly, SameSite=Strict session cookie.

    At most ``KNEEBRACE_LOGIN_RATE_PER_MINUTE`` attempts per client address (429 with
    ``Retry-After`` beyond); a name with too many failures in a row is locked (429 too)."""
    if (request.headers.get("origin") or request.headers.get("referer")) and not origin_allowed(
        request
    ):
        raise HTTPException(status_code=403, detail="request origin not allowed")
    result = await _checked_login(request, db, settings, body.username, body.password)
    if result.locked:
        raise HTTPException(
            status_code=429,
            detail="too many failed logins; try again later",
            headers={"Retry-After": str(max(1, math.ceil(result.retry_after_s)))},
        )
    if result.token is None or result.principal is None:
        raise HTTPException(status_code=401, detail="wrong username or password")
    _set_session_cookie(response, settings, result.token)
    return _me(db, result.principal)


@router.post("/password", response_model=MeOut)
async def change_password(
    body: PasswordChangeIn,
    request: Request,
    response: Response,
    principal: CurrentPrincipal,
    db: DatabaseDep,
    settings: SettingsDep,
) -> dict[str, object]:
    """Change your own password (required at the first sign-in with the one-time password).

    The current password is checked like a login (failures count towards the lockout); the new
    one needs at least 12 characters and must differ. Every other session of yours ends; this
    browser gets a new session cookie."""
    if principal.via != "session":
        raise HTTPException(status_code=403, detail="API keys have no password")
    if body.new_password == body.current_password:
        raise HTTPException(status_code=422, detail="the new password must differ")
    if len(body.new_password) < accounts.MIN_PASSWORD_LENGTH:
        raise HTTPException(
            status_code=422,
            detail=f"the new password needs at least {accounts.MIN_PASSWORD_LENGTH} characters",
        )
    check = await _checked_login(
        request, db, settings, principal.display_name, body.current_password
    )
    if check.token is None:
        raise HTTPException(status_code=401, detail="the current password is wrong")
    await run_in_threadpool(
        accounts.set_password,
        db,
        principal.display_name,
        body.new_password,
        actor=principal.actor,
    )
    result = await run_in_threadpool(
        accounts.login,
        db,
        principal.display_name,
        body.new_password,
        max_failures=settings.login_max_failures,
        lockout_s=settings.login_lockout_s,
        address=request.client.host if request.client is not None else "",
    )
    if result.token is None or result.principal is None:
        raise HTTPException(status_code=401, detail="sign in again with the new password")
    _set_session_cookie(response, settings, result.token)
    return _me(db, result.principal)


@router.post("/logout", status_code=204)
async def logout(
    request: Request, principal: CurrentPrincipal, db: DatabaseDep, settings: SettingsDep
) -> Response:
    token = request.cookies.get(settings.session_cookie_name)
    if token:
        await run_in_threadpool(accounts.logout, db, token, principal)
    response = Response(status_code=204)
    response.delete_cookie(settings.session_cookie_name, path="/")
    return response


@router.post("/sign-out", include_in_schema=False)
async def sign_out_form(
    request: Request, principal: CurrentPrincipal, db: DatabaseDep, settings: SettingsDep
) -> Response:
    """The dashboard's sign-out form: ends the browser session (every open tab of it closes)
    and goes back to the sign-in page. A cross-site form carries no session cookie
    (SameSite=Strict) and fails the Origin check (``current_principal``)."""
    token = request.cookies.get(settings.session_cookie_name)
    if token:
        await run_in_threadpool(accounts.logout, db, token, principal)
    response = RedirectResponse("/viser/?signed-out", status_code=303)
    response.delete_cookie(settings.session_cookie_name, path="/")
    return response


@router.get("/me", response_model=MeOut)
def me(principal: CurrentPrincipal, db: DatabaseDep) -> dict[str, object]:
    return _me(db, principal)
