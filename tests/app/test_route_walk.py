"""Every route, walked from the app itself (REST and the dashboard, HTTP and websocket):
authentication, API-key scopes, the Origin check and the clinic boundary.

Each route of the app must appear in :data:`PLAN` (a valid request for it) or in
:data:`PUBLIC`; a new route without an entry fails :func:`test_walk_covers_every_route`, so the
walks below have no gaps. Every refused request is sent *valid* (right body, fresh ETag), so a
missing check would show up as a 2xx; positive controls prove the requests are valid.
"""

from __future__ import annotations

import itertools
import re
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import msgspec
import pytest
import viser
from fastapi.testclient import TestClient
from sqlalchemy import select, update
from starlette.routing import Mount
from starlette.websockets import WebSocketDisconnect

from app.db.models import AuditEntry, BrowserSession
from app.main import create_app
from app.schemas import ErrorBody
from app.security import sha256_hex
from app.services import accounts
from tests.app.conftest import (
    ORIGIN,
    PASSWORD,
    World,
    example_suggestion,
    make_settings,
    populate,
)

LAXITY = Path(__file__).resolve().parents[2] / "kneebrace" / "data" / "laxity"
LAXITY_AP = (LAXITY / "acl_intact_ap.csv").read_bytes()
LAXITY_IE = (LAXITY / "acl_intact_ie.csv").read_bytes()
#: Readable without authentication: they describe the API (or are liveness / the login itself).
PUBLIC = {
    ("GET", "/openapi.json"),
    ("GET", "/docs"),
    ("GET", "/redoc"),
    ("GET", "/static-docs/*"),  # the docs pages' packaged JS/CSS (app.api.docs)
    ("GET", "/static-docs/vendor/*"),
    ("GET", "/health"),
    ("POST", "/api/auth/login"),
}
WS = "WS"
_codes = itertools.count(1)


def _gait_csv() -> bytes:
    from kneebrace.gait import normative_gait

    gait = normative_gait(duration_s=3.0)
    rows = ["time_s,flexion_deg,ap_force_n,ie_torque_nmm"]
    for i in range(0, gait.n_samples, 25):
        rows.append(
            f"{gait.time_s[i]:.4f},{gait.flexion_deg[i]:.4f},"
            f"{gait.ap_force_n[i]:.4f},{gait.ie_torque_nmm[i]:.4f}"
        )
    return ("\n".join(rows) + "\n").encode()


GAIT_CSV = _gait_csv()


# --- the app's routes -------------------------------------------------------------------------
def app_routes(app: Any) -> set[tuple[str, str]]:
    """(method, path) of every route; websockets as ("WS", path). Duplicates collapse."""
    try:
        from fastapi.routing import iter_route_contexts

        contexts: Iterator[Any] = iter_route_contexts(app.routes)
    except ImportError:  # older FastAPI: app.routes is already flat
        contexts = iter(app.routes)
    out = set()
    for route in contexts:
        path = route.path
        if isinstance(getattr(route, "route", route), Mount):  # static files
            out.add(("GET", path + "/*"))
            continue
        methods = route.methods
        if not methods:
            out.add((WS, path))
            continue
        out.update((m, path) for m in methods if m not in ("HEAD", "OPTIONS"))
    return out


@dataclass
class Target:
    """One clinic's resources the requests point at."""

    code: str
    sha256: str
    job_id: int
    tuning_job_id: int
    session_id: str
    export: dict[str, Any]


def _json(body: Any) -> dict[str, Any]:
    return {"json": body}


def _csv(body: bytes) -> dict[str, Any]:
    return {"content": body, "headers": {"Content-Type": "text/csv"}}


#: The smallest tuning study (its job runs in the background).
QUICK_TUNING = {"time_budget_s": 0.1, "bounds": {"priority_r": [1.0, 1.0]}}

