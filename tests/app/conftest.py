"""Fixtures for the product tests: a fresh database per test (SQLite in tmp_path, or a fresh
PostgreSQL database when KNEEBRACE_TEST_POSTGRES_URL is set), clinics, users and API keys."""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

from app.core.config import Settings
from app.main import create_app
from app.schemas import ProfileData
from app.services import accounts

ORIGIN = "http://127.0.0.1:8000"
PASSWORD = "correct horse battery staple"
POSTGRES_URL = os.environ.get("KNEEBRACE_TEST_POSTGRES_URL")


@pytest.fixture
def postgres_url() -> Iterator[str]:
    """A brand-new PostgreSQL database for one test, dropped afterwards."""
    if not POSTGRES_URL:
        pytest.skip("KNEEBRACE_TEST_POSTGRES_URL is not set")
    name = f"kneebrace_test_{uuid.uuid4().hex[:12]}"
    admin = create_engine(POSTGRES_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{name}"'))
    url = make_url(POSTGRES_URL).set(database=name).render_as_string(hide_password=False)
    try:
        yield url
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def database_url(request: pytest.FixtureRequest, tmp_path: Path) -> str | None:
    """None selects SQLite in the test's data dir; "postgres" a fresh PostgreSQL database."""
    if request.param == "postgres":
        return str(request.getfixturevalue("postgres_url"))
    return None


def make_settings(tmp_path: Path, database_url: str | None = None, **overrides: object) -> Settings:
    values: dict[str, object] = {
        "data_dir": tmp_path / "data",
        "database_url": database_url,
        "dashboard": False,
        "import_examples": False,
        "max_upload_bytes": 64 * 1024,
        # TestClient's Host; the tests of the login limit set their own rate
        "allowed_hosts": ("testserver", "test", "127.0.0.1", "localhost"),
        "login_rate_per_minute": 10_000,
    }
    values.update(overrides)
    return Settings.model_validate(values)


@dataclass
class World:
    """Two clinics A and B, each with an admin, a clinician, a read and a read-write key."""

    client: TestClient
    keys: dict[str, str]
    clinic_ids: dict[str, int]

    @property
    def app(self) -> Any:
        return self.client.app

    def login(self, username: str) -> TestClient:
        """A separate client logged in as ``username`` (cookie session, allowed Origin)."""
        client = TestClient(self.client.app, headers={"Origin": ORIGIN})
        response = client.post("/api/auth/login", json={"username": username, "password": PASSWORD})
        assert response.status_code == 200, response.text
        return client

    def key_headers(self, name: str) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.keys[name]}"}


def populate(client: TestClient) -> World:
    db = client.app.state.db  # type: ignore[attr-defined]
    keys: dict[str, str] = {}
    clinic_ids: dict[str, int] = {}
    for clinic in ("A", "B"):
        clinic_id = accounts.get_or_create_clinic(db, f"Clinic {clinic}")
        clinic_ids[clinic] = clinic_id
        for role in ("admin", "clinician"):
            accounts.create_user(
                db,
                username=f"{role}_{clinic.lower()}",
                password=PASSWORD,
                role=role,
                clinic_id=clinic_id,
            )
        for scope in ("read", "read-write"):
            _, key = accounts.create_api_key(db, clinic_id=clinic_id, name=scope, scope=scope)
            keys[f"{clinic}:{scope}"] = key
    return World(client=client, keys=keys, clinic_ids=clinic_ids)


@pytest.fixture
def world(tmp_path: Path, database_url: str | None) -> Iterator[World]:
    app = create_app(make_settings(tmp_path, database_url))
    with TestClient(app) as client:
        yield populate(client)


@pytest.fixture
def sqlite_world(tmp_path: Path) -> Iterator[World]:
    """The same world on SQLite only (for tests that are about the API, not the storage)."""
    app = create_app(make_settings(tmp_path))
    with TestClient(app) as client:
        yield populate(client)


@pytest.fixture(autouse=True)
def cheap_password_hashing(monkeypatch: pytest.MonkeyPatch) -> None:
    """argon2 with minimal cost: the tests are about behaviour, not hash strength."""
    from argon2 import PasswordHasher

    import app.security

    monkeypatch.setattr(
        app.security, "_hasher", PasswordHasher(time_cost=1, memory_cost=8, parallelism=1)
    )


def example_suggestion(*, priority_r: float) -> dict[str, Any]:
    """A stored ``suggested`` block (``kneebrace.profile``) as a tuning study writes it, for
    tests that need one without running a study (tests/app/test_tuning.py runs one)."""
    return {
        "settings": ProfileData().settings.model_dump() | {"priority_r": priority_r},
        "expected_recovery": {"ap_pct": 80.0, "ie_pct": None},
        "current_settings": ProfileData().settings.model_dump(),
        "current_recovery": {"ap_pct": 70.0, "ie_pct": -1.0},
        "laxity": {"ap_side_to_side_mm": 3.9, "ie_increase_deg": 2.5},
        "study": {
            "optimiser": "scipy differential_evolution (seed 0)",
            "bounds": {"priority_r": [0.5, 1.0]},
            "ap_weight": 1.0,
            "min_recovery_pct": None,
            "score": 80.0,
            "current_score": 70.0,
            "evaluations": 66,
            "seconds": 3.0,
            "seed": 0,
            "duration_s": 12.0,
            "time_budget_s": 1.0,
            "based_on_version": 1,
            "software_version": "0.0",
            "created_at": "2026-12-18T16:00:00Z",
        },
    }
