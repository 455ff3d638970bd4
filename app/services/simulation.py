"""The one adapter between the REST API and the engine's batch run of a patient.

A stored profile becomes the :class:`kneebrace.patient.Patient` and
:class:`kneebrace.settings.BraceSettings` it describes (:func:`app.services.datasets.
patient_for`), and :func:`kneebrace.simulation.simulate_patient` runs them: the same run as
``kneebrace simulate --profile <export>`` and the same loop a dashboard session of the patient
steps.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from app.schemas import ProfileData, SimulationOut, SimulationRequest
from app.services import datasets as ds
from kneebrace.simulation import simulate_patient

#: Longest series returned to a client; longer ones are decimated evenly.
MAX_SERIES_POINTS = 2000


def _decimated(values: np.ndarray) -> list[Any]:
    step = max(1, int(np.ceil(values.shape[0] / MAX_SERIES_POINTS)))
    out = values[::step]
    if np.issubdtype(out.dtype, np.floating):
        return [float(v) if np.isfinite(v) else None for v in out.tolist()]
    return [int(v) for v in out.tolist()]


def run_simulation(
    profile: ProfileData,
    request: SimulationRequest,
    files: ds.StoredFiles,
    *,
    patient_code: str = "patient",
) -> SimulationOut:
    """Run the patient's profile (thesis Ch. 5); InvalidData (422) if its data cannot be used."""
    patient = ds.patient_for(patient_code, profile, files)
    settings = profile.settings.to_engine()
    flexion: float | str = "gait" if request.flexion_deg is None else request.flexion_deg
    result = ds.checked(
        lambda: simulate_patient(
            patient,
            settings,
            duration_s=request.duration_s,
            flexion=flexion,  # type: ignore[arg-type]
        )
    )
    return SimulationOut(
        summary=result.summary,
        series={str(c): _decimated(result.series[c].to_numpy()) for c in result.series.columns},
        fault_log=[dict(e) for e in result.fault_log],
    )