#: A valid request for every non-public route: (path filled in, request options); ``etag`` is
#: the target patient's current ETag.
Request = Callable[[Target, str], tuple[str, dict[str, Any]]]
PLAN: dict[tuple[str, str], Request] = {
    ("POST", "/api/auth/logout"): lambda t, e: ("/api/auth/logout", {}),
    ("POST", "/api/auth/sign-out"): lambda t, e: ("/api/auth/sign-out", {}),
    ("POST", "/api/auth/password"): lambda t, e: (
        "/api/auth/password",
        _json({"current_password": PASSWORD, "new_password": PASSWORD + " 2"}),
    ),
    ("GET", "/api/auth/me"): lambda t, e: ("/api/auth/me", {}),
    ("GET", "/api/patients"): lambda t, e: ("/api/patients", {}),
    ("GET", "/api/patients.csv"): lambda t, e: ("/api/patients.csv", {}),
    ("POST", "/api/patients"): lambda t, e: (
        "/api/patients",
        _json({"code": f"NEW-{next(_codes)}", "profile": {}}),
    ),
    ("POST", "/api/patients/import"): lambda t, e: (
        f"/api/patients/import?code=IMP-{next(_codes)}",
        _json(t.export),
    ),
    ("GET", "/api/patients/{code}"): lambda t, e: (f"/api/patients/{t.code}", {}),
    ("PUT", "/api/patients/{code}"): lambda t, e: (
        f"/api/patients/{t.code}",
        _json({"profile": t.export["profile"] | {"notes": "changed"}}),
    ),
    ("PATCH", "/api/patients/{code}"): lambda t, e: (
        f"/api/patients/{t.code}",
        {
            "content": b'{"notes": "patched"}',
            "headers": {"Content-Type": "application/merge-patch+json"},
        },
    ),
    ("GET", "/api/patients/{code}/export"): lambda t, e: (f"/api/patients/{t.code}/export", {}),
    ("GET", "/api/patients/{code}/versions"): lambda t, e: (
        f"/api/patients/{t.code}/versions",
        {},
    ),
    ("GET", "/api/patients/{code}/versions/{version}"): lambda t, e: (
        f"/api/patients/{t.code}/versions/1",
        {},
    ),
    ("GET", "/api/patients/{code}/versions/{version}/diff/{other}"): lambda t, e: (
        f"/api/patients/{t.code}/versions/1/diff/2",
        {},
    ),
    ("POST", "/api/patients/{code}/versions/{version}/restore"): lambda t, e: (
        f"/api/patients/{t.code}/versions/1/restore",
        {},
    ),
    ("PUT", "/api/patients/{code}/laxity/{knee}/{dof}"): lambda t, e: (
        f"/api/patients/{t.code}/laxity/intact/ap?file_name=lab.csv",
        _csv(LAXITY_AP),
    ),
    ("PUT", "/api/patients/{code}/gait"): lambda t, e: (
        f"/api/patients/{t.code}/gait?format=csv&file_name=walk.csv",
        _csv(GAIT_CSV),
    ),
    ("GET", "/api/patients/{code}/files/{sha256}"): lambda t, e: (
        f"/api/patients/{t.code}/files/{t.sha256}",
        {},
    ),
    ("POST", "/api/patients/{code}/simulations"): lambda t, e: (
        f"/api/patients/{t.code}/simulations",
        _json({"flexion_deg": 30.0, "duration_s": 0.2}),
    ),
    ("GET", "/api/simulations/{job_id}"): lambda t, e: (f"/api/simulations/{t.job_id}", {}),
    ("GET", "/api/patients/{code}/tuning/{job_id}"): lambda t, e: (
        f"/api/patients/{t.code}/tuning/{t.tuning_job_id}",
        {},
    ),
    ("POST", "/api/patients/{code}/suggested/apply"): lambda t, e: (
        f"/api/patients/{t.code}/suggested/apply",
        {},
    ),
    ("GET", "/api/dashboard/sessions"): lambda t, e: ("/api/dashboard/sessions", {}),
    ("GET", "/api/dashboard/sessions/{session_id}/faults"): lambda t, e: (
        f"/api/dashboard/sessions/{t.session_id}/faults",
        {},
    ),
    ("GET", "/api/dashboard/sessions/{session_id}/report.pdf"): lambda t, e: (
        f"/api/dashboard/sessions/{t.session_id}/report.pdf",
        {},
    ),
    ("GET", "/api/dashboard/sessions/{session_id}/report.zip"): lambda t, e: (
        f"/api/dashboard/sessions/{t.session_id}/report.zip",
        {},
    ),
    ("GET", "/api/audit"): lambda t, e: ("/api/audit", {}),
    ("GET", "/api/audit.csv"): lambda t, e: ("/api/audit.csv", {}),
    ("GET", "/viser"): lambda t, e: ("/viser", {}),
    ("GET", "/viser/{path:path}"): lambda t, e: ("/viser/index.html", {}),
    (WS, "/viser"): lambda t, e: ("/viser", {}),
    (WS, "/viser/"): lambda t, e: ("/viser/", {}),
    # a study last but for the archive: its result is refused on an archived patient
    ("POST", "/api/patients/{code}/tuning"): lambda t, e: (
        f"/api/patients/{t.code}/tuning",
        _json(QUICK_TUNING),
    ),
    # archive and unarchive last: an archived patient refuses the other writes (409)
    ("DELETE", "/api/patients/{code}"): lambda t, e: (f"/api/patients/{t.code}", {}),
    ("POST", "/api/patients/{code}/unarchive"): lambda t, e: (
        f"/api/patients/{t.code}/unarchive",
        {},
    ),
}
STATE_CHANGING = [k for k in PLAN if k[0] in ("POST", "PUT", "DELETE")]
#: Writes a read-only key may make: a synchronous simulation stores nothing but its audit entry
#: (a background job is stored and needs read-write: tests/app/test_simulations.py).
READ_SCOPE_WRITES = {
    ("POST", "/api/patients/{code}/simulations"),
    ("POST", "/api/auth/logout"),
    ("POST", "/api/auth/sign-out"),
}
#: The caller's own credentials (a browser session's, not a key's): their positive controls
#: are in tests/app/test_clinician.py (a changed password or an ended session would end the
#: walk's own sessions here).
OWN_CREDENTIALS = {
    ("POST", "/api/auth/logout"),
    ("POST", "/api/auth/sign-out"),
    ("POST", "/api/auth/password"),
}


