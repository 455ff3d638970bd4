"""Issue 10 (hardening) on the REST side: logins that cannot stall writers, origins of the
served port, security headers, the Host allow-list, owner-only data files, the audit hash
chain, CSV control characters, the absolute session lifetime, bounded simulations and
orphaned jobs. Each test failed on main before the fix (see the issue's findings)."""

from __future__ import annotations

import asyncio
import operator
import os
import sqlite3
import stat
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import update

from app.core.config import Settings
from app.db.models import BrowserSession, SimulationJob
from app.main import create_app
from app.services import accounts
from app.services.workers import WorkerPool
from tests.app.conftest import ORIGIN, PASSWORD, World, make_settings, populate

WRITE = "A:read-write"


def _real_hashing(monkeypatch: pytest.MonkeyPatch) -> None:
    """argon2 at its real cost (the autouse fixture makes it cheap)."""
    from argon2 import PasswordHasher

    import app.security

    monkeypatch.setattr(app.security, "_hasher", PasswordHasher())


# --- finding 2: logins ----------------------------------------------------------------------
def test_a_password_is_never_hashed_inside_a_write_transaction(
    sqlite_world: World, monkeypatch: pytest.MonkeyPatch
) -> None:
    """While argon2 runs, another connection can take SQLite's write lock at once."""
    import app.security
    import app.services.accounts as accounts_module

    db_path = sqlite_world.app.state.settings.data_dir / "kneebrace.sqlite3"
    held: list[bool] = []
    real = app.security.verify_password

    def probing_verify(password_hash: str | None, password: str) -> bool:
        probe = sqlite3.connect(db_path, timeout=0, isolation_level=None)
        try:
            probe.execute("BEGIN IMMEDIATE")
            probe.execute("ROLLBACK")
            held.append(False)
        except sqlite3.OperationalError:  # database is locked
            held.append(True)
        finally:
            probe.close()
        return real(password_hash, password)

    monkeypatch.setattr(accounts_module, "verify_password", probing_verify)
    client = TestClient(sqlite_world.app)
    for username, password in (
        ("clinician_a", "wrong password"),  # known, wrong
        ("nobody_here", "wrong password"),  # unknown
        ("clinician_a", PASSWORD),  # right
    ):
        client.post("/api/auth/login", json={"username": username, "password": password})
    assert held == [False, False, False]


