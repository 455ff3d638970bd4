"""The dashboard's registry: viser server, proxy tickets, one session per browser tab.

How a tab is tied to a clinician: the reverse proxy (``app.dashboard.proxy``) authenticates the
browser's websocket, then opens its own upstream websocket to viser carrying a one-time ticket
header. The ticket names the principal. When viser reports the new connection, the manager reads
the ticket from that connection's handshake, so viser client id -> principal is known before the
tab gets any scene or GUI; an upstream connection without a valid ticket (anyone on the loopback
interface who is not the proxy) is closed at once.

Revocation reaches open tabs: the proxy hands the manager, with the principal, a ``recheck``
coroutine that resolves the tab's credential (its handshake's cookie or key) against the store
again. The manager re-checks before a save or a patient switch, the proxy before forwarding any
other action (:meth:`TabGrant.allowed`), and a watcher thread re-checks every tab every
:data:`REVALIDATE_PERIOD_S` without extending the session's idle timer. A tab whose principal
is gone or changed (logout, disabled, new password, moved to another clinic, idle or absolute
session expiry, a revoked key) is closed with websocket code :data:`REVOKED_CLOSE_CODE`.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import logging
import secrets
import threading
import time
from collections.abc import Awaitable, Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Protocol

import viser

from app.dashboard.loop import LoopScheduler, SessionLoop
from app.dashboard.session import DashboardSession, PatientContext, SessionRefused
from app.dashboard.suggest import SuggestionStore, TabTuning, TuningSource
from app.dashboard.view import DashboardView, show_refusal
from app.schemas import ProfileData
from app.services import datasets as ds
from app.services.errors import Forbidden

log = logging.getLogger("kneebrace.dashboard")

TICKET_HEADER = "X-Kneebrace-Ticket"
TICKET_TTL_S = 30.0
#: Every open tab's principal is re-checked against the store this often (s).
REVALIDATE_PERIOD_S = 0.5
#: A re-check that has not answered after this long counts as a refusal (fail closed).
RECHECK_TIMEOUT_S = 5.0
#: Websocket close code of a tab whose principal was revoked (4000-4999: application codes).
REVOKED_CLOSE_CODE = 4401

#: Resolves a tab's credential against the store again (``touch``: counts as activity).
Recheck = Callable[[bool], Awaitable[Any]]


class PrincipalLike(Protocol):
    """What the dashboard needs of ``app.security.Principal``."""

    @property
    def clinic_id(self) -> int: ...

    @property
    def display_name(self) -> str: ...


class PatientSource(SuggestionStore, Protocol):
    """What the dashboard needs of ``app.services.profiles.ProfileService``."""

    def list_patients(self, principal: Any) -> list[dict[str, Any]]: ...

    def get_profile(self, principal: Any, patient_code: str) -> dict[str, Any]: ...

    def stored_files(self, principal: Any, shas: list[str]) -> ds.StoredFiles: ...

    def store_file(
        self,
        principal: Any,
        patient_code: str,
        *,
        kind: str,
        content: bytes,
        file_name: str,
        check: Callable[[bytes, str], object],
    ) -> tuple[str, datetime]: ...

    def save_if_changed(
        self,
        principal: Any,
        patient_code: str,
        profile: ProfileData,
        if_match: str | None,
        *,
        comment: str,
    ) -> tuple[dict[str, Any], list[dict[str, Any]]]: ...


def principal_key(principal: PrincipalLike) -> str:
    """Who owns a tab: clinic and user id (display name for a principal without a user id,
    e.g. an API key), so two users of one clinic never share sessions."""
    user = getattr(principal, "user_id", None)
    who = f"user:{user}" if user is not None else f"name:{principal.display_name}"
    return f"{principal.clinic_id}:{who}"


@dataclass
class TabGrant:
    """One browser tab's right to the dashboard: who it is and how to check that it still is.

    Made by :meth:`DashboardManager.grant` on the proxy's event loop; ``recheck`` runs there."""

    principal: Any
    recheck: Recheck
    loop: asyncio.AbstractEventLoop
    ticket: str = field(default_factory=lambda: secrets.token_urlsafe(32))
    expires: float = field(default_factory=lambda: time.monotonic() + TICKET_TTL_S)
    client_id: int | None = None
    revoked: bool = False

    async def allowed(self, *, touch: bool = True) -> bool:
        """Re-check on the proxy's loop (an action): False if the principal was revoked."""
        if self.revoked:
            return False
        try:
            current = await asyncio.wait_for(self.recheck(touch), RECHECK_TIMEOUT_S)
        except Exception:  # the store cannot answer: fail closed
            log.exception("dashboard principal re-check failed")
            current = None
        if current != self.principal:
            self.revoked = True
        return not self.revoked

    def allowed_from_thread(self, *, touch: bool = True) -> bool:
        """The same from another thread (viser's callbacks, the watcher); never call it on
        ``loop``'s own thread."""
        if self.revoked:
            return False
        future: Future[bool] = asyncio.run_coroutine_threadsafe(
            self.allowed(touch=touch), self.loop
        )
        try:
            return future.result(RECHECK_TIMEOUT_S + 1.0)
        except Exception:
            future.cancel()
            self.revoked = True
            return False


