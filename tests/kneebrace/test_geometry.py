"""Brace geometry: frames, sign conventions, derivatives, vectorization (kneebrace.geometry)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import kneebrace
from kneebrace.errors import OperatingRangeError
from kneebrace.geometry import (
    BraceGeometry,
    BraceLoadDerivatives,
    as_brace_model,
    brace_loads,
    brace_loads_with_derivatives,
    pam_endpoints_mm,
    pam_lengths_mm,
    tibia_pose,
)
from tests.utils import assert_close

DATA = Path(kneebrace.__file__).parent / "data"
GEOMETRY = BraceGeometry()
flexions = st.floats(0.0, 90.0)
aps = st.floats(-15.0, 25.0)
ies = st.floats(-30.0, 30.0)
forces = st.floats(0.0, 80.0)


def _geometries() -> st.SearchStrategy[BraceGeometry]:
    low, high = BraceGeometry.parameter_bounds()

    def build(vector: list[float]) -> BraceGeometry | None:
        try:
            return BraceGeometry.from_parameters(vector)
        except ValueError:
            return None

    coords = [st.floats(lo, hi) for lo, hi in zip(low, high, strict=True)]
    return st.tuples(*coords).map(list).map(build).filter(lambda g: g is not None)  # type: ignore[return-value]


# --- frames -------------------------------------------------------------------------------------


def test_tibia_frame_coincides_with_knee_frame_at_zero_pose() -> None:
    pose = tibia_pose(GEOMETRY, 0.0, 0.0, 0.0)
    assert_close(pose.rotation, np.eye(3))
    assert_close(pose.origin_mm, np.zeros(3))
    ends = pam_endpoints_mm(GEOMETRY, 0.0, 0.0, 0.0)
    medial, lateral = GEOMETRY.tibia_attachments_mm()
    assert_close(ends.medial_tibia_mm, medial)
    assert_close(ends.lateral_tibia_mm, lateral)


def test_flexion_swings_the_distal_tibia_posteriorly() -> None:
    pose = tibia_pose(GEOMETRY, 90.0, 0.0, 0.0)
    distal_axis = pose.rotation @ np.array([0.0, 0.0, -1.0])
    assert_close(distal_axis, [-1.0, 0.0, 0.0], atol=1e-12)
    assert_close(np.linalg.det(pose.rotation), 1.0)


@settings(max_examples=40, deadline=None)
@given(flexion=flexions, ap=aps, ie=ies)
def test_ap_translation_moves_attachments_along_tibia_anterior_axis(
    flexion: float, ap: float, ie: float
) -> None:
    base = pam_endpoints_mm(GEOMETRY, flexion, 0.0, ie)
    moved = pam_endpoints_mm(GEOMETRY, flexion, ap, ie)
    anterior = tibia_pose(GEOMETRY, flexion, 0.0, 0.0).rotation[:, 0]
    for before, after in (
        (base.medial_tibia_mm, moved.medial_tibia_mm),
        (base.lateral_tibia_mm, moved.lateral_tibia_mm),
    ):
        assert_close(after - before, ap * anterior, atol=1e-9)
    assert_close(moved.medial_femur_mm, base.medial_femur_mm)


@settings(max_examples=40, deadline=None)
@given(flexion=flexions, ap=aps, ie=ies)
def test_ie_rotation_keeps_distance_to_long_axis(flexion: float, ap: float, ie: float) -> None:
    pose = tibia_pose(GEOMETRY, flexion, ap, 0.0)
    axis = pose.rotation[:, 2]
    for name in ("medial_tibia_mm", "lateral_tibia_mm"):
        point = getattr(pam_endpoints_mm(GEOMETRY, flexion, ap, ie), name)
        rel = point - pose.origin_mm
        radial = rel - (rel @ axis) * axis
        expected = np.hypot(GEOMETRY.tibia_anterior_mm, GEOMETRY.tibia_half_width_mm)
        assert_close(np.linalg.norm(radial), expected, rtol=1e-10)
        assert_close(rel @ axis, -GEOMETRY.tibia_distal_mm, atol=1e-9)


def test_internal_rotation_moves_medial_side_posteriorly() -> None:
    neutral = pam_endpoints_mm(GEOMETRY, 0.0, 0.0, 0.0)
    internal = pam_endpoints_mm(GEOMETRY, 0.0, 0.0, 10.0)
    assert internal.medial_tibia_mm[0] < neutral.medial_tibia_mm[0]
    assert internal.lateral_tibia_mm[0] > neutral.lateral_tibia_mm[0]
    # anterior axis turns towards medial (+y)
    assert tibia_pose(GEOMETRY, 0.0, 0.0, 10.0).rotation[1, 0] > 0


def test_endpoint_distance_equals_pam_length() -> None:
    flexion = np.array([0.0, 20.0, 45.0, 90.0])
    ap = np.array([-5.0, 0.0, 8.0, 12.0])
    ie = np.array([3.0, -12.0, 20.0, 0.0])
    ends = pam_endpoints_mm(GEOMETRY, flexion, ap, ie)
    medial, lateral = pam_lengths_mm(GEOMETRY, flexion, ap, ie)
    assert_close(np.linalg.norm(ends.medial_femur_mm - ends.medial_tibia_mm, axis=-1), medial)
    assert_close(np.linalg.norm(ends.lateral_femur_mm - ends.lateral_tibia_mm, axis=-1), lateral)


def test_body_frame_mirrors_left_knee_only() -> None:
    right = BraceGeometry(knee_side="right")
    left = BraceGeometry(knee_side="left")
    knee = pam_endpoints_mm(right, 30.0, 2.0, 5.0)
    body_right = pam_endpoints_mm(right, 30.0, 2.0, 5.0, frame="body")
    body_left = pam_endpoints_mm(left, 30.0, 2.0, 5.0, frame="body")
    assert_close(body_right.medial_tibia_mm, knee.medial_tibia_mm)
    assert_close(body_left.medial_tibia_mm, knee.medial_tibia_mm * [1, -1, 1])
    assert body_left.medial_femur_mm[1] < 0  # medial of a left knee is the subject's right
    rotation = tibia_pose(left, 30.0, 2.0, 5.0, frame="body").rotation
    assert_close(np.linalg.det(rotation), 1.0)
    # knee side never changes the physics
    assert_close(
        brace_loads(left, 30.0, 1.0, 4.0, 50.0, 20.0),
        brace_loads(right, 30.0, 1.0, 4.0, 50.0, 20.0),
    )


# --- sign conventions ---------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(flexion=flexions, force=st.floats(0.1, 80.0), ap=st.floats(-10.0, 15.0))
def test_equal_forces_give_no_torque_and_pull_posteriorly(
    flexion: float, force: float, ap: float
) -> None:
    ap_force, ie_torque = brace_loads(GEOMETRY, flexion, ap, 0.0, force, force)
    assert_close(ie_torque, 0.0, atol=1e-9 * force)
    assert ap_force < 0


@settings(max_examples=60, deadline=None)
@given(flexion=flexions, ap=aps, low=forces, extra=st.floats(0.5, 80.0))
def test_medial_above_lateral_gives_internal_torque(
    flexion: float, ap: float, low: float, extra: float
) -> None:
    _, internal = brace_loads(GEOMETRY, flexion, ap, 0.0, low + extra, low)
    _, external = brace_loads(GEOMETRY, flexion, ap, 0.0, low, low + extra)
    assert internal > 0
    assert external < 0
    assert_close(external, -internal, rtol=1e-12, atol=1e-9)  # mirror symmetry


@settings(max_examples=60, deadline=None)
@given(flexion=flexions, ap=aps, ie=ies, fm=forces, fl=forces)
def test_mirror_symmetry_swaps_sides(
    flexion: float, ap: float, ie: float, fm: float, fl: float
) -> None:
    ap_force, ie_torque = brace_loads(GEOMETRY, flexion, ap, ie, fm, fl)
    ap_mirror, ie_mirror = brace_loads(GEOMETRY, flexion, ap, -ie, fl, fm)
    assert_close(ap_mirror, ap_force, atol=1e-9)
    assert_close(ie_mirror, -ie_torque, atol=1e-9)
    medial, lateral = pam_lengths_mm(GEOMETRY, flexion, ap, ie)
    medial_m, lateral_m = pam_lengths_mm(GEOMETRY, flexion, ap, -ie)
    assert_close(medial_m, lateral, rtol=1e-12)
    assert_close(lateral_m, medial, rtol=1e-12)


@settings(max_examples=60, deadline=None)
@given(flexion=flexions, ap=aps, ie=ies, f1=forces, extra=st.floats(0.5, 80.0))
def test_more_force_gives_more_posterior_force(
    flexion: float, ap: float, ie: float, f1: float, extra: float
) -> None:
    ap1, _ = brace_loads(GEOMETRY, flexion, ap, ie, f1, f1)
    ap2, _ = brace_loads(GEOMETRY, flexion, ap, ie, f1 + extra, f1 + extra)
    assert ap2 < ap1 <= 0


@settings(max_examples=40, deadline=None)
@given(geometry=_geometries(), flexion=flexions, ie=ies, f1=forces, f2=forces)
def test_loads_are_linear_in_force_and_bounded_by_the_pull(
    geometry: BraceGeometry, flexion: float, ie: float, f1: float, f2: float
) -> None:
    ap1, ie1 = brace_loads(geometry, flexion, 0.0, ie, f1, f2)
    ap_m, ie_m = brace_loads(geometry, flexion, 0.0, ie, 1.0, 0.0)
    ap_l, ie_l = brace_loads(geometry, flexion, 0.0, ie, 0.0, 1.0)
    assert_close(ap1, f1 * ap_m + f2 * ap_l, atol=1e-9)
    assert_close(ie1, f1 * ie_m + f2 * ie_l, atol=1e-7)
    # a pull of magnitude f has an AP component of at most f
    assert abs(float(ap_m)) <= 1.0 + 1e-12
    assert abs(float(ap_l)) <= 1.0 + 1e-12


def test_zero_force_gives_zero_load() -> None:
    ap_force, ie_torque = brace_loads(GEOMETRY, 45.0, 3.0, 7.0, 0.0, 0.0)
    assert_close(ap_force, 0.0)
    assert_close(ie_torque, 0.0)


def test_analytic_case_at_zero_flexion() -> None:
    # Both attachment points at the same width: each line lies in a sagittal plane, from tibia
    # point (40, +-50, -40) to femur point (-40, +-50, 0), direction (-80, 0, 40) / |.|. Its
    # lever arm about the long axis for the AP component is the half width, so
    # AP = ux (fm + fl) and IE = -50 ux (fm - fl).
    geometry = BraceGeometry(
        femur_anterior_mm=-40.0,
        femur_proximal_mm=0.0,
        femur_half_width_mm=50.0,
        tibia_anterior_mm=40.0,
        tibia_distal_mm=40.0,
        tibia_half_width_mm=50.0,
    )
    ap_force, ie_torque = brace_loads(geometry, 0.0, 0.0, 0.0, 30.0, 10.0)
    ux = -80.0 / np.hypot(80.0, 40.0)
    assert_close(ap_force, 40.0 * ux)
    assert_close(ie_torque, -50.0 * ux * (30.0 - 10.0))
    medial, _ = pam_lengths_mm(geometry, 0.0, 0.0, 0.0)
    assert_close(medial, np.hypot(80.0, 40.0))
    # 10 mm anterior translation lengthens the line to |(-90, 0, 40)|
    medial, _ = pam_lengths_mm(geometry, 0.0, 10.0, 0.0)
    assert_close(medial, np.hypot(90.0, 40.0))


# --- loads as generalised forces, derivatives ---------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(geometry=_geometries(), flexion=flexions, ap=aps, ie=ies, fm=forces, fl=forces)
def test_loads_are_minus_force_times_length_gradient(
    geometry: BraceGeometry, flexion: float, ap: float, ie: float, fm: float, fl: float
) -> None:
    h_mm, h_deg = 1e-5, 1e-5

    def energy(a: float, r: float) -> float:
        medial, lateral = pam_lengths_mm(geometry, flexion, a, r)
        return float(fm * medial + fl * lateral)

    ap_force, ie_torque = brace_loads(geometry, flexion, ap, ie, fm, fl)
    d_ap = (energy(ap + h_mm, ie) - energy(ap - h_mm, ie)) / (2 * h_mm)
    d_ie = (energy(ap, ie + h_deg) - energy(ap, ie - h_deg)) / (2 * np.deg2rad(h_deg))
    assert_close(ap_force, -d_ap, atol=1e-5 * (1 + fm + fl))
    assert_close(ie_torque, -d_ie, atol=1e-3 * (1 + fm + fl))


@settings(max_examples=40, deadline=None)
@given(geometry=_geometries(), flexion=flexions, ap=aps, ie=ies, fm=forces, fl=forces)
def test_derivatives_match_finite_differences(
    geometry: BraceGeometry, flexion: float, ap: float, ie: float, fm: float, fl: float
) -> None:
    d = brace_loads_with_derivatives(geometry, flexion, ap, ie, fm, fl)
    ap0, ie0 = brace_loads(geometry, flexion, ap, ie, fm, fl)
    assert_close(d.ap_force_n, ap0)
    assert_close(d.ie_torque_nmm, ie0)
    h = 1e-4
    ap_p, ie_p = brace_loads(geometry, flexion, ap + h, ie, fm, fl)
    ap_m, ie_m = brace_loads(geometry, flexion, ap - h, ie, fm, fl)
    assert_close(d.dap_dap_n_per_mm, (ap_p - ap_m) / (2 * h), atol=1e-6, rtol=1e-5)
    assert_close(d.die_dap_nmm_per_mm, (ie_p - ie_m) / (2 * h), atol=1e-4, rtol=1e-5)
    ap_p, ie_p = brace_loads(geometry, flexion, ap, ie + h, fm, fl)
    ap_m, ie_m = brace_loads(geometry, flexion, ap, ie - h, fm, fl)
    assert_close(d.dap_die_n_per_deg, (ap_p - ap_m) / (2 * h), atol=1e-6, rtol=1e-5)
    assert_close(d.die_die_nmm_per_deg, (ie_p - ie_m) / (2 * h), atol=1e-4, rtol=1e-5)
    # the loads derive from a potential, so the Jacobian is symmetric (per radian)
    assert_close(d.dap_die_n_per_deg / np.deg2rad(1.0), d.die_dap_nmm_per_mm, atol=1e-9, rtol=1e-9)


# --- vectorization, validation ------------------------------------------------------------------


def test_array_call_equals_loop_over_scalars() -> None:
    rng = np.random.default_rng(7)
    n = 50
    flexion = rng.uniform(0, 90, n)
    ap = rng.uniform(-10, 15, n)
    ie = rng.uniform(-25, 25, n)
    fm, fl = rng.uniform(0, 80, n), rng.uniform(0, 80, n)
    ap_force, ie_torque = brace_loads(GEOMETRY, flexion, ap, ie, fm, fl)
    d = brace_loads_with_derivatives(GEOMETRY, flexion, ap, ie, fm, fl)
    medial, lateral = pam_lengths_mm(GEOMETRY, flexion, ap, ie)
    for i in range(n):
        a, t = brace_loads(GEOMETRY, flexion[i], ap[i], ie[i], fm[i], fl[i])
        assert np.shape(a) == ()
        assert_close(a, ap_force[i], rtol=1e-13, atol=1e-12)
        assert_close(t, ie_torque[i], rtol=1e-13, atol=1e-10)
        di = brace_loads_with_derivatives(GEOMETRY, flexion[i], ap[i], ie[i], fm[i], fl[i])
        for name in BraceLoadDerivatives.__dataclass_fields__:
            assert np.shape(getattr(di, name)) == ()
            assert_close(getattr(di, name), getattr(d, name)[i], rtol=1e-12, atol=1e-10)
        m, lat = pam_lengths_mm(GEOMETRY, flexion[i], ap[i], ie[i])
        assert_close(m, medial[i], rtol=1e-14)
        assert_close(lat, lateral[i], rtol=1e-14)


def test_broadcasting_shapes() -> None:
    flexion = np.linspace(0, 90, 4)[:, None]
    forces_n = np.array([0.0, 40.0, 80.0])[None, :]
    ap_force, ie_torque = brace_loads(GEOMETRY, flexion, 0.0, 0.0, forces_n, 10.0)
    assert ap_force.shape == ie_torque.shape == (4, 3)
    ends = pam_endpoints_mm(GEOMETRY, flexion, 0.0, np.zeros((1, 3)))
    assert ends.medial_tibia_mm.shape == ends.medial_femur_mm.shape == (4, 3, 3)
    assert tibia_pose(GEOMETRY, flexion, 0.0, 0.0).rotation.shape == (4, 1, 3, 3)
    model = as_brace_model(GEOMETRY)
    assert_close(model.loads(flexion, 0.0, 0.0, forces_n, 10.0)[0], ap_force)


@pytest.mark.parametrize("wrap", [float, lambda v: np.array([v, v])], ids=["scalar", "array"])
def test_rejects_bad_inputs(wrap: Callable[[float], npt.ArrayLike]) -> None:
    # scalars and arrays are checked alike (scalars come back as 0-d arrays)
    good = wrap(10.0)
    with pytest.raises(ValueError, match="non-finite"):
        brace_loads(GEOMETRY, 30.0, wrap(np.nan), 0.0, good, good)
    with pytest.raises(ValueError, match="non-finite"):
        brace_loads(GEOMETRY, 30.0, 0.0, 0.0, wrap(np.inf), good)
    with pytest.raises(ValueError, match="non-finite"):
        brace_loads_with_derivatives(GEOMETRY, 30.0, 0.0, wrap(np.nan), good, good)
    with pytest.raises(ValueError, match="only pull"):
        brace_loads(GEOMETRY, 30.0, 0.0, 0.0, wrap(-1.0), good)
    with pytest.raises(ValueError, match="only pull"):
        brace_loads_with_derivatives(GEOMETRY, 30.0, 0.0, 0.0, good, wrap(-1.0))
    with pytest.raises(OperatingRangeError):
        brace_loads(GEOMETRY, wrap(95.0), 0.0, 0.0, good, good)
    with pytest.raises(OperatingRangeError):
        pam_lengths_mm(GEOMETRY, wrap(-1.0), 0.0, 0.0)
    with pytest.raises(ValueError, match="non-finite"):
        pam_lengths_mm(GEOMETRY, 10.0, 0.0, wrap(np.inf))


def test_parameters_round_trip_and_bounds() -> None:
    vector = GEOMETRY.parameters()
    assert BraceGeometry.from_parameters(vector) == GEOMETRY
    low, high = BraceGeometry.parameter_bounds()
    assert np.all(low <= vector) and np.all(vector <= high)
    assert len(BraceGeometry.parameter_names()) == vector.size == low.size
    with pytest.raises(ValueError, match="bounds"):
        BraceGeometry.from_parameters(np.where(np.arange(vector.size) == 4, 300.0, vector))
    with pytest.raises(ValueError, match="expected"):
        BraceGeometry.from_parameters(vector[:-1])
    with pytest.raises(ValueError, match="finite"):
        BraceGeometry(tibia_distal_mm=float("nan"))
    with pytest.raises(ValueError, match="knee_side"):
        BraceGeometry(knee_side="middle")  # type: ignore[arg-type]


def test_default_geometry_against_inverse_plant_direction() -> None:
    # App. J.1 (inverse_plant/ap.csv): equal PAM forces move the tibia posteriorly at every
    # angle; App. J.2: medial-only force rotates it internally at 30-90 deg. The default
    # (uncalibrated) geometry must at least produce loads of those signs at the data's poses.
    ap = pd.read_csv(DATA / "inverse_plant" / "ap.csv")
    ie = pd.read_csv(DATA / "inverse_plant" / "ie.csv")
    f = ap["ap_force_component_n"].to_numpy()
    ap_force, _ = brace_loads(
        GEOMETRY, ap["flexion_deg"], ap["ap_displacement_mm"], ap["ie_rotation_deg"], f, f
    )
    assert np.all(ap_force[f > 0] < 0)
    m = ie["ie_force_component_n"].to_numpy()
    _, torque = brace_loads(
        GEOMETRY,
        ie["flexion_deg"],
        ie["ap_displacement_mm"],
        ie["ie_rotation_deg"],
        np.clip(m, 0, None),
        np.clip(-m, 0, None),
    )
    assert np.all(np.sign(torque[m != 0]) == np.sign(m[m != 0]))
