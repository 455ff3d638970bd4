"""Issue 10 on the dashboard: revocation reaches open tabs (one test per kind), the proxy
forwards only the client messages the GUI uses (nothing reaches another tab or viser's
persistent buffer), oversize uploads are refused at their first message, and the report is
built off the event loop. Uses the real app under uvicorn and websocket tabs like
``test_dashboard_live``. Each test failed on main before the fix."""

from __future__ import annotations

import asyncio
import statistics
import threading
import time
import uuid
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from typing import Any

import httpx
import msgspec
import pytest
import websockets
from sqlalchemy import update
from viser import _messages

from app.core.config import Settings
from app.db.models import BrowserSession
from app.services import accounts
from tests.app.test_dashboard_live import Tab, _camera, _free_port, _until

pytestmark = pytest.mark.xdist_group("dashboard-heavy")
PASSWORD = "correct horse battery staple"


class Server:
    def __init__(self, app: Any, base: str) -> None:
        self.app, self.base = app, base
        self._users = 0

    @property
    def db(self) -> Any:
        return self.app.state.db

    def user(self, clinic: str = "Clinic A") -> tuple[str, dict[str, str]]:
        """A fresh clinician of ``clinic`` and the cookies of a signed-in browser."""
        self._users += 1
        name = f"user{self._users}_{uuid.uuid4().hex[:6]}"
        clinic_id = accounts.get_or_create_clinic(self.db, clinic)
        accounts.create_user(
            self.db, username=name, password=PASSWORD, role="clinician", clinic_id=clinic_id
        )
        response = httpx.post(
            f"{self.base}/api/auth/login",
            json={"username": name, "password": PASSWORD},
            headers={"Origin": self.base},
        )
        assert response.status_code == 200, response.text
        return name, dict(response.cookies)

    async def tab(self, cookies: dict[str, str]) -> Tab:
        import viser

        cookie = "; ".join(f"{k}={v}" for k, v in cookies.items())
        ws = await websockets.connect(
            self.base.replace("http", "ws") + "/viser",
            additional_headers={"Origin": self.base, "Cookie": cookie},
            subprotocols=[websockets.Subprotocol(f"viser-v{viser.__version__}")],
            max_size=None,
        )
        tab = Tab(ws)
        await tab.send(_camera())
        tab._task = asyncio.create_task(tab.pump())  # type: ignore[attr-defined]
        await _until(lambda: any(m.get("type") == "GuiUplotMessage" for m in tab.messages))
        return tab


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    import uvicorn

    from app.main import create_app

    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    settings = Settings.model_validate(
        {
            "data_dir": tmp_path_factory.mktemp("hard") / "data",
            "dashboard": True,
            "import_examples": False,
            "allowed_origins": (base,),
            "login_rate_per_minute": 10_000,
        }
    )
    app = create_app(settings)
    uv = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=uv.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not uv.started and time.monotonic() < deadline:
        time.sleep(0.05)
    assert uv.started
    try:
        yield Server(app, base)
    finally:
        uv.should_exit = True
        thread.join(10)


def _run(scenario: Any, *, timeout_s: float = 120.0) -> None:
    """Run ``scenario`` with a guard against a hang (not a speed limit)."""
    asyncio.run(asyncio.wait_for(scenario(), timeout_s))


#: The hang guard of the report test: one worker process at nice 10 builds the reports, so it
#: yields to everything else on a busy machine (3 reports took up to 145 s with both cores
#: busy and other load, about 10 s idle).
REPORT_TIMEOUT_S = 600.0


async def _closed_within(tab: Tab, timeout_s: float) -> float:
    """Seconds until the tab's websocket closed (AssertionError after ``timeout_s``)."""
    begin = time.monotonic()
    await _until(lambda: tab.closed, timeout_s)
    return time.monotonic() - begin


# --- finding 1: revocation ------------------------------------------------------------------
def _logout(server: Server, name: str, cookies: dict[str, str]) -> None:
    with httpx.Client(base_url=server.base, cookies=cookies) as http:
        assert http.post("/api/auth/logout", headers={"Origin": server.base}).status_code == 204


def _expire(server: Server, name: str, cookies: dict[str, str]) -> None:
    idle = server.app.state.settings.session_idle_timeout_s
    with server.db.write() as session:
        from app.db.models import User

        user_id = session.query(User.id).filter_by(username=name).scalar()
        session.execute(
            update(BrowserSession)
            .where(BrowserSession.user_id == user_id)
            .values(last_seen_at=datetime.now(UTC) - timedelta(seconds=idle + 5))
        )


REVOCATIONS = {
    "logout": _logout,
    "disable": lambda s, name, c: accounts.set_disabled(s.db, name, True),
    "password change": lambda s, name, c: accounts.set_password(s.db, name, "a new password!"),
    "clinic move": lambda s, name, c: accounts.set_clinic(
        s.db, name, accounts.get_or_create_clinic(s.db, "Clinic B")
    ),
    "session expiry": _expire,
}


