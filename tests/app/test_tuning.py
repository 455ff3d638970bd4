"""Per-patient tuning through the API (issue 15): a background study, the suggestion in a new
profile version, using it, and clinic isolation."""

from __future__ import annotations

import time
from typing import Any

from kneebrace.profile import settings_from_profile, suggested_settings_from_profile
from kneebrace.tuning import TUNED
from tests.app.conftest import World, example_suggestion

WRITE = "A:read-write"
#: A small study (the first generation and one more): enough to find better settings than the
#: defaults on the built-in knee, and quick.
QUICK = {"ap_weight": 0.8, "time_budget_s": 0.1, "bounds": {"priority_r": [0.8, 1.0]}}


def wait_for(world: World, url: str, headers: dict[str, str]) -> dict[str, Any]:
    status: dict[str, Any] = {}
    for _ in range(3000):  # a bounded wait for the worker, not a timing assertion
        status = world.client.get(url, headers=headers).json()
        if status["status"] in ("done", "failed"):
            break
        time.sleep(0.1)
    return status


def test_tuning_job_stores_a_suggestion_that_can_be_used(sqlite_world: World) -> None:
    world, headers = sqlite_world, sqlite_world.key_headers(WRITE)
    created = world.client.post("/api/patients", json={"code": "P-0001"}, headers=headers)
    assert created.status_code == 201 and created.json()["profile"]["suggested"] is None
    job = world.client.post("/api/patients/P-0001/tuning", json=QUICK, headers=headers)
    assert job.status_code == 202, job.text
    assert job.json()["status"] in ("queued", "running", "done")
    url = f"/api/patients/P-0001/tuning/{job.json()['job_id']}"
    status = wait_for(world, url, headers)
    assert status["status"] == "done", status
    assert status["profile_version"] == 1 and status["suggested_version"] == 2

    # the suggestion is a new version; version 1 is unchanged
    patient = world.client.get("/api/patients/P-0001", headers=headers).json()
    assert patient["version"] == 2
    suggested = patient["profile"]["suggested"]
    assert suggested == status["suggested"]
    v1 = world.client.get("/api/patients/P-0001/versions/1", headers=headers).json()
    assert v1["profile"] == created.json()["profile"]
    assert suggested["current_settings"] == created.json()["profile"]["settings"]
    study = suggested["study"]
    assert study["based_on_version"] == 1 and study["ap_weight"] == 0.8
    assert study["bounds"]["priority_r"] == [0.8, 1.0]
    assert study["optimiser"].startswith("scipy differential_evolution")
    assert 0.8 <= suggested["settings"]["priority_r"] <= 1.0
    # the score it stores is the clinician's weighting of the recoveries it stores
    rec = suggested["expected_recovery"]
    assert abs(study["score"] - (0.8 * rec["ap_pct"] + 0.2 * rec["ie_pct"])) < 1e-9
    # on the built-in knee the defaults are far from the best (docs/cohort.md): better found
    assert study["score"] >= study["current_score"]
    assert suggested["laxity"]["ap_side_to_side_mm"] > 0
    # what runs has not changed yet
    assert patient["profile"]["settings"] == created.json()["profile"]["settings"]

    # use it: a third version whose settings are the suggestion's
    applied = world.client.post(
        "/api/patients/P-0001/suggested/apply", headers=headers | {"If-Match": patient["etag"]}
    )
    assert applied.status_code == 200, applied.text
    assert applied.json()["version"] == 3
    profile = applied.json()["profile"]
    assert settings_from_profile(profile) == suggested_settings_from_profile(profile)
    assert {n: profile["settings"][n] for n in TUNED} == {
        n: suggested["settings"][n] for n in TUNED
    }
    # a stale ETag changes nothing
    stale = world.client.post(
        "/api/patients/P-0001/suggested/apply", headers=headers | {"If-Match": patient["etag"]}
    )
    assert stale.status_code == 412
    versions = world.client.get("/api/patients/P-0001/versions", headers=headers).json()
    assert [v["version"] for v in versions] == [1, 2, 3]


def test_tuning_is_clinic_scoped_and_needs_write(sqlite_world: World) -> None:
    world, headers = sqlite_world, sqlite_world.key_headers(WRITE)
    assert world.client.post("/api/patients", json={"code": "P-0002"}, headers=headers).is_success
    etag = world.client.get("/api/patients/P-0002", headers=headers).json()["etag"]
    read = world.key_headers("A:read")
    assert (
        world.client.post("/api/patients/P-0002/tuning", json=QUICK, headers=read).status_code
        == 403
    )
    other = world.key_headers("B:read-write")
    assert (
        world.client.post("/api/patients/P-0002/tuning", json=QUICK, headers=other).status_code
        == 404
    )
    # no suggestion yet: nothing to use
    none = world.client.post(
        "/api/patients/P-0002/suggested/apply", headers=headers | {"If-Match": etag}
    )
    assert none.status_code == 409
    # bounds the engine refuses are named
    bad = world.client.post(
        "/api/patients/P-0002/tuning",
        json={"bounds": {"f_max_n": [10, 20]}},
        headers=headers,
    )
    assert bad.status_code == 422 and "f_max_n" in bad.text
    job = world.client.post("/api/patients/P-0002/tuning", json=QUICK, headers=headers).json()
    url = f"/api/patients/P-0002/tuning/{job['job_id']}"
    assert world.client.get(url, headers=other).status_code == 404
    # a tuning job is not a simulation job, and it belongs to its patient
    assert world.client.get(f"/api/simulations/{job['job_id']}", headers=headers).status_code == 404
    assert world.client.post("/api/patients", json={"code": "P-0003"}, headers=headers).is_success
    assert (
        world.client.get(f"/api/patients/P-0003/tuning/{job['job_id']}", headers=headers)
    ).status_code == 404
    # the profile changes while it runs: the suggestion is not stored on the newer version
    changed = world.client.patch(
        "/api/patients/P-0002",
        content=b'{"notes": "changed"}',
        headers=headers | {"If-Match": etag, "Content-Type": "application/merge-patch+json"},
    )
    assert changed.status_code == 200
    status = wait_for(world, url, headers)
    assert status["status"] == "failed" and "changed while tuning ran" in status["error"]
    assert world.client.get("/api/patients/P-0002", headers=headers).json()["version"] == 2


def test_profile_with_a_suggestion_round_trips(sqlite_world: World) -> None:
    """Export and import keep the suggested block as it was stored."""
    world, headers = sqlite_world, sqlite_world.key_headers(WRITE)
    block = example_suggestion(priority_r=0.9)
    created = world.client.post(
        "/api/patients", json={"code": "P-0004", "profile": {"suggested": block}}, headers=headers
    )
    assert created.status_code == 201, created.text
    export = world.client.get("/api/patients/P-0004/export", headers=headers).json()
    imported = world.client.post(
        "/api/patients/import?code=P-0005", json=export, headers=headers
    ).json()
    assert imported["profile"]["suggested"] == created.json()["profile"]["suggested"]
    assert imported["profile"]["suggested"]["settings"]["priority_r"] == 0.9
    assert suggested_settings_from_profile(export["profile"]).priority_r == 0.9  # type: ignore[union-attr]
