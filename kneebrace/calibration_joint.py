"""Joint calibration of the brace and the knee curves against the thesis's App. J sweeps.

With the knee curves held fixed one geometry misses the sweeps' targets (round 1: AP 30/60, IE
60 deg; :mod:`kneebrace.calibration`). The sweeps measure changes from the zero-actuation pose,
so they depend on where the curve sits between the two differing zero-load readings and on its
slope near zero load, which the data leave open within their error. :func:`calibrate` therefore
fits, jointly: the six geometry parameters, the :class:`~kneebrace.laxity.ExtraLaxityShape` of
the deficient internal IE branch at 30/60/90 deg (through every FE point exactly), and offsets of
the intact data points the sweeps cross (:data:`ADJUSTED_LOADS`), penalised so the refitted
intact curves stay within the data error (:func:`data_error_violations`). The result is committed
as data, ``kneebrace/data/calibration/C926B_R.json`` (:func:`write_calibration`, ``kneebrace
calibrate --write``), read back by :func:`kneebrace.calibration.default_brace_geometry`,
:func:`kneebrace.laxity.calibrated_extra_laxity_shapes` and
:func:`kneebrace.laxity.calibrated_data_offsets` (``default_knee_models()``). See
``docs/calibration.md`` for the method, bounds and results.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Final

import numpy as np
import numpy.typing as npt
import scipy
from scipy.optimize import least_squares

from kneebrace.actuators import pam_output
from kneebrace.calibration import (
    CALIBRATION_FLEXION_DEG,
    SHAPED_IE_FLEXION_DEG,
    TARGET_RMSE,
    Array,
    InversePlantData,
    _geometry_from,
    _plant,
    inverse_plant_rmse,
    load_inverse_plant_data,
    sweep_changes,
)
from kneebrace.calibration_data import (
    DEFAULT_CALIBRATION,
    CalibrationRecord,
    CalibrationStart,
    calibration_path,
    input_hashes,
    read_calibration,
    record_to_json,
)
from kneebrace.conventions import PAM_MAX_FORCE_N, Dof
from kneebrace.datasets import load_default_laxity
from kneebrace.geometry import BraceGeometry, pam_lengths_mm
from kneebrace.laxity import (
    EXTRA_LAXITY_MIN_COMPLIANCE_RATIO,
    DataOffsets,
    ExtraLaxityShape,
    KneeLaxityModel,
    default_knee_models,
    extra_laxity_compliance,
)
from kneebrace.version import __version__

__all__ = [
    "ADJUSTED_LOADS",
    "CALIBRATE_COMMAND",
    "POINT_ERROR_FACTOR",
    "POINT_ERROR_LIMIT",
    "RMSE_ALLOWANCE",
    "CalibrationResult",
    "calibrate",
    "calibrated_knee_models",
    "calibration_record",
    "calibration_residuals",
    "calibration_vector",
    "data_error_violations",
    "default_starts",
    "pam_reach_violation",
    "write_calibration",
]


#: Weight of the feasibility penalties (shape compliance outside its bounds, knee curve outside
#: its data error), per unit of violation scaled like the residuals; large, so the optimum is
#: feasible.
_PENALTY_WEIGHT: Final = 1000.0

#: Margin (mm, deg) by which the calibration keeps the knee curves inside their data error.
_PENALTY_MARGIN: Final = 0.005

#: Intact data points whose displacement the calibration may move within the data error, per DoF
#: and angle (deg): the loads (N or N*mm) the App. J sweeps cross (posterior AP up to about
#: -150 N, IE torques of about +-3000 N*mm). IE at 0 deg (a straight-line fit, already within
#: 0.1 deg) is not adjusted.
ADJUSTED_LOADS: Final[Mapping[Dof, Mapping[float, tuple[float, ...]]]] = {
    "ap": {a: (0.0, -20.041, -51.597, -99.764) for a in CALIBRATION_FLEXION_DEG},
    "ie": {a: (0.0, 931.0, -931.0, 2004.1, -2004.1, 3072.3, -3072.3) for a in (30.0, 60.0, 90.0)},
}

#: Extra intact RMSE (mm, deg) per angle the adjusted curves may have over the measured-data fit.
RMSE_ALLOWANCE: Final = {"ap": 0.1, "ie": 0.15}

#: A non-zero-load data point's error may grow to this multiple of its angle's measured-data RMSE.
POINT_ERROR_FACTOR: Final = 2.0

#: No loaded data point's error may exceed this (mm, deg): the bound
#: ``tests/kneebrace/test_laxity.py`` holds every default fit to. The two zero-load readings
#: disagree by up to 1.7 deg (hysteresis, IE 60/90 deg); there the data error is the band between
#: them, and the fitted x(0) must lie inside it.
POINT_ERROR_LIMIT: Final = {"ap": 0.4, "ie": 1.0}

#: Working range over which the default PAM must reach f_max with the calibrated brace (the
#: Chapter-5 excursions, ``tests/kneebrace/test_actuators.py``): flexion (deg), AP (mm), IE (deg).
_REACH_GRID: Final = np.meshgrid(
    np.linspace(0.0, 90.0, 19), [-14.0, 0.0, 11.0], [-11.0, 0.0, 19.0], indexing="ij"
)


def _offset_points() -> tuple[tuple[Dof, float, float], ...]:
    return tuple(
        (dof, angle, load)
        for dof, per_angle in ADJUSTED_LOADS.items()
        for angle, loads in per_angle.items()
        for load in loads
    )


@dataclass(frozen=True)
class CalibrationResult:
    """Outcome of :func:`calibrate`.

    Attributes
    ----------
    geometry:
        The calibrated brace.
    shapes:
        Calibrated :class:`ExtraLaxityShape` of the deficient IE branch per angle (deg).
    data_offsets:
        Calibrated intact data offsets (mm, deg), :data:`kneebrace.laxity.DataOffsets` layout.
    cost:
        Half the sum of squared scaled residuals (AP / 0.3 mm, IE / 1 deg, penalties).
    rmse:
        Per-angle RMSE like :func:`inverse_plant_rmse` (mm, deg).
    nfev:
        Residual evaluations over all starts (without the finite-difference Jacobians).
    """

    geometry: BraceGeometry
    shapes: Mapping[float, ExtraLaxityShape]
    data_offsets: DataOffsets
    cost: float
    rmse: dict[str, dict[str, float]]
    nfev: int


def calibration_vector(
    geometry: BraceGeometry,
    shapes: Mapping[float, ExtraLaxityShape],
    data_offsets: DataOffsets | None = None,
) -> Array:
    """Geometry parameters (mm), ``peak_load_fraction`` per shaped angle (the peak ratio is held
    at 1: with ``EXTRA_LAXITY_MIN_COMPLIANCE_RATIO = 1`` a taper is infeasible), then the intact
    data offsets (mm, deg) at :data:`ADJUSTED_LOADS` (missing ones are 0)."""
    offsets = data_offsets or {}
    tail = [shapes[angle].peak_load_fraction for angle in SHAPED_IE_FLEXION_DEG]
    moved = [
        offsets.get(dof, {}).get(angle, {}).get(load, 0.0) for dof, angle, load in _offset_points()
    ]
    return np.concatenate([geometry.parameters(), tail, moved])


def _from_vector(
    vector: Array,
) -> tuple[
    BraceGeometry, dict[float, ExtraLaxityShape], dict[str, dict[float, dict[float, float]]]
]:
    n = len(BraceGeometry.parameter_names())
    k = len(SHAPED_IE_FLEXION_DEG)
    geometry = BraceGeometry.from_parameters(vector[:n])
    shapes = {
        angle: ExtraLaxityShape(peak_load_fraction=float(vector[n + j]))
        for j, angle in enumerate(SHAPED_IE_FLEXION_DEG)
    }
    offsets: dict[str, dict[float, dict[float, float]]] = {}
    for (dof, angle, load), value in zip(_offset_points(), vector[n + k :], strict=True):
        offsets.setdefault(dof, {}).setdefault(angle, {})[load] = float(value)
    return geometry, shapes, offsets


@cache
def _measured_fit_rmse() -> Mapping[str, Mapping[float, float]]:
    """Per-angle RMSE (mm, deg) of the intact fit to the measured data (no offsets)."""
    intact = default_knee_models(deficient_fit="ratio")["intact"]
    errors = _intact_errors(intact)
    return {
        dof: {angle: float(np.sqrt(np.mean(err**2))) for angle, (_, err) in per.items()}
        for dof, per in errors.items()
    }


def _intact_errors(
    intact: KneeLaxityModel,
) -> dict[str, dict[float, tuple[np.ndarray, np.ndarray]]]:
    """Per DoF and angle: (data loads, fitted - measured displacement) of an intact knee."""
    out: dict[str, dict[float, tuple[np.ndarray, np.ndarray]]] = {}
    for dof in ("ap", "ie"):
        out[dof] = {}
        for angle, curve in zip(intact.flexion_deg_by_dof[dof], intact.curves[dof], strict=True):
            loads, disps, _ = intact.data.block(dof, angle)
            out[dof][angle] = (loads, curve.displacement_at(loads) - disps)
    return out


@cache
def _measured_fit_errors() -> dict[str, dict[float, tuple[np.ndarray, np.ndarray]]]:
    return _intact_errors(default_knee_models(deficient_fit="ratio")["intact"])


def data_error_violations(
    intact: KneeLaxityModel, *, margin: float = 0.0
) -> dict[str, dict[float, float]]:
    """How far an intact knee leaves the data error, per DoF and angle (mm, deg; 0 = within).

    The largest of: the fitted zero-load displacement outside the band between the two zero-load
    readings; a non-zero-load point's error above :data:`POINT_ERROR_FACTOR` times the angle's
    measured-data fit RMSE (or above the measured-data fit's own error there, if larger); the
    angle's RMSE above the measured-data fit RMSE plus :data:`RMSE_ALLOWANCE`.

    Parameters
    ----------
    intact:
        An intact knee fitted to the default C926B_R data (with or without offsets).
    margin:
        Every limit tightened by this much (mm or deg, >= 0); the calibration penalises
        violations with a small margin so that its optimum is strictly feasible.
    """
    base = _measured_fit_rmse()
    measured = _measured_fit_errors()
    out: dict[str, dict[float, float]] = {}
    for dof, per_angle in _intact_errors(intact).items():
        out[dof] = {}
        for angle, (loads, err) in per_angle.items():
            zero = loads == 0.0
            # Fitted x(0) minus each zero-load reading: inside the band iff the largest of these
            # is >= 0 and the smallest <= 0 (each by at least the margin).
            band_violation = (
                max(margin - float(np.max(err[zero])), margin + float(np.min(err[zero])))
                if np.any(zero)
                else 0.0
            )
            limit = np.maximum(
                POINT_ERROR_FACTOR * base[dof][angle], np.abs(measured[dof][angle][1])
            )
            point = float(np.max((np.abs(err) - limit + margin)[~zero], initial=0.0))
            point = max(
                point,
                float(np.max(np.abs(err[~zero]), initial=0.0)) - POINT_ERROR_LIMIT[dof] + margin,
            )
            rmse = float(np.sqrt(np.mean(err**2))) - base[dof][angle] - RMSE_ALLOWANCE[dof]
            out[dof][angle] = max(band_violation, point, rmse + margin, 0.0)
    return out


def _vector_bounds() -> tuple[Array, Array]:
    low, high = BraceGeometry.parameter_bounds()
    f_low, f_high = ExtraLaxityShape.BOUNDS["peak_load_fraction"]
    k = len(SHAPED_IE_FLEXION_DEG)
    data = load_default_laxity("intact")
    base = _measured_fit_rmse()
    width = []
    for dof, angle, load in _offset_points():
        loads, disps, _ = data.block(dof, angle)
        if load == 0.0:
            width.append(0.5 * float(np.ptp(disps[loads == 0.0])))
        else:
            width.append(POINT_ERROR_FACTOR * base[dof][angle])
    w = np.asarray(width)
    return np.concatenate([low, [f_low] * k, -w]), np.concatenate([high, [f_high] * k, w])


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


def _n_penalties() -> int:
    return len(SHAPED_IE_FLEXION_DEG) + sum(len(a) for a in ADJUSTED_LOADS.values()) + 1


def pam_reach_violation(geometry: BraceGeometry) -> float:
    """How far (mm) the PAM lines leave the lengths at which the default PAM
    (:class:`~kneebrace.actuators.PamModel`) reaches f_max, over the working range (0 = never)."""
    flexion, ap, ie = (g.ravel() for g in _REACH_GRID)
    worst = 0.0
    for length in pam_lengths_mm(geometry, flexion, ap, ie):
        out = pam_output(PAM_MAX_FORCE_N, length)
        short = length[~out.reachable]
        if short.size:
            lo, hi = _reachable_lengths_mm()
            worst = max(worst, float(np.max(np.maximum(lo - short, short - hi))) + 0.1)
    return worst


@cache
def _reachable_lengths_mm() -> tuple[float, float]:
    lengths = np.linspace(20.0, 400.0, 3801)
    ok = lengths[pam_output(PAM_MAX_FORCE_N, lengths).reachable]
    return float(ok.min()), float(ok.max())


def calibration_residuals(
    vector: npt.ArrayLike,
    *,
    deficient_ratio_fit: KneeLaxityModel | None = None,
    data: InversePlantData | None = None,
) -> Array:
    """Scaled residuals of the joint calibration at ``vector`` (see :func:`calibration_vector`).

    AP change errors / 0.3 mm, IE change errors / 1 deg (App. J rows); then one feasibility
    penalty per shaped angle and one per adjusted intact (DoF, angle)
    (:func:`data_error_violations`, scaled like the residuals). The intact knee is refitted with
    the vector's data offsets and the deficient knee rebased on it
    (:meth:`KneeLaxityModel.with_reference`; the swept branches are then exactly those of
    :func:`calibrated_knee_models`). An infeasible geometry (lines shorter than 40 mm) or a
    sweep that does not converge gives residuals of 1e3.
    """
    data = data or load_inverse_plant_data()
    if deficient_ratio_fit is None:
        deficient_ratio_fit = default_knee_models(deficient_fit="ratio")["deficient"]
    values = np.asarray(vector, dtype=float)
    n = len(data.ap) + len(data.ie) + _n_penalties()
    try:
        geometry, shapes, offsets = _from_vector(values)
        intact = KneeLaxityModel.fit_intact(load_default_laxity("intact"), data_offsets=offsets)
        ratio_fit = deficient_ratio_fit.with_reference(intact)
        shape_penalty = _shape_penalty(ratio_fit, shapes)
        # Sweep the nearest feasible knee: the ratio fit at the angles whose shape is infeasible.
        feasible = {
            angle: shape
            for (angle, shape), p in zip(shapes.items(), shape_penalty, strict=True)
            if p == 0
        }
        deficient = ratio_fit.with_extra_laxity_shapes({"ie": feasible})
        ap_change, ie_change = sweep_changes(_plant(intact, deficient, geometry), data)
    except (ValueError, RuntimeError):
        return np.full(n, 1e3)
    violations = data_error_violations(intact, margin=_PENALTY_MARGIN)
    knee_penalty = [
        violations[dof][angle] / TARGET_RMSE[dof]
        for dof, per_angle in ADJUSTED_LOADS.items()
        for angle in per_angle
    ]
    return np.concatenate(
        [
            (ap_change - data.ap.ap_change_mm.to_numpy()) / TARGET_RMSE["ap"],
            (ie_change - data.ie.ie_change_deg.to_numpy()) / TARGET_RMSE["ie"],
            _PENALTY_WEIGHT * shape_penalty,
            _PENALTY_WEIGHT * np.asarray(knee_penalty),
            [_PENALTY_WEIGHT * pam_reach_violation(geometry)],
        ]
    )


def calibrated_knee_models(
    shapes: Mapping[float, ExtraLaxityShape], data_offsets: DataOffsets
) -> dict[str, KneeLaxityModel]:
    """Intact knee fitted with ``data_offsets`` and the deficient knee on it with the IE
    ``shapes`` (every FE point matched exactly), ``{"intact": ..., "deficient": ...}``."""
    intact = KneeLaxityModel.fit_intact(load_default_laxity("intact"), data_offsets=data_offsets)
    deficient = KneeLaxityModel.fit_deficient(
        load_default_laxity("deficient"), reference=intact, extra_laxity_shapes={"ie": shapes}
    )
    return {"intact": intact, "deficient": deficient}


def _start_vector(start: CalibrationStart, offsets: DataOffsets | None = None) -> Array:
    shapes = {
        angle: ExtraLaxityShape(**fields)
        for angle, fields in start.extra_laxity_shapes["ie"].items()
    }
    return calibration_vector(_geometry_from(start.geometry_mm), shapes, offsets)


def default_starts() -> tuple[Array, ...]:
    """Deterministic starting vectors of :func:`calibrate`: the shipped calibration's result,
    its further starts (the round-1 calibration: geometry and shapes fitted with the
    measured-data knee) and the uncalibrated :class:`BraceGeometry`.

    Read without checking the data hashes, so that a calibration after a change of the data
    starts from the previous one.
    """
    record = read_calibration(check_inputs=False)
    result = CalibrationStart(record.geometry_mm, record.extra_laxity_shapes)
    start_shapes = {a: ExtraLaxityShape(peak_load_fraction=0.3) for a in SHAPED_IE_FLEXION_DEG}
    return (
        _start_vector(result, record.data_offsets),
        *(_start_vector(start) for start in record.starts.values()),
        calibration_vector(BraceGeometry(), start_shapes),
    )


def calibrate(
    *,
    starts: Sequence[npt.ArrayLike] | None = None,
    max_nfev: int = 100,
) -> CalibrationResult:
    """Joint least-squares calibration of the brace geometry, the deficient IE shapes and the
    intact knee curves within their data error.

    Bounded trust-region least squares (``scipy.optimize.least_squares``, ``trf``) of
    :func:`calibration_residuals` from each start; the lowest cost wins.

    Parameters
    ----------
    starts:
        Starting vectors (:func:`calibration_vector` layout); default :func:`default_starts`.
    max_nfev:
        Cap on residual evaluations per start (finite-difference Jacobian evaluations extra).

    Returns
    -------
    CalibrationResult
    """
    ratio_fit = default_knee_models(deficient_fit="ratio")["deficient"]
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
            kwargs={"deficient_ratio_fit": ratio_fit, "data": data},
        )
        nfev += fit.nfev
        if best is None or fit.cost < best.cost:
            best = fit
    assert best is not None
    geometry, shapes, offsets = _from_vector(best.x)
    models = calibrated_knee_models(shapes, offsets)
    return CalibrationResult(
        geometry=geometry,
        shapes=shapes,
        data_offsets=offsets,
        cost=float(best.cost),
        rmse=inverse_plant_rmse(_plant(models["intact"], models["deficient"], geometry), data),
        nfev=nfev,
    )


#: The command that re-runs the calibration and writes its file.
CALIBRATE_COMMAND: Final = "kneebrace calibrate --write"


def calibration_record(
    result: CalibrationResult, *, command: str = CALIBRATE_COMMAND
) -> CalibrationRecord:
    """The file contents for ``result``: the shipped data's hashes, the software versions, the
    result, and the further starts of the shipped calibration carried over."""
    previous = read_calibration(check_inputs=False)
    names = BraceGeometry.parameter_names()
    return CalibrationRecord(
        dataset=load_default_laxity("intact").name,
        command=command,
        software={"kneebrace": __version__, "numpy": np.__version__, "scipy": scipy.__version__},
        inputs=input_hashes(),
        geometry_mm=dict(zip(names, map(float, result.geometry.parameters()), strict=True)),
        extra_laxity_shapes={
            "ie": {
                angle: {"peak_load_fraction": s.peak_load_fraction, "peak_ratio": s.peak_ratio}
                for angle, s in result.shapes.items()
            }
        },
        data_offsets=result.data_offsets,
        cost=result.cost,
        nfev=result.nfev,
        rmse=result.rmse,
        starts=previous.starts,
    )


def write_calibration(
    result: CalibrationResult, *, path: Path | None = None, command: str = CALIBRATE_COMMAND
) -> Path:
    """Write ``result`` as the calibration file (default: the shipped
    ``kneebrace/data/calibration/C926B_R.json`` of this checkout); returns the path. The next
    process that imports :mod:`kneebrace` runs on it."""
    path = calibration_path(DEFAULT_CALIBRATION) if path is None else path
    path.write_text(record_to_json(calibration_record(result, command=command)), "utf-8")
    return path