def test_a_login_flood_with_made_up_names_does_not_stall_writers(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """8 clients post logins with made-up names for 6 s while a writer writes (real argon2,
    a 3 s busy timeout): every write is acknowledged, nothing answers 500, and a flood from
    one address is cut off with 429 + Retry-After. On main writes waited behind the hashing
    write transactions and failed with 'database is locked' (500)."""
    _real_hashing(monkeypatch)
    settings = make_settings(tmp_path, sqlite_busy_timeout_ms=3000, login_rate_per_minute=10)
    app = create_app(settings)
    statuses: list[int] = []
    latencies: list[float] = []
    stop = threading.Event()
    with TestClient(app) as client:
        world = populate(client)
        headers = world.key_headers(WRITE)

        def flood(k: int) -> None:
            attacker = TestClient(app)
            n = 0
            while not stop.is_set():
                n += 1
                r = attacker.post(
                    "/api/auth/login", json={"username": f"made-up-{k}-{n}", "password": "x" * 12}
                )
                statuses.append(r.status_code)
                if r.status_code == 429:
                    assert int(r.headers["Retry-After"]) >= 1

        threads = [threading.Thread(target=flood, args=(k,)) for k in range(8)]
        for t in threads:
            t.start()
        begin = time.monotonic()
        i = 0
        while time.monotonic() - begin < 6.0:
            i += 1
            t0 = time.monotonic()
            r = client.post(
                "/api/patients", json={"code": f"P-{i:04d}", "profile": {}}, headers=headers
            )
            latencies.append(time.monotonic() - t0)
            assert r.status_code == 201, r.text
        stop.set()
        for t in threads:
            t.join(30)
        assert 500 not in statuses
        assert set(statuses) <= {401, 429}
        assert 429 in statuses  # one address: the per-address limit (10/min) answered
        print(
            f"\nlogin flood: {len(statuses)} logins ({statuses.count(429)} x 429), "
            f"{len(latencies)} writes, median {statistics.median(latencies) * 1000:.1f} ms, "
            f"max {max(latencies) * 1000:.1f} ms"
        )
        # The unknown names are counted per name and address, visible to the deployment admin.
        failures = accounts.failed_logins(app.state.db)
        assert failures and all(f["reason"] == "unknown" for f in failures)
        assert sum(int(f["count"]) for f in failures) == statuses.count(401)


def test_unknown_wrong_and_locked_logins_do_the_same_work(
    sqlite_world: World, monkeypatch: pytest.MonkeyPatch
) -> None:
    """One argon2 verification whatever the outcome, and the same status for a locked real
    account and a locked unknown name (on main a locked account answered at once, without
    hashing, and unknown names were never locked)."""
    import app.services.accounts as accounts_module

    calls: list[str | None] = []
    real = accounts_module.verify_password

    def counting(password_hash: str | None, password: str) -> bool:
        calls.append(password_hash)
        return real(password_hash, password)

    monkeypatch.setattr(accounts_module, "verify_password", counting)
    client = TestClient(sqlite_world.app)
    answers = {}
    for name in ("clinician_a", "ghost_user"):
        for _ in range(5):
            client.post("/api/auth/login", json={"username": name, "password": "wrong one!!"})
        calls.clear()
        locked = client.post("/api/auth/login", json={"username": name, "password": PASSWORD})
        answers[name] = (locked.status_code, len(calls))
        assert int(locked.headers["Retry-After"]) >= 1
    assert answers == {"clinician_a": (429, 1), "ghost_user": (429, 1)}


def test_an_unknown_name_stays_locked_across_a_counting_window_boundary(
    sqlite_world: World, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Five failures of an unknown name just before a window boundary, the sixth attempt just
    after it: still locked (429 with Retry-After). Counting the current window alone let it
    through, which made the test above fail when it ran across a boundary."""
    import app.services.accounts as accounts_module

    width = max(60.0, sqlite_world.app.state.settings.login_lockout_s)
    boundary = (time.time() // width + 1) * width
    clock = {"t": boundary - 2.0}
    monkeypatch.setattr(accounts_module, "_now", lambda: datetime.fromtimestamp(clock["t"], UTC))
    client = TestClient(sqlite_world.app)
    for _ in range(5):
        client.post("/api/auth/login", json={"username": "ghost_2", "password": "wrong one!!"})
    clock["t"] = boundary + 1.0
    late = client.post("/api/auth/login", json={"username": "ghost_2", "password": "wrong one!!"})
    assert late.status_code == 429, late.text
    assert int(late.headers["Retry-After"]) >= 1


# --- finding 9: origins of the served port --------------------------------------------------
def test_allowed_origins_default_to_the_served_port(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("KNEEBRACE_ALLOWED_ORIGINS", raising=False)
    settings = Settings(port=8100)
    assert set(settings.resolved_allowed_origins) == {
        "http://127.0.0.1:8100",
        "http://localhost:8100",
    }
    named = Settings(host="kneebrace.clinic.example", port=8443)
    assert "http://kneebrace.clinic.example:8443" in named.resolved_allowed_origins
    assert "kneebrace.clinic.example" in named.resolved_allowed_hosts
    pinned = Settings(port=8100, allowed_origins="https://kb.example")
    assert pinned.resolved_allowed_origins == ("https://kb.example",)


def test_browser_sign_in_works_on_another_port(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, port=8100, allowed_origins=())
    with TestClient(create_app(settings)) as client:
        populate(client)
        for origin in ("http://127.0.0.1:8100", "http://localhost:8100"):
            response = client.post(
                "/api/auth/login",
                json={"username": "clinician_a", "password": PASSWORD},
                headers={"Origin": origin},
            )
            assert response.status_code == 200, (origin, response.text)
        stale = client.post(
            "/api/auth/login",
            json={"username": "clinician_a", "password": PASSWORD},
            headers={"Origin": "http://127.0.0.1:8000"},
        )
        assert stale.status_code == 403


def test_serve_passes_its_port_to_the_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    import argparse

    import uvicorn

    from app.commands import serve

    seen = {}
    monkeypatch.setattr("app.main.create_app", lambda s: seen.setdefault("settings", s))
    monkeypatch.setattr(uvicorn, "run", lambda *a, **k: None)
    serve.run(argparse.Namespace(host="127.0.0.1", port=8100, log_level="info"))
    assert "http://localhost:8100" in seen["settings"].resolved_allowed_origins


# --- finding 10: headers, Host, files, audit chain, CSV, session lifetime ------------------
def test_every_response_has_the_security_headers(sqlite_world: World) -> None:
    client = sqlite_world.client
    for path in ("/health", "/api/patients", "/nope", "/docs", "/redoc", "/openapi.json"):
        response = client.get(path)
        assert response.headers["x-content-type-options"] == "nosniff", path
        assert response.headers["x-frame-options"] == "DENY", path
        assert "frame-ancestors 'none'" in response.headers["content-security-policy"], path
    assert client.get("/api/patients").headers["cache-control"] == "no-store"
    docs = client.get("/docs").headers["content-security-policy"]
    assert "script-src 'self'" in docs and "unsafe-inline" not in docs.split("style-src")[0]


def test_the_docs_assets_are_served_locally(sqlite_world: World) -> None:
    client = sqlite_world.client
    page = client.get("/docs").text
    assert "cdn" not in page.lower() and "http" not in page.replace('rel="icon"', "")
    for asset in (
        "/static-docs/vendor/swagger-ui-bundle.js",
        "/static-docs/vendor/swagger-ui.css",
        "/static-docs/vendor/redoc.standalone.js",
        "/static-docs/swagger-init.js",
    ):
        assert client.get(asset).status_code == 200, asset
    assert "/static-docs/vendor/redoc.standalone.js" in client.get("/redoc").text


def test_a_foreign_host_header_is_refused(sqlite_world: World) -> None:
    response = sqlite_world.client.get("/health", headers={"Host": "evil.example"})
    assert response.status_code == 400
    assert response.json()["error"]["code"] == "bad_request"


def test_data_files_are_owner_only(tmp_path: Path) -> None:
    settings = make_settings(tmp_path)
    with TestClient(create_app(settings)) as client:
        populate(client)
        data = settings.data_dir
        assert stat.S_IMODE(os.stat(data).st_mode) == 0o700
        files = [data / "kneebrace.sqlite3", data / "kneebrace.sqlite3-wal"]
        files += [data / "kneebrace.sqlite3-shm"]
        for path in files:
            assert path.exists(), path
            assert stat.S_IMODE(os.stat(path).st_mode) == 0o600, path


def _cli(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "kneebrace", *args],
        capture_output=True, text=True, env=env, timeout=120,
    )  # fmt: skip


def test_audit_verify_finds_the_first_broken_link_in_a_tampered_copy(tmp_path: Path) -> None:
    settings = make_settings(tmp_path)
    with TestClient(create_app(settings)) as client:
        world = populate(client)
        headers = world.key_headers(WRITE)
        for i in range(5):
            client.post(
                "/api/patients", json={"code": f"P-{i:04d}", "profile": {}}, headers=headers
            )
    env = dict(os.environ, KNEEBRACE_DATA_DIR=str(settings.data_dir))
    intact = _cli("audit", "verify", env=env)
    assert intact.returncode == 0 and "intact" in intact.stdout, intact.stderr
    # A copy whose triggers are dropped and one row deleted, another edited.
    copy_dir = tmp_path / "copy"
    copy_dir.mkdir()
    source = sqlite3.connect(settings.data_dir / "kneebrace.sqlite3")
    target = sqlite3.connect(copy_dir / "kneebrace.sqlite3")
    source.backup(target)
    source.close()
    ids = [r[0] for r in target.execute("SELECT id FROM audit_log ORDER BY id")]
    target.execute("DROP TRIGGER audit_log_no_delete")
    target.execute("DROP TRIGGER audit_log_no_update")
    target.execute("DELETE FROM audit_log WHERE id = ?", (ids[6],))
    target.commit()
    target.close()
    env_copy = dict(os.environ, KNEEBRACE_DATA_DIR=str(copy_dir))
    broken = _cli("audit", "verify", env=env_copy)
    assert broken.returncode == 1
    assert f"row id {ids[7]}" in broken.stderr, broken.stderr
    edited = sqlite3.connect(copy_dir / "kneebrace.sqlite3")
    edited.execute("UPDATE audit_log SET actor = 'user:mallory' WHERE id = ?", (ids[2],))
    edited.commit()
    edited.close()
    assert f"row id {ids[2]}" in _cli("audit", "verify", env=env_copy).stderr


def test_csv_exports_neutralise_control_characters(sqlite_world: World) -> None:
    headers = sqlite_world.key_headers(WRITE)
    note = "a\x00b\x1b[31mred\u202eevil\x85c"
    created = sqlite_world.client.post(
        "/api/patients", json={"code": "P-0001", "profile": {"notes": note}}, headers=headers
    )
    assert created.status_code == 201, created.text
    text = sqlite_world.client.get("/api/patients.csv", headers=headers).text
    assert "a\ufffdb\ufffd[31mred\ufffdevil\ufffdc" in text
    for char in ("\x00", "\x1b", "\u202e", "\x85"):
        assert char not in text


def test_sessions_have_an_absolute_lifetime(sqlite_world: World) -> None:
    client = sqlite_world.login("clinician_a")
    assert client.get("/api/auth/me").status_code == 200
    max_age = sqlite_world.app.state.settings.session_max_age_s
    with sqlite_world.app.state.db.write() as session:
        session.execute(
            update(BrowserSession).values(
                created_at=datetime.now(UTC) - timedelta(seconds=max_age + 5)
            )
        )
    assert client.get("/api/auth/me").status_code == 401  # though it was active a moment ago


def test_the_one_time_password_never_reaches_the_log(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Without a terminal it goes to an owner-only file in the data dir; the log names the file."""
    settings = make_settings(tmp_path)
    code = (
        "import logging, os, sys\n"
        "logging.basicConfig(level=logging.INFO)\n"
        "from app.core.config import Settings\n"
        "from app.db.session import Database\n"
        "from app.services.bootstrap import first_start\n"
        "from app.services.profiles import ProfileService\n"
        "s = Settings(data_dir=sys.argv[1], import_examples=False, dashboard=False)\n"
        "db = Database.from_url(s.resolved_database_url)\n"
        "first_start(db, s, ProfileService(db))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code, str(settings.data_dir)],
        capture_output=True, text=True, timeout=120, start_new_session=True,  # no terminal
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    secret = settings.data_dir / "initial-admin-password"
    password = secret.read_text().strip()
    assert stat.S_IMODE(os.stat(secret).st_mode) == 0o600 and len(password) >= 20
    assert password not in done.stderr + done.stdout
    assert str(secret) in done.stderr


# --- findings 5, 7: jobs and simulations ----------------------------------------------------
def _patient(world: World) -> None:
    r = world.client.post(
        "/api/patients", json={"code": "P-0001", "profile": {}}, headers=world.key_headers(WRITE)
    )
    assert r.status_code == 201


def test_synchronous_runs_are_capped_and_longer_ones_must_be_jobs(sqlite_world: World) -> None:
    _patient(sqlite_world)
    read_key = sqlite_world.key_headers("A:read")
    long = sqlite_world.client.post(
        "/api/patients/P-0001/simulations", json={"duration_s": 120.0}, headers=read_key
    )
    assert long.status_code == 422
    assert "background" in long.json()["error"]["message"]


def test_simulations_beyond_the_clinic_quota_get_429_with_retry_after(
    tmp_path: Path,
) -> None:
    settings = make_settings(tmp_path, simulation_clinic_quota=1, simulation_queue_limit=2)
    with TestClient(create_app(settings)) as client:
        world = populate(client)
        _patient(world)
        headers = world.key_headers(WRITE)
        body = {"background": True, "duration_s": 60.0}
        first = client.post("/api/patients/P-0001/simulations", json=body, headers=headers)
        assert first.status_code == 202
        second = client.post("/api/patients/P-0001/simulations", json=body, headers=headers)
        assert second.status_code == 429 and int(second.headers["Retry-After"]) >= 1
        assert second.json()["error"]["code"] == "too_many_requests"


def test_jobs_orphaned_by_a_dead_server_are_failed_at_start_but_live_ones_are_not(
    tmp_path: Path,
) -> None:
    """Two servers share the database: one died with a running and a queued job (stale
    lease), the other is alive (fresh lease). A new server fails only the dead one's jobs."""
    settings = make_settings(tmp_path)
    with TestClient(create_app(settings)) as client:
        world = populate(client)
        _patient(world)
        db = client.app.state.db  # type: ignore[attr-defined]
        from app.db.models import Patient

        with db.write() as session:
            patient_id = session.query(Patient.id).filter_by(code="P-0001").scalar()
            old = datetime.now(UTC) - timedelta(minutes=10)
            rows = {
                "dead-running": SimulationJob(status="running", server_id="dead", heartbeat_at=old),
                "dead-queued": SimulationJob(status="queued", server_id="dead", heartbeat_at=None),
                "alive": SimulationJob(
                    status="running", server_id="alive", heartbeat_at=datetime.now(UTC)
                ),
            }
            for row in rows.values():
                row.clinic_id, row.patient_id = world.clinic_ids["A"], patient_id
                row.profile_version, row.request = 1, {}
                session.add(row)
            session.flush()
            ids = {k: r.id for k, r in rows.items()}
    with TestClient(create_app(settings)) as client:  # the next server's start
        db = client.app.state.db  # type: ignore[attr-defined]
        with db.read() as session:
            status = {k: session.get(SimulationJob, i) for k, i in ids.items()}
            assert status["dead-running"].status == "failed"  # type: ignore[union-attr]
            assert status["dead-queued"].status == "failed"  # type: ignore[union-attr]
            assert status["alive"].status == "running"  # type: ignore[union-attr]
            assert "stopped responding" in status["dead-running"].error  # type: ignore[union-attr]


def test_health_answers_quickly_while_simulations_run(sqlite_world: World) -> None:
    """/health latency during 3 synchronous 10 s simulations (printed for the report); the
    simulations run in worker processes, so the event loop keeps answering."""
    _patient(sqlite_world)
    headers = sqlite_world.key_headers("A:read")
    results: list[int] = []

    def simulate() -> None:
        client = TestClient(sqlite_world.app)
        r = client.post(
            "/api/patients/P-0001/simulations", json={"duration_s": 10.0}, headers=headers
        )
        results.append(r.status_code)

    threads = [threading.Thread(target=simulate) for _ in range(3)]
    for t in threads:
        t.start()
    latencies = []
    while any(t.is_alive() for t in threads):
        t0 = time.perf_counter()
        assert sqlite_world.client.get("/health").status_code == 200
        latencies.append(time.perf_counter() - t0)
        time.sleep(0.05)
    for t in threads:
        t.join()
    assert results == [200, 200, 200]
    print(
        f"\n/health during 3 sync simulations: median {statistics.median(latencies) * 1000:.1f}"
        f" ms, max {max(latencies) * 1000:.1f} ms over {len(latencies)} requests"
    )


class _SlowToStartExecutor:
    """Stands in for ``ProcessPoolExecutor``, whose ``submit`` can wait seconds for a worker
    process to start: this ``submit`` returns only after the event loop ran while it waited."""

    def __init__(self) -> None:
        self.submitting = threading.Event()
        self.loop_ran = threading.Event()

    def submit(self, fn: Callable[..., int], *args: int) -> Future[int]:
        self.submitting.set()
        if not self.loop_ran.wait(5.0):
            raise AssertionError("the event loop stood still while a worker was being started")
        future: Future[int] = Future()
        future.set_result(fn(*args))
        return future


def test_the_event_loop_runs_while_the_pool_starts_a_worker(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``WorkerPool.run`` (reports, synchronous simulations) submits from a thread: a worker's
    start (the forkserver importing the app: seconds) never holds up the event loop."""
    pool = WorkerPool(workers=1, queue_limit=1, clinic_quota=1)
    executor = _SlowToStartExecutor()
    monkeypatch.setattr(pool, "_executor", lambda: executor)

    async def scenario() -> int:
        task = asyncio.create_task(pool.run(1, operator.add, 2, 3))
        while not executor.submitting.is_set():
            await asyncio.sleep(0.01)
        executor.loop_ran.set()  # only reached if submit is not blocking this loop
        return await task

    assert asyncio.run(scenario()) == 5
    assert pool.in_flight == 0  # the slot is released when the task ends


def test_allowed_origin_in_conftest_is_the_default(sqlite_world: World) -> None:
    assert ORIGIN in sqlite_world.app.state.settings.resolved_allowed_origins
