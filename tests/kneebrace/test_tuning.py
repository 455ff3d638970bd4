"""Per-patient tuning: close to an exhaustive grid's best, within the clinician's bounds."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pandas as pd
import pytest

from kneebrace import __version__
from kneebrace.cli import main
from kneebrace.cohort.position import (
    DEFAULT_ARM,
    cohort_position,
    default_cohort_table,
    plant_laxity,
)
from kneebrace.patient import Patient
from kneebrace.profile import suggested_settings_from_profile
from kneebrace.settings import BraceSettings
from kneebrace.tuning import (
    TUNED,
    TuningBounds,
    evaluate_settings,
    preference_score,
    suggestion_document,
    tune_settings,
    tuning_case,
)

PATIENT = Patient()


@pytest.fixture(scope="module")
def case():
    return tuning_case(PATIENT)


@pytest.mark.slow
@pytest.mark.parametrize("ap_weight", [0.5])
def test_the_tuner_reaches_95_pct_of_an_exhaustive_grid(case, ap_weight: float) -> None:
    grid = [
        BraceSettings(priority_r=r, gamma_ap_n_per_mm=a, gamma_ie_n_per_deg=i, slew_rate_n_per_s=s)
        for r, a, i, s in itertools.product(
            np.linspace(0.0, 1.0, 6),
            (1, 2, 4, 8, 14, 20),
            (0.25, 0.5, 1, 2, 4, 8),
            (320, 1280, 5120),
        )
    ]
    scores = [
        preference_score(e.recovery_ap_pct, e.recovery_ie_pct, ap_weight)
        for e in evaluate_settings(case, grid)
        if e.feasible
    ]
    best = max(scores)
    result = tune_settings(PATIENT, case=case, ap_weight=ap_weight)
    assert best > 0
    assert result.score >= 0.95 * best
    assert result.suggested.feasible and result.score > result.current_score


def test_the_suggestion_keeps_to_the_bounds_and_the_seed(case) -> None:
    bounds = TuningBounds(
        {
            "priority_r": (0.4, 0.6),
            "gamma_ie_n_per_deg": (1.0, 1.0),
            "slew_rate_n_per_s": (640, 1280),
        }
    )
    runs = [
        tune_settings(PATIENT, case=case, bounds=bounds, generations=2, population=3, seed=4)
        for _ in range(2)
    ]
    assert runs[0].suggested.settings == runs[1].suggested.settings
    suggested = runs[0].suggested.settings
    assert bounds.contains(suggested)
    assert suggested.gamma_ie_n_per_deg == 1.0
    assert round(suggested.priority_r / 0.05, 9) % 1 == 0  # on the slider's step
    assert runs[0].current.settings == BraceSettings()


def test_bounds_outside_a_settings_range_are_refused() -> None:
    with pytest.raises(ValueError, match="gamma_ap_n_per_mm = 25"):
        TuningBounds({"gamma_ap_n_per_mm": (1.0, 25.0)})
    with pytest.raises(ValueError, match="not tuned: f_max_n"):
        TuningBounds({"f_max_n": (10.0, 20.0)})


def test_the_tune_command_prints_json(capsys) -> None:
    argv = ["tune", "--json", "--time-budget", "0", "--bound", "priority_r=1:1"]
    assert main(argv + ["--bound", "slew_rate_n_per_s=1280:1280"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["suggested"]["settings"]["priority_r"] == 1.0
    assert result["evaluations"] >= 2


def test_the_tune_command_places_the_patient_in_a_cohort(tmp_path, capsys) -> None:
    # A study table of ten patients: side-to-side 1..10 mm, AP recovery 0..90 %.
    table = pd.DataFrame(
        {
            "arm": "thesis",
            "ap_side_to_side_mm": np.arange(1.0, 11.0),
            "ie_increase_deg": np.linspace(2.0, 11.0, 10),
            "recovery_ap_pct": np.arange(0.0, 100.0, 10.0),
            "recovery_ie_pct": -1.0,
        }
    )
    path = tmp_path / "results.csv"
    table.to_csv(path, index=False)
    argv = ["tune", "--json", "--time-budget", "0", "--cohort-results", str(path)]
    assert main(argv + ["--bound", "priority_r=1:1", "--bound", "slew_rate_n_per_s=1280:1280"]) == 0
    out = json.loads(capsys.readouterr().out)
    current = out["cohort_position"]["current"]
    ssd = current["values"]["ap_side_to_side_mm"]  # the cadaver's: 3.87 mm
    assert 3.8 < ssd < 3.9
    assert current["percentiles"]["ap_side_to_side_mm"] == 30.0
    ap = current["values"]["recovery_ap_pct"]
    assert current["percentiles"]["recovery_ap_pct"] == 10.0 * (np.floor(ap / 10.0) + 1)
    assert current["patients"] == 10


def test_the_suggestion_document_states_its_study_and_refuses_an_infeasible_one(case) -> None:
    bounds = TuningBounds({"priority_r": (1.0, 1.0), "slew_rate_n_per_s": (1280, 1280)})
    result = tune_settings(PATIENT, case=case, bounds=bounds, generations=1, population=2)
    options = {
        "bounds": bounds,
        "min_recovery_pct": None,
        "seed": 0,
        "duration_s": 12.0,
        "time_budget_s": 60.0,
        "laxity": plant_laxity(case.model.plant),
        "based_on_version": 3,
        "created_at": "2026-12-18T17:00:00+00:00",
    }
    block = suggestion_document(result, **options)
    assert json.loads(json.dumps(block, allow_nan=False)) == block
    assert (
        suggested_settings_from_profile({"format_version": 2, "suggested": block})
        == result.suggested.settings
    )
    assert block["current_settings"] == BraceSettings().to_dict()
    assert block["expected_recovery"] == {
        "ap_pct": result.suggested.recovery_ap_pct,
        "ie_pct": result.suggested.recovery_ie_pct,
    }
    study = block["study"]
    assert study["bounds"]["priority_r"] == [1.0, 1.0] and study["based_on_version"] == 3
    assert study["software_version"] == __version__ and study["score"] == result.score
    # a floor no setting reaches leaves nothing to suggest
    floored = tune_settings(
        PATIENT, case=case, bounds=bounds, generations=1, population=2, min_recovery_pct=99.0
    )
    with pytest.raises(ValueError, match="recover at least 99"):
        suggestion_document(floored, **options | {"min_recovery_pct": 99.0})


def test_the_packaged_default_cohort_places_the_built_in_knee_as_documented() -> None:
    """docs/cohort.md: the cadaver knee (side-to-side 3.87 mm) is at the 17th percentile of the
    default 1 000-patient cohort's side-to-side difference."""
    table = default_cohort_table()
    assert len(table) == 1000 and set(table["arm"]) == {DEFAULT_ARM}
    ssd, ie_increase = plant_laxity(tuning_case(PATIENT).model.plant)
    position = cohort_position(
        table,
        arm=DEFAULT_ARM,
        ap_side_to_side_mm=ssd,
        ie_increase_deg=ie_increase,
        recovery_ap_pct=92.57,  # the cohort's median AP recovery at the defaults (docs/cohort.md)
        recovery_ie_pct=-0.49,
    )
    assert round(position.percentiles["ap_side_to_side_mm"]) == 17
    assert 49 <= position.percentiles["recovery_ap_pct"] <= 51


