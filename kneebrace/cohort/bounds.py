"""The best recovery the brace hardware allows for one virtual patient: the one call the cohort
study makes to the oracle (:mod:`kneebrace.oracle`), so a new bound is swapped in here only."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from kneebrace.metrics import recovery_pct
from kneebrace.oracle import oracle_forces
from kneebrace.plant import KneeBracePlant

__all__ = ["oracle_recovery_pct"]


def oracle_recovery_pct(
    plant: KneeBracePlant,
    *,
    flexion_deg: npt.ArrayLike,
    ap_force_n: npt.ArrayLike,
    ie_torque_nmm: npt.ArrayLike,
    intact_ap_mm: npt.ArrayLike,
    intact_ie_deg: npt.ArrayLike,
    deficient_ap_mm: npt.ArrayLike,
    deficient_ie_deg: npt.ArrayLike,
    priority_r: float,
    f_max_n: float,
) -> tuple[float, float]:
    """The oracle's Eq. 5.1 recovery (AP %, IE %) over the given samples, at ``priority_r``
    and ``f_max_n`` (N); each DoF's error is scaled by its deficient-vs-intact mean absolute
    error over the same samples (as :func:`kneebrace.simulation.oracle_solution`).

    Raises
    ------
    ValueError
        Where the injury does not show over the samples (recovery undefined).
    """
    intact_ap, intact_ie = np.asarray(intact_ap_mm), np.asarray(intact_ie_deg)
    deficient_ap, deficient_ie = np.asarray(deficient_ap_mm), np.asarray(deficient_ie_deg)
    solution = oracle_forces(
        plant,
        flexion_deg=flexion_deg,
        ap_force_n=ap_force_n,
        ie_torque_nmm=ie_torque_nmm,
        reference_ap_mm=intact_ap,
        reference_ie_deg=intact_ie,
        ap_scale_mm=max(float(np.mean(np.abs(deficient_ap - intact_ap))), 1e-9),
        ie_scale_deg=max(float(np.mean(np.abs(deficient_ie - intact_ie))), 1e-9),
        priority_r=priority_r,
        f_max_n=f_max_n,
    )
    return (
        recovery_pct(solution.braced_ap_mm, intact_ap, deficient_ap),
        recovery_pct(solution.braced_ie_deg, intact_ie, deficient_ie),
    )
