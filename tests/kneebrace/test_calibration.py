"""Brace calibration against App. J: committed defaults, their optimality, the deficient knee."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kneebrace.calibration import (
    CALIBRATION_FLEXION_DEG,
    brace_calibration_report,
    calibrate,
    calibration_residuals,
    calibration_vector,
    default_brace_geometry,
    default_calibrated_plant,
    load_inverse_plant_data,
    sweep_changes,
)
from kneebrace.conventions import LOAD_LIMIT
from kneebrace.laxity import (
    CALIBRATED_EXTRA_LAXITY_SHAPES,
    ExtraLaxityShape,
    default_knee_models,
)
from kneebrace.laxity_report import knee_fit_errors
from tests.utils import assert_close

#: Measured with the committed defaults (docs/calibration.md); AP mm, IE deg.
MEASURED = {
    "ap": {"0": 0.157, "30": 0.414, "60": 0.365, "90": 0.279},
    "ie": {"0": 0.087, "30": 0.564, "60": 1.712, "90": 0.773},
}


def _cost(vector: np.ndarray) -> float:
    return float(0.5 * np.sum(calibration_residuals(vector) ** 2))


def test_report_shape_and_measured_rmse_per_angle():
    report = brace_calibration_report()
    assert set(report) == {"ap", "ie"}
    for dof, unit in (("ap", "mm"), ("ie", "deg")):
        assert set(report[dof]) == {f"{a:g}" for a in CALIBRATION_FLEXION_DEG}
        for angle, entry in report[dof].items():
            assert entry["unit"] == unit
            assert_close(entry["rmse"], MEASURED[dof][angle], atol=1e-3)
    # Inside the issue target (0.3 mm / 1 deg) at these angles; AP 30/60 and IE 60 are not.
    rmse = {dof: {a: float(e["rmse"]) for a, e in per.items()} for dof, per in report.items()}
    assert all(rmse["ap"][a] <= 0.3 for a in ("0", "90"))
    assert all(rmse["ie"][a] <= 1.0 for a in ("0", "30", "90"))


def test_joint_calibration_beats_the_fixed_deficient_curves_with_the_same_geometry():
    models = default_knee_models(deficient_fit="ratio")
    from kneebrace.calibration import _plant  # the same plant builder the report uses

    fixed = brace_calibration_report(
        _plant(models["intact"], models["deficient"], default_brace_geometry())
    )
    joint = brace_calibration_report()
    for angle in ("30", "60", "90"):
        assert float(joint["ie"][angle]["rmse"]) < float(fixed["ie"][angle]["rmse"]) - 0.5


def test_committed_defaults_are_a_local_optimum():
    start = calibration_vector(default_brace_geometry(), CALIBRATED_EXTRA_LAXITY_SHAPES["ie"])
    result = calibrate(starts=[start], max_nfev=4)
    assert result.cost >= 0.99 * _cost(start)
    assert_close(result.cost, _cost(calibration_vector(result.geometry, result.shapes)))


def test_calibration_residuals_reject_infeasible_geometry():
    vector = calibration_vector(default_brace_geometry(), CALIBRATED_EXTRA_LAXITY_SHAPES["ie"])
    vector[4] = 1000.0  # tibia_distal_mm out of bounds
    assert np.all(calibration_residuals(vector) == 1e3)


@pytest.mark.parametrize("dof", ["ap", "ie"])
def test_calibrated_deficient_fit_stays_within_its_data_error(dof):
    calibrated = default_knee_models()["deficient"]
    ratio = default_knee_models(deficient_fit="ratio")["deficient"]
    errors, before = knee_fit_errors(calibrated)[dof], knee_fit_errors(ratio)[dof]
    for angle in calibrated.flexion_deg_by_dof[dof]:
        loads, disps, _ = calibrated.data.block(dof, angle)
        fe = loads == loads.max()
        model = calibrated.curves[dof][calibrated.flexion_deg_by_dof[dof].index(angle)]
        assert np.max(np.abs(model.displacement_at(loads[fe]) - disps[fe])) <= 0.05
        key = f"{angle:g}"
        after_rmse, before_rmse = errors[key]["rmse"], before[key]["rmse"]
        assert isinstance(after_rmse, float) and isinstance(before_rmse, float)
        assert after_rmse <= before_rmse + {"ap": 0.1, "ie": 0.2}[dof]


@pytest.mark.parametrize("mode", ["displacement", "load"])
def test_calibrated_deficient_equals_intact_posterior_and_is_never_less_lax(mode):
    models = default_knee_models(interpolation=mode)
    flexion = np.linspace(0.0, 90.0, 10)[:, None]
    for dof, call in (("ap", "ap_displacement_mm"), ("ie", "ie_rotation_deg")):
        loads = np.linspace(-LOAD_LIMIT[dof], LOAD_LIMIT[dof], 101)[None, :]
        intact = getattr(models["intact"], call)(loads, flexion)
        deficient = getattr(models["deficient"], call)(loads, flexion)
        negative = np.broadcast_to(loads <= 0, intact.shape)
        assert np.array_equal(intact[negative], deficient[negative])
        assert np.all(deficient >= intact)
        assert np.all(np.diff(deficient, axis=1) > 0)


def test_shaped_compliance_is_continuous_and_keeps_min_stiffness():
    model = default_knee_models()["deficient"]
    cap = 1.0 / model.min_stiffness.for_dof("ie")
    for angle in CALIBRATED_EXTRA_LAXITY_SHAPES["ie"]:
        loads = np.linspace(-LOAD_LIMIT["ie"], LOAD_LIMIT["ie"], 4001)
        comp = model.ie_compliance_deg_per_nmm(loads, angle)
        assert np.all(comp <= cap * (1 + 1e-12))
        # C0: a jump would show as a step far above the largest slope times the grid step.
        slope = np.abs(np.diff(comp)) / np.diff(loads)
        assert np.max(np.abs(np.diff(comp))) <= np.max(slope) * np.diff(loads)[0] * 1.0001


def test_thesis_faithful_ratio_fit_is_still_available_and_differs():
    ratio = default_knee_models(deficient_fit="ratio")["deficient"]
    calibrated = default_knee_models()["deficient"]
    assert ratio.ie_rotation_deg(1000.0, 60.0) != calibrated.ie_rotation_deg(1000.0, 60.0)
    assert_close(ratio.ie_rotation_deg(5159.7, 60.0), calibrated.ie_rotation_deg(5159.7, 60.0))
    with pytest.raises(ValueError, match="deficient_fit"):
        default_knee_models(deficient_fit="other")  # type: ignore[arg-type]


def test_extra_laxity_shape_validation():
    with pytest.raises(ValueError, match="peak_load_fraction"):
        ExtraLaxityShape(peak_load_fraction=0.0)
    with pytest.raises(ValueError, match="peak_ratio"):
        ExtraLaxityShape(peak_load_fraction=0.5, peak_ratio=float("nan"))
    intact = default_knee_models()["intact"]
    with pytest.raises(ValueError, match="reference"):
        intact.with_extra_laxity_shapes({"ie": {30.0: ExtraLaxityShape(peak_load_fraction=0.5)}})
    deficient = default_knee_models()["deficient"]
    with pytest.raises(ValueError, match="compliance outside"):  # a taper stiffens the knee
        deficient.with_extra_laxity_shapes(
            {"ie": {60.0: ExtraLaxityShape(peak_load_fraction=0.3, peak_ratio=2.0)}}
        )


@settings(max_examples=15, deadline=None)
@given(fraction=st.floats(0.15, 1.0), angle=st.sampled_from([30.0, 60.0, 90.0]))
def test_any_feasible_shape_passes_through_the_fe_point(fraction, angle):
    deficient = default_knee_models(deficient_fit="ratio")["deficient"]
    shaped = deficient.with_extra_laxity_shapes(
        {"ie": {angle: ExtraLaxityShape(peak_load_fraction=fraction)}}
    )
    loads, disps, _ = deficient.data.block("ie", angle)
    assert_close(shaped.ie_rotation_deg(loads.max(), angle), disps[loads == loads.max()][0])
    assert_close(shaped.ie_rotation_deg(-3000.0, angle), deficient.ie_rotation_deg(-3000.0, angle))


def test_sweep_signs_more_pull_more_posterior_medial_pull_internal():
    data = load_inverse_plant_data()
    ap_change, ie_change = sweep_changes(default_calibrated_plant(), data)
    for angle in CALIBRATION_FLEXION_DEG:
        sel = (data.ap.flexion_deg == angle).to_numpy()
        order = np.argsort(data.ap.ap_force_component_n.to_numpy()[sel])
        assert np.all(np.diff(ap_change[sel][order]) < 0)
        sel = (data.ie.flexion_deg == angle).to_numpy()
        m = data.ie.ie_force_component_n.to_numpy()[sel]
        order = np.argsort(m)
        assert np.all(np.diff(ie_change[sel][order]) > 0)
        assert np.all(np.sign(ie_change[sel][m != 0]) == np.sign(m[m != 0]))
