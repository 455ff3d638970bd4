"""The bounds: analytic cases on a linear plant, brute force on the real plant, and no force
trajectory within the box and the slew rate (random ones, closed-loop runs) ever beating them."""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kneebrace.gait import normative_gait
from kneebrace.metrics import recovery_pct, weighted_recovery
from kneebrace.model import default_plant
from kneebrace.oracle import (
    objective_weights,
    oracle_forces,
    slew_feasible,
    slew_limited_oracle_forces,
)
from kneebrace.plant import KneeBracePlant, LinearBrace, LinearKnee
from kneebrace.settings import BraceSettings
from kneebrace.simulation import simulate
from tests.utils import assert_close

INTACT = LinearKnee(ap_stiffness_n_per_mm=20.0, ie_stiffness_nmm_per_deg=1000.0)
DEFICIENT = LinearKnee(ap_stiffness_n_per_mm=10.0, ie_stiffness_nmm_per_deg=500.0)
PLANT = KneeBracePlant(intact=INTACT, deficient=DEFICIENT, brace=LinearBrace(lever_arm_mm=40.0))
#: Slack for "never beaten": the bound is solved numerically, pp of recovery.
SLACK_PP = 0.05


def test_reachable_reference_is_hit_exactly() -> None:
    # Deficient: x = (F - fm - fl)/10, phi = (T + 40 (fm - fl))/500. Target fm=30, fl=10:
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
    solution = oracle_forces(
        PLANT,
        flexion_deg=30.0,
        ap_force_n=100.0,
        ie_torque_nmm=0.0,
        reference_ap_mm=[-10.0],
        reference_ie_deg=[5.0],
        ap_scale_mm=1.0,
        ie_scale_deg=1.0,
        priority_r=r,
    )
    if r == 1.0:  # AP first: both PAMs at full pull (AP error can't be reduced further).
        assert_close(solution.f_medial_n, [80.0], atol=1e-6)
        assert_close(solution.f_lateral_n, [80.0], atol=1e-6)
    else:  # IE first: phi = 40 (fm - fl) / 500 = 5 -> fm - fl = 62.5, then the most AP pull.
        assert_close(solution.f_medial_n, [80.0], atol=1e-6)
        assert_close(solution.f_lateral_n, [17.5], atol=1e-6)


def test_weighted_optimum_is_the_l1_vertex() -> None:
    # AP needs fm + fl = 150 (x = (100 - fm - fl)/10 -> -5); IE needs fm - fl = 75. Unreachable
    # together: L1 trades at the rate of the weights. With w_AP = r/D_AP = 0.5/1 per mm and
    # w_IE = 0.5/0.1 per deg, one N of difference is worth 0.08 deg * 5 = 0.4 against one N of
    # sum worth 0.1 mm * 0.5 = 0.05: IE is met exactly (fm - fl = 75), AP as good as it then gets.
    solution = oracle_forces(
        PLANT,
        flexion_deg=30.0,
        ap_force_n=100.0,
        ie_torque_nmm=0.0,
        reference_ap_mm=[-5.0],
        reference_ie_deg=[6.0],
        ap_scale_mm=1.0,
        ie_scale_deg=0.1,
        priority_r=0.5,
    )
    assert_close(solution.f_medial_n - solution.f_lateral_n, [75.0], atol=1e-6)
    assert_close(solution.f_medial_n, [80.0], atol=1e-6)


@cache
def _real(flexion_deg: float | None = None) -> tuple[KneeBracePlant, dict[str, np.ndarray]]:
    """One whole stride of the normative gait, at its own flexion or a fixed one (deg)."""
    plant, _ = default_plant()
    gait = normative_gait(duration_s=2.2)
    at = gait.cycle_index() == 1
    flexion = np.asarray(gait.flexion_deg)[at]
    if flexion_deg is not None:
        flexion = np.full(flexion.size, flexion_deg)
    ap, ie = np.asarray(gait.ap_force_n)[at], np.asarray(gait.ie_torque_nmm)[at]
    unbraced = plant.solve(flexion, ap, ie, 0.0, 0.0)
    conditions = {
        "flexion_deg": flexion,
        "ap_force_n": ap,
        "ie_torque_nmm": ie,
        "reference_ap_mm": np.asarray(unbraced.intact_ap_mm),
        "reference_ie_deg": np.asarray(unbraced.intact_ie_deg),
        "deficient_ap_mm": np.asarray(unbraced.deficient_ap_mm),
        "deficient_ie_deg": np.asarray(unbraced.deficient_ie_deg),
    }
    return plant, conditions


