"""The dashboard's registry: viser server, proxy tickets, one session per browser tab.

How a tab is tied to a clinician: the reverse proxy (``app.dashboard.proxy``) authenticates the
browser's websocket, then opens its own upstream websocket to viser carrying a one-time ticket
header. The ticket names the principal. When viser reports the new connection, the manager reads
the ticket from that connection's handshake, so viser client id -> principal is known before the
tab gets any scene or GUI; an upstream connection without a valid ticket (anyone on the loopback
interface who is not the proxy) is closed at once.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Protocol

import viser

from app.dashboard.loop import LoopScheduler, SessionLoop
from app.dashboard.session import DashboardSession, PatientContext, SessionRefused
from app.dashboard.view import DashboardView, show_refusal
from app.schemas import ProfileData
from app.services import datasets as ds

log = logging.getLogger("kneebrace.dashboard")

TICKET_HEADER = "X-Kneebrace-Ticket"
TICKET_TTL_S = 30.0


class PrincipalLike(Protocol):
    """What the dashboard needs of ``app.security.Principal``."""

    @property
    def clinic_id(self) -> int: ...

    @property
    def display_name(self) -> str: ...


class PatientSource(Protocol):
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
class _Entry:
    session: DashboardSession | None
    principal: Any
    view: DashboardView | None = None
    loop: SessionLoop | None = None
    etag: str | None = None
    #: Patient codes offered in this tab's dropdown (the principal's clinic's).
    view_patients: tuple[str, ...] = ()


class _TabStore:
    """A tab's :class:`~app.dashboard.session.SessionStore`: the profile service, bound to the
    tab's clinician and patient (the service checks the clinician's rights on every call)."""

    def __init__(self, source: PatientSource, entry: _Entry, code: str) -> None:
        self.source, self.entry, self.code = source, entry, code

    def store_upload(
        self, kind: str, content: bytes, file_name: str, check: Callable[[bytes, str], object]
    ) -> tuple[str, datetime]:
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
        push_rate_hz: float = 30.0,
        viser_port: int = 0,
    ) -> None:
        self._patients = patients
        self.push_rate_hz = push_rate_hz
        self._lock = threading.Lock()
        self._tickets: dict[str, tuple[Any, float]] = {}
        self._client_principal: dict[int, Any] = {}
        self._entries: dict[int, _Entry] = {}
        #: One thread steps every tab round-robin (``app.dashboard.loop``).
        self.scheduler = LoopScheduler(push_rate_hz=push_rate_hz)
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

    # ------------------------------------------------------------------ tickets
    def issue_ticket(self, principal: Any) -> str:
        """A one-time ticket the proxy sends upstream for an authenticated browser."""
        ticket = secrets.token_urlsafe(32)
        now = time.monotonic()
        with self._lock:
            self._tickets = {k: v for k, v in self._tickets.items() if v[1] > now}
            self._tickets[ticket] = (principal, now + TICKET_TTL_S)
        return ticket

    def _redeem(self, ticket: str | None) -> Any | None:
        if not ticket:
            return None
        with self._lock:
            principal, expires = self._tickets.pop(ticket, (None, 0.0))
        return principal if expires > time.monotonic() else None

    async def _check_ticket(self, conn: Any) -> None:
        live = self.server._websock_server._live_connections.get(conn.client_id)
        headers = live.request.headers if live is not None and live.request is not None else {}
        principal = self._redeem(headers.get(TICKET_HEADER))
        if principal is None:
            log.warning("viser connection %s without a valid proxy ticket: closed", conn.client_id)
            if live is not None:
                await live.close(1008, "not via the kneebrace proxy")
            return
        with self._lock:
            self._client_principal[conn.client_id] = principal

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
            principal = self._client_principal.get(client.client_id)
        if principal is None:
            return  # refused in _check_ticket; nothing is drawn for it
        self._start(client, principal, None)

    def _start(self, client: viser.ClientHandle, principal: Any, code: str | None) -> None:
        context, etag, codes = self._patient_for(principal, code)
        entry = _Entry(session=None, principal=principal, etag=etag, view_patients=tuple(codes))
        source = self._patients()
        store = (
            _TabStore(source, entry, context.patient_code)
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
        entry.view = DashboardView(
            client,
            session,
            on_save=lambda s: s.save(),
            patients=codes,
            on_patient=lambda c: self._switch(client, c),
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
        self._start(client, entry.principal, code)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            entry = self._entries.pop(client.client_id, None)
            self._client_principal.pop(client.client_id, None)
        if entry is not None and entry.loop is not None:
            entry.loop.stop()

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
