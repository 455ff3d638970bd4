from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path, Query, Request, Response
from starlette.concurrency import run_in_threadpool

from app.api.deps import CurrentPrincipal, IfMatch, ProfilesDep, SettingsDep, WritePrincipal
from app.api.routes.patients import CodePath
from app.schemas import UploadOut
from app.services.profiles import raise_too_large
from kneebrace.gait_import import GaitFormat

router = APIRouter(prefix="/patients", tags=["uploads"])
FileName = Annotated[
    str, Query(min_length=1, max_length=200, description="shown in error messages only")
]


def _body_spec(media_types: tuple[str, ...]) -> dict[str, Any]:
    schema = {"type": "string", "format": "binary"}
    return {
        "requestBody": {
            "required": True,
            "content": {media: {"schema": schema} for media in media_types},
        }
    }


async def read_limited(request: Request, limit: int) -> bytes:
    """The request body, refusing (413) as soon as it exceeds ``limit`` bytes: the declared
    Content-Length is checked first, and a chunked body is counted while it streams in."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise_too_large(limit)
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise_too_large(limit)
        chunks.append(chunk)
    return b"".join(chunks)


@router.put(
    "/{code}/laxity/{knee}/{dof}",
    response_model=UploadOut,
    openapi_extra=_body_spec(("text/csv",)),
)
async def upload_laxity(
    code: CodePath,
    knee: Annotated[Literal["intact", "deficient"], Path()],
    dof: Annotated[Literal["ap", "ie"], Path()],
    request: Request,
    principal: WritePrincipal,
    profiles: ProfilesDep,
    settings: SettingsDep,
    response: Response,
    file_name: FileName = "laxity.csv",
    if_match: IfMatch = None,
) -> dict[str, Any]:
    """Upload a laxity CSV (body = the file) for the healthy (``intact``) or injured
    (``deficient``) knee. 422 lists every problem (row, column, reason); nothing is stored."""
    content = await read_limited(request, settings.max_upload_bytes)
    out = await run_in_threadpool(
        lambda: profiles.store_laxity_upload(
            principal,
            code,
            knee=knee,
            dof=dof,
            content=content,
            file_name=file_name,
            if_match=if_match,
        )
    )
    response.headers["ETag"] = str(out["patient"]["etag"])
    return out


@router.put(
    "/{code}/gait",
    response_model=UploadOut,
    openapi_extra=_body_spec(("text/csv", "text/plain", "application/octet-stream")),
)
async def upload_gait(
    code: CodePath,
    request: Request,
    principal: WritePrincipal,
    profiles: ProfilesDep,
    settings: SettingsDep,
    response: Response,
    format: Annotated[
        GaitFormat, Query(description="csv, mot (OpenSim .mot/.sto) or c3d (binary)")
    ] = "csv",
    file_name: FileName = "gait.csv",
    side: Annotated[
        Literal["left", "right"] | None,
        Query(description="knee column of a motion file with both knees (default: knee side)"),
    ] = None,
    flexion_sign: Annotated[
        Literal["auto", "positive", "negative"],
        Query(description="knee-angle sign of a motion file (default: detected)"),
    ] = "auto",
    if_match: IfMatch = None,
) -> dict[str, Any]:
    """Upload a gait file (CSV, OpenSim .mot/.sto, or C3D) and make it the patient's gait.

    One stride repeats with its duration as the stride; a longer file keeps its complete
    strides (``docs/gait.md``). 422 lists every problem (row, column, reason); nothing is stored.
    """
    content = await read_limited(request, settings.max_upload_bytes)
    out = await run_in_threadpool(
        lambda: profiles.store_gait_upload(
            principal,
            code,
            fmt=format,
            content=content,
            file_name=file_name,
            if_match=if_match,
            side=side,
            flexion_sign=flexion_sign,
        )
    )
    response.headers["ETag"] = str(out["patient"]["etag"])
    return out


@router.get(
    "/{code}/files/{sha256}",
    response_class=Response,
    responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}}}},
)
def download_file(
    code: CodePath,
    sha256: Annotated[str, Path(pattern=r"^[0-9a-f]{64}$")],
    principal: CurrentPrincipal,
    profiles: ProfilesDep,
) -> Response:
    """An uploaded file of the current profile, byte for byte (as text/plain, never rendered)."""
    content = profiles.dataset_bytes(principal, code, sha256)
    return Response(
        content,
        media_type="text/plain; charset=utf-8",
        headers={
            "Content-Disposition": f'attachment; filename="{sha256[:12]}.txt"',
            "X-Content-Type-Options": "nosniff",
        },
    )
