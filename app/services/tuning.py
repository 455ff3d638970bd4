"""Tuning studies as background jobs: the one adapter between the REST API (and the dashboard)
and :func:`kneebrace.tuning.tune_settings`.

A study runs the patient's current profile version in a worker process (the simulations' pool,
:mod:`app.services.workers`); when it finishes, this server stores the suggestion
(:func:`kneebrace.tuning.suggestion_document`) as a new profile version, if the tuned version is
still the current one (:meth:`app.services.profiles.ProfileService.save_suggestion`). The job
row is a :class:`~app.db.models.SimulationJob` whose request has ``"kind": "tuning"``.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from typing import Any

from app.schemas import ProfileData, TuningRequest
from app.security import Principal
from app.services import datasets as ds
from app.services.errors import InvalidData, NotFound
from app.services.jobs import SimulationService
from app.services.profiles import ProfileService
from kneebrace.cohort.position import plant_laxity
from kneebrace.errors import DataProblem
from kneebrace.tuning import TuningBounds, suggestion_document, tune_settings, tuning_case

KIND = "tuning"


def _bounds(request: TuningRequest) -> TuningBounds:
    """The clinician's bounds; InvalidData (422) naming a bound the engine refuses."""
    try:
        return TuningBounds(dict(request.bounds))
    except ValueError as error:
        raise InvalidData(
            "invalid tuning bounds", problems=[DataProblem(str(error), column="bounds")]
        ) from None


def tune_task(
    profile: ProfileData,
    request: TuningRequest,
    files: ds.StoredFiles,
    patient_code: str,
    version: int,
) -> dict[str, Any]:
    """Runs in a worker: the study of one profile version; returns the ``suggested`` block
    (JSON round-tripped here, so a bad value fails the task, not a later read)."""
    patient = ds.patient_for(patient_code, profile, files)
    bounds = _bounds(request)
    case = ds.checked(lambda: tuning_case(patient))
    result = tune_settings(
        patient,
        case=case,
        current=profile.settings.to_engine(),
        bounds=bounds,
        ap_weight=request.ap_weight,
        min_recovery_pct=request.min_recovery_pct,
        seed=request.seed,
        time_budget_s=request.time_budget_s,
    )
    try:
        block = suggestion_document(
            result,
            bounds=bounds,
            min_recovery_pct=request.min_recovery_pct,
            seed=request.seed,
            duration_s=case.n_samples * case.dt_s,
            time_budget_s=request.time_budget_s,
            laxity=plant_laxity(case.model.plant),
            based_on_version=version,
            created_at=datetime.now(UTC).isoformat(),
        )
    except ValueError as error:
        raise InvalidData(str(error)) from None
    return dict(json.loads(json.dumps(block, allow_nan=False)))


class TuningService:
    """Start a study and read its job (every call clinic-scoped)."""

    def __init__(self, simulations: SimulationService, profiles: ProfileService) -> None:
        self.simulations = simulations
        self.profiles = profiles

    def submit(
        self, principal: Principal, patient_code: str, request: TuningRequest
    ) -> dict[str, Any]:
        """Queue a study of the current version (403 read-only, 422 bad bounds, 429 busy)."""
        _bounds(request)

        def finish(block: dict[str, Any]) -> dict[str, Any]:
            saved = self.profiles.save_suggestion(principal, patient_code, block)
            return {"suggested_version": saved["version"], "suggested": block}

        job_id = self.simulations.submit_job(
            principal,
            patient_code,
            request={"kind": KIND, **request.model_dump(mode="json")},
            action="tuning.submit",
            task=lambda profile, files, version: (
                tune_task,
                (profile, request, files, patient_code, version),
            ),
            finish=finish,
        )
        return self.get(principal, patient_code, job_id)

    def get(self, principal: Principal, patient_code: str, job_id: int) -> dict[str, Any]:
        """The job (404 if it is not a tuning job of this patient in the caller's clinic)."""
        job = self.simulations.get(principal, job_id, kind=KIND)
        if job["patient_code"] != patient_code:
            raise NotFound("no such job")
        result = job.pop("result") or {}
        return job | {
            "suggested_version": result.get("suggested_version"),
            "suggested": result.get("suggested"),
        }
