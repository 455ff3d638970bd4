"""Brace calibration against App. J: committed defaults, their optimality, the knee curves."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kneebrace.calibration import (
    CALIBRATION_FLEXION_DEG,
    _plant,
    brace_calibration_report,
    default_brace_geometry,
    default_calibrated_plant,
    load_inverse_plant_data,
    sweep_changes,
)
from kneebrace.calibration_data import (
    calibration_path,
    input_hashes,
    read_calibration,
    record_from_json,
    record_to_json,
)
from kneebrace.calibration_joint import (
    ADJUSTED_LOADS,
    RMSE_ALLOWANCE,
    CalibrationResult,
    _vector_bounds,
    calibrate,
    calibrated_knee_models,
    calibration_residuals,
    calibration_vector,
    data_error_violations,
    pam_reach_violation,
    write_calibration,
)
from kneebrace.conventions import LOAD_LIMIT
from kneebrace.datasets import Dof, load_default_laxity
from kneebrace.geometry import BraceGeometry
from kneebrace.laxity import (
    ExtraLaxityShape,
    KneeLaxityModel,
    calibrated_data_offsets,
    calibrated_extra_laxity_shapes,
    default_knee_models,
)
from kneebrace.laxity_report import THESIS_INTACT_RMSE, knee_fit_errors
from tests.utils import assert_close

#: Measured with the committed defaults (docs/calibration.md); AP mm, IE deg.
MEASURED = {
    "ap": {"0": 0.072, "30": 0.197, "60": 0.180, "90": 0.015},
    "ie": {"0": 0.076, "30": 0.468, "60": 0.972, "90": 0.286},
}

#: Intact RMSE of the measured-data fit (docs/laxity.md), mm / deg.
MEASURED_FIT_RMSE = {
    "ap": {"0": 0.119, "30": 0.156, "60": 0.055, "90": 0.125},
    "ie": {"0": 0.027, "30": 0.197, "60": 0.378, "90": 0.401},
}


def _default_vector() -> np.ndarray:
    return calibration_vector(
        default_brace_geometry(), calibrated_extra_laxity_shapes()["ie"], calibrated_data_offsets()
    )


def _cost(vector: np.ndarray) -> float:
    return float(0.5 * np.sum(calibration_residuals(vector) ** 2))


def _rmse(report) -> dict[str, dict[str, float]]:
    return {dof: {a: float(e["rmse"]) for a, e in per.items()} for dof, per in report.items()}


# -- the App. J target ------------------------------------------------------------------------


def test_report_shape_and_measured_rmse_per_angle():
    report = brace_calibration_report()
    assert set(report) == {"ap", "ie"}
    for dof, unit in (("ap", "mm"), ("ie", "deg")):
        assert set(report[dof]) == {f"{a:g}" for a in CALIBRATION_FLEXION_DEG}
        for angle, entry in report[dof].items():
            assert entry["unit"] == unit
            assert_close(entry["rmse"], MEASURED[dof][angle], atol=1e-3)


def test_calibration_meets_the_app_j_target():
    # Issue target: <= 0.3 mm and <= 1 deg at each of 0/30/60/90 deg, one geometry.
    rmse = _rmse(brace_calibration_report())
    assert all(value <= 0.3 for value in rmse["ap"].values()), rmse
    assert all(value <= 1.0 for value in rmse["ie"].values()), rmse


def test_the_knee_adjustments_are_needed_for_the_target():
    # Same geometry and shapes on the measured-data knee: the target is missed.
    models = calibrated_knee_models(calibrated_extra_laxity_shapes()["ie"], {})
    plain = _rmse(
        brace_calibration_report(
            _plant(models["intact"], models["deficient"], default_brace_geometry())
        )
    )
    assert max(plain["ap"].values()) > 0.3 or max(plain["ie"].values()) > 1.0


def test_residuals_at_the_defaults_reproduce_the_report():
    # The calibration loop's fast knee (rebased ratio fit) sweeps exactly like the final one.
    data = load_inverse_plant_data()
    residuals = calibration_residuals(_default_vector())
    n_ap, n_ie = len(data.ap), len(data.ie)
    ap_err, ie_err = residuals[:n_ap] * 0.3, residuals[n_ap : n_ap + n_ie] * 1.0
    rmse = _rmse(brace_calibration_report())
    for angle in CALIBRATION_FLEXION_DEG:
        key = f"{angle:g}"
        sel_ap = (data.ap.flexion_deg == angle).to_numpy()
        sel_ie = (data.ie.flexion_deg == angle).to_numpy()
        assert_close(np.sqrt(np.mean(ap_err[sel_ap] ** 2)), rmse["ap"][key], rtol=1e-9)
        assert_close(np.sqrt(np.mean(ie_err[sel_ie] ** 2)), rmse["ie"][key], rtol=1e-9)
    # Shapes feasible; the PAM reaches f_max over the working range (the knee penalties carry
    # a small margin, their margin-free check is test_calibrated_intact_has_no_data_error_...).
    assert np.all(residuals[n_ap + n_ie : n_ap + n_ie + 3] == 0.0)
    assert residuals[-1] == 0.0 and pam_reach_violation(default_brace_geometry()) == 0.0


def test_committed_defaults_are_a_local_optimum():
    # The round trip of the shipped file: re-running calibrate() from it does not find a lower
    # cost by more than 1 %. Not a bit-for-bit reproduction: calibrate() from its default starts
    # takes minutes and, in the flat valley around this optimum, moves the vector by up to
    # 0.17 (mm, deg) for a 0.46 % lower cost (27.852 -> 27.723; docs/calibration.md).
    start = _default_vector()
    result = calibrate(starts=[start], max_nfev=2)
    assert result.cost >= 0.99 * _cost(start)
    assert_close(
        result.cost,
        _cost(calibration_vector(result.geometry, result.shapes, result.data_offsets)),
    )


def test_calibration_residuals_reject_infeasible_geometry():
    vector = _default_vector()
    vector[4] = 1000.0  # tibia_distal_mm out of bounds
    assert np.all(calibration_residuals(vector) == 1e3)


def test_default_vector_lies_within_its_bounds():
    low, high = _vector_bounds()
    vector = _default_vector()
    assert np.all(vector >= low) and np.all(vector <= high)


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


# -- the calibrated intact knee stays within its data error -----------------------------------


@pytest.mark.parametrize("dof", ["ap", "ie"])
def test_calibrated_intact_rmse_within_table_3_3_and_the_allowance(dof):
    errors = knee_fit_errors(default_knee_models()["intact"])[dof]
    for angle, entry in errors.items():
        rmse = entry["rmse"]
        assert isinstance(rmse, float)
        assert rmse <= THESIS_INTACT_RMSE[dof][angle]
        assert rmse <= MEASURED_FIT_RMSE[dof][angle] + RMSE_ALLOWANCE[dof] + 1e-3


@pytest.mark.parametrize("dof", ["ap", "ie"])
def test_calibrated_intact_zero_load_lies_between_the_two_zero_readings(dof):
    model = default_knee_models()["intact"]
    for angle, curve in zip(model.flexion_deg_by_dof[dof], model.curves[dof], strict=True):
        loads, disps, _ = model.data.block(dof, angle)
        zero = disps[loads == 0.0]
        x0 = float(curve.displacement_at(0.0))
        assert zero.min() - 1e-9 <= x0 <= zero.max() + 1e-9, (dof, angle, x0, zero)


def test_calibrated_intact_has_no_data_error_violation():
    violations = data_error_violations(default_knee_models()["intact"])
    assert all(v == 0.0 for per in violations.values() for v in per.values()), violations
    # The check is not vacuous: offsets far outside the data error violate it.
    far = {"ie": {60.0: {0.0: 3.0}}, "ap": {30.0: {-20.041: 1.0}}}
    moved = data_error_violations(
        KneeLaxityModel.fit_intact(load_default_laxity("intact"), data_offsets=far)
    )
    assert moved["ie"][60.0] > 0.5 and moved["ap"][30.0] > 0.2


def test_committed_offsets_are_only_at_adjusted_loads():
    for dof, per_angle in calibrated_data_offsets().items():
        for angle, per_load in per_angle.items():
            assert set(per_load) <= set(ADJUSTED_LOADS[dof][angle])


# -- the calibrated deficient knee -------------------------------------------------------------


@pytest.mark.parametrize("dof", ["ap", "ie"])
def test_calibrated_deficient_matches_every_fe_point(dof):
    deficient = default_knee_models()["deficient"]
    for angle, curve in zip(deficient.flexion_deg_by_dof[dof], deficient.curves[dof], strict=True):
        loads, disps, _ = deficient.data.block(dof, angle)
        fe = loads > 0
        assert np.max(np.abs(curve.displacement_at(loads[fe]) - disps[fe])) <= 0.05


@pytest.mark.parametrize("mode", ["displacement", "load"])
def test_calibrated_deficient_equals_intact_posterior_is_never_less_lax_and_monotone(mode):
    models = default_knee_models(interpolation=mode)
    flexion = np.linspace(0.0, 90.0, 10)[:, None]
    dofs: tuple[tuple[Dof, str], ...] = (("ap", "ap_displacement_mm"), ("ie", "ie_rotation_deg"))
    for dof, call in dofs:
        loads = np.linspace(-LOAD_LIMIT[dof], LOAD_LIMIT[dof], 101)[None, :]
        cap = 1.0 / models["deficient"].min_stiffness.for_dof(dof)
        for knee in ("intact", "deficient"):
            x = getattr(models[knee], call)(loads, flexion)
            assert np.all(np.diff(x, axis=1) > 0)
            comp = models[knee].displacement_and_compliance(dof, loads, flexion)[1]
            assert np.all(comp <= cap * (1 + 1e-9))
        intact = getattr(models["intact"], call)(loads, flexion)
        deficient = getattr(models["deficient"], call)(loads, flexion)
        negative = np.broadcast_to(loads <= 0, intact.shape)
        assert np.array_equal(intact[negative], deficient[negative])
        assert np.all(deficient >= intact)


def test_shaped_compliance_is_continuous_and_keeps_min_stiffness():
    model = default_knee_models()["deficient"]
    cap = 1.0 / model.min_stiffness.for_dof("ie")
    for angle in calibrated_extra_laxity_shapes()["ie"]:
        loads = np.linspace(-LOAD_LIMIT["ie"], LOAD_LIMIT["ie"], 4001)
        comp = model.ie_compliance_deg_per_nmm(loads, angle)
        assert np.all(comp <= cap * (1 + 1e-12))
        # C0: a jump would show as a step far above the largest slope times the grid step.
        slope = np.abs(np.diff(comp)) / np.diff(loads)
        assert np.max(np.abs(np.diff(comp))) <= np.max(slope) * np.diff(loads)[0] * 1.0001


def test_thesis_closest_fit_is_still_available_and_differs():
    ratio = default_knee_models(deficient_fit="ratio")
    calibrated = default_knee_models()
    assert not ratio["intact"].data_offsets
    assert calibrated["intact"].data_offsets
    assert ratio["deficient"].ie_rotation_deg(1000.0, 60.0) != calibrated[
        "deficient"
    ].ie_rotation_deg(1000.0, 60.0)
    assert_close(
        ratio["deficient"].ie_rotation_deg(5159.7, 60.0),
        calibrated["deficient"].ie_rotation_deg(5159.7, 60.0),
    )
    with pytest.raises(ValueError, match="deficient_fit"):
        default_knee_models(deficient_fit="other")  # type: ignore[arg-type]


# -- data offsets and rebasing (kneebrace.laxity) ---------------------------------------------


@settings(max_examples=10, deadline=None)
@given(
    shift=st.floats(-2.0, 2.0),
    dof=st.sampled_from(["ap", "ie"]),
    angle=st.sampled_from([30.0, 60.0, 90.0]),
)
def test_a_uniform_offset_shifts_the_fitted_curve_exactly(shift, dof, angle):
    # The fit is least squares with a free x(0): moving every point by c moves the curve by c.
    data = load_default_laxity("intact")
    loads = data.block(dof, angle)[0]
    offsets = {dof: {angle: {float(f): shift for f in np.unique(loads)}}}
    base = default_knee_models(deficient_fit="ratio")["intact"]
    moved = KneeLaxityModel.fit_intact(data, data_offsets=offsets)
    j = base.flexion_deg_by_dof[dof].index(angle)
    assert_close(
        moved.curves[dof][j].displacement, base.curves[dof][j].displacement + shift, atol=1e-7
    )
    assert_close(
        moved.curves[dof][j].compliance, base.curves[dof][j].compliance, rtol=1e-6, atol=1e-12
    )


def test_data_offsets_are_validated():
    data = load_default_laxity("intact")
    for bad, match in (
        ({"xx": {30.0: {0.0: 0.1}}}, "dof"),
        ({"ap": {45.0: {0.0: 0.1}}}, "45"),
        ({"ap": {30.0: {1.0: 0.1}}}, "load 1"),
        ({"ap": {30.0: {0.0: float("nan")}}}, "finite"),
    ):
        with pytest.raises(ValueError, match=match):
            KneeLaxityModel.fit_intact(data, data_offsets=bad)
    # an injured knee takes no data offsets: its posterior/external branches are its reference's
    intact = default_knee_models()["intact"]
    with pytest.raises(TypeError, match="data_offsets"):
        KneeLaxityModel.fit_deficient(  # type: ignore[call-arg]
            load_default_laxity("deficient"),
            reference=intact,
            data_offsets={"ap": {30.0: {0.0: 0.1}}},
        )


def test_rebasing_the_ratio_fit_on_its_own_reference_reproduces_it():
    ratio = default_knee_models(deficient_fit="ratio")["deficient"]
    assert ratio.reference is not None
    rebased = ratio.with_reference(ratio.reference)
    for dof in ("ap", "ie"):
        for old, new in zip(ratio.curves[dof], rebased.curves[dof], strict=True):
            assert np.array_equal(old.displacement, new.displacement)
            assert np.array_equal(old.compliance, new.compliance)
    with pytest.raises(ValueError, match="injured"):
        ratio.reference.with_reference(ratio.reference)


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
    deficient = default_knee_models()["deficient"]
    shaped = deficient.with_extra_laxity_shapes(
        {"ie": {angle: ExtraLaxityShape(peak_load_fraction=fraction)}}
    )
    loads, disps, _ = deficient.data.block("ie", angle)
    assert_close(shaped.ie_rotation_deg(loads.max(), angle), disps[loads == loads.max()][0])
    assert_close(shaped.ie_rotation_deg(-3000.0, angle), deficient.ie_rotation_deg(-3000.0, angle))


# -- the calibration as data (kneebrace/data/calibration/C926B_R.json) -------------------------


def test_the_shipped_file_is_what_runs() -> None:
    record = read_calibration()
    names = BraceGeometry.parameter_names()
    assert tuple(record.geometry_mm) == names
    assert np.array_equal(
        default_brace_geometry().parameters(), [record.geometry_mm[n] for n in names]
    )
    shapes = calibrated_extra_laxity_shapes()
    assert {a: s.peak_load_fraction for a, s in shapes["ie"].items()} == {
        a: f["peak_load_fraction"] for a, f in record.extra_laxity_shapes["ie"].items()
    }
    assert calibrated_data_offsets() == record.data_offsets
    assert record.inputs == input_hashes() and record.dataset == load_default_laxity("intact").name


def test_the_shipped_file_is_exactly_what_the_writer_writes(tmp_path) -> None:
    shipped = calibration_path().read_text("utf-8")
    record = read_calibration()
    assert record_to_json(record) == shipped
    # write_calibration of the same result (the path `kneebrace calibrate --write` takes) gives
    # the same numbers, bit for bit, with this software's versions and the given command.
    result = CalibrationResult(
        geometry=default_brace_geometry(),
        shapes=calibrated_extra_laxity_shapes()["ie"],
        data_offsets=calibrated_data_offsets(),
        cost=record.cost,
        rmse={dof: dict(per) for dof, per in record.rmse.items()},
        nfev=7,
    )
    path = write_calibration(result, path=tmp_path / "c.json", command="test")
    again = record_from_json(path.read_text("utf-8"))
    assert again.command == "test" and again.nfev == 7
    for field in ("geometry_mm", "extra_laxity_shapes", "data_offsets", "cost", "rmse", "starts"):
        assert getattr(again, field) == getattr(record, field), field


def test_the_recorded_cost_and_rmse_are_those_of_the_recorded_parameters() -> None:
    record = read_calibration()
    assert_close(_cost(_default_vector()), record.cost, rtol=1e-9)
    report = _rmse(brace_calibration_report())
    assert set(report) == set(record.rmse)
    for dof, per_angle in report.items():
        assert per_angle == pytest.approx(record.rmse[dof], rel=1e-9)


def test_a_tampered_or_stale_file_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    text = calibration_path().read_text("utf-8")
    with pytest.raises(ValueError, match="inputs_sha256"):
        record_from_json(text.replace('"inputs_sha256": "', '"inputs_sha256": "0'))
    with pytest.raises(ValueError, match="format"):
        record_from_json(text.replace('"format": 1', '"format": 2'))
    changed = dict(input_hashes(), **{"laxity/acl_intact_ap.csv": "0" * 64})
    monkeypatch.setattr("kneebrace.calibration_data.input_hashes", lambda: changed)
    read_calibration.cache_clear()
    try:
        with pytest.raises(RuntimeError, match="acl_intact_ap.csv.*kneebrace calibrate --write"):
            read_calibration()
        # a new calibration still starts from the stale one
        assert read_calibration(check_inputs=False).geometry_mm
    finally:
        read_calibration.cache_clear()


def test_the_calibrate_command_writes_a_file_that_reads_back(tmp_path, capsys) -> None:
    from kneebrace.cli import main

    out = tmp_path / "C926B_R.json"
    assert main(["calibrate", "--max-nfev", "1", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    record = record_from_json(out.read_text("utf-8"))
    assert record.command == f"kneebrace calibrate --out {out} --max-nfev 1"
    assert record.inputs == input_hashes() and record.nfev is not None and record.nfev >= 3
    assert record.starts == read_calibration().starts  # the further starts carry over
    # one evaluation per start cannot beat the shipped optimum by more than round-off
    assert record.cost >= read_calibration().cost * (1 - 1e-6)
    assert f"wrote {out}" in printed
