"""One virtual patient of a cohort row: knees, brace, inverse plant and walking.

* Knees: the cadaver C926B_R pair (:func:`kneebrace.laxity.default_knee_models`) scaled by
  :func:`kneebrace.laxity.scaling.scaled_knee_pair`; the tear's AP extra laxity is scaled so
  that the pair's anterior side-to-side difference (30 deg, 133 N) is the row's
  ``ap_side_to_side_mm``, up to the stiffness bounds of the curves.
* Brace: the default calibrated brace on the row's knee side (the side mirrors the drawing; the
  physics is the same, :mod:`kneebrace.geometry`), its inverse plant identified on the patient's
  braced knee (:func:`kneebrace.loop.identify_patient_inverse_plant`).
* Walking: the normative gait (:func:`kneebrace.gait.normative_at_phase`) at the row's body
  weight, stride after stride, each stride's duration drawn with the row's ``gait_seed`` from a
  normal of mean ``stride_time_s`` and coefficient of variation ``stride_cv_pct``; the ILC
  period is the mean stride (thesis Sec. 4.4.2), so a varying stride is what the ILC sees.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
import numpy.typing as npt

from kneebrace.conventions import KneeSide
from kneebrace.gait import CONTROL_RATE_HZ, normative_at_phase
from kneebrace.kernel import LoopModel
from kneebrace.laxity import KneeLaxityModel, default_knee_models
from kneebrace.laxity.scaling import anterior_side_to_side_mm, scaled_knee_pair
from kneebrace.loop import identify_patient_inverse_plant
from kneebrace.model import build_plant, default_geometry
from kneebrace.plant import LaxityModel

__all__ = [
    "IE_INCREASE_FLEXION_DEG",
    "IE_INCREASE_TORQUE_NMM",
    "VirtualGait",
    "internal_rotation_increase_deg",
    "virtual_gait",
    "virtual_knees",
    "virtual_loop_model",
]

Array = npt.NDArray[np.float64]

#: Where the tear's internal-rotation increase is reported: 30 deg flexion, 5 N*m.
IE_INCREASE_FLEXION_DEG = 30.0
IE_INCREASE_TORQUE_NMM = 5000.0


@cache
def _cadaver() -> tuple[KneeLaxityModel, KneeLaxityModel, float]:
    knees = default_knee_models()
    intact, deficient = knees["intact"], knees["deficient"]
    return intact, deficient, anterior_side_to_side_mm(intact, deficient)


def virtual_knees(row: Any) -> tuple[KneeLaxityModel, KneeLaxityModel]:
    """The healthy and injured knee of a cohort row (a mapping or a pandas row)."""
    intact, deficient, cadaver_ssd_mm = _cadaver()
    k_ap = float(row["intact_ap_scale"])
    return scaled_knee_pair(
        intact,
        deficient,
        intact_ap_scale=k_ap,
        intact_ie_scale=float(row["intact_ie_scale"]),
        extra_ap_scale=float(row["ap_side_to_side_mm"]) / (k_ap * cadaver_ssd_mm),
        extra_ie_scale=float(row["ie_extra_scale"]),
    )


def internal_rotation_increase_deg(intact: LaxityModel, deficient: LaxityModel) -> float:
    """Injured minus healthy internal rotation from 0 to 5 N*m at 30 deg flexion, deg."""
    torques = np.array([0.0, IE_INCREASE_TORQUE_NMM])
    injured = deficient.ie_rotation_deg(torques, IE_INCREASE_FLEXION_DEG)
    healthy = intact.ie_rotation_deg(torques, IE_INCREASE_FLEXION_DEG)
    return float((injured[1] - injured[0]) - (healthy[1] - healthy[0]))


def virtual_loop_model(row: Any) -> LoopModel:
    """The closed-loop model (plant, brace, inverse plant) of a cohort row."""
    intact, deficient = virtual_knees(row)
    side: KneeSide = "left" if row["knee_side"] == "left" else "right"
    geometry = dataclasses.replace(default_geometry(), knee_side=side)
    plant = build_plant(intact=intact, deficient=deficient, geometry=geometry)
    return LoopModel(plant=plant, geometry=geometry, tables=identify_patient_inverse_plant(plant))


@dataclass(frozen=True)
class VirtualGait:
    """A virtual patient's walk: per-sample conditions and where strides start."""

    flexion_deg: Array
    ap_force_n: Array
    ie_torque_nmm: Array
    stride_starts: npt.NDArray[np.int64]
    """First sample of every stride, starting with 0."""
    period_samples: int
    """The ILC period: the mean stride, samples."""
    rate_hz: float


def virtual_gait(row: Any, *, duration_s: float, rate_hz: float = CONTROL_RATE_HZ) -> VirtualGait:
    """``duration_s`` of walking of a cohort row at ``rate_hz`` (see the module docstring)."""
    n = int(round(duration_s * rate_hz))
    mean_s = float(row["stride_time_s"])
    cv = float(row["stride_cv_pct"]) / 100.0
    rng = np.random.default_rng(int(row["gait_seed"]))
    lengths: list[int] = []
    while sum(lengths) < n:
        stride_s = mean_s * (1.0 + cv * float(np.clip(rng.standard_normal(), -4.0, 4.0)))
        lengths.append(max(2, int(round(stride_s * rate_hz))))
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    stride = np.repeat(np.arange(len(lengths)), lengths)[:n]
    within = np.arange(n) - starts[stride]
    phase_pct = 100.0 * within / np.asarray(lengths, dtype=float)[stride]
    flexion, ap, ie = normative_at_phase(phase_pct, body_weight_kg=float(row["body_weight_kg"]))
    return VirtualGait(
        flexion_deg=flexion,
        ap_force_n=ap,
        ie_torque_nmm=ie,
        stride_starts=starts,
        period_samples=int(round(mean_s * rate_hz)),
        rate_hz=float(rate_hz),
    )
