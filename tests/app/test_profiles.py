"""Profiles through the REST API on SQLite and PostgreSQL: versions, ETags, export/import."""

from __future__ import annotations

import json
import threading
from typing import Any

import pytest
from sqlalchemy import text

from tests.app.conftest import World

WRITE = "A:read-write"


def create(world: World, code: str = "P-0001", **profile: Any) -> dict[str, Any]:
    response = world.client.post(
        "/api/patients", json={"code": code, "profile": profile}, headers=world.key_headers(WRITE)
    )
    assert response.status_code == 201, response.text
    assert response.headers["ETag"] == response.json()["etag"]
    return response.json()


def put(world: World, code: str, profile: dict[str, Any], etag: str | None) -> Any:
    headers = world.key_headers(WRITE) | ({"If-Match": etag} if etag is not None else {})
    return world.client.put(f"/api/patients/{code}", json={"profile": profile}, headers=headers)


def test_create_read_update_versions_diff_restore(world: World) -> None:
    created = create(world, body_weight_kg=70.0, notes="first")
    assert created["version"] == 1
    assert created["profile"]["settings"]["gamma_ap_n_per_mm"] == 4.0  # thesis Sec. 5.2 default
    read = world.client.get("/api/patients/P-0001", headers=world.key_headers("A:read"))
    assert read.status_code == 200
    assert read.json()["profile"] == created["profile"]

    profile = dict(created["profile"], body_weight_kg=81.0, notes="second")
    missing = put(world, "P-0001", profile, None)
    assert missing.status_code == 428
    assert missing.json()["error"]["code"] == "precondition_required"
    updated = put(world, "P-0001", profile, created["etag"])
    assert updated.status_code == 200, updated.text
    assert updated.json()["version"] == 2
    assert updated.headers["ETag"] != created["etag"]

    stale = put(world, "P-0001", dict(profile, notes="lost"), created["etag"])
    assert stale.status_code == 412
    current = world.client.get("/api/patients/P-0001", headers=world.key_headers("A:read")).json()
    assert current["profile"]["notes"] == "second" and current["version"] == 2

    versions = world.client.get("/api/patients/P-0001/versions", headers=world.key_headers(WRITE))
    assert [v["version"] for v in versions.json()] == [1, 2]
    diff = world.client.get(
        "/api/patients/P-0001/versions/1/diff/2", headers=world.key_headers(WRITE)
    ).json()
    assert {c["path"]: (c["old"], c["new"]) for c in diff["changes"]} == {
        "body_weight_kg": (70.0, 81.0),
        "notes": ("first", "second"),
    }

    restored = world.client.post(
        "/api/patients/P-0001/versions/1/restore",
        headers=world.key_headers(WRITE) | {"If-Match": updated.json()["etag"]},
    )
    assert restored.status_code == 200, restored.text
    assert restored.json()["version"] == 3
    assert restored.json()["profile"] == created["profile"]
    old = world.client.get("/api/patients/P-0001/versions/2", headers=world.key_headers(WRITE))
    assert old.json()["profile"]["notes"] == "second"  # history is immutable


def test_archive_hides_from_list_and_blocks_writes(world: World) -> None:
    created = create(world)
    archived = world.client.delete(
        "/api/patients/P-0001", headers=world.key_headers(WRITE) | {"If-Match": created["etag"]}
    )
    assert archived.status_code == 200 and archived.json()["archived"] is True
    listed = world.client.get("/api/patients", headers=world.key_headers(WRITE)).json()
    assert listed == []
    with_archived = world.client.get(
        "/api/patients?archived=true", headers=world.key_headers(WRITE)
    ).json()
    assert [p["code"] for p in with_archived] == ["P-0001"]
    blocked = put(world, "P-0001", created["profile"], archived.json()["etag"])
    assert blocked.status_code == 409


