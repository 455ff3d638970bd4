"""The one adapter between the REST API and ``kneebrace.simulation.simulate`` (lead's module).

Everything the engine needs is built from a stored profile here, so a change of the engine's
call is a change of :func:`run_simulation` only.
"""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np

from app.schemas import ProfileData, SimulationRequest
from app.services import datasets as ds
from app.services.errors import InvalidData, Unavailable
from kneebrace.errors import DataProblem, KneebraceDataError, OperatingRangeError

#: Longest series returned to a client; longer ones are decimated evenly.
MAX_SERIES_POINTS = 2000


def _simulate() -> Any:
    try:
        return importlib.import_module("kneebrace.simulation").simulate
    except (ImportError, AttributeError):
        raise Unavailable("kneebrace.simulation is not available in this build") from None


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        if value.ndim == 0:
            return _jsonable(value.item())
        step = max(1, int(np.ceil(value.shape[0] / MAX_SERIES_POINTS)))
        return [_jsonable(v) for v in value[::step].tolist()]
    if isinstance(value, float | np.floating):
        f = float(value)
        return f if np.isfinite(f) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, str | int | bool) or value is None:
        return value
    return str(value)


def summarise(result: Any) -> dict[str, Any]:
    """``{"summary": {...}, "series": {...}}`` from whatever SimulationResult offers."""
    for name in ("as_dict", "to_dict"):
        method = getattr(result, name, None)
        if callable(method):
            raw = method()
            break
    else:
        raw = dict(vars(result)) if hasattr(result, "__dict__") else {"value": result}
    summary = {k: v for k, v in raw.items() if not isinstance(v, np.ndarray | list | tuple)}
    series = {k: v for k, v in raw.items() if isinstance(v, np.ndarray | list | tuple)}
    return {"summary": _jsonable(summary), "series": _jsonable(series)}


def run_simulation(
    profile: ProfileData, request: SimulationRequest, blobs: ds.BlobLookup
) -> dict[str, Any]:
    """Run the thesis controller on the profile's knee, gait and settings (thesis Ch. 5)."""
    simulate = _simulate()
    intact, deficient = ds.fitted_knees(profile, blobs)
    gait = ds.gait_profile(profile, blobs)
    c = profile.controller
    try:
        result = simulate(
            laxity_intact=intact,
            laxity_deficient=deficient,
            gait=gait,
            r=c.r,
            gamma_ap=c.gamma_ap,
            gamma_ie=c.gamma_ie,
            inverse_plant=c.inverse_plant,
            f_max_n=c.f_max_n,
            slew_rate_n_per_s=c.slew_rate_n_per_s,
            soft_limits=c.soft_limits_for_engine(),
            flexion_deg=request.flexion_deg,
            duration_s=request.duration_s,
            body_weight_kg=profile.body_weight_kg,
        )
    except KneebraceDataError as exc:
        raise InvalidData("the simulation refused its inputs", problems=exc.problems) from None
    except (OperatingRangeError, ValueError) as exc:
        raise InvalidData(
            "the simulation refused its inputs", problems=[DataProblem(str(exc))]
        ) from None
    return summarise(result)
