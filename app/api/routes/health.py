from __future__ import annotations

from fastapi import APIRouter

from app.schemas import HealthOut

router = APIRouter(tags=["health"])


@router.get("/health", response_model=HealthOut)
def health() -> dict[str, str]:
    """Liveness only: no authentication, no data."""
    return {"status": "ok"}