@pytest.mark.parametrize("kind", list(REVOCATIONS))
def test_revocation_closes_the_users_open_tabs(server: Server, kind: str) -> None:
    """Every kind of revocation closes every tab of the user (code 4401) within a second or
    so (the watcher re-checks twice a second), and an action sent after it never applies."""
    name, cookies = server.user()
    manager = server.app.state.dashboard_manager

    async def scenario() -> None:
        tabs = [await server.tab(cookies), await server.tab(cookies)]
        ids = [int(t.client_id) for t in tabs]
        sessions = [manager._entries[i].session for i in ids]
        REVOCATIONS[kind](server, name, cookies)
        await tabs[0].set_value(
            "Priority: rotation ↔ forward shift", 0.25
        )  # right after the revocation
        waits = [await _closed_within(t, 5.0) for t in tabs]
        print(f"\n{kind}: tabs closed {max(waits):.2f} s after the revocation")
        assert [t.ws.close_code for t in tabs] == [4401, 4401]
        assert all(i not in manager._entries for i in ids)
        assert sessions[0].settings_dict()["priority_r"] != 0.25

    _run(scenario)


def test_a_save_after_revocation_is_refused_by_the_manager(server: Server) -> None:
    """The manager re-checks the principal itself before a save (not only the proxy)."""
    name, cookies = server.user()
    manager = server.app.state.dashboard_manager

    async def scenario() -> None:
        tab = await server.tab(cookies)
        entry = manager._entries[int(tab.client_id)]
        accounts.set_disabled(server.db, name, True)
        message = await asyncio.to_thread(manager._save, entry)
        assert message.startswith("Not saved")
        await _closed_within(tab, 5.0)

    _run(scenario)


# --- finding 3: the proxy's allow-list ------------------------------------------------------
def test_messages_from_one_tab_never_reach_another_tab_or_the_replay_buffer(
    server: Server,
) -> None:
    """A clinic-B tab sends GuiFormDirtyMessage (viser re-broadcasts it to every other tab and
    buffers it) and other message types the GUI never uses: none reaches a clinic-A tab, and
    a tab opened afterwards downloads nothing of them."""
    _, cookies_a = server.user("Clinic A")
    _, cookies_b = server.user("Clinic B")

    async def scenario() -> None:
        a = await server.tab(cookies_a)
        b = await server.tab(cookies_b)
        marker = "x" * 1000
        for i in range(200):
            await b.send({"type": "GuiFormDirtyMessage", "uuid": f"{marker}-{i}"})
        await b.send({"type": "GuiFormSubmitMessage", "uuid": marker})
        await b.send({"type": "CommandTriggerMessage", "uuid": marker})
        await b.send({"type": "LocalStorageGetItemResponseMessage", "key": marker, "value": "v"})
        await b.send({"type": "GuiUpdateMessage", "uuid": marker, "updates": {"value": 1}})
        await b.set_value("Learning speed, rotation [N/deg]", 2.5)  # b still works afterwards
        sid = int(b.client_id)
        manager = server.app.state.dashboard_manager
        await _until(
            lambda: manager._entries[sid].session.settings_dict()["gamma_ie_n_per_deg"] == 2.5
        )
        late = await server.tab(cookies_a)
        await asyncio.sleep(0.5)
        for tab in (a, late):
            seen = [m for m in tab.messages if marker in str(m)]
            assert seen == [], seen[:2]
        buffer = manager.server._websock_server._broadcast_buffer
        assert marker not in str(list(buffer.message_from_id.values()))
        for tab in (a, b, late):
            await tab.ws.close()

    _run(scenario)


def test_an_oversize_upload_is_refused_at_its_first_message(server: Server) -> None:
    """A FileTransferStartUpload declaring more than the limit reaches viser as a refused
    zero-byte upload (the GUI says why); its parts are never buffered."""
    from app.dashboard.session import MAX_UPLOAD_BYTES

    _, cookies = server.user()
    manager = server.app.state.dashboard_manager

    async def scenario() -> None:
        tab = await server.tab(cookies)
        client = manager.server._connected_clients[int(tab.client_id)]
        states = client.gui._current_file_upload_states
        source = tab.component("Upload injured-knee laxity CSV")["uuid"]
        transfer = str(uuid.uuid4())
        size = 200 * MAX_UPLOAD_BYTES
        await tab.send(
            _messages.FileTransferStartUpload(
                source_component_uuid=source, transfer_uuid=transfer, filename="huge.csv",
                mime_type="text/csv", part_count=400, size_bytes=size,
            ).as_serializable_dict()
        )  # fmt: skip
        part = b"0" * (512 * 1024)
        for index in range(8):
            await tab.send(
                _messages.FileTransferPart(
                    source_component_uuid=source, transfer_uuid=transfer, part_index=index,
                    content=part,
                ).as_serializable_dict()
            )  # fmt: skip
        text = await _until(
            lambda: next((t for t in tab.markdown_texts() if "huge.csv" in t), None)
        )
        assert "refused: larger than" in text
        assert transfer not in states
        # A part of a transfer the proxy never accepted is dropped too.
        stray = str(uuid.uuid4())
        await tab.send(
            _messages.FileTransferPart(
                source_component_uuid=source, transfer_uuid=stray, part_index=0, content=part
            ).as_serializable_dict()
        )
        await asyncio.sleep(0.3)
        assert stray not in states and not tab.closed
        await tab.ws.close()

    _run(scenario)


