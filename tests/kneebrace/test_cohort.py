"""The virtual cohort: scaled knees, the drawn table, the virtual walk, the study table."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kneebrace.cli import main
from kneebrace.cohort import (
    COHORT_COLUMNS,
    RESULT_COLUMNS,
    check_cohort,
    controller_arms,
    draw_cohort,
    read_cohort_csv,
    simulate_chunk,
    write_cohort_csv,
)
from kneebrace.cohort.virtual import virtual_gait, virtual_knees
from kneebrace.conventions import DEFAULT_BODY_WEIGHT_KG, DOFS
from kneebrace.gait import normative_cycle
from kneebrace.laxity import default_knee_models
from kneebrace.laxity.scaling import anterior_side_to_side_mm, scaled_knee_pair
from kneebrace.patient import Patient
from kneebrace.settings import CONTROLLER_KINDS, BraceSettings
from kneebrace.simulation import simulate_patient
from tests.utils import assert_close

KNEES = default_knee_models()
CADAVER_SSD_MM = anterior_side_to_side_mm(KNEES["intact"], KNEES["deficient"])


def _cadaver_row(**changes: object) -> dict[str, object]:
    """A cohort row that is the built-in patient: cadaver knees, normative gait, no variability."""
    row: dict[str, object] = {
        "patient_id": "CAD",
        "knee_side": "right",
        "sex": "M",
        "height_m": 1.8,
        "body_weight_kg": DEFAULT_BODY_WEIGHT_KG,
        "stride_time_s": 1.1,
        "stride_cv_pct": 0.0,
        "gait_seed": 1,
        "ap_side_to_side_mm": CADAVER_SSD_MM,
        "ie_extra_scale": 1.0,
        "intact_ap_scale": 1.0,
        "intact_ie_scale": 1.0,
    }
    return row | changes


# -- scaled knees -------------------------------------------------------------------------------


def test_unit_scales_give_the_fitted_knees() -> None:
    intact, deficient = scaled_knee_pair(KNEES["intact"], KNEES["deficient"])
    loads = {"ap": np.linspace(-399.0, 399.0, 61), "ie": np.linspace(-12_400.0, 12_400.0, 61)}
    for flexion in (0.0, 20.0, 30.0, 55.0, 90.0):
        for dof in DOFS:
            for new, old in ((intact, KNEES["intact"]), (deficient, KNEES["deficient"])):
                assert_close(
                    new.displacement_and_compliance(dof, loads[dof], flexion)[0],
                    old.displacement_and_compliance(dof, loads[dof], flexion)[0],
                    atol=1e-12,
                )


@settings(max_examples=40, deadline=None)
@given(
    k_ap=st.floats(0.3, 3.0),
    k_ie=st.floats(0.3, 3.0),
    s_ap=st.floats(0.0, 5.0),
    s_ie=st.floats(0.0, 5.0),
    flexion=st.floats(0.0, 90.0),
)
def test_scaled_knees_are_monotone_and_the_tear_only_adds_laxity(
    k_ap: float, k_ie: float, s_ap: float, s_ie: float, flexion: float
) -> None:
    intact, deficient = scaled_knee_pair(
        KNEES["intact"],
        KNEES["deficient"],
        intact_ap_scale=k_ap,
        intact_ie_scale=k_ie,
        extra_ap_scale=s_ap,
        extra_ie_scale=s_ie,
    )
    for dof, limit in (("ap", 400.0), ("ie", 12_500.0)):
        loads = np.linspace(-limit, limit, 201)
        x_int, c_int = intact.displacement_and_compliance(dof, loads, flexion)
        x_def, c_def = deficient.displacement_and_compliance(dof, loads, flexion)
        assert np.all(c_int > 0) and np.all(c_def > 0)
        assert np.all(np.diff(x_int) > 0) and np.all(np.diff(x_def) > 0)
        assert np.all(x_def[loads > 0] >= x_int[loads > 0] - 1e-12)
        assert_close(x_def[loads <= 0], x_int[loads <= 0], atol=1e-12)


def test_side_to_side_difference_scales_with_the_tear_and_the_healthy_knee() -> None:
    # c_def' - c_int' = k s (c_def - c_int): the difference scales by k s (no bound is hit).
    intact, deficient = scaled_knee_pair(
        KNEES["intact"], KNEES["deficient"], intact_ap_scale=1.25, extra_ap_scale=1.6
    )
    assert anterior_side_to_side_mm(intact, deficient) == pytest.approx(
        1.25 * 1.6 * CADAVER_SSD_MM, rel=1e-12
    )


def test_a_row_gets_the_side_to_side_difference_it_asks_for() -> None:
    intact, deficient = virtual_knees(_cadaver_row(ap_side_to_side_mm=7.5, intact_ap_scale=0.8))
    assert anterior_side_to_side_mm(intact, deficient) == pytest.approx(7.5, rel=1e-9)


# -- the cohort table ---------------------------------------------------------------------------


def test_the_cohort_is_reproducible_and_differs_by_seed() -> None:
    a = draw_cohort(50, seed=11)
    assert list(a.columns) == list(COHORT_COLUMNS)
    pd.testing.assert_frame_equal(a, draw_cohort(50, seed=11))
    assert not a.equals(draw_cohort(50, seed=12))
    assert a["patient_id"].is_unique


def test_the_drawn_cohort_follows_its_distributions() -> None:
    cohort = draw_cohort(4000, seed=5)
    # docs/cohort.md: side-to-side 6.1 +- 2.6 mm truncated to [1.5, 15]; stride 1.1 s.
    assert cohort["ap_side_to_side_mm"].between(1.5, 15.0).all()
    assert cohort["ap_side_to_side_mm"].mean() == pytest.approx(6.3, abs=0.3)
    assert cohort["stride_time_s"].mean() == pytest.approx(1.1, abs=0.01)
    assert (cohort["knee_side"] == "right").mean() == pytest.approx(41 / 85, abs=0.03)
    rho = np.corrcoef(np.log(cohort["intact_ap_scale"]), np.log(cohort["intact_ie_scale"]))[0, 1]
    assert rho == pytest.approx(0.24, abs=0.05)


def test_a_cohort_csv_round_trips_and_edits_are_checked(tmp_path) -> None:
    cohort = draw_cohort(5, seed=2)
    path = tmp_path / "cohort.csv"
    write_cohort_csv(cohort, path)
    pd.testing.assert_frame_equal(read_cohort_csv(path), cohort)
    edited = cohort.copy()
    edited.loc[2, "ap_side_to_side_mm"] = 40.0
    with pytest.raises(ValueError, match="ap_side_to_side_mm of V0003"):
        check_cohort(edited)
    with pytest.raises(ValueError, match="missing"):
        check_cohort(cohort.drop(columns=["gait_seed"]))


# -- the virtual walk ---------------------------------------------------------------------------


def test_a_steady_walk_is_the_normative_cycle_repeated() -> None:
    gait = virtual_gait(_cadaver_row(), duration_s=3.3)
    cycle = normative_cycle(DEFAULT_BODY_WEIGHT_KG)
    assert gait.period_samples == 1100
    assert list(gait.stride_starts) == [0, 1100, 2200]
    assert_close(gait.ap_force_n, np.tile(cycle.ap_force_n, 3), atol=1e-9)
    assert_close(gait.flexion_deg, np.tile(cycle.flexion_deg, 3), atol=1e-9)


def test_stride_times_vary_by_the_row_and_are_seeded() -> None:
    row = _cadaver_row(stride_cv_pct=3.0, gait_seed=9)
    gait = virtual_gait(row, duration_s=60.0)
    lengths = np.diff(gait.stride_starts)
    assert np.std(lengths) / np.mean(lengths) == pytest.approx(0.03, abs=0.01)
    assert_close(virtual_gait(row, duration_s=60.0).ap_force_n, gait.ap_force_n, atol=0.0)


# -- the study table ----------------------------------------------------------------------------


def test_the_cadaver_row_recovers_as_the_built_in_patient() -> None:
    """A row that is the built-in patient scores as simulate_patient's last window."""
    settings = BraceSettings(controller="thesis")
    table = simulate_chunk(pd.DataFrame([_cadaver_row()]), controller_arms(["thesis"]))
    summary = simulate_patient(Patient(), settings, duration_s=12.0).summary
    row = table.iloc[0]
    # both over the last 2 complete strides (8 and 9)
    assert row["recovery_ap_pct"] == pytest.approx(summary.last_window.recovery_ap_pct, abs=1e-6)
    assert row["recovery_ie_pct"] == pytest.approx(summary.last_window.recovery_ie_pct, abs=1e-6)
    assert row["peak_medial_n"] == pytest.approx(summary.peak_force_n["medial"], abs=1e-6)
    # The cohort's bound is the per-sample optimum (ideal PAMs): never below the slew-limited
    # bound simulate_patient reports at the default 1280 N/s, and above the run itself.
    oracle = summary.oracle.last_window
    assert oracle.recovery_ap_pct - 1e-6 <= row["oracle_ap_pct"] <= 100.0 + 1e-9
    assert row["recovery_ap_pct"] <= row["oracle_ap_pct"]


