"""Laxity part of ``kneebrace validate``: fit errors per knee, DoF and angle (thesis Sec. 3.6).

* ``rmse``: model displacement vs data displacement at the data loads (mm or deg), the quantity
  of thesis Table 3.3;
* ``fit_rmse_load``: data load vs model load at the data displacement (N or N*mm), the quantity
  of thesis Table 3.2 (which the thesis reports for the augmented deficient fits);
* ``interpolated``: at 15, 45 and 75 deg (Sec. 3.6.2), whether the displacement over a dense load
  grid in the operating range lies between the neighbouring fitted angles' displacements.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Final

import numpy as np

from kneebrace.conventions import DISPLACEMENT_UNIT, LOAD_LIMIT, LOAD_UNIT, Dof
from kneebrace.laxity import KneeLaxityModel, default_knee_models
from kneebrace.reference import thesis_by_angle

__all__ = [
    "INTERPOLATED_ANGLES_DEG",
    "THESIS_DEFICIENT_FIT_RMSE_LOAD",
    "THESIS_INTACT_RMSE",
    "between_neighbours",
    "format_laxity_table",
    "knee_fit_errors",
    "laxity_validation",
]

#: Thesis Table 3.3: RMSE of the ACL intact model vs the laxity data (AP mm, IE deg), from
#: ``kneebrace/data/thesis_reference.csv``.
THESIS_INTACT_RMSE: Final[dict[str, dict[str, float]]] = thesis_by_angle("fit_rmse", "intact")

#: Thesis Table 3.2: RMSE of the augmented ACL deficient curve fits in load units (AP N, IE N*mm),
#: from ``kneebrace/data/thesis_reference.csv``.
THESIS_DEFICIENT_FIT_RMSE_LOAD: Final[dict[str, dict[str, float]]] = thesis_by_angle(
    "fit_rmse_load", "deficient"
)

#: Interpolated angles checked in Sec. 3.6.2 (deg).
INTERPOLATED_ANGLES_DEG: Final = (15.0, 45.0, 75.0)

_GRID_POINTS: Final = 801


def _angle_key(angle: float) -> str:
    return f"{angle:g}"


def knee_fit_errors(model: KneeLaxityModel) -> dict[str, dict[str, dict[str, object]]]:
    """Per DoF and fitted angle: displacement RMSE and load RMSE of one knee against its data.

    The load-direction error inverts each fitted curve at the data displacements, continuing it
    linearly if a data displacement lies beyond the operating range (IE at 0 deg is so stiff that
    the linear fit reaches the largest measured rotation only beyond 12 500 N*mm).
    """
    out: dict[str, dict[str, dict[str, object]]] = {}
    for dof in ("ap", "ie"):
        out[dof] = {}
        for angle, curve in zip(model.flexion_deg_by_dof[dof], model.curves[dof], strict=True):
            loads, disps, _ = model.data.block(dof, angle)
            disp_error = curve.displacement_at(loads) - disps
            load_error = curve.load_at(disps, extrapolate=True) - loads
            out[dof][_angle_key(angle)] = {
                "rmse": float(np.sqrt(np.mean(disp_error**2))),
                "unit": DISPLACEMENT_UNIT[dof],
                "fit_rmse_load": float(np.sqrt(np.mean(load_error**2))),
                "load_unit": LOAD_UNIT[dof],
            }
    return out


def between_neighbours(models: Mapping[str, KneeLaxityModel], dof: Dof, flexion_deg: float) -> bool:
    """True if, for every knee in ``models`` and every load of a dense operating-range grid, the
    displacement at ``flexion_deg`` lies between those at the neighbouring fitted angles."""
    loads = np.linspace(-LOAD_LIMIT[dof], LOAD_LIMIT[dof], _GRID_POINTS)
    for model in models.values():
        angles = np.asarray(model.flexion_deg_by_dof[dof])
        upper = int(np.searchsorted(angles, flexion_deg))
        if upper == 0 or upper == len(angles):
            return False
        values = [
            _displacement(model, dof, loads, a)
            for a in (angles[upper - 1], flexion_deg, angles[upper])
        ]
        low = np.minimum(values[0], values[2])
        high = np.maximum(values[0], values[2])
        tolerance = 1e-9 * (1.0 + np.abs(values[1]))
        if not np.all((values[1] >= low - tolerance) & (values[1] <= high + tolerance)):
            return False
    return True


def laxity_validation(models: Mapping[str, KneeLaxityModel] | None = None) -> dict[str, object]:
    """The ``"laxity"`` and ``"interpolated"`` parts of ``kneebrace validate --json``.

    Parameters
    ----------
    models:
        ``{"intact": ..., "deficient": ...}``; default
        :func:`~kneebrace.laxity.default_knee_models`.

    Returns
    -------
    dict
        ``{"laxity": {knee: {dof: {angle: {"rmse", "unit", "fit_rmse_load", "load_unit"}}}},
        "interpolated": {dof: {"15"|"45"|"75": {"between_neighbours": bool}}}}``.
    """
    models = default_knee_models() if models is None else models
    return {
        "laxity": {knee: knee_fit_errors(model) for knee, model in models.items()},
        "interpolated": {
            dof: {
                _angle_key(angle): {"between_neighbours": between_neighbours(models, dof, angle)}
                for angle in INTERPOLATED_ANGLES_DEG
            }
            for dof in ("ap", "ie")
        },
    }


def format_laxity_table(report: Mapping[str, object]) -> str:
    """Readable table of :func:`laxity_validation`'s result, intact RMSE next to Table 3.3."""
    laxity = report["laxity"]
    assert isinstance(laxity, Mapping)
    lines = [
        f"{'knee':<10} {'dof':<3} {'flexion':>7} {'rmse':>8} {'thesis':>7} {'load rmse':>10}",
    ]
    for knee, per_dof in laxity.items():
        for dof, per_angle in per_dof.items():
            for angle, entry in per_angle.items():
                thesis = THESIS_INTACT_RMSE[dof].get(angle) if knee == "intact" else None
                thesis_text = f"{thesis:7.2f}" if thesis is not None else f"{'-':>7}"
                lines.append(
                    f"{knee:<10} {dof:<3} {angle:>7} {entry['rmse']:8.3f} {thesis_text} "
                    f"{entry['fit_rmse_load']:10.3g} ({entry['unit']}, {entry['load_unit']})"
                )
    interpolated = report["interpolated"]
    assert isinstance(interpolated, Mapping)
    for dof, per_angle in interpolated.items():
        flags = ", ".join(f"{a} deg: {v['between_neighbours']}" for a, v in per_angle.items())
        lines.append(f"interpolated {dof}: between neighbours at {flags}")
    return "\n".join(lines)


def _displacement(model: KneeLaxityModel, dof: Dof, loads: np.ndarray, angle: float) -> np.ndarray:
    if dof == "ap":
        return model.ap_displacement_mm(loads, angle)
    return model.ie_rotation_deg(loads, angle)
