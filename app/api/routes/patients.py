from __future__ import annotations

import json
from typing import Annotated, Any

from fastapi import APIRouter, Path, Query, Request, Response
from starlette.concurrency import run_in_threadpool

from app.api.deps import CurrentPrincipal, IfMatch, ProfilesDep, WritePrincipal
from app.schemas import (
    PATIENT_CODE_PATTERN,
    PatientCreate,
    PatientOut,
    PatientSummary,
    ProfileUpdate,
    VersionDetail,
    VersionDiff,
    VersionOut,
)
from app.services.errors import InvalidData, UnsupportedMedia
from kneebrace.errors import DataProblem

router = APIRouter(prefix="/patients", tags=["patients"])
CodePath = Annotated[str, Path(pattern=PATIENT_CODE_PATTERN, description="patient code")]
VersionPath = Annotated[int, Path(ge=1, le=2**31 - 1)]


def _with_etag(response: Response, out: dict[str, Any]) -> dict[str, Any]:
    response.headers["ETag"] = str(out["etag"])
    return out


@router.get("", response_model=list[PatientSummary])
def list_patients(
    principal: CurrentPrincipal, profiles: ProfilesDep, archived: bool = False
) -> list[dict[str, Any]]:
    """Your clinic's patients (archived ones with ``?archived=true``)."""
    return profiles.list_patients(principal, include_archived=archived)


@router.post("", response_model=PatientOut, status_code=201)
def create_patient(
    body: PatientCreate, principal: WritePrincipal, profiles: ProfilesDep, response: Response
) -> dict[str, Any]:
    return _with_etag(response, profiles.create_patient(principal, body.code, body.profile))


@router.get(
    ".csv",
    response_class=Response,
    responses={200: {"content": {"text/csv": {"schema": {"type": "string"}}}}},
)
def patients_csv(
    principal: CurrentPrincipal, profiles: ProfilesDep, archived: bool = False
) -> Response:
    """The patient list as CSV; cells that a spreadsheet would run as formulas are escaped."""
    text = profiles.patients_csv(principal, include_archived=archived)
    return Response(
        text,
        media_type="text/csv; charset=utf-8",
        headers={"Content-Disposition": 'attachment; filename="patients.csv"'},
    )


@router.get("/{code}", response_model=PatientOut)
def read_patient(
    code: CodePath, principal: CurrentPrincipal, profiles: ProfilesDep, response: Response
) -> dict[str, Any]:
    return _with_etag(response, profiles.get_profile(principal, code))


@router.put("/{code}", response_model=PatientOut)
def update_patient(
    code: CodePath,
    body: ProfileUpdate,
    principal: WritePrincipal,
    profiles: ProfilesDep,
    response: Response,
    if_match: IfMatch = None,
) -> dict[str, Any]:
    """Save a new version. Needs ``If-Match`` (428 without, 412 if stale)."""
    out = profiles.save_profile(principal, code, body.profile, if_match, comment=body.comment)
    return _with_etag(response, out)


@router.patch(
    "/{code}",
    response_model=PatientOut,
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/merge-patch+json": {
                    "schema": {"type": "object", "additionalProperties": True}
                }
            },
        }
    },
)
async def patch_patient(
    code: CodePath,
    request: Request,
    principal: WritePrincipal,
    profiles: ProfilesDep,
    response: Response,
    comment: Annotated[str, Query(max_length=500)] = "",
    if_match: IfMatch = None,
) -> dict[str, Any]:
    """Change some fields: the body is a JSON Merge Patch (RFC 7396) of the profile, sent as
    ``application/merge-patch+json`` (objects merge, ``null`` deletes, anything else replaces).
    The result must be a whole valid profile. Needs ``If-Match`` (428 without, 412 if stale)."""
    media = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if media not in ("application/merge-patch+json", "application/json"):
        raise UnsupportedMedia("send the patch as application/merge-patch+json (RFC 7396)")
    try:
        patch = json.loads(await request.body(), parse_constant=_refuse_constant)
    except (ValueError, UnicodeDecodeError) as exc:
        raise InvalidData(
            "the body is not a JSON object", problems=[DataProblem(f"not JSON: {exc}")]
        ) from None
    if not isinstance(patch, dict):
        raise InvalidData(
            "a merge patch of a profile is a JSON object",
            problems=[DataProblem("the body must be a JSON object")],
        )
    out = await run_in_threadpool(
        lambda: profiles.patch_profile(principal, code, patch, if_match, comment=comment)
    )
    return _with_etag(response, out)


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not a JSON number")


@router.delete("/{code}", response_model=PatientOut)
def archive_patient(
    code: CodePath,
    principal: WritePrincipal,
    profiles: ProfilesDep,
    response: Response,
    if_match: IfMatch = None,
) -> dict[str, Any]:
    """Archive (soft delete): hidden from the list, history kept."""
    return _with_etag(response, profiles.archive(principal, code, if_match, archived=True))


@router.post("/{code}/unarchive", response_model=PatientOut)
def unarchive_patient(
    code: CodePath,
    principal: WritePrincipal,
    profiles: ProfilesDep,
    response: Response,
    if_match: IfMatch = None,
) -> dict[str, Any]:
    return _with_etag(response, profiles.archive(principal, code, if_match, archived=False))


@router.get("/{code}/versions", response_model=list[VersionOut])
def list_versions(
    code: CodePath, principal: CurrentPrincipal, profiles: ProfilesDep
) -> list[dict[str, Any]]:
    return profiles.list_versions(principal, code)


@router.get("/{code}/versions/{version}", response_model=VersionDetail)
def read_version(
    code: CodePath, version: VersionPath, principal: CurrentPrincipal, profiles: ProfilesDep
) -> dict[str, Any]:
    return profiles.get_version(principal, code, version)


@router.get("/{code}/versions/{version}/diff/{other}", response_model=VersionDiff)
def diff_versions(
    code: CodePath,
    version: VersionPath,
    other: VersionPath,
    principal: CurrentPrincipal,
    profiles: ProfilesDep,
) -> dict[str, Any]:
    """Field-by-field changes from ``version`` to ``other``."""
    return profiles.diff_versions(principal, code, version, other)


@router.post("/{code}/versions/{version}/restore", response_model=PatientOut)
def restore_version(
    code: CodePath,
    version: VersionPath,
    principal: WritePrincipal,
    profiles: ProfilesDep,
    response: Response,
    if_match: IfMatch = None,
) -> dict[str, Any]:
    """Make an old version current again (as a new version)."""
    return _with_etag(response, profiles.restore_version(principal, code, version, if_match))
