"""The one adapter between the REST API and ``kneebrace.simulation.simulate`` (lead's module).

Everything the engine needs is built from a stored profile here (:func:`_engine_inputs`), so a
change of the engine's call is a change of this module only.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from app.schemas import ProfileData, SimulationRequest, UploadedGait
from app.services import datasets as ds
from app.services.errors import InvalidData
from kneebrace.errors import DataProblem, KneebraceDataError, OperatingRangeError

#: Longest series returned to a client; longer ones are decimated evenly.
MAX_SERIES_POINTS = 2000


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
    """``{"summary": {...}, "series": {column: [...]}, "fault_log": [...]}`` of a
    :class:`kneebrace.simulation.SimulationResult` (series decimated to MAX_SERIES_POINTS)."""
    series = getattr(result, "series", None)
    columns: dict[str, Any] = {}
    if series is not None:
        columns = {str(c): np.asarray(series[c]) for c in series.columns}
    return {
        "summary": _jsonable(dict(getattr(result, "summary", {}) or {})),
        "series": _jsonable(columns),
        "fault_log": _jsonable(list(getattr(result, "fault_log", []) or [])),
    }


def _engine_inputs(profile: ProfileData, request: SimulationRequest, blobs: ds.BlobLookup) -> Any:
    import dataclasses

    from kneebrace.actuators import PamLimits
    from kneebrace.control.controller import ControllerSettings as EngineSettings
    from kneebrace.model import build_plant, default_geometry
    from kneebrace.simulation import simulation_safety_limits

    intact, deficient = ds.fitted_knees(profile, blobs)
    if isinstance(profile.gait, UploadedGait):
        gait = ds.gait_profile(profile, blobs)
    else:
        from kneebrace.gait import normative_gait

        gait = normative_gait(body_weight_kg=profile.body_weight_kg, duration_s=request.duration_s)
    c = profile.controller
    geometry = default_geometry()  # the one named placement, "default"
    plant = build_plant(intact=intact, deficient=deficient, geometry=geometry)
    settings = EngineSettings(
        priority_r=c.r,
        gamma_ap_n_per_mm=c.gamma_ap,
        gamma_ie_n_per_deg=c.gamma_ie,
        inverse_plant=c.inverse_plant,
        f_max_n=c.f_max_n,
    )
    # PamLimits states rates in N_max/s of its own f_max (Sec. 5.5); the profile stores N/s.
    rate_nmax_per_s = c.slew_rate_n_per_s / c.f_max_n
    pam_limits = PamLimits(
        f_max_n=c.f_max_n,
        rise_rate_nmax_per_s=rate_nmax_per_s,
        fall_rate_nmax_per_s=rate_nmax_per_s,
    )
    safety = dataclasses.replace(
        simulation_safety_limits(c.f_max_n), soft_limits=c.soft_limits_for_engine()
    )
    flexion: float | str = "gait" if request.flexion_deg is None else request.flexion_deg
    return {
        "plant": plant,
        "geometry": geometry,
        "gait": gait,
        "flexion": flexion,
        "settings": settings,
        "pam_limits": pam_limits,
        "safety_limits": safety,
        "with_oracle": True,  # the oracle bound is reported beside every simulation
    }


def run_simulation(
    profile: ProfileData, request: SimulationRequest, blobs: ds.BlobLookup
) -> dict[str, Any]:
    """Run the thesis controller on the profile's knee, gait and settings (thesis Ch. 5)."""
    from kneebrace.simulation import simulate

    try:
        result = simulate(**_engine_inputs(profile, request, blobs))
    except KneebraceDataError as exc:
        raise InvalidData("the simulation refused its inputs", problems=exc.problems) from None
    except (OperatingRangeError, ValueError) as exc:
        raise InvalidData(
            "the simulation refused its inputs", problems=[DataProblem(str(exc))]
        ) from None
    return summarise(result)
