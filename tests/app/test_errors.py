"""One error model for every 4xx/5xx: ``{"error": {"code", "message", "problems"}}``, from the
routes, FastAPI's validation, Starlette's routing, the body-size middleware, a crash (500) and
the dashboard proxy; and the audit log records who did what, when, with which outcome."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.schemas import ErrorBody
from app.services.errors import Unavailable
from tests.app.conftest import ORIGIN, PASSWORD, World

WRITE = "A:read-write"


def assert_error(response: Any, status: int, code: str | None = None) -> dict[str, Any]:
    assert response.status_code == status, (response.status_code, response.text)
    assert response.headers["content-type"].startswith("application/json")
    body = response.json()
    assert set(body) == {"error"} and set(body["error"]) == {"code", "message", "problems"}
    ErrorBody.model_validate(body)
    if code is not None:
        assert body["error"]["code"] == code, body
    return dict(body["error"])


def test_every_kind_of_error_has_the_one_shape(sqlite_world: World) -> None:
    world = sqlite_world
    client = world.client
    rw = world.key_headers(WRITE)
    created = client.post("/api/patients", json={"code": "P-0001", "profile": {}}, headers=rw)
    etag = created.json()["etag"]
    put: dict[str, Any] = {"profile": created.json()["profile"]}

    assert_error(client.get("/api/patients"), 401, "unauthorized")
    assert_error(client.post("/api/patients", json=put, headers=world.key_headers("A:read")), 403)
    assert_error(client.get("/api/patients/NOPE-1", headers=rw), 404, "not_found")
    assert_error(client.get("/no/such/path", headers=rw), 404, "not_found")
    assert_error(client.post("/api/patients/P-0001", headers=rw), 405, "method_not_allowed")
    assert_error(
        client.patch("/api/patients/P-0001", content=b"{}", headers=rw | {"If-Match": etag}),
        415,
        "unsupported_media_type",
    )
    assert_error(
        client.put("/api/patients/P-0001", json={"profile": {}}, headers=rw | {"If-Match": etag}),
        422,
        "invalid_request",
    )
    assert_error(
        client.post("/api/patients", json={"code": "P-0001", "profile": {}}, headers=rw),
        409,
        "conflict",
    )
    client.put("/api/patients/P-0001", json=put, headers=rw | {"If-Match": etag})
    stale = client.put("/api/patients/P-0001", json=put, headers=rw | {"If-Match": etag})
    assert_error(stale, 412, "precondition_failed")
    assert stale.headers["ETag"] != etag  # the current one, to re-read
    limit = world.app.state.settings.max_upload_bytes
    assert_error(
        client.put(
            "/api/patients/P-0001/laxity/intact/ap",
            content=b"x" * (limit + 1),
            headers=rw | {"If-Match": etag, "Content-Type": "text/csv"},
        ),
        413,
        "payload_too_large",
    )
    assert_error(
        client.post("/api/patients/import", content=b"{" + b" " * 6 * limit + b"}", headers=rw),
        413,
        "payload_too_large",
    )
    bad = assert_error(
        client.post("/api/patients", json={"code": "P-0002", "profile": {"x": 1}}, headers=rw),
        422,
        "invalid_request",
    )
    assert bad["problems"] and all(p["reason"] for p in bad["problems"])
    assert_error(
        client.post("/api/patients", content=b"{not json", headers=rw), 422, "invalid_request"
    )
    assert_error(client.put("/api/patients/P-0001", json=put, headers=rw), 428)
    for _ in range(world.app.state.settings.login_max_failures):
        client.post("/api/auth/login", json={"username": "clinician_a", "password": "nope"})
    assert_error(
        client.post("/api/auth/login", json={"username": "clinician_a", "password": PASSWORD}),
        429,
    )


def test_crashes_and_unavailable_engines_keep_the_shape(
    sqlite_world: World, monkeypatch: pytest.MonkeyPatch
) -> None:
    world = sqlite_world
    rw = world.key_headers(WRITE)
    world.client.post("/api/patients", json={"code": "P-0001", "profile": {}}, headers=rw)
    profiles = world.app.state.profiles

    def crash(*_: Any, **__: Any) -> Any:
        raise RuntimeError("a bug: secret detail /etc/passwd")

    monkeypatch.setattr(profiles, "list_versions", crash)
    client = TestClient(world.app, raise_server_exceptions=False)
    error = assert_error(client.get("/api/patients/P-0001/versions", headers=rw), 500)
    assert error["code"] == "internal_error" and "secret" not in error["message"]

    def unavailable(*_: Any, **__: Any) -> Any:
        raise Unavailable("kneebrace.simulation is not available in this build")

    monkeypatch.setattr(world.app.state.simulations, "run", unavailable)
    assert_error(
        client.post("/api/patients/P-0001/simulations", json={"duration_s": 0.1}, headers=rw),
        503,
        "unavailable",
    )


def test_dashboard_proxy_errors_use_the_model_unless_a_browser_asks_for_html(
    tmp_path: Any,
) -> None:
    from app.main import create_app
    from tests.app.conftest import make_settings, populate

    app = create_app(make_settings(tmp_path, dashboard=True))
    with TestClient(app) as client:
        world = populate(client)
        assert_error(client.get("/viser/", headers={"Accept": "application/json"}), 401)
        assert_error(client.get("/viser/"), 401)  # no Accept at all: an API client
        page = client.get("/viser/", headers={"Accept": "text/html,application/xhtml+xml"})
        assert page.status_code == 401 and page.headers["content-type"].startswith("text/html")
        session = world.login("clinician_a")
        assert_error(session.get("/viser/../../etc/passwd"), 404)
        assert_error(session.get("/viser/a/%2e%2e/b"), 404)
        ok = session.get("/viser/", headers={"Accept": "text/html"})
        assert ok.status_code == 200 and ok.headers["content-type"].startswith("text/html")


def test_openapi_documents_the_error_model_on_every_operation(sqlite_world: World) -> None:
    schema = TestClient(sqlite_world.app).get("/openapi.json").json()
    operations = [
        (path, method, op)
        for path, item in schema["paths"].items()
        for method, op in item.items()
        if path.startswith("/api/")
    ]
    assert len(operations) >= 20
    for path, method, op in operations:
        for status in ("401", "404", "422", "500"):
            ref = op["responses"][status]["content"]["application/json"]["schema"]["$ref"]
            assert ref.endswith("/ErrorBody"), (path, method, status)


# --- audit ------------------------------------------------------------------------------------
def test_audit_log_records_who_what_when_and_outcome(sqlite_world: World) -> None:
    """Logins, failed logins, views, changes, uploads, exports, imports, CSV exports,
    simulations and API-key use each leave an entry; readable by clinic A's admin only."""
    world = sqlite_world
    rw = world.key_headers(WRITE)
    client = world.client
    anonymous = TestClient(world.app, headers={"Origin": ORIGIN})
    anonymous.post("/api/auth/login", json={"username": "clinician_a", "password": "wrong"})
    clinician = world.login("clinician_a")
    created = clinician.post("/api/patients", json={"code": "P-0001", "profile": {}})
    etag = created.json()["etag"]
    clinician.get("/api/patients/P-0001")
    updated = clinician.put(
        "/api/patients/P-0001",
        json={"profile": created.json()["profile"] | {"notes": "n"}},
        headers={"If-Match": etag},
    )
    etag = updated.json()["etag"]
    restored = clinician.post("/api/patients/P-0001/versions/1/restore", headers={"If-Match": etag})
    etag = restored.json()["etag"]
    from tests.app.test_uploads import INTACT_AP

    clinician.put(
        "/api/patients/P-0001/laxity/intact/ap",
        content=INTACT_AP.encode(),
        headers={"If-Match": etag, "Content-Type": "text/csv"},
    )
    document = client.get("/api/patients/P-0001/export", headers=rw).json()
    client.post("/api/patients/import?code=P-0002", json=document, headers=rw)
    client.get("/api/patients.csv", headers=rw)
    etag = client.get("/api/patients/P-0002", headers=rw).json()["etag"]
    client.delete("/api/patients/P-0002", headers=rw | {"If-Match": etag})
    clinician.post("/api/auth/logout")

    admin = world.login("admin_a")
    entries = admin.get("/api/audit?limit=1000").json()
    seen = {(e["action"], e["outcome"]) for e in entries}
    expected = {
        ("auth.login", "failed"),
        ("auth.login", "ok"),
        ("auth.logout", "ok"),
        ("patient.create", "ok"),
        ("profile.view", "ok"),
        ("profile.update", "ok"),
        ("profile.restore", "ok"),
        ("upload.laxity", "ok"),
        ("profile.export", "ok"),
        ("profile.import", "ok"),
        ("patients.export_csv", "ok"),
        ("patient.archive", "ok"),
        ("apikey.use", "ok"),
    }
    assert expected <= seen, expected - seen
    for entry in entries:
        assert entry["actor"] and entry["at"] and entry["outcome"]
    actors = {e["action"]: e["actor"] for e in entries}
    assert actors["profile.update"] == "user:clinician_a"
    assert actors["profile.import"].startswith("apikey:") and actors["profile.import"].endswith(
        ":read-write"
    )
    ids = [e["id"] for e in entries]
    assert ids == sorted(ids, reverse=True)  # newest first
    assert world.login("clinician_a").get("/api/audit").status_code == 403
    assert client.get("/api/audit", headers=rw).status_code == 403
    assert world.login("admin_b").get("/api/audit").json()[0]["actor"] == "user:admin_b"