def send(client: TestClient, key: tuple[str, str], target: Target, etag: str, **extra: Any) -> Any:
    """Send the PLAN request for ``key`` (If-Match = ``etag``) and return the response."""
    method, _ = key
    url, options = PLAN[key](target, etag)
    headers = {"If-Match": etag} | options.pop("headers", {}) | extra.pop("headers", {})
    return client.request(method, url, headers=headers, **options, **extra)


def assert_error_model(response: Any) -> None:
    assert response.headers["content-type"].startswith("application/json"), response.text
    body = response.json()
    assert set(body) == {"error"}, body
    ErrorBody.model_validate(body)


def _camera_message() -> bytes:
    from viser import _messages

    message = _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=(0.5, 0.5, 0.5),
        fov=1.0,
        near=0.01,
        far=100.0,
        image_height=480,
        image_width=640,
        look_at=(0.0, 0.0, 0.0),
        up_direction=(0.0, 0.0, 1.0),
    )
    return msgspec.msgpack.encode(message.as_serializable_dict())


VISER_PROTOCOL = [f"viser-v{viser.__version__}"]


def live_sessions(client: TestClient) -> int:
    """How many dashboard sessions the client's user has (-1 if it may not list them)."""
    response = client.get("/api/dashboard/sessions")
    return len(response.json()) if response.status_code == 200 else -1


def close_gracefully(ws: Any, client: TestClient, baseline: int) -> None:
    """Close a dashboard websocket once its session is up, and wait until it is gone again
    (both bounded waits, no timing assertion).

    The TestClient cancels the app as soon as the browser side closes; without this wait the
    proxy's upstream close to viser is cut off and viser's shutdown waits for its timeout.
    """
    for _ in range(500):
        if live_sessions(client) > baseline:
            break
        time.sleep(0.01)
    ws.close(1000)
    for _ in range(500):
        if live_sessions(client) <= baseline:
            return
        time.sleep(0.01)


