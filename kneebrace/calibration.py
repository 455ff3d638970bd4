"""Brace calibration against the thesis's inverse-plant identification (Appendix J, Sec. 4.4.1).

The thesis identified its inverse plant by sweeping its Simulink model with no external load
(Appendix J; ``kneebrace/data/inverse_plant``):

* ``ap.csv``: the same force (0..80 N) on both PAMs -> AP displacement (and IE rotation);
* ``ie.csv``: a medial-lateral difference M (-80..80 N, the other PAM at 0) -> IE rotation.

Those curves are the only record of the thesis's brace placement (its figures are lost). We
calibrate :class:`~kneebrace.geometry.BraceGeometry` so that *our* braced ACL-deficient knee,
swept the same way, reproduces the *changes* relative to zero actuation (the absolute zero-load
positions differ with the laxity fit, see ``docs/model.md``): AP displacement change for the AP
sweep and IE rotation change for the IE sweep, at 0/30/60/90 deg. One geometry serves all
angles (the thesis switched PAM placement between discrete angles, Sec. 3.4.2; a real brace
cannot during gait). Residuals are scaled by the targets (0.3 mm, 1 deg) so both DOFs count.

With the knee curves held fixed one geometry misses the target at some angles;
:mod:`kneebrace.calibration_joint` calibrates the geometry jointly with the knee curves within
their data error, and the result is data, ``kneebrace/data/calibration/C926B_R.json``, read back
by :func:`default_brace_geometry`. See ``docs/calibration.md`` for the method, bounds and
results.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Final

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy.optimize import least_squares

from kneebrace.calibration_data import (
    read_calibration,
)
from kneebrace.geometry import BraceGeometry, as_brace_model
from kneebrace.laxity import (
    default_knee_models,
)
from kneebrace.plant import KneeBracePlant, LaxityModel

__all__ = [
    "CALIBRATION_FLEXION_DEG",
    "SHAPED_IE_FLEXION_DEG",
    "TARGET_RMSE",
    "UNITS",
    "InversePlantData",
    "brace_calibration_report",
    "calibrate_brace",
    "default_brace_geometry",
    "default_calibrated_plant",
    "inverse_plant_rmse",
    "load_inverse_plant_data",
    "sweep_changes",
]

Array = npt.NDArray[np.float64]

#: Calibration targets per angle (issue acceptance): AP RMSE <= 0.3 mm, IE RMSE <= 1 deg.
TARGET_RMSE = {"ap": 0.3, "ie": 1.0}
CALIBRATION_FLEXION_DEG = (0.0, 30.0, 60.0, 90.0)
UNITS: Final = {"ap": "mm", "ie": "deg"}

#: Deficient IE angles whose extra-laxity shape is calibrated (0 deg: the knee is nearly rigid in
#: IE and already within 0.1 deg, so it keeps the ratio g).
SHAPED_IE_FLEXION_DEG: Final = (30.0, 60.0, 90.0)


def _geometry_from(geometry_mm: Mapping[str, float]) -> BraceGeometry:
    names = BraceGeometry.parameter_names()
    if set(geometry_mm) != set(names):
        raise ValueError(f"calibration geometry needs the parameters {names}")
    return BraceGeometry.from_parameters([geometry_mm[name] for name in names])


def default_brace_geometry() -> BraceGeometry:
    """The calibrated default brace placement (mirror-symmetric, one geometry for 0-90 deg),
    read from ``kneebrace/data/calibration/C926B_R.json`` (:func:`calibrate`'s result)."""
    return _geometry_from(read_calibration().geometry_mm)


@dataclass(frozen=True)
class InversePlantData:
    """The thesis's Appendix J sweeps, as changes relative to zero actuation.

    Attributes
    ----------
    ap:
        Columns ``flexion_deg, ap_force_component_n, ap_change_mm``.
    ie:
        Columns ``flexion_deg, ie_force_component_n, ie_change_deg``.
    """

    ap: pd.DataFrame
    ie: pd.DataFrame


@cache
def load_inverse_plant_data() -> InversePlantData:
    """Appendix J data (shipped in ``kneebrace/data/inverse_plant``), zero-referenced."""
    folder = resources.files("kneebrace") / "data" / "inverse_plant"
    with (folder / "ap.csv").open() as handle:
        ap = pd.read_csv(handle)
    with (folder / "ie.csv").open() as handle:
        ie = pd.read_csv(handle)
    ap_zero = ap[ap.ap_force_component_n == 0].set_index("flexion_deg").ap_displacement_mm
    ie_zero = ie[ie.ie_force_component_n == 0].set_index("flexion_deg").ie_rotation_deg
    ap = ap.assign(ap_change_mm=ap.ap_displacement_mm - ap.flexion_deg.map(ap_zero))
    ie = ie.assign(ie_change_deg=ie.ie_rotation_deg - ie.flexion_deg.map(ie_zero))
    return InversePlantData(
        ap=ap[["flexion_deg", "ap_force_component_n", "ap_change_mm"]].reset_index(drop=True),
        ie=ie[["flexion_deg", "ie_force_component_n", "ie_change_deg"]].reset_index(drop=True),
    )


def sweep_changes(
    plant: KneeBracePlant, data: InversePlantData | None = None
) -> tuple[Array, Array]:
    """Our braced deficient knee swept like Appendix J: (AP change mm, IE change deg) per row."""
    data = data or load_inverse_plant_data()
    ap_theta = data.ap.flexion_deg.to_numpy(float)
    a = data.ap.ap_force_component_n.to_numpy(float)
    ie_theta = data.ie.flexion_deg.to_numpy(float)
    m = data.ie.ie_force_component_n.to_numpy(float)
    theta = np.concatenate([ap_theta, ie_theta, np.asarray(CALIBRATION_FLEXION_DEG)])
    medial = np.concatenate([a, np.maximum(m, 0.0), np.zeros(len(CALIBRATION_FLEXION_DEG))])
    lateral = np.concatenate([a, np.maximum(-m, 0.0), np.zeros(len(CALIBRATION_FLEXION_DEG))])
    x, phi = plant.solve_braced(theta, 0.0, 0.0, medial, lateral)
    zeros = dict(
        zip(
            CALIBRATION_FLEXION_DEG,
            zip(x[-4:], phi[-4:], strict=True),
            strict=True,
        )
    )
    n_ap = len(a)
    ap_zero = np.array([zeros[t][0] for t in ap_theta])
    ie_zero = np.array([zeros[t][1] for t in ie_theta])
    return x[:n_ap] - ap_zero, phi[n_ap : n_ap + len(m)] - ie_zero


def inverse_plant_rmse(
    plant: KneeBracePlant, data: InversePlantData | None = None
) -> dict[str, dict[str, float]]:
    """Per-angle RMSE of our sweeps against Appendix J: ``{"ap"|"ie": {"0": ..., ...}}``."""
    data = data or load_inverse_plant_data()
    ap_change, ie_change = sweep_changes(plant, data)
    out: dict[str, dict[str, float]] = {"ap": {}, "ie": {}}
    for theta in CALIBRATION_FLEXION_DEG:
        sel_ap = data.ap.flexion_deg.to_numpy() == theta
        sel_ie = data.ie.flexion_deg.to_numpy() == theta
        err_ap = ap_change[sel_ap] - data.ap.ap_change_mm.to_numpy()[sel_ap]
        err_ie = ie_change[sel_ie] - data.ie.ie_change_deg.to_numpy()[sel_ie]
        out["ap"][f"{theta:g}"] = float(np.sqrt(np.mean(err_ap**2)))
        out["ie"][f"{theta:g}"] = float(np.sqrt(np.mean(err_ie**2)))
    return out


def _plant(intact: LaxityModel, deficient: LaxityModel, geometry: BraceGeometry) -> KneeBracePlant:
    return KneeBracePlant(intact=intact, deficient=deficient, brace=as_brace_model(geometry))


def calibrate_brace(
    intact: LaxityModel,
    deficient: LaxityModel,
    *,
    initial: BraceGeometry | None = None,
    max_nfev: int = 200,
) -> BraceGeometry:
    """Least-squares fit of the attachment points to Appendix J (bounded, one geometry).

    Parameters
    ----------
    intact, deficient:
        The fitted knee (the sweep uses the deficient one).
    initial:
        Starting geometry (default :class:`BraceGeometry`).
    max_nfev:
        Cap on residual evaluations.
    """
    data = load_inverse_plant_data()
    start = initial or BraceGeometry()
    low, high = BraceGeometry.parameter_bounds()
    target_ap = data.ap.ap_change_mm.to_numpy()
    target_ie = data.ie.ie_change_deg.to_numpy()
    n = len(target_ap) + len(target_ie)

    def residuals(vector: Array) -> Array:
        try:
            geometry = BraceGeometry.from_parameters(vector, knee_side=start.knee_side)
        except ValueError:
            return np.full(n, 1e3)
        ap_change, ie_change = sweep_changes(_plant(intact, deficient, geometry), data)
        return np.concatenate(
            [
                (ap_change - target_ap) / TARGET_RMSE["ap"],
                (ie_change - target_ie) / TARGET_RMSE["ie"],
            ]
        )

    fit = least_squares(
        residuals,
        start.parameters(),
        bounds=(low, high),
        x_scale=np.maximum(high - low, 1.0) / 10.0,
        max_nfev=max_nfev,
    )
    return BraceGeometry.from_parameters(fit.x, knee_side=start.knee_side)


def default_calibrated_plant() -> KneeBracePlant:
    """The cadaver knees (jointly calibrated deficient fit) with :func:`default_brace_geometry`."""
    models = default_knee_models()
    return _plant(models["intact"], models["deficient"], default_brace_geometry())


def brace_calibration_report(
    plant: KneeBracePlant | None = None,
) -> dict[str, dict[str, dict[str, float | str]]]:
    """The ``brace_calibration`` part of ``kneebrace validate --json``, computed now.

    Parameters
    ----------
    plant:
        The plant to sweep like App. J (no external load); default
        :func:`default_calibrated_plant`.

    Returns
    -------
    dict
        ``{"ap"|"ie": {"0"|"30"|"60"|"90": {"rmse": float, "unit": "mm"|"deg"}}}``: RMSE of the
        AP change (AP sweep, 0..80 N on both PAMs) and of the IE change (IE sweep, -80..80 N)
        against App. J at each angle.
    """
    rmse = inverse_plant_rmse(default_calibrated_plant() if plant is None else plant)
    return {
        dof: {angle: {"rmse": value, "unit": UNITS[dof]} for angle, value in per_angle.items()}
        for dof, per_angle in rmse.items()
    }
