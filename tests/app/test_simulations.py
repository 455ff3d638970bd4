"""Simulations through the API: a synchronous run and a background job (thesis Ch. 5)."""

from __future__ import annotations

import math
import time

from tests.app.conftest import World
from tests.utils import assert_close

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


def test_a_110_kg_patient_runs_and_its_summary_counts_the_extrapolation(
    sqlite_world: World,
) -> None:
    world = sqlite_world
    headers = world.key_headers(WRITE)
    profile = {"body_weight_kg": 110.0}
    created = world.client.post(
        "/api/patients", json={"code": "P-0110", "profile": profile}, headers=headers
    )
    assert created.status_code == 201, created.text
    request = {"duration_s": 2.2}
    sync = world.client.post("/api/patients/P-0110/simulations", json=request, headers=headers)
    assert sync.status_code == 200, sync.text
    summary, series = sync.json()["summary"], sync.json()["series"]
    assert summary["patient"]["body_weight_kg"] == 110.0
    assert 0 < summary["extrapolated_samples"] < summary["n_samples"]
    assert_close(
        summary["outside_measured_range_pct"],
        100 * summary["extrapolated_samples"] / summary["n_samples"],
    )
    assert summary["beyond_thesis_range_samples"] > 0  # -503 N: beyond the thesis's -400 N
    assert summary["extrapolation_notice"].startswith("outside the measured cadaver range: ")
    assert summary["measured_load_range"] == {
        "ap_force_n": [-99.764, 99.764],
        "ie_torque_nmm": [-5159.7, 5159.7],
    }
    assert set(series["extrapolated"]) == {0, 1}


def test_jobs_survive_a_pool_restart_and_a_stop_fails_unfinished_jobs_at_once(
    sqlite_world: World,
) -> None:
    """The lifespan stops the worker pool; a later submit gets a new one. A stop kills the
    running worker and marks its job failed at once, not after the run (issue 10, finding 5:
    a graceful stop took 43 s behind one running job)."""
    import app.services.jobs as jobs
    from app.schemas import SimulationRequest
    from app.security import Principal

    world = sqlite_world
    service = world.app.state.simulations
    principal = Principal(None, world.clinic_ids["A"], "clinician", "apikey", "read-write", "t")
    headers = world.key_headers(WRITE)
    world.client.post("/api/patients", json={"code": "P-0001", "profile": {}}, headers=headers)
    service.shutdown()  # what the lifespan does on stop
    job = service.submit(principal, "P-0001", SimulationRequest(flexion_deg=30.0, duration_s=1.0))
    status = job
    for _ in range(600):  # bounded wait for the worker process
        status = service.get(principal, job["job_id"])
        if status["status"] in ("done", "failed"):
            break
        time.sleep(0.1)
    assert status["status"] == "done", status["error"]
    long = service.submit(principal, "P-0001", SimulationRequest(duration_s=120.0))
    queued = service.submit(principal, "P-0001", SimulationRequest(duration_s=120.0))
    time.sleep(1.0)  # the first one is running in the worker by now
    begin = time.monotonic()
    service.shutdown()
    stop_s = time.monotonic() - begin
    for submitted in (long, queued):
        after = service.get(principal, submitted["job_id"])
        assert after["status"] == "failed" and after["error"] == jobs.STOPPED_ERROR
    assert stop_s < 10.0, stop_s  # a container's stop timeout; it takes well under 1 s
    service.start()
