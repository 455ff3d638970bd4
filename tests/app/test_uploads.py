"""Hostile uploads are refused or neutralised and store nothing (row counts unchanged)."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import pytest

from tests.app.conftest import World

LAXITY = Path(__file__).resolve().parents[2] / "kneebrace" / "data" / "laxity"
INTACT_AP = (LAXITY / "acl_intact_ap.csv").read_text()
WRITE = "A:read-write"


@pytest.fixture
def patient(sqlite_world: World) -> tuple[World, str]:
    created = sqlite_world.client.post(
        "/api/patients",
        json={"code": "P-0001", "profile": {}},
        headers=sqlite_world.key_headers(WRITE),
    )
    return sqlite_world, created.json()["etag"]


def _upload(
    world: World,
    etag: str,
    body: str | bytes,
    *,
    path: str = "laxity/intact/ap",
    file_name: str = "lab.csv",
) -> httpx.Response:
    return world.client.put(
        f"/api/patients/P-0001/{path}",
        params={"file_name": file_name},
        content=body.encode() if isinstance(body, str) else body,
        headers=world.key_headers(WRITE) | {"If-Match": etag, "Content-Type": "text/csv"},
    )


def test_valid_laxity_upload_becomes_a_new_version(patient: tuple[World, str]) -> None:
    world, etag = patient
    response = _upload(world, etag, INTACT_AP, file_name="../../etc/passwd")
    assert response.status_code == 200, response.text
    out = response.json()
    ref = out["patient"]["profile"]["laxity"]["intact"]["ap"]
    assert ref["source"] == "upload" and ref["sha256"] == out["sha256"]
    assert ref["file_name"] == "passwd"  # a label only; storage is by sha256
    assert out["patient"]["version"] == 2
    stored = world.client.get(
        f"/api/patients/P-0001/files/{out['sha256']}", headers=world.key_headers(WRITE)
    )
    assert stored.content == INTACT_AP.encode()
    assert not list(world.app.state.settings.data_dir.glob("**/passwd"))


HOSTILE = {
    "nan": INTACT_AP.replace("2.534110668", "nan"),
    "inf": INTACT_AP.replace("1.953006261", "inf"),
    "missing column": "\n".join(",".join(r.split(",")[:2]) for r in INTACT_AP.splitlines()),
    "wrong column": INTACT_AP.replace("ap_force_n", "force"),
    "extra column": INTACT_AP.replace("ap_displacement_mm", "ap_displacement_mm,x", 1),
    "not numbers": INTACT_AP.replace("72.716", "=cmd|' /C calc'!A0"),
    "out of range load": INTACT_AP.replace("72.716", "7271.6"),
    "non-monotone": INTACT_AP.replace("2.534110668", "-9.0"),
    "binary": "\x00\x01\x02",
    "empty": "",
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_hostile_laxity_upload_is_refused_and_nothing_stored(
    patient: tuple[World, str], case: str
) -> None:
    world, etag = patient
    before = world.app.state.profiles.count_rows()
    response = _upload(world, etag, HOSTILE[case])
    assert response.status_code == 422, (case, response.text)
    problems = response.json()["error"]["problems"]
    assert problems and all(p["reason"] for p in problems)
    assert world.app.state.profiles.count_rows() == before
    current = world.client.get("/api/patients/P-0001", headers=world.key_headers(WRITE)).json()
    assert current["etag"] == etag


def test_problems_name_row_and_column(patient: tuple[World, str]) -> None:
    world, etag = patient
    problems = _upload(world, etag, HOSTILE["nan"]).json()["error"]["problems"]
    assert {"row": 1, "column": "ap_displacement_mm"}.items() <= problems[0].items()


def test_upload_needs_if_match_and_fresh_etag(patient: tuple[World, str]) -> None:
    world, etag = patient
    no_etag = world.client.put(
        "/api/patients/P-0001/laxity/intact/ap",
        content=INTACT_AP.encode(),
        headers=world.key_headers(WRITE) | {"Content-Type": "text/csv"},
    )
    assert no_etag.status_code == 428
    assert _upload(world, '"r999"', INTACT_AP).status_code == 412


def test_declared_oversize_body_is_refused_with_413(patient: tuple[World, str]) -> None:
    world, etag = patient
    limit = world.app.state.settings.max_upload_bytes
    before = world.app.state.profiles.count_rows()
    response = _upload(world, etag, b"a" * (limit + 1))
    assert response.status_code == 413
    assert response.json()["error"]["code"] == "payload_too_large"
    assert world.app.state.profiles.count_rows() == before


def test_streamed_oversize_body_stops_early(patient: tuple[World, str]) -> None:
    """A chunked body without Content-Length is cut off at the limit, not read to the end."""
    world, etag = patient
    limit = world.app.state.settings.max_upload_bytes
    chunk = b"x" * 4096
    total_chunks = 50 * limit // len(chunk)
    sent = 0

    async def body() -> AsyncIterator[bytes]:
        nonlocal sent
        for _ in range(total_chunks):
            sent += 1
            yield chunk

    async def go() -> httpx.Response:
        transport = httpx.ASGITransport(app=world.app)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as client:
            return await client.put(
                "/api/patients/P-0001/laxity/intact/ap",
                content=body(),
                headers=world.key_headers(WRITE) | {"If-Match": etag, "Content-Type": "text/csv"},
            )

    response = asyncio.run(go())
    assert response.status_code == 413
    assert sent * len(chunk) <= limit + 2 * len(chunk)
    assert sent < total_chunks


@pytest.mark.parametrize(
    "code", ["../etc", "a", "x" * 40, "P 1", "P%2F..%2F1", "-lead", "P.1", "Ω-1"]
)
def test_odd_patient_codes_are_refused(sqlite_world: World, code: str) -> None:
    headers = sqlite_world.key_headers(WRITE)
    before = sqlite_world.app.state.profiles.count_rows()
    created = sqlite_world.client.post(
        "/api/patients", json={"code": code, "profile": {}}, headers=headers
    )
    assert created.status_code == 422
    read = sqlite_world.client.get(f"/api/patients/{code}", headers=headers)
    assert read.status_code in (404, 422)
    assert sqlite_world.app.state.profiles.count_rows() == before


def test_import_validates_everything_before_storing(sqlite_world: World) -> None:
    world = sqlite_world
    headers = world.key_headers(WRITE)
    created = world.client.post(
        "/api/patients", json={"code": "P-0001", "profile": {}}, headers=headers
    ).json()
    assert _upload(world, created["etag"], INTACT_AP).status_code == 200
    document = world.client.get("/api/patients/P-0001/export", headers=headers).json()
    ((sha, embedded),) = document["files"].items()
    assert embedded["content"] == INTACT_AP
    before = world.app.state.profiles.count_rows()
    tampered = dict(document, code="P-0002")
    tampered["files"] = {sha: dict(embedded, content=HOSTILE["nan"])}
    refused = world.client.post("/api/patients/import", json=tampered, headers=headers)
    assert refused.status_code == 422  # sha256 no longer matches, and the data has a NaN
    assert world.app.state.profiles.count_rows() == before
    ok = world.client.post(
        "/api/patients/import", json=dict(document, code="P-0002"), headers=headers
    )
    assert ok.status_code == 201, ok.text
