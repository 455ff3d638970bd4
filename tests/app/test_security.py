"""Login, lockout, sessions, API keys, first start, the audit log and CSV escaping (the
route-by-route walks are in test_route_walk.py)."""

from __future__ import annotations

import io
import re
from datetime import UTC, datetime, timedelta
from pathlib import Path

from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st
from sqlalchemy import select, text, update

from app.core.text import printable
from app.db.models import ApiKey, BrowserSession, User
from app.main import create_app
from app.services import accounts
from app.services.bootstrap import first_start
from app.services.profiles import FORMULA_PREFIXES, escape_csv_cell
from tests.app.conftest import ORIGIN, PASSWORD, World, make_settings


def test_login_cookie_me_logout_and_error_shape(sqlite_world: World) -> None:
    client = TestClient(sqlite_world.app, headers={"Origin": ORIGIN})
    response = client.post(
        "/api/auth/login", json={"username": "clinician_a", "password": PASSWORD}
    )
    assert response.status_code == 200
    cookie = response.headers["set-cookie"].lower()
    assert "httponly" in cookie and "samesite=strict" in cookie
    me = client.get("/api/auth/me").json()
    assert me["role"] == "clinician" and me["clinic"] == "Clinic A" and me["via"] == "session"
    assert client.post("/api/auth/logout").status_code == 204
    after = client.get("/api/auth/me")
    assert after.status_code == 401
    assert set(after.json()) == {"error"} and after.json()["error"]["code"] == "unauthorized"
    missing = client.get("/api/nothing-here")
    assert missing.status_code == 404 and "error" in missing.json()


def test_failed_logins_lock_the_account_and_are_audited(sqlite_world: World) -> None:
    client = TestClient(sqlite_world.app)
    for _ in range(5):
        bad = client.post("/api/auth/login", json={"username": "clinician_a", "password": "nope"})
        assert bad.status_code == 401
    locked = client.post("/api/auth/login", json={"username": "clinician_a", "password": PASSWORD})
    assert locked.status_code == 429
    assert int(locked.headers["Retry-After"]) > 0
    admin = sqlite_world.login("admin_a")
    outcomes = [e["outcome"] for e in admin.get("/api/audit").json() if e["action"] == "auth.login"]
    assert outcomes.count("failed") == 5 and outcomes.count("locked") == 0
    # Attempts on a locked account are counted, not written one audit row each.
    counted = accounts.failed_logins(sqlite_world.app.state.db)
    assert [(r["username"], r["reason"], r["count"]) for r in counted] == [
        ("clinician_a", "locked", 1)
    ]


def test_cookie_writes_need_an_allowed_origin(sqlite_world: World) -> None:
    client = sqlite_world.login("clinician_a")
    body = {"code": "P-0001", "profile": {}}
    del client.headers["Origin"]
    assert client.post("/api/patients", json=body).status_code == 403
    evil = client.post("/api/patients", json=body, headers={"Origin": "https://evil.example"})
    assert evil.status_code == 403
    via_referer = client.post("/api/patients", json=body, headers={"Referer": ORIGIN + "/app"})
    assert via_referer.status_code == 201
    assert client.get("/api/patients").status_code == 200  # reads need no Origin
    # API keys carry no ambient credentials: no Origin needed.
    keyed = sqlite_world.client.post(
        "/api/patients",
        json={"code": "P-0002", "profile": {}},
        headers=sqlite_world.key_headers("A:read-write"),
    )
    assert keyed.status_code == 201


def test_idle_session_expires(sqlite_world: World) -> None:
    client = sqlite_world.login("clinician_a")
    assert client.get("/api/auth/me").status_code == 200
    db = sqlite_world.app.state.db
    idle = sqlite_world.app.state.settings.session_idle_timeout_s
    with db.write() as session:
        session.execute(
            update(BrowserSession).values(
                last_seen_at=datetime.now(UTC) - timedelta(seconds=idle + 5)
            )
        )
    assert client.get("/api/auth/me").status_code == 401
    with db.read() as session:
        assert session.scalars(select(BrowserSession)).all() == []


def test_api_key_scopes_revocation_and_hashing(sqlite_world: World) -> None:
    world = sqlite_world
    read_only = world.client.post(
        "/api/patients", json={"code": "P-0001", "profile": {}}, headers=world.key_headers("A:read")
    )
    assert read_only.status_code == 403
    x_api_key = world.client.get("/api/patients", headers={"X-API-Key": world.keys["A:read"]})
    assert x_api_key.status_code == 200
    db = world.app.state.db
    with db.read() as session:
        stored = " ".join(k.key_sha256 + k.prefix for k in session.scalars(select(ApiKey)))
    assert all(key not in stored for key in world.keys.values())
    from app.services import accounts

    key_id = next(k["id"] for k in accounts.list_api_keys(db) if k["name"] == "read")
    accounts.revoke_api_key(db, int(str(key_id)))
    assert world.client.get("/api/patients", headers=world.key_headers("A:read")).status_code == 401