def _problem(r: float, flexion_deg: float | None = None) -> dict[str, object]:
    _, c = _real(flexion_deg)
    return {
        "flexion_deg": c["flexion_deg"],
        "ap_force_n": c["ap_force_n"],
        "ie_torque_nmm": c["ie_torque_nmm"],
        "reference_ap_mm": c["reference_ap_mm"],
        "reference_ie_deg": c["reference_ie_deg"],
        "ap_scale_mm": float(np.mean(np.abs(c["deficient_ap_mm"] - c["reference_ap_mm"]))),
        "ie_scale_deg": float(np.mean(np.abs(c["deficient_ie_deg"] - c["reference_ie_deg"]))),
        "priority_r": r,
    }


def _scores(
    r: float, f_medial: np.ndarray, f_lateral: np.ndarray, flexion_deg: float | None = None
) -> tuple[float, float, float]:
    """AP and IE recovery and J (%) of a force trajectory over the stride."""
    plant, c = _real(flexion_deg)
    ap, ie = plant.solve_braced(
        c["flexion_deg"], c["ap_force_n"], c["ie_torque_nmm"], f_medial, f_lateral
    )
    rec_ap = recovery_pct(ap, c["reference_ap_mm"], c["deficient_ap_mm"])
    rec_ie = recovery_pct(ie, c["reference_ie_deg"], c["deficient_ie_deg"])
    return rec_ap, rec_ie, weighted_recovery(r, rec_ap, rec_ie)


@cache
def _bounds(
    r: float, max_step_n: float, flexion_deg: float | None = None
) -> tuple[tuple[float, float, float], ...]:
    plant, _ = _real(flexion_deg)
    problem = _problem(r, flexion_deg)
    ideal = oracle_forces(plant, **problem)  # type: ignore[arg-type]
    slow = slew_limited_oracle_forces(plant, **problem, max_step_n=max_step_n, start=ideal)  # type: ignore[arg-type]
    return (
        _scores(r, ideal.f_medial_n, ideal.f_lateral_n, flexion_deg),
        _scores(r, slow.f_medial_n, slow.f_lateral_n, flexion_deg),
    )


def test_per_sample_optimum_beats_a_force_grid_on_the_real_knee() -> None:
    plant, c = _real()
    at = np.arange(0, c["flexion_deg"].size, 61)
    grid = np.linspace(0.0, 80.0, 81)
    fm, fl = (g.ravel() for g in np.meshgrid(grid, grid, indexing="ij"))
    for r in (0.0, 0.4, 1.0):
        problem = _problem(r)
        solution = oracle_forces(plant, **problem)  # type: ignore[arg-type]
        w_ap, w_ie = objective_weights(r, problem["ap_scale_mm"], problem["ie_scale_deg"])  # type: ignore[arg-type]
        for k in at:
            ap, ie = plant.solve_braced(
                c["flexion_deg"][k], c["ap_force_n"][k], c["ie_torque_nmm"][k], fm, fl
            )
            grid_cost = w_ap * np.abs(ap - c["reference_ap_mm"][k])
            grid_cost += w_ie * np.abs(ie - c["reference_ie_deg"][k])
            mine = w_ap * abs(solution.braced_ap_mm[k] - c["reference_ap_mm"][k])
            mine += w_ie * abs(solution.braced_ie_deg[k] - c["reference_ie_deg"][k])
            assert mine <= grid_cost.min() + 1e-9, (r, k)