@pytest.mark.parametrize(
    "bad",
    [
        {"settings": {"priority_r": 1.5}},
        {"settings": {"f_max_n": 81.0}},
        {"settings": {"slew_rate_n_per_s": 10.0}},
        {"settings": {"gamma_ap_n_per_mm": 20.5}},
        {"settings": {"controller": "pid"}},
        {"body_weight_kg": 300.5},
        {"body_weight_kg": 0.0},
        {"knee_side": "both"},
        {"brace": {"geometry": "../../etc/passwd"}},
        {"settings": {"soft_limits": [{"flexion_deg": 60}, {"flexion_deg": 30}]}},
        {"controller": {"r": 1.0}},
        {"unknown_field": 1},
    ],
)
def test_invalid_profiles_are_refused_with_problems(world: World, bad: dict[str, Any]) -> None:
    response = world.client.post(
        "/api/patients", json={"code": "P-0002", "profile": bad}, headers=world.key_headers(WRITE)
    )
    assert response.status_code == 422
    body = response.json()["error"]
    assert body["problems"] and all("reason" in p for p in body["problems"])
    assert world.client.get("/api/patients", headers=world.key_headers(WRITE)).json() == []


def test_export_import_round_trip(world: World) -> None:
    create(world, notes="moves to clinic B", body_weight_kg=64.5)
    exported = world.client.get("/api/patients/P-0001/export", headers=world.key_headers(WRITE))
    assert exported.status_code == 200
    document = exported.json()
    assert document["format"] == "kneebrace-profile"
    imported = world.client.post(
        "/api/patients/import", json=document, headers=world.key_headers("B:read-write")
    )
    assert imported.status_code == 201, imported.text
    assert imported.json()["profile"] == document["profile"]
    assert imported.json()["clinic"] == "Clinic B"
    again = world.client.post(
        "/api/patients/import", json=document, headers=world.key_headers("B:read-write")
    )
    assert again.status_code == 409


