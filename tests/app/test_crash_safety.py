"""SIGKILL a process that is saving profile versions, many times: SQLite stays intact and
every acknowledged version survives."""

from __future__ import annotations

import multiprocessing
import os
import random
import signal
import sqlite3
import time
from multiprocessing.connection import Connection
from pathlib import Path

from app.schemas import ProfileData

KILLS = 20


def _writer(url: str, conn: Connection) -> None:
    """Child: save versions forever; report each version number only after its commit."""
    from app.db.session import Database
    from app.security import Principal
    from app.services.profiles import ProfileService

    db = Database.from_url(url)
    service = ProfileService(db)
    principal = Principal(None, 1, "clinician", "apikey", "read-write", "crash-test")
    etag = service.get_profile(principal, "P-0001")["etag"]
    conn.send("ready")
    n = 0
    while True:
        n += 1
        profile = ProfileData(notes=f"save {n} " + "x" * random.randint(0, 4000))
        out = service.save_profile(principal, "P-0001", profile, etag)
        etag = out["etag"]
        conn.send(int(out["version"]))  # acknowledged: committed before this line


def test_sigkill_during_saves_loses_no_acknowledged_version(tmp_path: Path) -> None:
    from app.db.migrate import upgrade_to_head
    from app.db.session import Database
    from app.security import Principal
    from app.services import accounts
    from app.services.profiles import ProfileService

    path = tmp_path / "crash.sqlite3"
    url = f"sqlite:///{path}"
    db = Database.from_url(url)
    upgrade_to_head(db.engine)
    clinic_id = accounts.get_or_create_clinic(db, "Clinic A")
    assert clinic_id == 1
    principal = Principal(None, clinic_id, "clinician", "apikey", "read-write", "setup")
    ProfileService(db).create_patient(principal, "P-0001", ProfileData())
    db.dispose()

    ctx = multiprocessing.get_context("forkserver")
    # Children fork from a server that has imported the app once: each start is fast.
    ctx.set_forkserver_preload(["app.services.profiles", "app.db.session"])
    rng = random.Random(20210601)
    acknowledged: list[int] = []
    for _ in range(KILLS):
        parent, child = ctx.Pipe(duplex=False)
        process = ctx.Process(target=_writer, args=(url, child), daemon=True)
        process.start()
        child.close()
        assert parent.poll(30) and parent.recv() == "ready"
        # Let it commit a few versions, then kill it at a random moment.
        deadline_reads = rng.randint(1, 6)
        for _ in range(deadline_reads):
            if parent.poll(5):
                acknowledged.append(parent.recv())
        time.sleep(rng.uniform(0.0, 0.02))  # mid-transaction or between two, at random
        assert process.pid is not None
        os.kill(process.pid, signal.SIGKILL)
        process.join(10)
        assert process.exitcode == -signal.SIGKILL
        while parent.poll(0):  # acknowledgements already in the pipe count too
            try:
                acknowledged.append(parent.recv())
            except EOFError:
                break
        parent.close()

    raw = sqlite3.connect(path)
    try:
        assert raw.execute("PRAGMA integrity_check").fetchone() == ("ok",)
        stored = {v for (v,) in raw.execute("SELECT version FROM profile_versions")}
        head = raw.execute("SELECT head_version FROM patients").fetchone()[0]
    finally:
        raw.close()
    assert len(acknowledged) >= KILLS
    assert set(acknowledged) <= stored
    assert stored == set(range(1, head + 1))  # no gaps, no half-written version
    # and the app carries on: every stored version reads back, the next save lands
    db = Database.from_url(url)
    try:
        service = ProfileService(db)
        current = service.get_profile(principal, "P-0001")
        assert current["version"] == head
        for version in sorted(stored):
            assert service.get_version(principal, "P-0001", version)["version"] == version
        saved = service.save_profile(principal, "P-0001", ProfileData(), current["etag"])
        assert saved["version"] == head + 1
    finally:
        db.dispose()
