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
def patient(world: World) -> tuple[World, str]:
    """Patient P-0001 of clinic A (SQLite and PostgreSQL) and its ETag."""
    created = world.client.post(
        "/api/patients",
        json={"code": "P-0001", "profile": {}},
        headers=world.key_headers(WRITE),
    )
    return world, created.json()["etag"]


@pytest.fixture
def sqlite_patient(sqlite_world: World) -> tuple[World, str]:
    """The same on SQLite only: for checks that refuse before any storage is touched (the
    storage parity is covered by the laxity cases above on both databases)."""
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
    path, _, query = path.partition("?")
    params = dict(p.split("=", 1) for p in query.split("&") if p) | {"file_name": file_name}
    return world.client.put(
        f"/api/patients/P-0001/{path}",
        params=params,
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


# --- gait uploads -----------------------------------------------------------------------------
def _gait_rows() -> list[str]:
    from kneebrace.gait import normative_gait

    gait = normative_gait(duration_s=3.0)  # the engine's normative profile, 2.7 strides
    rows = ["time_s,flexion_deg,ap_force_n,ie_torque_nmm"]
    for i in range(0, gait.n_samples, 20):
        rows.append(
            f"{gait.time_s[i]:.4f},{gait.flexion_deg[i]:.4f},"
            f"{gait.ap_force_n[i]:.4f},{gait.ie_torque_nmm[i]:.4f}"
        )
    return rows


GAIT_ROWS = _gait_rows()
GAIT_CSV = "\n".join(GAIT_ROWS) + "\n"
GAIT_MOT = (
    "\n".join(
        ["walk", "version=1", f"nRows={len(GAIT_ROWS) - 1}", "nColumns=2", "inDegrees=yes"]
        + ["endheader", "time\tknee_angle_r"]
        + [f"{r.split(',')[0]}\t{-float(r.split(',')[1]):.4f}" for r in GAIT_ROWS[1:]]
    )
    + "\n"
)


def _cell(rows: list[str], row: int, column: int, value: str) -> str:
    cells = rows[row].split(",")
    cells[column] = value
    return "\n".join([*rows[:row], ",".join(cells), *rows[row + 1 :]]) + "\n"


HOSTILE_GAIT = {
    "nan": ("csv", _cell(GAIT_ROWS, 5, 1, "nan"), "flexion_deg"),
    "inf": ("csv", _cell(GAIT_ROWS, 5, 2, "inf"), "ap_force_n"),
    "formula": ("csv", _cell(GAIT_ROWS, 5, 3, "=1+2"), "ie_torque_nmm"),
    "missing time column": ("csv", GAIT_CSV.replace("time_s", "t", 1), "time_s"),
    "missing load column": (
        "csv",
        "\n".join(",".join(r.split(",")[:2] + r.split(",")[3:]) for r in GAIT_ROWS),
        "ap_force_n",
    ),
    "time not increasing": ("csv", _cell(GAIT_ROWS, 6, 0, "0.01"), "time_s"),
    "flexion out of range": ("csv", _cell(GAIT_ROWS, 5, 1, "170"), "flexion_deg"),
    "load out of range": ("csv", _cell(GAIT_ROWS, 5, 2, "99999"), "ap_force_n"),
    "mot without endheader": ("mot", GAIT_MOT.replace("endheader", "x"), None),
    "mot with nan": (
        "mot",
        GAIT_MOT.replace(GAIT_MOT.splitlines()[10].split("\t")[1], "nan"),
        None,
    ),
    "mot too short": ("mot", "\n".join(GAIT_MOT.splitlines()[:9]), None),
    "csv as mot": ("mot", GAIT_CSV, None),
}


def test_valid_gait_uploads_csv_and_mot(patient: tuple[World, str]) -> None:
    world, etag = patient
    csv_up = _upload(world, etag, GAIT_CSV, path="gait?format=csv", file_name="walk.csv")
    assert csv_up.status_code == 200, csv_up.text
    gait = csv_up.json()["patient"]["profile"]["gait"]
    assert gait == {
        "source": "upload",
        "sha256": csv_up.json()["sha256"],
        "file_name": "walk.csv",
        "format": "csv",
        "side": None,
        "flexion_sign": "auto",
    }
    etag = csv_up.json()["patient"]["etag"]
    mot_up = _upload(world, etag, GAIT_MOT, path="gait?format=mot", file_name="walk.mot")
    assert mot_up.status_code == 200, mot_up.text
    assert mot_up.json()["patient"]["profile"]["gait"]["format"] == "mot"
    assert mot_up.json()["patient"]["version"] == 3


@pytest.mark.parametrize("case", sorted(HOSTILE_GAIT))
def test_hostile_gait_upload_is_refused_and_nothing_stored(
    sqlite_patient: tuple[World, str], case: str
) -> None:
    world, etag = sqlite_patient
    fmt, body, column = HOSTILE_GAIT[case]
    before = world.app.state.profiles.count_rows()
    response = _upload(world, etag, body, path=f"gait?format={fmt}", file_name=f"walk.{fmt}")
    assert response.status_code == 422, (case, response.text)
    problems = response.json()["error"]["problems"]
    assert problems and all(p["reason"] for p in problems)
    assert all(p["file"] == f"walk.{fmt}" for p in problems)
    if column is not None:
        assert any(column in (p["column"] or "") for p in problems), problems
    assert world.app.state.profiles.count_rows() == before
    current = world.client.get("/api/patients/P-0001", headers=world.key_headers(WRITE)).json()
    assert current["etag"] == etag and current["profile"]["gait"] == {"source": "default"}


# --- hostile JSON bodies ----------------------------------------------------------------------
@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_non_finite_numbers_in_json_are_refused(
    sqlite_patient: tuple[World, str], literal: str
) -> None:
    world, etag = sqlite_patient
    before = world.app.state.profiles.count_rows()
    for path, method, body in (
        ("/api/patients", "POST", '{"code": "P-0002", "profile": {"body_weight_kg": %s}}'),
        ("/api/patients/P-0001", "PUT", '{"profile": {"settings": {"priority_r": %s}}}'),
        ("/api/patients/P-0001/simulations", "POST", '{"flexion_deg": %s}'),
    ):
        response = world.client.request(
            method,
            path,
            content=(body % literal).encode(),
            headers=world.key_headers(WRITE)
            | {"If-Match": etag, "Content-Type": "application/json"},
        )
        assert response.status_code == 422, (path, literal, response.text)
        assert response.json()["error"]["problems"]
    assert world.app.state.profiles.count_rows() == before


def test_huge_json_bodies_are_refused_declared_and_streamed(patient: tuple[World, str]) -> None:
    """Import bodies over 6x the upload limit: 413 from the declared length, and a chunked body
    is cut off while it streams; nothing stored."""
    world, _ = patient
    limit = 6 * world.app.state.settings.max_upload_bytes
    before = world.app.state.profiles.count_rows()
    padding = "x" * (limit + 1)
    document = '{"code": "P-0009", "profile": {"notes": "' + padding + '"}}'
    declared = world.client.post(
        "/api/patients/import",
        content=document.encode(),
        headers=world.key_headers(WRITE) | {"Content-Type": "application/json"},
    )
    assert declared.status_code == 413
    assert declared.json()["error"]["code"] == "payload_too_large"
    chunk = b"x" * 8192
    sent = 0

    async def body() -> AsyncIterator[bytes]:
        nonlocal sent
        yield b'{"code": "P-0009", "profile": {"notes": "'
        for _ in range(20 * limit // len(chunk)):
            sent += 1
            yield chunk

    async def go() -> httpx.Response:
        transport = httpx.ASGITransport(app=world.app)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as client:
            return await client.post(
                "/api/patients/import",
                content=body(),
                headers=world.key_headers(WRITE) | {"Content-Type": "application/json"},
            )

    streamed = asyncio.run(go())
    assert streamed.status_code == 413
    assert streamed.json()["error"]["code"] == "payload_too_large"
    assert sent * len(chunk) <= limit + 2 * len(chunk)
    assert world.app.state.profiles.count_rows() == before


@pytest.mark.parametrize("code", ["..", "..%2F..%2Fetc", "%2e%2e", "P-0001%00", "P-0001;drop"])
def test_odd_codes_on_upload_routes_store_nothing(
    sqlite_patient: tuple[World, str], code: str
) -> None:
    world, etag = sqlite_patient
    before = world.app.state.profiles.count_rows()
    response = world.client.put(
        f"/api/patients/{code}/laxity/intact/ap",
        content=INTACT_AP.encode(),
        headers=world.key_headers(WRITE) | {"If-Match": etag, "Content-Type": "text/csv"},
    )
    assert response.status_code in (404, 422), (code, response.status_code)
    assert set(response.json()) == {"error"}
    assert world.app.state.profiles.count_rows() == before
    assert not list(world.app.state.settings.data_dir.glob("**/*.csv"))


def test_c3d_gait_upload_runs_as_the_cli_runs_it(
    sqlite_patient: tuple[World, str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A binary C3D upload (PUT .../gait?format=c3d) is stored byte for byte, runs through the
    same reader in a REST simulation as `kneebrace simulate --gait` does, and the dashboard
    session accepts the same bytes."""
    import json

    from kneebrace.cli import main
    from tests.c3d_files import one_stride_c3d

    world, etag = sqlite_patient
    content = one_stride_c3d()
    assert not content.isascii()  # binary: not UTF-8 text
    up = _upload(world, etag, content, path="gait?format=c3d&side=left", file_name="lab.c3d")
    assert up.status_code == 200, up.text
    gait = up.json()["patient"]["profile"]["gait"]
    assert (gait["format"], gait["side"], gait["file_name"]) == ("c3d", "left", "lab.c3d")
    headers = world.key_headers(WRITE)
    stored = world.client.get(f"/api/patients/P-0001/files/{up.json()['sha256']}", headers=headers)
    assert stored.status_code == 200 and stored.content == content
    rest = world.client.post(
        "/api/patients/P-0001/simulations", json={"duration_s": 2.0}, headers=headers
    )
    assert rest.status_code == 200, rest.text
    rest_summary = rest.json()["summary"]
    assert rest_summary["sources"]["gait"]["sha256"] == up.json()["sha256"]

    path = tmp_path / "lab.c3d"
    path.write_bytes(content)
    args = ["simulate", "--gait", str(path), "--knee-side", "left", "--duration", "2", "--json"]
    assert main(args) == 0
    cli_summary = json.loads(capsys.readouterr().out)
    for window in ("first_window", "last_window"):
        for key in ("recovery_ap_pct", "recovery_ie_pct"):
            assert rest_summary[window][key] == cli_summary[window][key], (window, key)

    # the text formats still refuse binary bytes; a C3D that is not one names the file
    as_csv = _upload(world, up.json()["patient"]["etag"], content, path="gait?format=csv")
    assert as_csv.status_code == 422 and "UTF-8" in as_csv.text
    fake = _upload(world, up.json()["patient"]["etag"], b"a,b\n1,2\n", path="gait?format=c3d")
    assert fake.status_code == 422 and "not a readable C3D" in fake.text
