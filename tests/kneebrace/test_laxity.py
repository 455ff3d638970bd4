"""Monotone laxity fits, interpolation across flexion, deficient knee, ranges and the report."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kneebrace.conventions import LOAD_LIMIT
from kneebrace.datasets import load_default_laxity, read_laxity_data
from kneebrace.errors import KneebraceDataError, OperatingRangeError
from kneebrace.laxity import (
    Interpolation,
    KneeLaxityModel,
    MinStiffness,
    default_knee_models,
    fit_monotone_curve,
)
from kneebrace.laxity_report import THESIS_INTACT_RMSE, laxity_validation
from tests.utils import assert_close

ANGLES = (0.0, 30.0, 60.0, 90.0)
MODES: tuple[Interpolation, ...] = ("displacement", "load")
KNEES = ("intact", "deficient")
#: Largest single-point displacement error allowed for the intact fits at loaded data points
#: (mm, deg); zero-load readings are held to the band between the two readings instead.
POINT_ERROR_BOUND = {"ap": 0.4, "ie": 1.0}


def _disp(model: KneeLaxityModel, dof: str, load, flexion):
    fn = model.ap_displacement_mm if dof == "ap" else model.ie_rotation_deg
    return fn(load, flexion)


def _load(model: KneeLaxityModel, dof: str, disp, flexion):
    fn = model.ap_force_n if dof == "ap" else model.ie_torque_nmm
    return fn(disp, flexion)


def _comp(model: KneeLaxityModel, dof: str, load, flexion):
    fn = model.ap_compliance_mm_per_n if dof == "ap" else model.ie_compliance_deg_per_nmm
    return fn(load, flexion)


# -- fits against data ------------------------------------------------------------------------


@pytest.mark.parametrize("dof", ["ap", "ie"])
@pytest.mark.parametrize("angle", ANGLES)
def test_intact_fit_beats_thesis_table_3_3_and_bounds_every_point(dof, angle):
    model = default_knee_models()["intact"]
    loads, disps, _ = model.data.block(dof, angle)
    error = _disp(model, dof, loads, angle) - disps
    rmse = float(np.sqrt(np.mean(error**2)))
    assert rmse <= THESIS_INTACT_RMSE[dof][f"{angle:g}"]
    zero = loads == 0.0
    assert np.max(np.abs(error[~zero])) <= POINT_ERROR_BOUND[dof]
    # The two zero-load readings differ (hysteresis, up to 1.7 deg); their data error is the band
    # between them, and the fitted zero-load displacement lies inside it.
    fitted_zero = float(_disp(model, dof, 0.0, angle))
    assert disps[zero].min() - 1e-9 <= fitted_zero <= disps[zero].max() + 1e-9


@pytest.mark.parametrize("dof", ["ap", "ie"])
@pytest.mark.parametrize("angle", ANGLES)
def test_deficient_fit_matches_fe_point_and_posterior_data(dof, angle):
    model = default_knee_models()["deficient"]
    loads, disps, _ = model.data.block(dof, angle)
    fitted = _disp(model, dof, loads, angle)
    anterior = loads > 0  # the single FE point per angle
    assert_close(fitted[anterior], disps[anterior], atol=1e-6)
    # Posterior/external rows are the intact rows rounded to 0.1 mm (AP) or copied (IE).
    tolerance = {"ap": 0.4, "ie": 1.0}[dof]
    loaded = ~anterior & (loads != 0.0)
    assert np.max(np.abs(fitted[loaded] - disps[loaded])) <= tolerance
    # Zero load: inside the band of the intact knee's two readings (+ the 0.05 of the rounding).
    intact_loads, intact_disps, _ = load_default_laxity("intact").block(dof, angle)
    band = intact_disps[intact_loads == 0.0]
    fitted_zero = float(_disp(model, dof, 0.0, angle))
    assert band.min() - 0.05 <= fitted_zero <= band.max() + 0.05


def test_linear_spring_is_recovered_exactly():
    loads = np.array([-80.0, -20.0, 0.0, 30.0, 90.0])
    curve = fit_monotone_curve(loads, 0.05 * loads + 1.0, min_stiffness=1.0, load_limit=400.0)
    grid = np.linspace(-400.0, 400.0, 41)
    assert_close(curve.displacement_at(grid), 0.05 * grid + 1.0, atol=1e-9)
    assert_close(curve.compliance_at(grid), np.full_like(grid, 0.05), atol=1e-12)
    assert_close(curve.load_at(0.05 * grid + 1.0), grid, atol=1e-7)


def test_min_stiffness_bounds_a_plateau_in_the_data():
    # A flat stretch (zero stiffness) in the data must not give a zero-stiffness curve.
    loads = np.array([-100.0, -50.0, 0.0, 10.0, 50.0, 100.0])
    disps = np.array([-5.0, -3.0, 0.0, 20.0, 20.5, 21.0])
    curve = fit_monotone_curve(loads, disps, min_stiffness=2.0, load_limit=400.0)
    grid = np.linspace(-400, 400, 2001)
    assert np.all(curve.compliance_at(grid) <= 0.5 + 1e-12)
    assert np.all(np.diff(curve.displacement_at(grid)) > 0)


# -- monotonicity, inverse, modes -------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(
    flexion=st.floats(0.0, 90.0),
    mode=st.sampled_from(MODES),
    knee=st.sampled_from(KNEES),
    dof=st.sampled_from(["ap", "ie"]),
)
def test_every_mode_is_monotone_in_load_at_every_flexion(flexion, mode, knee, dof):
    model = default_knee_models(interpolation=mode)[knee]
    loads = np.linspace(-LOAD_LIMIT[dof], LOAD_LIMIT[dof], 1201)
    disp = _disp(model, dof, loads, flexion)
    assert np.all(np.isfinite(disp))
    assert np.all(np.diff(disp) > 0)
    assert np.all(_comp(model, dof, loads, flexion) > 0)


@settings(max_examples=25, deadline=None)
@given(
    load_fraction=st.floats(-1.0, 1.0),
    flexion=st.floats(0.0, 90.0),
    mode=st.sampled_from(MODES),
    knee=st.sampled_from(KNEES),
    dof=st.sampled_from(["ap", "ie"]),
)
def test_inverse_is_consistent(load_fraction, flexion, mode, knee, dof):
    model = default_knee_models(interpolation=mode)[knee]
    load = load_fraction * LOAD_LIMIT[dof]
    disp = _disp(model, dof, load, flexion)
    assert_close(_load(model, dof, disp, flexion), load, atol=1e-6 * LOAD_LIMIT[dof])


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("knee", KNEES)
def test_compliance_is_the_derivative_and_respects_min_stiffness(mode, knee):
    model = default_knee_models(interpolation=mode)[knee]
    min_stiffness = MinStiffness()
    for dof in ("ap", "ie"):
        limit = LOAD_LIMIT[dof]
        flexion = np.linspace(0.0, 90.0, 19)[:, None]
        loads = np.linspace(-limit, limit, 401)[None, :]
        comp = _comp(model, dof, loads, flexion)
        assert np.all(comp <= 1.0 / min_stiffness.for_dof(dof) * (1 + 1e-9))
        step = 1e-4 * limit
        mid = np.linspace(-0.99 * limit, 0.99 * limit, 37)
        numeric = (_disp(model, dof, mid + step, 45.0) - _disp(model, dof, mid - step, 45.0)) / (
            2 * step
        )
        assert_close(_comp(model, dof, mid, 45.0), numeric, rtol=2e-3, atol=1e-9)


def test_interpolation_modes_differ_at_45_deg_and_both_lie_between_30_and_60():
    loads = np.linspace(-400.0, 400.0, 161)
    by_mode = {}
    for mode in MODES:
        model = default_knee_models(interpolation=mode)["intact"]
        x30, x45, x60 = (model.ap_displacement_mm(loads, a) for a in (30.0, 45.0, 60.0))
        assert np.all((x45 >= np.minimum(x30, x60) - 1e-9) & (x45 <= np.maximum(x30, x60) + 1e-9))
        by_mode[mode] = x45
        if mode == "displacement":
            assert_close(x45, 0.5 * (x30 + x60), atol=1e-9)  # linear in displacement
    assert np.max(np.abs(by_mode["displacement"] - by_mode["load"])) > 0.5  # mm
    # "load" mode is linear in load at fixed displacement (thesis surface, Sec. 3.3.5.3).
    model = default_knee_models(interpolation="load")["intact"]
    x = np.linspace(4.0, 9.0, 11)
    f30, f45, f60 = (model.ap_force_n(x, a) for a in (30.0, 45.0, 60.0))
    assert_close(f45, 0.5 * (f30 + f60), atol=1e-6)


def test_default_models_are_cached_and_modes_share_the_fit():
    assert default_knee_models()["intact"] is default_knee_models()["intact"]
    load_mode = default_knee_models(interpolation="load")["deficient"]
    assert load_mode.interpolation == "load"
    assert load_mode.curves is default_knee_models()["deficient"].curves


# -- deficient vs intact ----------------------------------------------------------------------


@pytest.mark.parametrize("mode", MODES)
def test_deficient_equals_intact_for_posterior_and_external_loads(mode):
    models = default_knee_models(interpolation=mode)
    flexion = np.array([0.0, 7.5, 30.0, 45.0, 60.0, 81.0, 90.0])[:, None]
    for dof in ("ap", "ie"):
        loads = np.linspace(-LOAD_LIMIT[dof], 0.0, 101)[None, :]
        intact = _disp(models["intact"], dof, loads, flexion)
        deficient = _disp(models["deficient"], dof, loads, flexion)
        assert np.array_equal(intact, deficient)


@pytest.mark.parametrize("mode", MODES)
def test_deficient_is_never_posterior_or_more_external_than_intact(mode):
    models = default_knee_models(interpolation=mode)
    flexion = np.linspace(0.0, 90.0, 13)[:, None]
    for dof in ("ap", "ie"):
        loads = np.linspace(-LOAD_LIMIT[dof], LOAD_LIMIT[dof], 201)[None, :]
        gap = _disp(models["deficient"], dof, loads, flexion) - _disp(
            models["intact"], dof, loads, flexion
        )
        assert np.all(gap >= 0.0)
        anterior = np.broadcast_to(loads > LOAD_LIMIT[dof] * 0.05, gap.shape)
        assert np.all(gap[anterior] > 0.0)  # the extra laxity is real on the ACL side


def test_injured_knee_with_angles_the_reference_lacks_is_rejected():
    header_ap = "flexion_deg,ap_force_n,ap_displacement_mm\n"
    header_ie = "flexion_deg,ie_torque_nmm,ie_rotation_deg\n"
    healthy = read_laxity_data(
        "patient",
        (header_ap + "0,-50,-3\n0,0,0\n0,50,2\n30,-50,-2\n30,0,1\n30,50,4\n").encode(),
        (header_ie + "0,-5000,-3\n0,0,0\n0,5000,2\n30,-5000,-9\n30,0,1\n30,5000,8\n").encode(),
        ap_file_name="healthy_ap.csv",
        ie_file_name="healthy_ie.csv",
    )
    injured = read_laxity_data(
        "patient",
        (header_ap + "0,0,0\n0,50,4\n45,0,1\n45,50,8\n").encode(),
        (header_ie + "0,0,0\n0,5000,3\n30,0,1\n30,5000,10\n").encode(),
        ap_file_name="injured_ap.csv",
        ie_file_name="injured_ie.csv",
    )
    reference = KneeLaxityModel.fit_intact(healthy)
    with pytest.raises(KneebraceDataError) as info:
        KneeLaxityModel.fit_deficient(injured, reference=reference)
    (problem,) = info.value.problems
    assert (problem.file, problem.flexion_deg, problem.column) == (
        "injured_ap.csv",
        45.0,
        "flexion_deg",
    )


def test_patient_upload_fits_with_same_code_and_properties():
    header_ap = "flexion_deg,ap_force_n,ap_displacement_mm\n"
    header_ie = "flexion_deg,ie_torque_nmm,ie_rotation_deg\n"
    healthy = read_laxity_data(
        "patient",
        (header_ap + "10,-80,-4\n10,0,0\n10,80,3\n50,-80,-1\n50,0,3\n50,40,6\n50,80,7\n").encode(),
        (
            header_ie
            + "10,-5000,-6\n10,0,0\n10,5000,5\n50,-5000,-12\n50,0,2\n50,5000,15\n"
            + "90,-5000,-14\n90,0,4\n90,5000,20\n"
        ).encode(),
        ap_file_name="a.csv",
        ie_file_name="i.csv",
    )
    injured = read_laxity_data(
        "patient",
        (header_ap + "10,0,0\n10,80,6\n50,0,3\n50,80,12\n").encode(),
        (header_ie + "10,0,0\n10,5000,7\n90,0,4\n90,5000,24\n").encode(),
        ap_file_name="b.csv",
        ie_file_name="j.csv",
    )
    intact = KneeLaxityModel.fit_intact(healthy)
    deficient = KneeLaxityModel.fit_deficient(injured, reference=intact)
    assert intact.fitted_flexion_deg == (10.0, 50.0, 90.0)
    assert intact.flexion_deg_by_dof["ap"] == (10.0, 50.0)
    assert_close(deficient.ap_displacement_mm([80.0, 80.0], [10.0, 50.0]), [6.0, 12.0], atol=1e-6)
    assert_close(deficient.ie_rotation_deg(5000.0, 10.0), 7.0, atol=1e-6)
    # IE has no injured data at 50 deg: the extra-laxity ratio is interpolated in flexion.
    g10, g50, g90 = deficient.extra_laxity_ratio["ie"]
    assert g10 > 1.0 and g90 > 1.0
    assert_close(g50, g10 + (g90 - g10) * 40.0 / 80.0)
    # Outside the fitted angles (0-10 and 50-90 deg) the nearest fitted curve holds.
    assert_close(intact.ap_displacement_mm(80.0, 0.0), intact.ap_displacement_mm(80.0, 10.0))
    grid = np.linspace(-400, 400, 801)
    for flexion in (0.0, 30.0, 90.0):
        assert np.all(np.diff(deficient.ap_displacement_mm(grid, flexion)) > 0)


# -- operating range --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("call", "args"),
    [
        ("ap_displacement_mm", (0.0, -0.1)),
        ("ap_displacement_mm", (0.0, 90.5)),
        ("ap_displacement_mm", (400.5, 30.0)),
        ("ap_displacement_mm", (np.nan, 30.0)),
        ("ie_rotation_deg", (-12_600.0, 30.0)),
        ("ap_compliance_mm_per_n", (-401.0, 30.0)),
        ("ie_compliance_deg_per_nmm", (0.0, np.inf)),
        ("ap_force_n", (80.0, 30.0)),
        ("ap_force_n", (0.0, 120.0)),
        ("ie_torque_nmm", (-89.0, 60.0)),
    ],
)
@pytest.mark.parametrize("mode", MODES)
def test_queries_outside_the_operating_range_raise(call, args, mode):
    model = default_knee_models(interpolation=mode)["deficient"]
    with pytest.raises(OperatingRangeError):
        getattr(model, call)(*args)


@pytest.mark.parametrize("dof", ["ap", "ie"])
def test_displacement_range_is_exactly_the_operating_load_range(dof):
    model = default_knee_models()["intact"]
    lo, hi = model.displacement_range(dof, 45.0)
    assert_close(_load(model, dof, lo, 45.0), -LOAD_LIMIT[dof], atol=1e-9)
    assert_close(_load(model, dof, hi, 45.0), LOAD_LIMIT[dof], atol=1e-9)
    with pytest.raises(OperatingRangeError):
        _load(model, dof, hi + 1e-6, 45.0)


def test_arrays_broadcast_and_keep_shape():
    model = default_knee_models()["intact"]
    out = model.ap_displacement_mm(np.zeros((3, 1)), np.array([0.0, 45.0]))
    assert out.shape == (3, 2)


# -- report -----------------------------------------------------------------------------------


def test_laxity_validation_report_shape_and_targets():
    report = laxity_validation()
    assert set(report) == {"laxity", "interpolated"}
    laxity = report["laxity"]
    assert isinstance(laxity, dict)
    for knee in KNEES:
        for dof in ("ap", "ie"):
            assert set(laxity[knee][dof]) == {"0", "30", "60", "90"}
            for angle, entry in laxity[knee][dof].items():
                assert set(entry) == {"rmse", "unit", "fit_rmse_load", "load_unit"}
                assert entry["unit"] == {"ap": "mm", "ie": "deg"}[dof]
                assert entry["load_unit"] == {"ap": "N", "ie": "N*mm"}[dof]
                assert np.isfinite(entry["fit_rmse_load"]) and entry["fit_rmse_load"] >= 0
                if knee == "intact":
                    assert entry["rmse"] <= THESIS_INTACT_RMSE[dof][angle]
    assert report["interpolated"] == {
        dof: {a: {"between_neighbours": True} for a in ("15", "45", "75")} for dof in ("ap", "ie")
    }


def test_report_rmse_is_recomputed_from_the_data():
    models = default_knee_models()
    entry = laxity_validation(models)["laxity"]["intact"]["ap"]["60"]  # type: ignore[index]
    data = load_default_laxity("intact")
    loads, disps, _ = data.block("ap", 60.0)
    expected = np.sqrt(np.mean((models["intact"].ap_displacement_mm(loads, 60.0) - disps) ** 2))
    assert_close(entry["rmse"], expected)


@settings(max_examples=60, deadline=None)
@given(
    stiffness=st.floats(min_value=2.0, max_value=500.0),
    offset=st.floats(min_value=-5.0, max_value=5.0),
)
def test_curve_inverse_accepts_values_exactly_at_the_stated_range_ends(stiffness, offset):
    """The range ends a curve states are inside: load_at(end) answers the end load."""
    loads = np.array([-80.0, -20.0, 0.0, 30.0, 90.0])
    curve = fit_monotone_curve(
        loads, loads / stiffness + offset, min_stiffness=1.0, load_limit=400.0
    )
    lo, hi = (float(v) for v in curve.displacement_at([-400.0, 400.0]))
    # The ends as stated to the user (rounded to 12 significant digits) and as computed.
    for end, load in ((lo, -400.0), (hi, 400.0), (float(f"{lo:.12g}"), -400.0)):
        assert_close(curve.load_at(end), load, atol=1e-6)
    with pytest.raises(OperatingRangeError):
        curve.load_at(hi + 1e-6 * (hi - lo))
