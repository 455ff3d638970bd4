"""Per-patient tuning: a background study, its job, and using its suggestion (issue 15)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Response
from starlette.concurrency import run_in_threadpool

from app.api.deps import CurrentPrincipal, IfMatch, ProfilesDep, TuningDep, WritePrincipal
from app.api.routes.patients import CodePath, _with_etag
from app.schemas import PatientOut, TuningJobOut, TuningRequest

router = APIRouter(prefix="/patients", tags=["tuning"])


@router.post("/{code}/tuning", response_model=TuningJobOut, status_code=202)
async def start_tuning(
    code: CodePath, body: TuningRequest, principal: WritePrincipal, tuning: TuningDep
) -> dict[str, Any]:
    """Search r, both learning gains and the slew rate within ``bounds`` for the best
    ``ap_weight`` AP + (1 - ap_weight) IE recovery of the patient's current profile
    (``kneebrace tune``). Answers 202 with a job to poll; when it is done the suggestion is in a
    new profile version (``profile.suggested``). 429 with ``Retry-After`` when busy."""
    return await run_in_threadpool(tuning.submit, principal, code, body)


@router.get("/{code}/tuning/{job_id}", response_model=TuningJobOut)
def tuning_job(
    code: CodePath,
    job_id: Annotated[int, Path(ge=1, le=2**31 - 1)],
    principal: CurrentPrincipal,
    tuning: TuningDep,
) -> dict[str, Any]:
    return tuning.get(principal, code, job_id)


@router.post("/{code}/suggested/apply", response_model=PatientOut)
def use_suggested_settings(
    code: CodePath,
    principal: WritePrincipal,
    profiles: ProfilesDep,
    response: Response,
    if_match: IfMatch = None,
) -> dict[str, Any]:
    """Use the suggested settings: a new version whose settings are the profile's suggested
    ones (409 if it holds none). Needs ``If-Match`` (428 without, 412 if stale)."""
    return _with_etag(response, profiles.apply_suggestion(principal, code, if_match))
