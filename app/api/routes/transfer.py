from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Response

from app.api.deps import CurrentPrincipal, ProfilesDep, WritePrincipal
from app.api.routes.patients import CodePath
from app.schemas import PATIENT_CODE_PATTERN, PatientOut, ProfileExport

router = APIRouter(prefix="/patients", tags=["export/import"])


@router.post("/import", response_model=PatientOut, status_code=201)
def import_profile(
    body: ProfileExport,
    principal: WritePrincipal,
    profiles: ProfilesDep,
    response: Response,
    code: Annotated[
        str | None, Query(pattern=PATIENT_CODE_PATTERN, description="store under this code")
    ] = None,
) -> dict[str, Any]:
    """Create a patient from an exported JSON file; every file is checked before anything is
    stored (422 with the problems otherwise, 409 if the code exists in your clinic)."""
    out = profiles.import_profile(principal, body, code=code)
    response.headers["ETag"] = str(out["etag"])
    return out


@router.get("/{code}/export", response_model=ProfileExport)
def export_profile(
    code: CodePath, principal: CurrentPrincipal, profiles: ProfilesDep, response: Response
) -> dict[str, Any]:
    """The whole profile as one JSON file, datasets embedded."""
    response.headers["Content-Disposition"] = f'attachment; filename="{code}.kneebrace.json"'
    return profiles.export_profile(principal, code)
