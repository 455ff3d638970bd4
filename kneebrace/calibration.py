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

With the deficient knee's internal branch held fixed (the ratio-g fit of ``docs/laxity.md``) one
geometry misses the IE target at 30/60 deg: App. J needs much more internal rotation at small
internal torque than that curve has, and nothing else constrains the branch between zero and the
single FE point per angle. :func:`calibrate` therefore fits the six geometry parameters jointly
with an :class:`~kneebrace.laxity.ExtraLaxityShape` (2 numbers) of the deficient IE branch at
30/60/90 deg, which still passes through every FE point exactly; the result is committed as
:func:`default_brace_geometry` and :data:`kneebrace.laxity.CALIBRATED_EXTRA_LAXITY_SHAPES`.
See ``docs/calibration.md`` for the method, bounds and results.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Final

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy.optimize import least_squares

from kneebrace.geometry import BraceGeometry, as_brace_model
from kneebrace.laxity import (
    CALIBRATED_EXTRA_LAXITY_SHAPES,
    EXTRA_LAXITY_MIN_COMPLIANCE_RATIO,
    ExtraLaxityShape,
    KneeLaxityModel,
    default_knee_models,
    extra_laxity_compliance,
)
from kneebrace.plant import KneeBracePlant, LaxityModel

Array = npt.NDArray[np.float64]

#: Calibration targets per angle (issue acceptance): AP RMSE <= 0.3 mm, IE RMSE <= 1 deg.
TARGET_RMSE = {"ap": 0.3, "ie": 1.0}
CALIBRATION_FLEXION_DEG = (0.0, 30.0, 60.0, 90.0)
UNITS: Final = {"ap": "mm", "ie": "deg"}

#: Deficient IE angles whose extra-laxity shape is calibrated (0 deg: the knee is nearly rigid in
#: IE and already within 0.1 deg, so it keeps the ratio g).
SHAPED_IE_FLEXION_DEG: Final = (30.0, 60.0, 90.0)

#: The calibrated attachment points (mm, :meth:`BraceGeometry.parameters` order), the result of
#: :func:`calibrate` with its default starts; ``tests/kneebrace/test_calibration.py`` checks that
#: they are a local optimum of :func:`calibration_residuals`.
CALIBRATED_GEOMETRY_MM: Final = (
    15.237566265650086,
    30.23225751482291,
    34.21318491118467,
    45.32293301892425,
    40.00000000000001,
    52.017877989855826,
)


def default_brace_geometry() -> BraceGeometry:
    """The calibrated default brace placement (mirror-symmetric, one geometry for 0-90 deg)."""
    return BraceGeometry.from_parameters(CALIBRATED_GEOMETRY_MM)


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


def _unit_of(dof: str) -> str:
    return UNITS[dof]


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
        dof: {angle: {"rmse": value, "unit": _unit_of(dof)} for angle, value in per_angle.items()}
        for dof, per_angle in rmse.items()
    }


# --------------------------------------------------------------------------------------------
# Joint calibration: geometry + deficient IE extra-laxity shapes
# --------------------------------------------------------------------------------------------

#: Weight of the feasibility penalty (compliance below the floor or above the cap), per unit of
#: relative violation; large, so the optimum is feasible.
_PENALTY_WEIGHT: Final = 100.0


@dataclass(frozen=True)
class CalibrationResult:
    """Outcome of :func:`calibrate`.

    Attributes
    ----------
    geometry:
        The calibrated brace.
    shapes:
        Calibrated :class:`ExtraLaxityShape` of the deficient IE branch per angle (deg).
    cost:
        Half the sum of squared scaled residuals (AP / 0.3 mm, IE / 1 deg, penalties).
    rmse:
        Per-angle RMSE like :func:`inverse_plant_rmse` (mm, deg).
    nfev:
        Residual evaluations over all starts.
    """

    geometry: BraceGeometry
    shapes: Mapping[float, ExtraLaxityShape]
    cost: float
    rmse: dict[str, dict[str, float]]
    nfev: int


def calibration_vector(geometry: BraceGeometry, shapes: Mapping[float, ExtraLaxityShape]) -> Array:
    """Geometry parameters (mm) then ``peak_load_fraction`` per shaped angle (the peak ratio is
    held at 1: with ``EXTRA_LAXITY_MIN_COMPLIANCE_RATIO = 1`` a taper is infeasible)."""
    tail = [shapes[angle].peak_load_fraction for angle in SHAPED_IE_FLEXION_DEG]
    return np.concatenate([geometry.parameters(), tail])


def _from_vector(vector: Array) -> tuple[BraceGeometry, dict[float, ExtraLaxityShape]]:
    n = len(BraceGeometry.parameter_names())
    geometry = BraceGeometry.from_parameters(vector[:n])
    shapes = {
        angle: ExtraLaxityShape(peak_load_fraction=float(vector[n + j]))
        for j, angle in enumerate(SHAPED_IE_FLEXION_DEG)
    }
    return geometry, shapes


def _vector_bounds() -> tuple[Array, Array]:
    low, high = BraceGeometry.parameter_bounds()
    f_low, f_high = ExtraLaxityShape.BOUNDS["peak_load_fraction"]
    k = len(SHAPED_IE_FLEXION_DEG)
    return np.concatenate([low, [f_low] * k]), np.concatenate([high, [f_high] * k])