@dataclass
class _Entry:
    session: DashboardSession | None
    principal: Any
    grant: TabGrant | None = None
    view: DashboardView | None = None
    loop: SessionLoop | None = None
    etag: str | None = None
    #: Patient codes offered in this tab's dropdown (the principal's clinic's).
    view_patients: tuple[str, ...] = ()


class _TabStore:
    """A tab's :class:`~app.dashboard.session.SessionStore`: the profile service, bound to the
    tab's clinician and patient; the principal is re-checked against the store before each
    call (``allowed``) and the service checks the clinician's rights in it."""

    def __init__(
        self, source: PatientSource, entry: _Entry, code: str, allowed: Callable[[], bool]
    ) -> None:
        self.source, self.entry, self.code, self.allowed = source, entry, code, allowed

    def store_upload(
        self, kind: str, content: bytes, file_name: str, check: Callable[[bytes, str], object]
    ) -> tuple[str, datetime]:
        if not self.allowed():
            raise Forbidden("you are signed out (this tab closes)")
        return self.source.store_file(
            self.entry.principal,
            self.code,
            kind=kind,
            content=content,
            file_name=file_name,
            check=check,
        )

    def save(self, profile: ProfileData) -> list[dict[str, Any]]:
        out, changes = self.source.save_if_changed(
            self.entry.principal,
            self.code,
            profile,
            self.entry.etag,
            comment="saved from the dashboard",
        )
        self.entry.etag = str(out["etag"])
        return changes


