"""The static plant against analytic cases (linear springs, a pose-dependent brace)."""

from __future__ import annotations

from dataclasses import dataclass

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


def test_external_load_outside_the_operating_range_raises() -> None:
    plant = KneeBracePlant(intact=KNEE, deficient=LAX_KNEE, brace=LinearBrace(lever_arm_mm=40.0))
    with pytest.raises(OperatingRangeError, match="ap_force_n"):
        plant.solve(30.0, [0.0, 450.0], 0.0, 0.0, 0.0)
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