def test_concurrent_writes_with_one_etag(world: World) -> None:
    """Two real threads write with the same ETag: exactly one 200 and one 412."""
    created = create(world)
    barrier = threading.Barrier(2)
    statuses: list[int] = []

    def write(note: str) -> None:
        barrier.wait()
        response = put(world, "P-0001", dict(created["profile"], notes=note), created["etag"])
        statuses.append(response.status_code)

    threads = [threading.Thread(target=write, args=(n,)) for n in ("left", "right")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(statuses) == [200, 412]
    versions = world.client.get("/api/patients/P-0001/versions", headers=world.key_headers(WRITE))
    assert [v["version"] for v in versions.json()] == [1, 2]


def test_audit_log_is_append_only_in_the_database(world: World) -> None:
    create(world)
    db = world.app.state.db
    for statement in ("UPDATE audit_log SET outcome = 'x'", "DELETE FROM audit_log"):
        with pytest.raises(Exception, match="append-only"), db.engine.begin() as conn:
            conn.execute(text(statement))
    for statement in ("UPDATE profile_versions SET comment = 'x'", "DELETE FROM profile_versions"):
        with pytest.raises(Exception, match="append-only"), db.engine.begin() as conn:
            conn.execute(text(statement))
    admin = world.login("admin_a")
    entries = admin.get("/api/audit").json()
    actions = {e["action"] for e in entries}
    assert {"patient.create", "auth.login", "apikey.use"} <= actions


def _patch(world: World, code: str, body: Any, etag: str | None, **headers: str) -> Any:
    headers = world.key_headers(WRITE) | {"Content-Type": "application/merge-patch+json"} | headers
    if etag is not None:
        headers["If-Match"] = etag
    content = body if isinstance(body, bytes) else json.dumps(body).encode()
    return world.client.patch(f"/api/patients/{code}", content=content, headers=headers)


def test_patch_is_a_json_merge_patch_with_the_etag_rules(world: World) -> None:
    created = create(world, body_weight_kg=70.0, notes="first")
    # Nested objects merge: one setting changes, the others stay.
    patched = _patch(world, "P-0001", {"settings": {"priority_r": 0.5}}, created["etag"])
    assert patched.status_code == 200, patched.text
    profile = patched.json()["profile"]
    assert profile["settings"]["priority_r"] == 0.5
    assert profile["settings"]["gamma_ap_n_per_mm"] == 4.0 and profile["body_weight_kg"] == 70.0
    assert patched.json()["version"] == 2
    assert _patch(world, "P-0001", {"notes": "x"}, None).status_code == 428
    assert _patch(world, "P-0001", {"notes": "x"}, created["etag"]).status_code == 412
    etag = patched.json()["etag"]
    # null deletes (RFC 7396); a field a profile needs cannot be deleted
    gone = _patch(world, "P-0001", {"settings": {"priority_r": None}}, etag)
    assert gone.status_code == 422 and "settings.priority_r" in gone.text
    # the merged result is validated like any profile; nothing stored on refusal
    assert _patch(world, "P-0001", {"settings": {"priority_r": 2}}, etag).status_code == 422
    assert _patch(world, "P-0001", [1, 2], etag).status_code == 422
    assert _patch(world, "P-0001", b"{", etag).status_code == 422
    wrong_type = _patch(world, "P-0001", {"notes": "x"}, etag, **{"Content-Type": "text/plain"})
    assert wrong_type.status_code == 415
    versions = world.client.get("/api/patients/P-0001/versions", headers=world.key_headers(WRITE))
    assert [v["version"] for v in versions.json()] == [1, 2]


def test_put_needs_every_field_so_nothing_is_reset_silently(world: World) -> None:
    created = create(world, body_weight_kg=70.0, notes="keep me")
    partial = put(world, "P-0001", {"notes": "only this"}, created["etag"])
    assert partial.status_code == 422
    assert "body_weight_kg" in partial.text and "PATCH" in partial.text
    current = world.client.get("/api/patients/P-0001", headers=world.key_headers(WRITE)).json()
    assert current["profile"]["body_weight_kg"] == 70.0 and current["version"] == 1


def test_a_version_1_profile_reads_as_version_2_and_diffs_by_meaning(sqlite_world: World) -> None:
    """Profiles stored by kneebrace 0.1 are never rewritten; every read upgrades them."""
    from app.db.models import Patient, ProfileVersion

    world = sqlite_world
    created = create(world)
    v1 = {
        "knee_side": "right",
        "body_weight_kg": 87.5,
        "controller": {
            "r": 0.5,
            "gamma_ap": 4.0,
            "gamma_ie": 1.0,
            "inverse_plant": True,
            "f_max_n": 80.0,
            "slew_rate_n_per_s": 1280.0,
            "soft_limits": [],
        },
    }
    with world.app.state.db.write() as session:
        patient = session.query(Patient).filter_by(code="P-0001").one()
        row = session.query(ProfileVersion).filter_by(patient_id=patient.id, version=1).one()
        row_id = row.id
    with world.app.state.db.engine.begin() as connection:  # as 0.1 stored it
        connection.execute(text("DROP TRIGGER IF EXISTS profile_versions_no_update"))
        connection.execute(
            text("UPDATE profile_versions SET data = :d WHERE id = :i"),
            {"d": json.dumps(v1), "i": row_id},
        )
    read = world.client.get("/api/patients/P-0001", headers=world.key_headers(WRITE)).json()
    assert read["profile"]["format_version"] == 2
    assert read["profile"]["settings"]["priority_r"] == 0.5
    updated = put(world, "P-0001", read["profile"] | {"notes": "v2"}, created["etag"])
    assert updated.status_code == 200, updated.text
    diff = world.client.get(
        "/api/patients/P-0001/versions/1/diff/2", headers=world.key_headers(WRITE)
    ).json()
    assert [c["path"] for c in diff["changes"]] == ["notes"]