@pytest.mark.parametrize("flexion_deg", [None, 30.0])
def test_no_brace_scores_zero_and_the_bounds_are_ordered(flexion_deg: float | None) -> None:
    n = _real(flexion_deg)[1]["flexion_deg"].size
    assert _scores(1.0, np.zeros(n), np.zeros(n), flexion_deg)[:2] == (0.0, 0.0)
    for r, dof in ((1.0, 0), (0.0, 1), (0.5, 2)):
        ideal, slow = _bounds(r, 1.28, flexion_deg)
        fast = _bounds(r, 5.12, flexion_deg)[1]
        # slower PAMs can only do worse; every bound at least no brace (0 %)
        assert ideal[dof] + SLACK_PP >= fast[dof] >= slow[dof] - SLACK_PP >= -SLACK_PP


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    r=st.sampled_from([0.0, 0.5, 1.0]),
    seed=st.integers(0, 2**32 - 1),
    level=st.floats(0.0, 80.0),
)
def test_no_random_feasible_trajectory_beats_the_bounds(r: float, seed: int, level: float) -> None:
    """Random force trajectories inside the box and the slew limit (1.28 N a sample, 16
    N_max/s at 1 kHz), through the plant: never above the slew-limited bound (nor the ideal)."""
    n = _real()[1]["flexion_deg"].size
    rng = np.random.default_rng(seed)
    steps = rng.uniform(-1.28, 1.28, size=(n, 2))
    forces = np.clip(level + np.cumsum(steps, axis=0), 0.0, 80.0)
    forces = slew_feasible(forces, 1.28, np.array([0]))
    assert np.all(np.abs(np.diff(forces, axis=0)) <= 1.28 + 1e-12)
    ours = _scores(r, forces[:, 0], forces[:, 1])
    ideal, slow = _bounds(r, 1.28)
    dof = {1.0: 0, 0.0: 1, 0.5: 2}[r]
    assert ours[dof] <= slow[dof] + SLACK_PP <= ideal[dof] + 2 * SLACK_PP


@pytest.mark.parametrize("flexion", ["gait", 30.0])
@pytest.mark.parametrize("r", [0.0, 0.5, 1.0])
def test_no_closed_loop_run_beats_its_bound(r: float, flexion: object) -> None:
    """The thesis controller, perturbed (noisy AP load, other learning gains), over 3 strides
    at the default 16 N_max/s and the ideal 64 N_max/s: at most 100 % of the bound."""
    plant, geometry = default_plant()
    gait = normative_gait(duration_s=3.3)
    noise = np.random.default_rng(int(10 * r) + (flexion == "gait")).standard_normal(gait.n_samples)
    gait = replace(gait, ap_force_n=gait.ap_force_n * (1.0 + 0.05 * noise))
    for slew, gamma in ((1280.0, 1.0), (5120.0, 2.0)):
        base = BraceSettings()
        settings_ = BraceSettings(
            priority_r=r,
            slew_rate_n_per_s=slew,
            gamma_ap_n_per_mm=gamma * base.gamma_ap_n_per_mm,
            gamma_ie_n_per_deg=gamma * base.gamma_ie_n_per_deg,
        )
        summary = simulate(
            plant=plant, geometry=geometry, gait=gait, flexion=flexion, settings=settings_
        ).summary
        assert summary.oracle is not None and summary.last_window.strides == (1, 2)
        ours, best = summary.weighted_recovery_pct, summary.oracle.weighted_recovery_pct
        assert ours is not None and best is not None
        assert ours <= best + SLACK_PP, (slew, gamma, ours, best)
        for cycle, bound in zip(summary.per_cycle[:3], summary.oracle.per_cycle, strict=True):
            ap, ie = cycle.recovery_ap_pct, cycle.recovery_ie_pct
            best_ap, best_ie = bound.recovery_ap_pct, bound.recovery_ie_pct
            assert ap is not None and ie is not None and best_ap is not None and best_ie is not None
            j = weighted_recovery(r, ap, ie)
            assert j <= weighted_recovery(r, best_ap, best_ie) + SLACK_PP