def ws_refusal(client: TestClient, path: str, headers: dict[str, str]) -> int | None:
    """The close code if the websocket handshake is refused, None if it is accepted (then the
    session is closed again)."""
    baseline = live_sessions(client)
    try:
        with client.websocket_connect(path, headers=headers, subprotocols=VISER_PROTOCOL) as ws:
            ws.send_bytes(_camera_message())
            ws.receive_bytes()
            close_gracefully(ws, client, baseline)
    except WebSocketDisconnect as refused:
        return refused.code
    return None


# --- a world with the dashboard on: clinics A and B, each with a patient, an upload, a job -----
@dataclass
class DashWorld:
    world: World
    targets: dict[str, Target]

    @property
    def client(self) -> TestClient:
        return self.world.client

    def etag(self, clinic: str) -> str:
        code = self.targets[clinic].code
        headers = self.world.key_headers(f"{clinic}:read")
        return str(self.client.get(f"/api/patients/{code}", headers=headers).json()["etag"])

    def rows(self) -> dict[str, int]:
        return dict(self.world.app.state.profiles.count_rows())


def _setup_clinic(world: World, clinic: str) -> Target:
    client, headers = world.client, world.key_headers(f"{clinic}:read-write")
    code = f"{clinic}-0001"
    # every version holds a suggestion (to use); the study submitted here is refused when it
    # ends, because the upload makes a newer version first (its job id is walked)
    profile = {"suggested": example_suggestion(priority_r=0.9)}
    created = client.post("/api/patients", json={"code": code, "profile": profile}, headers=headers)
    assert created.status_code == 201, created.text
    tuning = client.post(f"/api/patients/{code}/tuning", json=QUICK_TUNING, headers=headers)
    assert tuning.status_code == 202, tuning.text
    upload = client.put(
        f"/api/patients/{code}/laxity/intact/ap?file_name=lab.csv",
        content=LAXITY_AP,
        headers=headers | {"If-Match": created.json()["etag"], "Content-Type": "text/csv"},
    )
    assert upload.status_code == 200, upload.text
    job = client.post(
        f"/api/patients/{code}/simulations",
        json={"background": True, "flexion_deg": 30.0, "duration_s": 0.2},
        headers=headers,
    )
    assert job.status_code == 202, job.text
    export = client.get(f"/api/patients/{code}/export", headers=headers).json()
    return Target(
        code=code,
        sha256=upload.json()["sha256"],
        job_id=int(job.json()["job_id"]),
        tuning_job_id=int(tuning.json()["job_id"]),
        session_id="",
        export=export,
    )


@pytest.fixture
def dash_world(tmp_path: Path) -> Iterator[DashWorld]:
    """Clinics A and B, each with a patient (2 versions, an upload), a job and a live dashboard
    session of its clinician (websocket through the /viser proxy, open for the whole test)."""
    app = create_app(make_settings(tmp_path, dashboard=True))
    with TestClient(app) as client:
        world = populate(client)
        targets = {clinic: _setup_clinic(world, clinic) for clinic in ("A", "B")}
        # (the clients are not entered as context managers: that would run the lifespan again)
        a, b = world.login("clinician_a"), world.login("clinician_b")
        with (
            a.websocket_connect("/viser", subprotocols=VISER_PROTOCOL) as ws_a,
            b.websocket_connect("/viser", subprotocols=VISER_PROTOCOL) as ws_b,
        ):
            for clinic, http, ws in (("A", a, ws_a), ("B", b, ws_b)):
                ws.send_bytes(_camera_message())
                ws.receive_bytes()
                sessions: list[dict[str, Any]] = []
                for _ in range(200):  # a bounded wait for viser's connect callback
                    sessions = http.get("/api/dashboard/sessions").json()
                    if sessions:
                        break
                    ws.receive_bytes()
                assert len(sessions) == 1, sessions
                targets[clinic].session_id = str(sessions[0]["session_id"])
                assert sessions[0]["patient_code"] == targets[clinic].code
            yield DashWorld(world=world, targets=targets)
            close_gracefully(ws_a, a, 0)
            close_gracefully(ws_b, b, 0)