def test_the_proxy_filter_counts_upload_parts() -> None:
    from app.dashboard.proxy import ClientFilter

    checks = ClientFilter(max_upload_bytes=100_000)

    def start(uid: str, size: int, parts: int) -> bytes | None:
        return checks.check(
            msgspec.msgpack.encode(
                _messages.FileTransferStartUpload(
                    source_component_uuid="s", transfer_uuid=uid, filename="f.csv",
                    mime_type="text/csv", part_count=parts, size_bytes=size,
                ).as_serializable_dict()
            )
        )  # fmt: skip

    def part(uid: str, index: int, content: bytes) -> bytes | None:
        return checks.check(
            msgspec.msgpack.encode(
                _messages.FileTransferPart(
                    source_component_uuid="s", transfer_uuid=uid, part_index=index,
                    content=content,
                ).as_serializable_dict()
            )
        )  # fmt: skip

    assert start("t", 40_000, 3) is not None
    assert part("t", 0, b"x" * 20_000) is not None
    assert part("t", 0, b"x" * 20_000) is None  # a duplicate part
    assert part("t", 5, b"x" * 10) is None  # beyond the declared part count
    assert part("t", 1, b"x" * 20_001) is None  # more than the declared size
    assert "t" not in checks.uploads  # a transfer that lied is forgotten
    assert part("t", 2, b"x") is None
    assert start("u", 10, 500) is None  # 500 parts for 10 bytes
    refused = start("big", 200_000, 13)  # over the limit: a zero-byte upload saying why
    assert refused is not None
    decoded = msgspec.msgpack.decode(refused)
    assert decoded["size_bytes"] == decoded["part_count"] == 0
    assert "refused" in decoded["filename"] and "big" not in checks.uploads
    assert start("a", 10, 1) is not None and start("b", 10, 1) is not None
    assert start("c", 10, 1) is None  # at most two open uploads per tab


# --- finding 6: the report off the event loop -----------------------------------------------
def test_health_stays_fast_while_reports_are_built(server: Server) -> None:
    """6 report downloads of an open tab at once: each answers with the report or 429 with
    ``Retry-After`` (never 404 or 500), ``/health`` answers throughout (its latency is printed
    for the report, not asserted: a benchmark, not a timed test), the tab stays open, and the
    downloads are audited as ``dashboard.report``.

    Failed twice before: the zip was built inside the async route (/health 2 ms -> 2350 ms);
    then the first download started the pool's worker process on the event loop, which stood
    still until the forkserver had imported the app (1.7-3.8 s on the shared machine, 5.7-14 s
    with both cores busy). Past 6 s the revocation watcher's re-check of the tab timed out and
    closed it (fail closed), so the other downloads of the signed-in tab answered 404."""
    name, cookies = server.user()

    async def scenario() -> None:
        tab = await server.tab(cookies)
        sid = tab.client_id
        await asyncio.sleep(3.0)  # some history to plot
        async with httpx.AsyncClient(
            base_url=server.base, cookies=cookies, timeout=REPORT_TIMEOUT_S
        ) as http:
            latencies: list[float] = []

            async def probe() -> None:
                async with httpx.AsyncClient(base_url=server.base, timeout=30) as other:
                    while not done.is_set():
                        t0 = time.perf_counter()
                        assert (await other.get("/health")).status_code == 200
                        latencies.append(time.perf_counter() - t0)
                        await asyncio.sleep(0.02)

            done = asyncio.Event()
            prober = asyncio.create_task(probe())
            url = f"/api/dashboard/sessions/{sid}/report.zip"
            begin = time.perf_counter()
            answers = await asyncio.gather(*(http.get(url) for _ in range(6)))
            took_s = time.perf_counter() - begin
            done.set()
            await prober
        statuses = sorted(r.status_code for r in answers)
        assert set(statuses) <= {200, 429} and 200 in statuses, statuses
        assert not tab.closed, "the open tab was closed while its reports were built"
        for r in answers:
            if r.status_code == 429:
                assert int(r.headers["Retry-After"]) >= 1
            else:
                assert r.content.startswith(b"PK"), "not a zip"
        print(
            f"\n/health during 6 report downloads ({statuses}, {took_s:.1f} s): median "
            f"{statistics.median(latencies) * 1000:.1f} ms, max {max(latencies) * 1000:.1f} ms"
            f" over {len(latencies)} requests"
        )
        with server.db.read() as session:
            from app.db.models import AuditEntry

            reports = session.query(AuditEntry).filter_by(action="dashboard.report").count()
        assert reports == statuses.count(200)
        await tab.ws.close()

    _run(scenario, timeout_s=REPORT_TIMEOUT_S)
