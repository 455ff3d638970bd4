"""The REST API routers; each module is a few thin routes over app.services."""

from __future__ import annotations

from fastapi import APIRouter

from app.api.errors import ERROR_RESPONSES
from app.api.routes import (
    audit,
    auth,
    dashboard,
    patients,
    simulations,
    transfer,
    tuning,
    uploads,
)

api_router = APIRouter(prefix="/api", responses=ERROR_RESPONSES)
api_router.include_router(auth.router)
api_router.include_router(transfer.router)  # before patients: /patients/import is literal
api_router.include_router(patients.router)
api_router.include_router(uploads.router)
api_router.include_router(simulations.router)
api_router.include_router(tuning.router)
api_router.include_router(dashboard.router)
api_router.include_router(audit.router)