# --- the walks --------------------------------------------------------------------------------
def test_walk_covers_every_route(dash_world: DashWorld) -> None:
    """No gaps: every route of the app (REST, dashboard, websocket) is public or planned."""
    routes = app_routes(dash_world.world.app)
    assert routes - PUBLIC == set(PLAN), (routes - PUBLIC) ^ set(PLAN)
    assert len(PLAN) >= 25


def test_public_routes_answer_without_authentication(sqlite_world: World) -> None:
    client = TestClient(sqlite_world.app)
    assert client.get("/health").json() == {"status": "ok"}
    schema = client.get("/openapi.json")
    assert schema.status_code == 200 and "/api/patients/{code}" in schema.json()["paths"]
    docs = client.get("/docs")
    assert docs.status_code == 200 and "swagger" in docs.text.lower()
    assert client.get("/redoc").status_code == 200
    wrong = client.post("/api/auth/login", json={"username": "admin_a", "password": "x" * 12})
    assert wrong.status_code == 401
    assert_error_model(wrong)


def test_every_route_refuses_anonymous_and_dead_credentials(dash_world: DashWorld) -> None:
    """No credentials, a made-up key or cookie, a revoked key, an expired session: 401 on every
    HTTP route (in the error model), and every websocket handshake is refused (1008)."""
    world = dash_world.world
    target = dash_world.targets["A"]
    etag = dash_world.etag("A")
    db = world.app.state.db
    stale = world.login("clinician_a")
    settings = world.app.state.settings
    idle = timedelta(seconds=settings.session_idle_timeout_s + 60)
    token = sha256_hex(stale.cookies[settings.session_cookie_name])
    with db.write() as session:  # this session goes idle beyond the timeout
        session.execute(
            update(BrowserSession)
            .where(BrowserSession.token_sha256 == token)
            .values(last_seen_at=datetime.now(UTC) - idle)
        )
    _, revoked = accounts.create_api_key(
        db, clinic_id=world.clinic_ids["A"], name="old", scope="read-write"
    )
    revoked_id = max(int(str(k["id"])) for k in accounts.list_api_keys(db))
    accounts.revoke_api_key(db, revoked_id)
    before = dash_world.rows()
    callers: dict[str, tuple[TestClient, dict[str, str]]] = {
        "anonymous": (TestClient(world.app), {"Origin": ORIGIN}),
        "made-up key": (
            TestClient(world.app),
            {"Origin": ORIGIN, "Authorization": "Bearer kb_" + "x" * 43},
        ),
        "made-up X-API-Key": (TestClient(world.app), {"Origin": ORIGIN, "X-API-Key": "kb_nope"}),
        "revoked key": (
            TestClient(world.app),
            {"Origin": ORIGIN, "Authorization": f"Bearer {revoked}"},
        ),
        "made-up cookie": (
            TestClient(world.app, cookies={settings.session_cookie_name: "forged"}),
            {"Origin": ORIGIN},
        ),
        "expired session": (stale, {"Origin": ORIGIN}),
    }
    checked = 0
    for name, (client, headers) in callers.items():
        for key in PLAN:
            method, path = key
            if method == WS:
                code = ws_refusal(client, PLAN[key](target, etag)[0], headers)
                assert code == 1008, (name, path, code)
            else:
                response = send(
                    client,
                    key,
                    target,
                    etag,
                    headers=headers | {"Accept": "application/json"},
                )
                assert response.status_code == 401, (name, key, response.status_code)
                assert_error_model(response)
            checked += 1
    assert checked == len(callers) * len(PLAN)
    assert dash_world.rows() == before
    # a browser without a session gets the sign-in page instead of the JSON error
    page = TestClient(world.app).get("/viser/", headers={"Accept": "text/html"})
    assert page.status_code == 401 and "/api/auth/login" in page.text


