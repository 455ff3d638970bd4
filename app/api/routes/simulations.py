from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Response
from starlette.concurrency import run_in_threadpool

from app.api.deps import CurrentPrincipal, SimulationsDep
from app.api.routes.patients import CodePath
from app.schemas import SimulationJobOut, SimulationOut, SimulationRequest

router = APIRouter(tags=["simulations"])


@router.post(
    "/patients/{code}/simulations",
    response_model=None,
    responses={
        200: {"model": SimulationOut, "description": "synchronous run: summary and series"},
        202: {"model": SimulationJobOut, "description": "background job queued"},
    },
)
async def simulate(
    code: CodePath,
    body: SimulationRequest,
    principal: CurrentPrincipal,
    simulations: SimulationsDep,
    response: Response,
) -> SimulationOut | dict[str, Any]:
    """Run the patient's current profile: its knees, gait, body weight and settings (thesis
    Ch. 5), the same run as ``kneebrace simulate --profile <export>``.

    ``background=false`` answers with ``{"summary", "series", "fault_log"}`` and may simulate at
    most 30 s (422 beyond); ``background=true`` answers 202 with a job to poll at
    ``/api/simulations/{job_id}``. Both run in the server's worker processes: 429 with
    ``Retry-After`` when its queue or your clinic's share of it is full.
    """
    if body.background:
        response.status_code = 202
        return await run_in_threadpool(simulations.submit, principal, code, body)
    return await simulations.run(principal, code, body)


@router.get("/simulations/{job_id}", response_model=SimulationJobOut)
def simulation_job(
    job_id: Annotated[int, Path(ge=1, le=2**31 - 1)],
    principal: CurrentPrincipal,
    simulations: SimulationsDep,
) -> dict[str, Any]:
    return simulations.get(principal, job_id)