def test_first_start_prints_one_time_password_once(tmp_path: Path) -> None:
    settings = make_settings(tmp_path)
    app = create_app(settings)
    out = io.StringIO()
    first_start(app.state.db, settings, app.state.profiles, stream=out)
    match = re.search(r"one-time password: (\S+)", out.getvalue())
    assert match is not None
    password = match.group(1)
    again = io.StringIO()
    first_start(app.state.db, settings, app.state.profiles, stream=again)
    assert again.getvalue() == ""
    with app.state.db.read() as session:
        user = session.scalars(select(User).where(User.username == "admin")).one()
        assert user.role == "admin" and password not in user.password_hash
    with app.state.db.engine.connect() as conn:
        dump = "\n".join(conn.connection.iterdump())
    assert password not in dump
    with TestClient(app) as client:
        login = client.post("/api/auth/login", json={"username": "admin", "password": password})
        assert login.status_code == 200


def test_demo_patient_imported_on_first_start(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, import_examples=True)
    app = create_app(settings)
    first_start(app.state.db, settings, app.state.profiles, stream=io.StringIO())
    with app.state.db.engine.connect() as conn:
        codes = [r[0] for r in conn.execute(text("SELECT code FROM patients"))]
    assert codes == ["DEMO-001"]
    from app.security import Principal

    demo = Principal(None, 1, "admin", "session", "read", "test")
    profile = app.state.profiles.get_profile(demo, "DEMO-001")["profile"]
    assert profile["body_weight_kg"] == 87.5
    assert profile["laxity"]["intact"]["ap"]["name"] == "cadaver C926B_R"
    assert profile["gait"] == {"source": "default"}


# --- clinic boundary -----------------------------------------------------------------------
def _b_resources(world: World) -> dict[str, str]:
    headers = world.key_headers("B:read-write")
    created = world.client.post(
        "/api/patients", json={"code": "B-0001", "profile": {}}, headers=headers
    ).json()
    laxity = Path("kneebrace/data/laxity/acl_intact_ap.csv").read_bytes()
    upload = world.client.put(
        "/api/patients/B-0001/laxity/intact/ap?file_name=b.csv",
        content=laxity,
        headers=headers | {"If-Match": created["etag"], "Content-Type": "text/csv"},
    )
    assert upload.status_code == 200, upload.text
    return {
        "code": "B-0001",
        "sha256": upload.json()["sha256"],
        "etag": upload.json()["patient"]["etag"],
    }


def test_audit_log_is_per_clinic_and_admin_only(sqlite_world: World) -> None:
    _b_resources(sqlite_world)
    admin_a = sqlite_world.login("admin_a")
    targets = {e["target"] for e in admin_a.get("/api/audit").json()}
    assert not any("B-0001" in t for t in targets)
    assert sqlite_world.login("clinician_a").get("/api/audit").status_code == 403
    keyed = sqlite_world.client.get("/api/audit", headers=sqlite_world.key_headers("A:read-write"))
    assert keyed.status_code == 403


# --- CSV formula injection ------------------------------------------------------------------
@settings(max_examples=200, deadline=None)
@given(st.text(max_size=30))
def test_escaped_cells_never_start_a_formula(value: str) -> None:
    cell = escape_csv_cell(value)
    if cell.startswith(FORMULA_PREFIXES):
        float(cell)  # only plain numbers such as "-3.5" may keep a leading sign
    shown = printable(value)  # control characters neutralised (tests/app/test_hardening.py)
    assert cell.removeprefix("'") == shown or cell == shown


def test_exported_csv_neutralises_formulas(sqlite_world: World) -> None:
    headers = sqlite_world.key_headers("A:read-write")
    for code, note in (
        ("P-0001", '=HYPERLINK("http://x")'),
        ("P-0002", "@SUM(A1)"),
        ("P-0003", "\tcmd"),
    ):
        created = sqlite_world.client.post(
            "/api/patients", json={"code": code, "profile": {"notes": note}}, headers=headers
        )
        assert created.status_code == 201
    import csv

    text_csv = sqlite_world.client.get("/api/patients.csv", headers=headers).text
    rows = list(csv.DictReader(io.StringIO(text_csv)))
    assert [r["notes"] for r in rows] == ['\'=HYPERLINK("http://x")', "'@SUM(A1)", "'\tcmd"]
    assert rows[0]["body_weight_kg"] == "87.5"