def test_websocket_needs_an_allowed_origin(dash_world: DashWorld) -> None:
    client = dash_world.world.login("clinician_a")
    del client.headers["Origin"]
    for path in ("/viser", "/viser/"):
        assert ws_refusal(client, path, {}) == 1008
        assert ws_refusal(client, path, {"Origin": "https://evil.example"}) == 1008
        assert ws_refusal(client, path, {"Origin": ORIGIN}) is None  # the positive control


def test_read_only_key_cannot_change_anything(dash_world: DashWorld) -> None:
    """A read key on its own clinic's patient: every state-changing route 403, nothing stored.
    The same requests with the read-write key then succeed (they were valid)."""
    world = dash_world.world
    target = dash_world.targets["A"]
    read = TestClient(world.app, headers=world.key_headers("A:read"))
    write = TestClient(world.app, headers=world.key_headers("A:read-write"))
    before, etag = dash_world.rows(), dash_world.etag("A")
    for key in STATE_CHANGING:
        if key in READ_SCOPE_WRITES:
            continue
        response = send(read, key, target, etag)
        assert response.status_code == 403, (key, response.status_code, response.text)
        assert_error_model(response)
    assert dash_world.rows() == before and dash_world.etag("A") == etag
    for key in STATE_CHANGING:
        if key in OWN_CREDENTIALS:
            continue
        response = send(write, key, target, dash_world.etag("A"))
        assert 200 <= response.status_code < 300, (key, response.status_code, response.text)


def test_cookie_writes_need_an_allowed_origin_on_every_route(dash_world: DashWorld) -> None:
    """CSRF: a session cookie without an allowed Origin (or Referer) changes nothing, on every
    state-changing route; with the Origin the same requests succeed."""
    world = dash_world.world
    target = dash_world.targets["A"]
    client = world.login("clinician_a")
    del client.headers["Origin"]
    before, etag = dash_world.rows(), dash_world.etag("A")
    for key in STATE_CHANGING:
        for headers in ({}, {"Origin": "https://evil.example"}, {"Referer": "https://evil/x"}):
            response = send(client, key, target, etag, headers=headers)
            assert response.status_code == 403, (key, headers, response.status_code)
            assert_error_model(response)
    assert dash_world.rows() == before and dash_world.etag("A") == etag
    for key in STATE_CHANGING:
        if key in OWN_CREDENTIALS:
            continue
        response = send(client, key, target, dash_world.etag("A"), headers={"Origin": ORIGIN})
        assert 200 <= response.status_code < 300, (key, response.status_code, response.text)
    evil_login = TestClient(world.app).post(
        "/api/auth/login",
        json={"username": "clinician_a", "password": "correct horse battery staple"},
        headers={"Origin": "https://evil.example"},
    )
    assert evil_login.status_code == 403


#: Routes without a clinic resource in the path, and how the matrix checks them instead.
BY_CONTENT = {
    ("GET", "/api/auth/me"),  # the caller's own clinic
    ("POST", "/api/auth/logout"),  # the caller's own session
    ("POST", "/api/auth/sign-out"),
    ("POST", "/api/auth/password"),  # the caller's own password
    ("GET", "/api/patients"),  # must not list B's patient
    ("GET", "/api/patients.csv"),
    ("POST", "/api/patients"),  # creates in the caller's clinic (codes are per clinic)
    ("POST", "/api/patients/import"),  # the same: an export moves into the caller's clinic
    ("GET", "/api/dashboard/sessions"),  # must not list B's session
    ("GET", "/api/audit"),  # must not show B's entries
    ("GET", "/api/audit.csv"),
    ("GET", "/viser"),  # the page; what a session shows is the caller's clinic (below)
    ("GET", "/viser/{path:path}"),
    (WS, "/viser"),
    (WS, "/viser/"),
}


