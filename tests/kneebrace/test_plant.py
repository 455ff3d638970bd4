"""The static plant against analytic cases (linear springs, a pose-dependent brace)."""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.optimize import fsolve

from kneebrace.errors import OperatingRangeError
from kneebrace.plant import KneeBracePlant, LinearBrace, LinearKnee
from tests.utils import assert_close

KNEE = LinearKnee(ap_stiffness_n_per_mm=12.0, ie_stiffness_nmm_per_deg=800.0, ap_offset_mm=1.5)
LAX_KNEE = LinearKnee(ap_stiffness_n_per_mm=6.0, ie_stiffness_nmm_per_deg=400.0, ap_offset_mm=2.0)


def test_linear_springs_have_the_analytic_equilibrium() -> None:
    rng = np.random.default_rng(3)
    n = 500
    flexion = rng.uniform(0, 90, n)
    ap = rng.uniform(-230, 100, n)
    ie = rng.uniform(-4000, 9000, n)
    medial = rng.uniform(0, 80, n)
    lateral = rng.uniform(0, 80, n)
    plant = KneeBracePlant(intact=KNEE, deficient=LAX_KNEE, brace=LinearBrace(lever_arm_mm=40.0))
    state = plant.solve(flexion, ap, ie, medial, lateral)
    assert_close(state.intact_ap_mm, 1.5 + ap / 12.0)
    assert_close(state.intact_ie_deg, ie / 800.0)
    assert_close(state.deficient_ap_mm, 2.0 + ap / 6.0)
    assert_close(state.braced_ap_mm, 2.0 + (ap - medial - lateral) / 6.0, atol=1e-7)
    assert_close(state.braced_ie_deg, (ie + 40.0 * (medial - lateral)) / 400.0, atol=1e-7)
    assert not state.outside_operating_range.any()


def test_zero_brace_force_leaves_the_deficient_knee_unchanged() -> None:
    plant = KneeBracePlant(intact=KNEE, deficient=LAX_KNEE, brace=LinearBrace(lever_arm_mm=40.0))
    ap = np.linspace(-400, 400, 41)
    state = plant.solve(30.0, ap, 0.0, 0.0, 0.0)
    assert_close(state.braced_ap_mm, state.deficient_ap_mm)


@dataclass(frozen=True)
class PoseDependentBrace:
    """Lever arm and pull direction change with the tibia pose (like real PAM lines)."""

    def loads(self, flexion_deg, ap_displacement_mm, ie_rotation_deg, f_medial_n, f_lateral_n):
        cos_ap = np.cos(np.radians(10.0 + 0.8 * ap_displacement_mm))
        lever = 40.0 * np.cos(np.radians(ie_rotation_deg))
        return (
            -(f_medial_n + f_lateral_n) * cos_ap,
            lever * (f_medial_n - f_lateral_n) + 0.3 * ap_displacement_mm * f_medial_n,
        )

    def loads_with_derivatives(self, flexion_deg, ap_mm, ie_deg, f_medial_n, f_lateral_n):
        ap, ie = self.loads(flexion_deg, ap_mm, ie_deg, f_medial_n, f_lateral_n)
        h = 1e-6  # central differences: the analytic case needs no geometry module
        ap_p, ie_p = self.loads(flexion_deg, ap_mm + h, ie_deg, f_medial_n, f_lateral_n)
        ap_m, ie_m = self.loads(flexion_deg, ap_mm - h, ie_deg, f_medial_n, f_lateral_n)
        ap_q, ie_q = self.loads(flexion_deg, ap_mm, ie_deg + h, f_medial_n, f_lateral_n)
        ap_r, ie_r = self.loads(flexion_deg, ap_mm, ie_deg - h, f_medial_n, f_lateral_n)
        return SimpleNamespace(
            ap_force_n=ap,
            ie_torque_nmm=ie,
            dap_dap_n_per_mm=(ap_p - ap_m) / (2 * h),
            dap_die_n_per_deg=(ap_q - ap_r) / (2 * h),
            die_dap_nmm_per_mm=(ie_p - ie_m) / (2 * h),
            die_die_nmm_per_deg=(ie_q - ie_r) / (2 * h),
        )


def test_pose_dependent_brace_matches_a_general_root_finder() -> None:
    brace = PoseDependentBrace()
    plant = KneeBracePlant(intact=KNEE, deficient=LAX_KNEE, brace=brace)
    cases = [(30.0, 80.0, 5000.0, 60.0, 10.0), (60.0, -200.0, -3000.0, 5.0, 70.0)]
    for flexion, ap, ie, fm, fl in cases:
        state = plant.solve(flexion, ap, ie, fm, fl)

        def residual(v, flexion=flexion, ap=ap, ie=ie, fm=fm, fl=fl):
            b_ap, b_ie = brace.loads(flexion, v[0], v[1], fm, fl)
            return [v[0] - (2.0 + (ap + b_ap) / 6.0), v[1] - (ie + b_ie) / 400.0]

        expected = fsolve(residual, [0.0, 0.0], xtol=1e-12)
        assert_close([float(state.braced_ap_mm), float(state.braced_ie_deg)], expected, atol=1e-6)


