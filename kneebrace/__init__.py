"""kneebrace: simulation and control of a soft robotic knee brace for ACL-deficient knees.

A Python rebuild of J. Jansen (2021), *Control of Soft Robotic Knee Brace Treating ACL Lesion
Using Iterative Learning* (MSc thesis, University of Twente). Conventions: see
:mod:`kneebrace.conventions`.

What a notebook needs is importable from here::

    import kneebrace as kb

    patient = kb.Patient(code="P-1", body_weight_kg=70.0)
    result = kb.simulate_patient(patient, kb.BraceSettings(priority_r=0.5), duration_s=12.0)

Each name is the object of the module named in :data:`PUBLIC_API`, imported here directly
(``import kneebrace`` therefore loads the science library, about 1.7 s).
"""

from __future__ import annotations

from typing import Final

from kneebrace.control.controller import ThesisController
from kneebrace.control.ilc import ArimotoILC
from kneebrace.control.inverse_plant import identify_inverse_plant
from kneebrace.control.saturation import actuator_saturation_handler
from kneebrace.conventions import Dof, Knee, KneeSide
from kneebrace.errors import DataProblem, KneebraceDataError, OperatingRangeError
from kneebrace.gait import GaitCycle, GaitProfile, normative_cycle, normative_gait
from kneebrace.gait_import import read_gait_file
from kneebrace.live import LiveRun
from kneebrace.metrics import recovery_pct
from kneebrace.model import default_geometry, default_plant
from kneebrace.oracle import oracle_forces
from kneebrace.patient import InputFile, Patient
from kneebrace.settings import BraceSettings
from kneebrace.simulation import RunSummary, SimulationResult, simulate, simulate_patient
from kneebrace.version import __version__

#: Public name -> the module that defines it.
PUBLIC_API: Final[dict[str, str]] = {
    "ArimotoILC": "kneebrace.control.ilc",
    "BraceSettings": "kneebrace.settings",
    "DataProblem": "kneebrace.errors",
    "Dof": "kneebrace.conventions",
    "GaitCycle": "kneebrace.gait",
    "GaitProfile": "kneebrace.gait",
    "InputFile": "kneebrace.patient",
    "Knee": "kneebrace.conventions",
    "KneeSide": "kneebrace.conventions",
    "KneebraceDataError": "kneebrace.errors",
    "LiveRun": "kneebrace.live",
    "OperatingRangeError": "kneebrace.errors",
    "Patient": "kneebrace.patient",
    "RunSummary": "kneebrace.simulation",
    "SimulationResult": "kneebrace.simulation",
    "ThesisController": "kneebrace.control.controller",
    "actuator_saturation_handler": "kneebrace.control.saturation",
    "default_geometry": "kneebrace.model",
    "default_plant": "kneebrace.model",
    "identify_inverse_plant": "kneebrace.control.inverse_plant",
    "normative_cycle": "kneebrace.gait",
    "normative_gait": "kneebrace.gait",
    "oracle_forces": "kneebrace.oracle",
    "read_gait_file": "kneebrace.gait_import",
    "recovery_pct": "kneebrace.metrics",
    "simulate": "kneebrace.simulation",
    "simulate_patient": "kneebrace.simulation",
}

__all__ = [
    "PUBLIC_API",
    "__version__",
    "ArimotoILC",
    "BraceSettings",
    "DataProblem",
    "Dof",
    "GaitCycle",
    "GaitProfile",
    "InputFile",
    "Knee",
    "KneeSide",
    "KneebraceDataError",
    "LiveRun",
    "OperatingRangeError",
    "Patient",
    "RunSummary",
    "SimulationResult",
    "ThesisController",
    "actuator_saturation_handler",
    "default_geometry",
    "default_plant",
    "identify_inverse_plant",
    "normative_cycle",
    "normative_gait",
    "oracle_forces",
    "read_gait_file",
    "recovery_pct",
    "simulate",
    "simulate_patient",
]
