"""The bounds in a run's summary: the scoring window it states, the ratios it reports and the
fields derived from the run (kneebrace.bounds, kneebrace.simulation)."""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest

from kneebrace.gait import normative_gait
from kneebrace.metrics import (
    first_stride_staying_above,
    max_sign_alternating_steps,
    recovery_over_window,
    weighted_recovery,
)
from kneebrace.model import default_plant
from kneebrace.settings import BraceSettings
from kneebrace.simulation import SimulationResult, simulate, with_oracle_bound
from tests.utils import assert_close


@cache
def _run(r: float, slew: float, scoring: str = "last_2_strides") -> SimulationResult:
    plant, geometry = default_plant()
    return simulate(
        plant=plant,
        geometry=geometry,
        gait=normative_gait(duration_s=3.3),
        flexion=30.0,
        settings=BraceSettings(priority_r=r, slew_rate_n_per_s=slew),
        scoring=scoring,  # type: ignore[arg-type]
    )


@pytest.mark.parametrize("scoring", ["last_2_strides", "thesis_2s"])
def test_the_summary_states_its_window_and_scores_over_it(scoring: str) -> None:
    result = _run(1.0, 1280.0, scoring)
    summary, series = result.summary, result.series
    last, first = summary.last_window, summary.first_window
    assert summary.scoring == scoring == last.kind == first.kind
    if scoring == "last_2_strides":  # strides of 1.1 s from t = 0; stride 3 is one sample
        assert summary.complete_strides == [0, 1, 2]
        assert (last.strides, last.start_s, last.end_s) == ((1, 2), 1.1, 3.299)
        assert (first.strides, first.start_s, first.end_s) == ((0, 1), 0.0, 2.199)
    else:  # the thesis's last and first 2 s
        assert (last.start_s, last.end_s, last.strides) == (pytest.approx(1.3), 3.3, (1, 2, 3))
        assert (first.start_s, first.end_s, first.strides) == (0.0, 2.0, (0, 1))
    t = series["time_s"].to_numpy()
    expected = recovery_over_window(
        t,
        series["braced_ap_mm"].to_numpy(),
        series["intact_ap_mm"].to_numpy(),
        series["deficient_ap_mm"].to_numpy(),
        last.start_s,
        last.end_s,
    )
    assert last.recovery_ap_pct == expected
    assert summary.oracle is not None and summary.oracle.last_window.strides == last.strides


def test_slow_pams_get_the_slew_limited_bound_and_it_is_tighter() -> None:
    fast, slow = _run(1.0, 5120.0).summary, _run(1.0, 1280.0).summary
    assert fast.oracle is not None and slow.oracle is not None
    assert slow.oracle.kind == "slew_limited"
    fast_ap, slow_ap = (
        fast.oracle.last_window.recovery_ap_pct,
        slow.oracle.last_window.recovery_ap_pct,
    )
    assert fast_ap is not None and slow_ap is not None and slow_ap < fast_ap - 1.0
    assert fast_ap > 99.9  # at 64 N_max/s the AP reference is reachable at 30 deg
    # the slew-limited bound's forces obey the slew: peak force reached within 1.28 N a sample
    assert slow.oracle.peak_force_n["medial"] <= 80.0
    assert slow.pct_of_oracle["ap"] == pytest.approx(100.0 * slow.recovery_ap_pct / slow_ap)


@pytest.mark.parametrize("r", [0.0, 0.5, 1.0])
def test_ratios_are_reported_only_against_a_bound(r: float) -> None:
    summary = _run(r, 1280.0).summary
    assert summary.oracle is not None
    ap, ie = summary.last_window.recovery_ap_pct, summary.last_window.recovery_ie_pct
    assert ap is not None and ie is not None
    assert summary.weighted_recovery_pct == pytest.approx(weighted_recovery(r, ap, ie))
    if 0.0 < r < 1.0:
        assert summary.pct_of_oracle == {"ap": None, "ie": None}
        bound = summary.oracle.weighted_recovery_pct
        assert bound is not None
        assert summary.j_reduction_pct_of_oracle == pytest.approx(
            100.0 * summary.weighted_recovery_pct / bound
        )
    else:
        dof, other = ("ap", "ie") if r == 1.0 else ("ie", "ap")
        assert summary.pct_of_oracle[dof] is not None and summary.pct_of_oracle[other] is None
        assert "prioritised DOF only" in str(summary.pct_of_oracle_reason[other])
        assert summary.j_reduction_pct_of_oracle is None
        assert summary.j_reduction_pct_of_oracle_reason is not None


def test_cycles_to_90pct_and_alternation_follow_from_the_run() -> None:
    for slew in (5120.0, 1280.0):
        result = _run(1.0, slew)
        summary = result.summary
        assert summary.oracle is not None
        ours = [c.recovery_ap_pct for c in summary.per_cycle[:3]]
        # each stride's own per-sample bound, or the window's slew-limited one
        bounds = [c.recovery_ap_pct for c in summary.oracle.per_cycle]
        if summary.oracle.kind == "slew_limited":
            bounds = [summary.oracle.last_window.recovery_ap_pct] * 3
        assert summary.cycles_to_90pct_of_oracle == first_stride_staying_above(
            [0, 1, 2], ours, bounds, 0.9
        )
    for pam in ("medial", "lateral"):
        steps = max_sign_alternating_steps(result.series[f"{pam}_n"].to_numpy())
        assert summary.max_sign_alternating_steps[pam] == steps


def test_no_brace_scores_zero_percent_of_the_bound() -> None:
    result = _run(1.0, 1280.0)
    series = result.series.assign(
        braced_ap_mm=result.series["deficient_ap_mm"],
        braced_ie_deg=result.series["deficient_ie_deg"],
    )
    last = dataclasses.replace(result.summary.last_window, recovery_ap_pct=0.0, recovery_ie_pct=0.0)
    unbraced = dataclasses.replace(result.summary, last_window=last, weighted_recovery_pct=0.0)
    plant, _ = default_plant()
    summary = with_oracle_bound(unbraced, plant, series)
    assert summary.pct_of_oracle["ap"] == 0.0
    assert summary.oracle is not None and result.summary.oracle is not None
    # the bound depends on the conditions only, not on what the brace did
    assert summary.oracle == result.summary.oracle
    ours = series["braced_ap_mm"].to_numpy()
    assert_close(ours, series["deficient_ap_mm"].to_numpy())
    assert np.all(np.isfinite(ours))