def test_a_candidate_scores_as_the_patients_run_reports() -> None:
    """The tuner's recovery of a candidate is the run summary's last window (2 strides)."""
    from kneebrace.simulation import simulate_patient
    from kneebrace.tuning import evaluate_settings

    settings = BraceSettings(priority_r=0.5, controller="thesis")
    (evaluation,) = evaluate_settings(tuning_case(PATIENT), [settings])
    window = simulate_patient(PATIENT, settings, duration_s=12.0, with_oracle=False).summary
    assert evaluation.recovery_ap_pct == pytest.approx(window.last_window.recovery_ap_pct, abs=1e-9)
    assert evaluation.recovery_ie_pct == pytest.approx(window.last_window.recovery_ie_pct, abs=1e-9)


@pytest.mark.parametrize("controller", ["phase_learning", "thesis"])
def test_only_what_the_controller_reads_is_tuned(controller: str) -> None:
    """The phase-learning controller reads the learning speed, the thesis controller the two
    ILC gains (kneebrace.settings.reads_setting): the others keep their current values."""
    from kneebrace.settings import reads_setting

    current = BraceSettings(controller=controller)  # type: ignore[arg-type]
    result = tune_settings(PATIENT, current=current, time_budget_s=3.0)
    for name in TUNED:
        if not reads_setting(controller, name):
            assert getattr(result.suggested.settings, name) == getattr(current, name)
    assert not reads_setting("thesis", "learning_speed")
    assert not reads_setting("phase_learning", "gamma_ap_n_per_mm")
