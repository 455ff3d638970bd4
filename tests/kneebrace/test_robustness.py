"""The robustness study (kneebrace.robustness): its plan, its scoring and its report."""

from __future__ import annotations

import json

from kneebrace.gait import LOAD_TIMINGS
from kneebrace.robustness import (
    PRIORITIES,
    STUDY_CONDITIONS,
    StudyRun,
    run_study,
    study_runs,
)
from kneebrace.settings import CONTROLLER_KINDS


def test_the_plan_runs_every_combination_and_seeds_only_random_conditions() -> None:
    runs = list(study_runs(seeds=5))
    random = sum(c.random for c in STUDY_CONDITIONS)
    fixed = len(STUDY_CONDITIONS) - random
    per = len(CONTROLLER_KINDS) * len(PRIORITIES) * len(LOAD_TIMINGS)
    assert len(runs) == per * (5 * random + fixed)
    assert len(set(runs)) == len(runs)
    slow = next(r for r in runs if r.condition == "PAMs 8 N_max/s")
    assert slow.settings().slew_rate_n_per_s == 640.0 and slow.seed == 0
    noisy = next(r for r in runs if r.condition == "stride + noise + mismatch" and r.seed == 3)
    c = noisy.conditions()
    assert c.model_mismatch and c.stride_variability == 0.1 and c.seed == 3
    assert c.noise_ap_mm == 0.2 and c.noise_flexion_deg == 0.3


def test_a_small_study_writes_its_table_report_and_figures(tmp_path) -> None:
    runs = [
        StudyRun(controller, "nominal", r, "late_stance_internal", 0)
        for controller in CONTROLLER_KINDS
        for r in (1.0, 0.5)
    ]
    payload = run_study(tmp_path, runs=runs, workers=1)
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["table"] == payload["table"] and len(saved["runs"]) == len(runs)
    for row in payload["table"]:
        # the bound is one: no run above 100 % of it (prioritised DOF at r = 1, J at r = 0.5)
        assert row["median_pct_of_bound"] is not None
        assert row["median_pct_of_bound"] <= 100.0 + 1e-9
        assert row["target_pct"] == (99.0 if row["priority_r"] == 1.0 else 99.5)
        assert row["meets_target"] == (row["median_pct_of_bound"] >= row["target_pct"])
    report = (tmp_path / "report.md").read_text()
    assert "## Load timing `late_stance_internal`" in report
    assert all(name in report for name in CONTROLLER_KINDS)
    assert (tmp_path / "robustness_late_stance_internal.png").stat().st_size > 10_000