def _shape_penalty(ratio_fit: KneeLaxityModel, shapes: Mapping[float, ExtraLaxityShape]) -> Array:
    """Relative violation of [floor x intact, 1/min stiffness] per shaped angle (0 if feasible)."""
    reference = ratio_fit.reference
    assert reference is not None
    angles = reference.flexion_deg_by_dof["ie"]
    cap = 1.0 / ratio_fit.min_stiffness.for_dof("ie")
    out = []
    for angle in SHAPED_IE_FLEXION_DEG:
        base = reference.curves["ie"][angles.index(angle)]
        loads, disps, _ = ratio_fit.data.block("ie", angle)
        end = float(loads.max())
        comp = extra_laxity_compliance(
            base,
            shapes[angle],
            end_load=end,
            end_displacement=float(np.mean(disps[loads == end])),
        )
        low = EXTRA_LAXITY_MIN_COMPLIANCE_RATIO * base.compliance
        below = np.max(np.maximum(low - comp, 0.0) / base.compliance)
        above = np.max(np.maximum(comp - cap, 0.0) / cap)
        out.append(float(below + above))
    return np.asarray(out)


def calibration_residuals(
    vector: npt.ArrayLike,
    *,
    intact: KneeLaxityModel | None = None,
    deficient_ratio_fit: KneeLaxityModel | None = None,
    data: InversePlantData | None = None,
) -> Array:
    """Scaled residuals of the joint calibration at ``vector`` (see :func:`calibration_vector`).

    AP change errors / 0.3 mm, IE change errors / 1 deg (App. J rows), then one feasibility
    penalty per shaped angle. An infeasible geometry (lines shorter than 40 mm) or a sweep that
    does not converge gives residuals of 1e3.
    """
    data = data or load_inverse_plant_data()
    if intact is None or deficient_ratio_fit is None:
        models = default_knee_models(deficient_fit="ratio")
        intact, deficient_ratio_fit = models["intact"], models["deficient"]
    values = np.asarray(vector, dtype=float)
    n = len(data.ap) + len(data.ie) + len(SHAPED_IE_FLEXION_DEG)
    try:
        geometry, shapes = _from_vector(values)
    except ValueError:
        return np.full(n, 1e3)
    try:
        penalty = _shape_penalty(deficient_ratio_fit, shapes)
        # Sweep the nearest feasible knee: the ratio fit at the angles whose shape is infeasible.
        feasible = {
            angle: shape
            for (angle, shape), p in zip(shapes.items(), penalty, strict=True)
            if p == 0
        }
        deficient = deficient_ratio_fit.with_extra_laxity_shapes({"ie": feasible})
        ap_change, ie_change = sweep_changes(_plant(intact, deficient, geometry), data)
    except (ValueError, RuntimeError):
        return np.full(n, 1e3)
    return np.concatenate(
        [
            (ap_change - data.ap.ap_change_mm.to_numpy()) / TARGET_RMSE["ap"],
            (ie_change - data.ie.ie_change_deg.to_numpy()) / TARGET_RMSE["ie"],
            _PENALTY_WEIGHT * penalty,
        ]
    )


def default_starts() -> tuple[Array, ...]:
    """Deterministic starting vectors of :func:`calibrate`: the committed defaults, the
    uncalibrated :class:`BraceGeometry` and a few seeded feasible draws."""
    low, high = _vector_bounds()
    start_shapes = {a: ExtraLaxityShape(peak_load_fraction=0.3) for a in SHAPED_IE_FLEXION_DEG}
    starts = [
        calibration_vector(default_brace_geometry(), CALIBRATED_EXTRA_LAXITY_SHAPES["ie"]),
        calibration_vector(BraceGeometry(), start_shapes),
    ]
    rng = np.random.default_rng(20210)
    while len(starts) < 6:
        v = rng.uniform(low, high)
        try:
            _from_vector(v)
        except ValueError:
            continue
        starts.append(v)
    return tuple(starts)


def calibrate(
    *,
    starts: Sequence[npt.ArrayLike] | None = None,
    max_nfev: int = 300,
) -> CalibrationResult:
    """Joint least-squares calibration of the brace geometry and the deficient IE shapes.

    Bounded trust-region least squares (``scipy.optimize.least_squares``, ``trf``) of
    :func:`calibration_residuals` from each start; the lowest cost wins. The problem has several
    local minima (the line-length limit cuts the geometry space), hence several starts.

    Parameters
    ----------
    starts:
        Starting vectors (:func:`calibration_vector` layout); default :func:`default_starts`.
    max_nfev:
        Cap on residual evaluations per start.

    Returns
    -------
    CalibrationResult
    """
    models = default_knee_models(deficient_fit="ratio")
    intact, ratio_fit = models["intact"], models["deficient"]
    data = load_inverse_plant_data()
    low, high = _vector_bounds()
    best = None
    nfev = 0
    for start in default_starts() if starts is None else starts:
        x0 = np.clip(np.asarray(start, dtype=float), low, high)
        fit = least_squares(
            calibration_residuals,
            x0,
            bounds=(low, high),
            x_scale=(high - low) / 10.0,
            diff_step=1e-4,
            max_nfev=max_nfev,
            kwargs={"intact": intact, "deficient_ratio_fit": ratio_fit, "data": data},
        )
        nfev += fit.nfev
        if best is None or fit.cost < best.cost:
            best = fit
    assert best is not None
    geometry, shapes = _from_vector(best.x)
    deficient = ratio_fit.with_extra_laxity_shapes({"ie": shapes})
    return CalibrationResult(
        geometry=geometry,
        shapes=shapes,
        cost=float(best.cost),
        rmse=inverse_plant_rmse(_plant(intact, deficient, geometry), data),
        nfev=nfev,
    )
