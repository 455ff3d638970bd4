"""The storage layer itself: SQLite settings, the data directory, transactions, and the
optimistic-locking guard under a real interleaving (SQLite and PostgreSQL)."""

from __future__ import annotations

import shutil
import subprocess
import threading
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select
from sqlalchemy.exc import OperationalError

from app.core.config import Settings
from app.db.migrate import upgrade_to_head
from app.db.models import Patient, ProfileVersion
from app.db.session import Database
from app.main import create_app
from app.schemas import ProfileData
from app.security import Principal
from app.services import accounts
from app.services.errors import PreconditionFailed
from app.services.profiles import ProfileService
from tests.app.conftest import World, make_settings

REPO = Path(__file__).resolve().parents[2]


def _service(world: World) -> tuple[ProfileService, Principal]:
    principal = Principal(None, world.clinic_ids["A"], "clinician", "apikey", "read-write", "t")
    return world.app.state.profiles, principal


def test_sqlite_runs_in_wal_with_busy_timeout_full_sync_and_foreign_keys(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, sqlite_busy_timeout_ms=4321)
    app = create_app(settings)
    with TestClient(app):
        with app.state.db.engine.connect() as conn:
            pragma = {
                name: conn.exec_driver_sql(f"PRAGMA {name}").scalar()
                for name in ("journal_mode", "busy_timeout", "synchronous", "foreign_keys")
            }
    assert pragma == {
        "journal_mode": "wal",
        "busy_timeout": 4321,
        "synchronous": 2,
        "foreign_keys": 1,
    }
    assert (settings.data_dir / "kneebrace.sqlite3").is_file()


def test_data_dir_comes_from_the_environment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("KNEEBRACE_DATA_DIR", str(tmp_path / "elsewhere"))
    monkeypatch.setenv("KNEEBRACE_DASHBOARD", "false")
    monkeypatch.setenv("KNEEBRACE_IMPORT_EXAMPLES", "true")
    monkeypatch.delenv("KNEEBRACE_DATABASE_URL", raising=False)
    settings = Settings()
    assert settings.resolved_database_url.endswith("/elsewhere/kneebrace.sqlite3")
    app = create_app()
    with TestClient(app):
        pass
    assert (tmp_path / "elsewhere" / "kneebrace.sqlite3").is_file()
    # the demo patient comes from the repository's examples/ (the data dir has none)
    with app.state.db.read() as session:
        assert session.scalars(select(Patient.code)).all() == ["DEMO-001"]


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_patient_data_is_git_ignored_but_examples_are_not() -> None:
    if not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    data = [
        "patient_profiles/kneebrace.sqlite3",
        "patient_profiles/kneebrace.sqlite3-wal",
        "patient_profiles/kneebrace.sqlite3-shm",
        "patient_profiles/uploads/lab.csv",
    ]
    kept = ["patient_profiles/examples/demo-patient.json", "patient_profiles/README.md"]
    ignored = subprocess.run(
        ["git", "check-ignore", "--no-index", *data, *kept],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=False,
    ).stdout.split()
    assert ignored == data


def test_a_failed_write_changes_nothing(world: World) -> None:
    service, principal = _service(world)
    service.create_patient(principal, "P-0001", ProfileData())
    before = service.count_rows()
    db = world.app.state.db
    with pytest.raises(RuntimeError), db.write() as session:
        session.add(Patient(clinic_id=principal.clinic_id, code="P-0002"))
        session.flush()  # the row reached the database inside the transaction ...
        raise RuntimeError("crash before commit")
    assert service.count_rows() == before  # ... and was rolled back


def test_sqlite_writers_take_the_lock_at_begin(tmp_path: Path) -> None:
    """BEGIN IMMEDIATE: while one write transaction is open a second writer cannot start (it
    waits up to busy_timeout; here 0), so a read-then-write can never interleave on SQLite."""
    url = f"sqlite:///{tmp_path / 'lock.sqlite3'}"
    first = Database.from_url(url)
    upgrade_to_head(first.engine)
    second = Database.from_url(url, busy_timeout_ms=0)
    try:
        with first.write() as session:
            session.execute(select(func.count()).select_from(Patient))
            with pytest.raises(OperationalError, match="locked"), second.write() as other:
                other.execute(select(func.count()).select_from(Patient))
        with second.write() as other:  # free again once the first committed
            other.execute(select(func.count()).select_from(Patient))
    finally:
        first.dispose()
        second.dispose()


@pytest.mark.postgres
def test_postgres_stale_revision_cannot_slip_past_the_update_guard(postgres_url: str) -> None:
    """READ COMMITTED lets two transactions read the same revision. The first commits; the
    second's conditional UPDATE (WHERE revision = read revision) then matches no row: 412, and
    no second version is stored."""
    db = Database.from_url(postgres_url)
    try:
        upgrade_to_head(db.engine)
        clinic_id = accounts.get_or_create_clinic(db, "Clinic A")
        principal = Principal(None, clinic_id, "clinician", "apikey", "read-write", "t")
        service = ProfileService(db)
        etag = service.create_patient(principal, "P-0001", ProfileData())["etag"]
        with db.write() as session:
            # this transaction reads revision 1 (and keeps the row object: _bump's own query
            # then sees the revision it read), taking no lock ...
            stale = service._patient(session, principal, "P-0001")
            # ... while another transaction commits a save with the same ETag
            winner = service.save_profile(principal, "P-0001", ProfileData(notes="won"), etag)
            assert winner["version"] == 2 and stale.revision == 1
            with pytest.raises(PreconditionFailed, match="changed since it was read") as refused:
                service._bump(
                    session,
                    principal,
                    "P-0001",
                    etag,
                    new_data=ProfileData(notes="lost").model_dump(mode="json"),
                    comment="",
                )
            assert "ETag" not in refused.value.headers  # refused by the UPDATE, not the read
        with db.read() as session:
            notes = [str(v.data["notes"]) for v in session.scalars(select(ProfileVersion))]
        assert sorted(notes) == ["", "won"]
    finally:
        db.dispose()


def _race(service: ProfileService, principal: Principal, etag: str, writers: int) -> list[str]:
    """``writers`` threads save at once with the same ETag; their outcomes ("200"/"412")."""
    barrier = threading.Barrier(writers)
    outcomes: list[str] = []
    lock = threading.Lock()

    def write(note: str) -> None:
        barrier.wait(timeout=60)
        try:
            service.save_profile(principal, "P-0001", ProfileData(notes=note), etag)
            outcome = "200"
        except PreconditionFailed:
            outcome = "412"
        with lock:
            outcomes.append(outcome)

    threads = [threading.Thread(target=write, args=(f"writer {i}",)) for i in range(writers)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(60)
    return sorted(outcomes)


def test_many_writers_with_one_etag_exactly_one_wins(world: World) -> None:
    """Rounds of four threads saving with the same ETag: one 200, three 412, one new version."""
    service, principal = _service(world)
    etag = service.create_patient(principal, "P-0001", ProfileData())["etag"]
    for round_ in range(4):
        assert _race(service, principal, etag, 4) == ["200", "412", "412", "412"]
        current = service.get_profile(principal, "P-0001")
        assert current["version"] == round_ + 2
        etag = current["etag"]
