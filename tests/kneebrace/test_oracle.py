"""The oracle against analytic cases on a linear plant."""

from __future__ import annotations

import numpy as np
import pytest

from kneebrace.oracle import _box_qp_2d, oracle_forces
from kneebrace.plant import KneeBracePlant, LinearBrace, LinearKnee
from tests.utils import assert_close

INTACT = LinearKnee(ap_stiffness_n_per_mm=20.0, ie_stiffness_nmm_per_deg=1000.0)
DEFICIENT = LinearKnee(ap_stiffness_n_per_mm=10.0, ie_stiffness_nmm_per_deg=500.0)
PLANT = KneeBracePlant(intact=INTACT, deficient=DEFICIENT, brace=LinearBrace(lever_arm_mm=40.0))


def test_reachable_reference_is_hit_exactly() -> None:
    # Deficient: x = F/10, phi = (T + 40 (fm - fl))/500. Target fm=30, fl=10:
    ap_load = np.array([100.0, 50.0])
    ie_torque = np.array([1000.0, -500.0])
    fm, fl = np.array([30.0, 5.0]), np.array([10.0, 25.0])
    ref_ap = (ap_load - fm - fl) / 10.0
    ref_ie = (ie_torque + 40.0 * (fm - fl)) / 500.0
    solution = oracle_forces(
        PLANT,
        flexion_deg=30.0,
        ap_force_n=ap_load,
        ie_torque_nmm=ie_torque,
        reference_ap_mm=ref_ap,
        reference_ie_deg=ref_ie,
        ap_scale_mm=1.0,
        ie_scale_deg=1.0,
        priority_r=0.5,
    )
    assert_close(solution.f_medial_n, fm, atol=1e-6)
    assert_close(solution.f_lateral_n, fl, atol=1e-6)


@pytest.mark.parametrize("r", [0.0, 1.0])
def test_unreachable_reference_follows_the_priority(r: float) -> None:
    # Needs 200 N of AP pull (both PAMs at 80 give 160) and a large internal torque.
    ref_ap, ref_ie = np.array([-10.0]), np.array([5.0])
    solution = oracle_forces(
        PLANT,
        flexion_deg=30.0,
        ap_force_n=100.0,
        ie_torque_nmm=0.0,
        reference_ap_mm=ref_ap,
        reference_ie_deg=ref_ie,
        ap_scale_mm=1.0,
        ie_scale_deg=1.0,
        priority_r=r,
    )
    if r == 1.0:  # AP first: both PAMs at full pull (AP error can't be reduced further).
        assert_close(solution.f_medial_n, [80.0], atol=1e-6)
        assert_close(solution.f_lateral_n, [80.0], atol=1e-6)
    else:  # IE first: phi = 40 (fm - fl) / 500 = 5 -> fm - fl = 62.5, then AP as good as it gets.
        # The 1e-3 AP weight floor trades 0.16 N of difference for AP (analytic optimum 62.34).
        assert_close(solution.f_medial_n - solution.f_lateral_n, [62.34], atol=0.02)
        assert_close(solution.f_medial_n, [80.0], atol=1e-4)


def test_box_qp_matches_brute_force() -> None:
    rng = np.random.default_rng(0)
    n = 200
    a = rng.normal(size=(n, 2, 2))
    h = np.einsum("nij,nkj->nik", a, a)
    g = rng.normal(size=(n, 2)) * 3
    lo, hi = np.full((n, 2), -1.0), np.full((n, 2), 1.0)
    z = _box_qp_2d(h[:, 0, 0], h[:, 0, 1], h[:, 1, 1], g[:, 0], g[:, 1], lo, hi, np.zeros((n, 2)))
    grid = np.linspace(-1, 1, 201)
    za, zb = np.meshgrid(grid, grid, indexing="ij")
    for i in range(0, n, 20):
        cost = 0.5 * (h[i, 0, 0] * za**2 + 2 * h[i, 0, 1] * za * zb + h[i, 1, 1] * zb**2)
        cost += g[i, 0] * za + g[i, 1] * zb
        zi = z[i]
        mine = 0.5 * zi @ h[i] @ zi + g[i] @ zi
        assert mine <= cost.min() + 1e-9
