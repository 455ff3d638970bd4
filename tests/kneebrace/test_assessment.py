"""Recovery in words (kneebrace.assessment): bands at their edges, causes from analytic cycles,
and the two cases the dashboard is judged on (the demo patient at r = 1 and r = 0.5)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from kneebrace.assessment import SETTLING_CYCLES, judge_cycle, recovery_band
from kneebrace.live import LiveRun
from kneebrace.patient import Patient
from kneebrace.settings import BraceSettings


@pytest.mark.parametrize(
    ("pct", "band"),
    [(100.0, "close"), (80.0, "close"), (79.9, "partial"), (30.0, "partial"),
     (29.9, "slight"), (5.0, "slight"), (4.9, "none"), (-5.0, "none"), (-5.1, "worse"),
     (None, "unknown"), (float("nan"), "unknown")],
)  # fmt: skip
def test_bands_at_their_edges(pct: float | None, band: str) -> None:
    assert recovery_band(pct)[0] == band


@given(st.floats(-500, 100), st.floats(-500, 100))
def test_a_higher_recovery_never_gets_a_worse_band(a: float, b: float) -> None:
    order = ["worse", "none", "slight", "partial", "close"]
    low, high = sorted((a, b))
    assert order.index(recovery_band(low)[0]) <= order.index(recovery_band(high)[0])


def _cycle(braced_offset: float, *, f_lateral_n: float = 10.0) -> dict[str, np.ndarray]:
    """A cycle where the injured knee sits 1 mm / 1 deg anterior/internal of the healthy one and
    the braced knee ``braced_offset`` times that."""
    phase = np.linspace(0, 2 * np.pi, 200)
    intact = np.sin(phase)
    return {
        "intact_ap_mm": intact,
        "deficient_ap_mm": intact + 1.0,
        "braced_ap_mm": intact + braced_offset,
        "intact_ie_deg": intact,
        "deficient_ie_deg": intact + 1.0,
        "braced_ie_deg": intact + 1.0,
        "f_medial_n": np.full(200, 5.0),
        "f_lateral_n": np.full(200, f_lateral_n),
    }


def test_pulling_past_the_healthy_knee_is_named_as_over_correction() -> None:
    # Braced 1.2 mm posterior of the healthy knee: Eq. 5.1 gives 100 - 120 = -20 %.
    ap, ie = judge_cycle(
        recovery_ap_pct=-20.0,
        recovery_ie_pct=0.0,
        samples=_cycle(-1.2),
        settings=BraceSettings(priority_r=1.0),
        cycles_since_change=10,
    )
    assert ap.worse_than_no_brace and "overcorrected" in ap.causes
    assert "WORSE than without the brace (-20 %)" in ap.text and "Try:" in ap.text
    # IE untouched at r = 1: put down to the priority, with what to try.
    assert ie.band == "none" and ie.causes == ("priority",)
    assert "lower the priority" in ie.text


def test_a_poor_recovery_right_after_a_change_is_put_down_to_learning() -> None:
    ap, _ = judge_cycle(
        recovery_ap_pct=2.0,
        recovery_ie_pct=0.0,
        samples=_cycle(0.98),
        settings=BraceSettings(),
        cycles_since_change=SETTLING_CYCLES - 1,
    )
    assert ap.causes == ("learning",) and "still learning" in ap.text and "Try:" not in ap.text


def test_a_muscle_at_its_limit_is_named_with_its_share_of_the_cycle() -> None:
    ap, _ = judge_cycle(
        recovery_ap_pct=10.0,
        recovery_ie_pct=0.0,
        samples=_cycle(0.9, f_lateral_n=80.0),
        settings=BraceSettings(),
        cycles_since_change=10,
    )
    assert "force_limit" in ap.causes and "100 % of the step" in ap.text


def test_a_good_recovery_has_no_cause() -> None:
    ap, _ = judge_cycle(
        recovery_ap_pct=90.0,
        recovery_ie_pct=0.0,
        samples=_cycle(0.1),
        settings=BraceSettings(),
        cycles_since_change=10,
    )
    assert ap.band == "close" and ap.causes == ()


def _demo_verdicts(priority_r: float, controller: str = "phase_learning"):  # type: ignore[no-untyped-def]
    settings = BraceSettings(priority_r=priority_r, controller=controller)
    run = LiveRun(Patient(code="DEMO", body_weight_kg=87.5), settings)
    run.step(6 * run.cycle_data.stride_samples + 10)
    last = run.completed_cycles()[-1]
    h = run.history()
    in_cycle = h["cycle"] == last.cycle
    return judge_cycle(
        recovery_ap_pct=last.recovery_ap_pct,
        recovery_ie_pct=last.recovery_ie_pct,
        samples={k: v[in_cycle] for k, v in h.items()},
        settings=settings,
        cycles_since_change=last.cycle + 1,
    )


def test_the_thesis_controller_at_ie_priority_is_worse_than_no_brace_and_says_why() -> None:
    # r = 0: the external torque's lateral pull drives the tibia past the healthy knee's AP
    # motion. (At r = 0.5 it was worse than no brace too while the inverse plant chattered.)
    ap, _ = _demo_verdicts(0.0, "thesis")
    assert ap.worse_than_no_brace
    assert {"overcorrected", "priority"} <= set(ap.causes)
    assert "raise the priority towards 1" in ap.text


def test_the_demo_patient_at_the_default_says_why_rotation_is_not_corrected() -> None:
    ap, ie = _demo_verdicts(1.0)
    assert not ap.worse_than_no_brace and ap.band in ("close", "partial")
    assert ie.band == "none" and "priority" in ie.causes