def test_cross_clinic_matrix(dash_world: DashWorld) -> None:
    """Clinic A's sessions and keys against clinic B's patient, versions, uploads, exports,
    simulations, jobs, dashboard session and audit: never 2xx, B unchanged."""
    world = dash_world.world
    b = dash_world.targets["B"]
    callers = {
        "clinician session": world.login("clinician_a"),
        "admin session": world.login("admin_a"),
        "read-write key": TestClient(world.app, headers=world.key_headers("A:read-write")),
        "read key": TestClient(world.app, headers=world.key_headers("A:read")),
    }
    b_etag = dash_world.etag("B")
    b_versions = world.client.get(
        f"/api/patients/{b.code}/versions", headers=world.key_headers("B:read")
    ).json()
    scoped = [key for key in PLAN if key not in BY_CONTENT]
    assert all("{" in path for _, path in scoped)
    for name, client in callers.items():
        for key in scoped:
            response = send(client, key, b, b_etag)
            assert response.status_code in (403, 404), (name, key, response.status_code)
            assert_error_model(response)
        assert b.code not in client.get("/api/patients?archived=true").text
        assert b.code not in client.get("/api/patients.csv?archived=true").text
        # dashboard sessions are listed to their own user only (clinic and user)
        sessions = client.get("/api/dashboard/sessions").json()
        mine = [dash_world.targets["A"].session_id] if name == "clinician session" else []
        assert [s["session_id"] for s in sessions] == mine
        assert client.get("/api/auth/me").json()["clinic"] == "Clinic A"
    audit = callers["admin session"].get("/api/audit?limit=1000")
    assert audit.status_code == 200 and b.code not in audit.text
    assert b.code not in callers["admin session"].get("/api/audit.csv").text
    # B's patient is exactly as it was, and B still sees it
    assert dash_world.etag("B") == b_etag
    after = world.client.get(
        f"/api/patients/{b.code}/versions", headers=world.key_headers("B:read")
    )
    assert after.json() == b_versions
    # positive control: B's own read-write key gets 2xx for the same requests
    own = TestClient(world.app, headers=world.key_headers("B:read-write"))
    owner = world.login("clinician_b")  # a dashboard session is its own user's only
    for key in scoped:
        client = owner if "{session_id}" in key[1] else own
        response = send(client, key, b, dash_world.etag("B"))
        assert 200 <= response.status_code < 300, (key, response.status_code, response.text)


def test_foreign_uploads_cannot_be_referenced_by_hash(dash_world: DashWorld) -> None:
    """Knowing B's file hash does not let A use it: blobs are looked up in A's clinic only."""
    world = dash_world.world
    a, b = dash_world.targets["A"], dash_world.targets["B"]
    assert a.sha256 == b.sha256  # the same shipped file, stored once per clinic
    headers = world.key_headers("B:read-write")
    other = world.client.put(
        f"/api/patients/{b.code}/laxity/intact/ie?file_name=ie.csv",
        content=LAXITY_IE,
        headers=headers | {"If-Match": dash_world.etag("B"), "Content-Type": "text/csv"},
    )
    assert other.status_code == 200, other.text
    sha = other.json()["sha256"]
    profile = world.client.get(
        f"/api/patients/{a.code}", headers=world.key_headers("A:read")
    ).json()["profile"]
    profile["laxity"]["intact"]["ie"] = {"source": "upload", "sha256": sha, "file_name": "x.csv"}
    before = dash_world.rows()
    response = world.client.put(
        f"/api/patients/{a.code}",
        json={"profile": profile},
        headers=world.key_headers("A:read-write") | {"If-Match": dash_world.etag("A")},
    )
    assert response.status_code == 422, response.text
    assert dash_world.rows() == before
    fetched = world.client.get(
        f"/api/patients/{a.code}/files/{sha}", headers=world.key_headers("A:read")
    )
    assert fetched.status_code == 404


def test_audit_entries_of_the_walk_stay_in_their_clinic(dash_world: DashWorld) -> None:
    db = dash_world.world.app.state.db
    with db.read() as session:
        rows = session.execute(select(AuditEntry.clinic_id, AuditEntry.target)).all()
    ids = dash_world.world.clinic_ids
    for clinic_id, target in rows:
        if re.search(r"patient:B-", target):
            assert clinic_id == ids["B"], target
        if re.search(r"patient:A-", target):
            assert clinic_id == ids["A"], target