class DashboardManager:
    """Owns the viser server and every live session."""

    def __init__(
        self,
        *,
        patients: Callable[[], PatientSource | None] = lambda: None,
        tuning: Callable[[], TuningSource | None] = lambda: None,
        push_rate_hz: float = 30.0,
        viser_port: int = 0,
    ) -> None:
        self._patients = patients
        self._tuning = tuning
        self.push_rate_hz = push_rate_hz
        self._lock = threading.Lock()
        self._tickets: dict[str, TabGrant] = {}
        self._grants: dict[int, TabGrant] = {}
        self._entries: dict[int, _Entry] = {}
        #: One thread steps every tab round-robin (``app.dashboard.loop``).
        self.scheduler = LoopScheduler(push_rate_hz=push_rate_hz)
        # viser prints a banner with its internal port, which no browser can use (only the
        # proxy reaches it): keep it off the terminal; `kneebrace serve` prints /viser/.
        with contextlib.redirect_stdout(io.StringIO()):
            self.server = viser.ViserServer(host="127.0.0.1", port=viser_port, verbose=False)
        host, port = self.server.get_host(), self.server.get_port()
        if host != "127.0.0.1" or port <= 0 or (viser_port and port != viser_port):
            self.server.stop()
            raise RuntimeError(f"viser could not bind 127.0.0.1:{viser_port} (got {host}:{port})")
        self.port = port
        _disable_share(self.server)
        self.server._websock_server.on_client_connect(self._check_ticket)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self._stop = threading.Event()
        self._watcher = threading.Thread(
            target=self._watch, name="kneebrace-tab-watch", daemon=True
        )
        self._watcher.start()

    # ------------------------------------------------------------------ tickets
    def grant(self, principal: Any, recheck: Recheck) -> TabGrant:
        """A tab's grant with a one-time ticket the proxy sends upstream (call it on the
        proxy's event loop: ``recheck`` runs there)."""
        grant = TabGrant(principal, recheck, asyncio.get_running_loop())
        now = time.monotonic()
        with self._lock:
            self._tickets = {k: g for k, g in self._tickets.items() if g.expires > now}
            self._tickets[grant.ticket] = grant
        return grant

    def _redeem(self, ticket: str | None) -> TabGrant | None:
        if not ticket:
            return None
        with self._lock:
            grant = self._tickets.pop(ticket, None)
        return grant if grant is not None and grant.expires > time.monotonic() else None

    async def _check_ticket(self, conn: Any) -> None:
        live = self.server._websock_server._live_connections.get(conn.client_id)
        headers = live.request.headers if live is not None and live.request is not None else {}
        grant = self._redeem(headers.get(TICKET_HEADER))
        if grant is None:
            log.warning("viser connection %s without a valid proxy ticket: closed", conn.client_id)
            if live is not None:
                await live.close(1008, "not via the kneebrace proxy")
            return
        grant.client_id = conn.client_id
        with self._lock:
            self._grants[conn.client_id] = grant

    # --------------------------------------------------------------- revocation
    def _principal_now(self, client_id: int) -> Any | None:
        """The tab's principal if the store still vouches for it (an action: counts as
        activity), else None and the tab is being closed. Call from viser's threads."""
        with self._lock:
            grant = self._grants.get(client_id)
        if grant is None or not grant.allowed_from_thread(touch=True):
            self.close_tab(client_id, "signed out")
            return None
        return grant.principal

    def close_tab(self, client_id: int, reason: str) -> None:
        """Stop the tab's loop and close its viser connection with REVOKED_CLOSE_CODE (the
        proxy passes the code on to the browser). Safe from any thread."""
        with self._lock:
            grant = self._grants.get(client_id)
            entry = self._entries.pop(client_id, None)
        if grant is not None:
            grant.revoked = True
        if entry is not None and entry.loop is not None:
            entry.loop.stop()
        live = self.server._websock_server._live_connections.get(client_id)
        if live is not None:
            asyncio.run_coroutine_threadsafe(
                live.close(REVOKED_CLOSE_CODE, reason), self.server._event_loop
            )

    def _watch(self) -> None:
        """Re-check every open tab's principal every REVALIDATE_PERIOD_S; close revoked ones."""
        while not self._stop.wait(REVALIDATE_PERIOD_S):
            with self._lock:
                grants = list(self._grants.items())
            pending = {
                cid: asyncio.run_coroutine_threadsafe(g.allowed(touch=False), g.loop)
                for cid, g in grants
                if not g.loop.is_closed()
            }
            for cid, future in pending.items():
                try:
                    still = future.result(RECHECK_TIMEOUT_S + 1.0)
                    if not still:
                        log.info("dashboard tab %s: principal revoked, closing", cid)
                except Exception:  # no answer: the proxy's event loop stands still (fail closed)
                    future.cancel()
                    log.warning("dashboard tab %s: principal re-check unanswered, closing", cid)
                    still = False
                if not still:
                    self.close_tab(cid, "signed out")

    # ----------------------------------------------------------------- sessions
    def _patient_for(
        self, principal: Any, code: str | None = None
    ) -> tuple[PatientContext, str | None, list[str]]:
        """The patient a tab of ``principal`` runs: ``code`` if it is one of the clinic's
        patients, else the first; the built-in demo when there is no store or no patient."""
        source = self._patients()
        if source is None:
            return PatientContext(), None, ["DEMO"]
        codes = [p["code"] for p in source.list_patients(principal)]
        if not codes:
            return PatientContext(), None, ["DEMO"]
        chosen = str(code if code in codes else codes[0])
        stored = source.get_profile(principal, chosen)
        profile = ProfileData.model_validate(stored["profile"])
        files = source.stored_files(principal, list(ds.referenced_files(profile)))
        context = PatientContext(patient_code=chosen, profile=profile, files=files, stored=True)
        return context, stored.get("etag"), codes

    def _on_connect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            grant = self._grants.get(client.client_id)
        if grant is None or grant.revoked:
            return  # refused in _check_ticket (or already revoked); nothing is drawn for it
        self._start(client, grant.principal, None)

    def _start(self, client: viser.ClientHandle, principal: Any, code: str | None) -> None:
        context, etag, codes = self._patient_for(principal, code)
        with self._lock:
            grant = self._grants.get(client.client_id)
        entry = _Entry(
            session=None, principal=principal, grant=grant, etag=etag, view_patients=tuple(codes)
        )
        source = self._patients()
        store = (
            _TabStore(source, entry, context.patient_code, lambda: self._still_allowed(entry))
            if source is not None and context.stored
            else None
        )
        with self._lock:
            old = self._entries.get(client.client_id)
        if old is not None and old.loop is not None:
            old.loop.stop()  # before the reset: the old view must not draw on removed handles
        client.scene.reset()
        client.gui.reset()
        try:
            session = DashboardSession(context, owner=principal_key(principal), store=store)
        except SessionRefused as refused:
            log.warning("dashboard: %s", refused)
            show_refusal(
                client, refused, codes, context.patient_code, lambda c: self._switch(client, c)
            )
            with self._lock:
                self._entries[client.client_id] = entry
            return
        entry.session = session
        tuning = self._tuning()
        tab_tuning = (
            TabTuning(
                source, tuning, entry, context.patient_code, lambda: self._still_allowed(entry)
            )
            if store is not None and tuning is not None and source is not None
            else None
        )
        entry.view = DashboardView(
            client,
            session,
            on_save=lambda s: self._save(entry),
            patients=codes,
            on_patient=lambda c: self._switch(client, c),
            signed_in_as=getattr(principal, "display_name", None),
            tuning=tab_tuning,
        )
        view = entry.view
        entry.loop = SessionLoop(
            session, view.render, push_rate_hz=self.push_rate_hz, scheduler=self.scheduler
        )
        with self._lock:
            self._entries[client.client_id] = entry
        entry.loop.start()

    def _switch(self, client: viser.ClientHandle, code: str) -> None:
        with self._lock:
            entry = self._entries.get(client.client_id)
        if entry is None or (entry.session is not None and entry.session.patient_code == code):
            return
        if code not in entry.view_patients:
            return  # not a patient of this tab's list (the browser is not trusted)
        principal = self._principal_now(client.client_id)
        if principal is None:
            return  # revoked: the tab is being closed
        self._start(client, principal, code)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            entry = self._entries.pop(client.client_id, None)
            self._grants.pop(client.client_id, None)
        if entry is not None and entry.loop is not None:
            entry.loop.stop()

    def _save(self, entry: _Entry) -> str:
        """Save to profile, after re-checking the tab's principal against the store."""
        if not self._still_allowed(entry):
            return "Not saved: you are signed out (this tab closes)."
        assert entry.session is not None
        return entry.session.save()

    def _still_allowed(self, entry: _Entry) -> bool:
        client_id = None if entry.grant is None else entry.grant.client_id
        return client_id is not None and self._principal_now(client_id) is not None

    # --------------------------------------------------------------------- REST
    def _visible(self, principal: Any) -> list[tuple[int, _Entry]]:
        """The caller's own tabs (same clinic and user); nobody else's patient or settings."""
        key = principal_key(principal)
        with self._lock:
            return [
                (cid, e)
                for cid, e in self._entries.items()
                if e.session is not None and e.session.owner == key
            ]

    def sessions_for(self, principal: Any) -> list[dict[str, Any]]:
        """The caller's live sessions (one per tab): time, cycle, latest recovery, forces,
        settings, loop statistics."""
        out = []
        for cid, entry in self._visible(principal):
            assert entry.session is not None
            state = entry.session.state_dict()
            state["session_id"] = str(cid)
            state["owner"] = entry.session.owner
            state["loop"] = entry.loop.stats.as_dict() if entry.loop is not None else None
            out.append(state)
        return out

    def session_for(self, principal: Any, session_id: str) -> DashboardSession | None:
        for cid, entry in self._visible(principal):
            if str(cid) == session_id:
                return entry.session
        return None

    def fault_log(self, principal: Any, session_id: str) -> list[dict[str, Any]] | None:
        """The session's safety supervisor log plus its own errors (a stopped loop, a failed
        save, a refused setting), or None if the principal's clinic has no such session."""
        session = self.session_for(principal, session_id)
        return None if session is None else session.fault_log()

    def close(self) -> None:
        self._stop.set()
        with self._lock:
            entries = list(self._entries.values())
            self._entries.clear()
        for entry in entries:
            if entry.loop is not None:
                entry.loop.stop()
        self.scheduler.stop()
        self.server.stop()


def _disable_share(server: viser.ViserServer) -> None:
    """viser's share URL opens a public tunnel (share.viser.studio) to the server: refuse it.

    viser registers ``ShareUrlRequest`` / ``ShareUrlDisconnect`` handlers in ``ViserServer``
    (``_viser.py``) that call ``request_share_url``; drop them and make the method refuse. The
    proxy also drops those messages and every tab hides the button (``configure_theme``).
    """
    from viser import _messages

    for message in (_messages.ShareUrlRequest, _messages.ShareUrlDisconnect):
        server._websock_server._incoming_handlers.pop(message, None)

    def refuse(*_: Any, **__: Any) -> None:
        raise RuntimeError("share URLs are disabled in kneebrace")

    server.request_share_url = refuse  # type: ignore[method-assign]