def test_external_load_beyond_the_hard_limit_raises() -> None:
    plant = KneeBracePlant(intact=KNEE, deficient=LAX_KNEE, brace=LinearBrace(lever_arm_mm=40.0))
    plant.solve(30.0, [0.0, 450.0, -800.0], 0.0, 0.0, 0.0)  # beyond +-400 N: extrapolated
    with pytest.raises(OperatingRangeError, match=r"ap_force_n = 850 N .*hard limit"):
        plant.solve(30.0, [0.0, 850.0], 0.0, 0.0, 0.0)
    with pytest.raises(OperatingRangeError, match="flexion_deg"):
        plant.solve(95.0, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(OperatingRangeError, match="ie_torque_nmm"):
        plant.solve(30.0, 0.0, np.nan, 0.0, 0.0)


def test_brace_pull_beyond_the_range_is_flagged_and_continued_linearly() -> None:
    plant = KneeBracePlant(intact=KNEE, deficient=LAX_KNEE, brace=LinearBrace(lever_arm_mm=40.0))
    state = plant.solve(30.0, [-390.0, -100.0], 0.0, 80.0, 80.0)
    assert state.outside_operating_range.tolist() == [True, False]
    assert_close(state.braced_ap_mm, 2.0 + (np.array([-390.0, -100.0]) - 160.0) / 6.0)


def test_negative_or_nan_pam_force_is_refused() -> None:
    plant = KneeBracePlant(intact=KNEE, deficient=LAX_KNEE, brace=LinearBrace(lever_arm_mm=40.0))
    with pytest.raises(ValueError, match="pull only"):
        plant.solve(30.0, 0.0, 0.0, -1.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        plant.solve(30.0, 0.0, 0.0, np.inf, 0.0)


def test_the_per_sample_solve_matches_the_vectorized_solve_on_the_real_knee() -> None:
    """The compiled per-sample Newton solve (:mod:`kneebrace.kernel.plant`, what the closed
    loop runs) and the vectorized one reach the same equilibrium, from either start."""
    from kneebrace.geometry import BraceGeometry, as_brace_model
    from kneebrace.kernel import LoopModel
    from kneebrace.kernel.pack import pack_models
    from kneebrace.kernel.plant import CONVERGED, step_braced, unbraced_pose
    from kneebrace.laxity import default_knee_models
    from kneebrace.loop import identify_patient_inverse_plant

    models = default_knee_models()
    geometry = BraceGeometry()
    plant = KneeBracePlant(
        intact=models["intact"], deficient=models["deficient"], brace=as_brace_model(geometry)
    )
    packed = pack_models(
        [LoopModel(plant=plant, geometry=geometry, tables=identify_patient_inverse_plant(plant))]
    )
    rng = np.random.default_rng(11)
    n = 200
    flexion = rng.uniform(0, 90, n)
    ap = rng.uniform(-230, 100, n)
    ie = rng.uniform(-4500, 9000, n)
    fm, fl = rng.uniform(0, 80, n), rng.uniform(0, 80, n)
    ap_vec, ie_vec = plant.solve_braced(flexion, ap, ie, fm, fl)
    for k in range(n):
        args = (packed, 0, flexion[k], ap[k], ie[k], fm[k], fl[k])
        start = unbraced_pose(packed, 0, flexion[k], ap[k], ie[k])
        for x0, phi0 in (start, (3.0, -2.0)):
            x, phi, status, _, _ = step_braced(*args, x0, phi0)
            assert status == CONVERGED
            assert_close([x, phi], [ap_vec[k], ie_vec[k]], atol=1e-6)


def test_zero_brace_force_gives_the_bare_laxity_model() -> None:
    from kneebrace.geometry import BraceGeometry, as_brace_model
    from kneebrace.laxity import default_knee_models

    models = default_knee_models()
    plant = KneeBracePlant(
        intact=models["intact"],
        deficient=models["deficient"],
        brace=as_brace_model(BraceGeometry()),
    )
    flexion = np.linspace(0, 90, 37)
    ap = np.linspace(-400, 400, 37)
    ie = np.linspace(-12500, 12500, 37)
    state = plant.solve(flexion, ap, ie, 0.0, 0.0)
    intact, deficient = models["intact"], models["deficient"]
    np.testing.assert_array_equal(state.intact_ap_mm, intact.ap_displacement_mm(ap, flexion))
    np.testing.assert_array_equal(state.intact_ie_deg, intact.ie_rotation_deg(ie, flexion))
    np.testing.assert_array_equal(state.deficient_ap_mm, deficient.ap_displacement_mm(ap, flexion))
    np.testing.assert_array_equal(state.deficient_ie_deg, deficient.ie_rotation_deg(ie, flexion))
    assert_close(state.braced_ap_mm, state.deficient_ap_mm, atol=1e-12)
    assert_close(state.braced_ie_deg, state.deficient_ie_deg, atol=1e-12)
