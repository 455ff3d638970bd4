"""Simulations through the API: a synchronous run and a background job (thesis Ch. 5)."""

from __future__ import annotations

import math
import time

import pytest

from tests.app.conftest import World

WRITE = "A:read-write"


def test_sync_and_background_simulation(sqlite_world: World) -> None:
    world = sqlite_world
    headers = world.key_headers(WRITE)
    assert (
        world.client.post(
            "/api/patients", json={"code": "P-0001", "profile": {}}, headers=headers
        ).status_code
        == 201
    )
    request = {"flexion_deg": 30.0, "duration_s": 1.0}
    sync = world.client.post("/api/patients/P-0001/simulations", json=request, headers=headers)
    assert sync.status_code == 200, sync.text
    summary, series = sync.json()["summary"], sync.json()["series"]
    window = summary["last_window"]
    assert math.isfinite(window["recovery_ap_pct"]) and math.isfinite(window["recovery_ie_pct"])
    assert summary["flexion"] == 30.0 and summary["settings"]["slew_rate_n_per_s"] == 1280.0
    assert len(series["time_s"]) == len(series["flexion_deg"]) > 10
    assert set(series["flexion_deg"]) == {30.0}

    job = world.client.post(
        "/api/patients/P-0001/simulations", json=request | {"background": True}, headers=headers
    )
    assert job.status_code == 202 and job.json()["status"] in ("queued", "running", "done")
    job_id = job.json()["job_id"]
    status = job.json()
    for _ in range(600):  # a bounded wait for the worker thread, not a timing assertion
        status = world.client.get(f"/api/simulations/{job_id}", headers=headers).json()
        if status["status"] in ("done", "failed"):
            break
        time.sleep(0.1)
    assert status["status"] == "done", status
    assert status["result"]["summary"] == summary
    other = world.client.get(f"/api/simulations/{job_id}", headers=world.key_headers("B:read"))
    assert other.status_code == 404
    read_only = world.client.post(
        "/api/patients/P-0001/simulations",
        json=request | {"background": True},
        headers=world.key_headers("A:read"),
    )
    assert read_only.status_code == 403


def test_jobs_survive_a_lifespan_restart_and_queued_jobs_fail_on_shutdown(
    sqlite_world: World, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The lifespan stops the job pool; a second lifespan (or any later submit) gets a new one.
    A job still queued when the server stops is marked failed, not left "queued" forever."""
    import app.services.jobs as jobs
    from app.schemas import SimulationRequest
    from app.security import Principal

    world = sqlite_world
    service = world.app.state.simulations
    principal = Principal(None, world.clinic_ids["A"], "clinician", "apikey", "read-write", "t")
    headers = world.key_headers(WRITE)
    world.client.post("/api/patients", json={"code": "P-0001", "profile": {}}, headers=headers)

    class Done:
        def model_dump(self, mode: str) -> dict[str, object]:
            return {"summary": {"ok": 1.0}}

    monkeypatch.setattr(jobs, "run_simulation", lambda *_, **__: Done())
    service.shutdown()  # what the lifespan does on stop
    job = service.submit(principal, "P-0001", SimulationRequest(duration_s=0.1))
    status = job
    for _ in range(600):  # bounded wait for the worker thread
        status = service.get(principal, job["job_id"])
        if status["status"] in ("done", "failed"):
            break
        time.sleep(0.05)
    assert status["status"] == "done" and status["result"] == {"summary": {"ok": 1.0}}
    # a job the pool dropped at shutdown (queued, never started)
    with world.app.state.db.write() as session:
        from app.db.models import Patient, SimulationJob

        patient_id = session.query(Patient.id).filter_by(code="P-0001").scalar()
        row = SimulationJob(
            clinic_id=principal.clinic_id,
            patient_id=patient_id,
            profile_version=1,
            status="queued",
            request={},
        )
        session.add(row)
        session.flush()
        dropped = row.id
    service._pending.add(dropped)
    service.shutdown()
    after = service.get(principal, dropped)
    assert after["status"] == "failed" and after["error"] == jobs.STOPPED_ERROR