def test_chunks_are_independent_and_every_controller_runs() -> None:
    cohort = draw_cohort(3, seed=4)
    arms = controller_arms(CONTROLLER_KINDS) + controller_arms(
        ["thesis"], settings=BraceSettings(priority_r=0.5)
    )
    whole = simulate_chunk(cohort, arms, duration_s=3.0, with_oracle=False, threads=2)
    parts = pd.concat(
        [
            simulate_chunk(cohort.iloc[[i]], arms, duration_s=3.0, with_oracle=False)
            for i in range(3)
        ],
        ignore_index=True,
    )
    pd.testing.assert_frame_equal(whole, parts)
    assert list(whole.columns) == list(RESULT_COLUMNS)
    assert len(whole) == 3 * len(arms)
    assert whole["error"].eq("").all()
    assert whole["failed"].equals(
        whole["negative_recovery"] | whole["fault"].ne("") | whole["error"].ne("")
    )
    assert (whole["peak_medial_n"] <= 80.0 + 1e-9).all()
    assert math.isnan(whole["oracle_ap_pct"].iloc[0])


def test_the_cohort_command_writes_the_study(tmp_path, capsys) -> None:
    out = tmp_path / "study"
    assert (
        main(
            ["cohort", "--patients", "2", "--duration", "3", "--out", str(out), "--no-oracle"]
            + ["--priority", "1", "0.5", "--workers", "1"]
        )
        == 0
    )
    results = pd.read_csv(out / "results.csv", keep_default_na=False)
    assert len(results) == 2 * 2 * len(CONTROLLER_KINDS)
    assert set(results["priority_r"]) == {1.0, 0.5}
    for name in ("cohort.csv", "summary.csv", "recovery_by_arm.png", "failure_map.png"):
        assert (out / name).stat().st_size > 0
    pd.testing.assert_frame_equal(read_cohort_csv(out / "cohort.csv"), draw_cohort(2, seed=0))
    assert "2 patients" in capsys.readouterr().out


def test_the_laxest_knees_of_the_default_cohort_are_identified() -> None:
    """Rows 3, 140, 147, 313, 417 and 717 of the default cohort need more Newton iterations in
    the inverse-plant sweep (up to 240 N a PAM) than a live sample's 30."""
    from kneebrace.cohort.virtual import virtual_loop_model

    cohort = draw_cohort(1000, seed=0)
    for i in (3, 140, 147, 313, 417, 717):
        model = virtual_loop_model(cohort.iloc[i])
        assert np.all(np.isfinite(model.tables.ap_displacement_mm))
