"""Every registered experiment and run (short runs): the settings are what the registry declared,
the recoveries finite, no run beats its oracle where the oracle bounds it, the report renders
every section; and the registry's own rules (shared runs once, conflicting runs refused)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from kneebrace.experiments import (
    EXPERIMENTS,
    THESIS_SETTINGS,
    ExperimentRegistry,
    Run,
    RunResult,
    check_claims,
    experiment_plan,
    result_of,
    run_plan,
    write_report,
)
from kneebrace.experiments.report import TABLES, TEMPLATES
from kneebrace.experiments.runner import oracle_key
from kneebrace.reference import thesis_recoveries

# One group: under ``pytest -n 2 --dist loadgroup`` one worker runs the plan once for all tests.
pytestmark = pytest.mark.xdist_group("experiments-smoke")

#: Three strides of the normative gait (1.1 s each): every run of the plan in a few seconds.
SMOKE_DURATION_S = 3.3
#: Slack for "no controller beats the oracle" (the oracle is solved numerically), pp.
ORACLE_SLACK_PCT = 0.5

DECLARED = [(experiment.name, run) for experiment in EXPERIMENTS for run in experiment.runs()]


@pytest.fixture(scope="module")
def smoke() -> dict[str, RunResult]:
    return run_plan(experiment_plan(), duration_s=SMOKE_DURATION_S, workers=1, progress=False)


@pytest.mark.parametrize(
    ("experiment", "run"), DECLARED, ids=[f"{name}-{run.key}" for name, run in DECLARED]
)
def test_every_registered_run(experiment: str, run: Run, smoke: dict[str, RunResult]) -> None:
    result = result_of(smoke, run.key)
    summary = result.summary
    # the simulation ran what the registry declared
    assert summary["settings"] == run.simulation_settings().to_dict()
    assert summary["flexion"] == run.flexion
    assert summary["inverse_plant_relaxation"] == run.relaxation
    assert summary["duration_s"] == pytest.approx(SMOKE_DURATION_S)
    # finite recoveries, ours and the oracle's, in both windows
    for dof in ("ap", "ie"):
        for first in (False, True):
            ours, oracle = (
                result.recovery(dof, first=first),
                result.oracle_recovery(dof, first=first),
            )
            assert math.isfinite(ours) and math.isfinite(oracle), (dof, first)
            # at r = 1 (r = 0) the oracle is the best AP (IE) recovery any controller can reach
            bound = run.settings.priority_r == (1.0 if dof == "ap" else 0.0)
            if bound:
                assert ours <= oracle + ORACLE_SLACK_PCT, (dof, first, ours, oracle)
    # at any r the bound of J = r Rec_AP + (1 - r) Rec_IE over the last window
    ours_j, best_j = result.weighted(), result.weighted(oracle=True)
    assert ours_j is not None and best_j is not None
    assert ours_j <= best_j + ORACLE_SLACK_PCT, (ours_j, best_j)
    assert 0.0 <= result.chatter["ilc_ap_alternating_pct"] <= 100.0
    assert math.isfinite(result.chatter["ie_excess_step_deg"])
    # the force never steps faster than the run's slew rate allows
    step_limit = run.simulation_settings().slew_rate_n_per_s / float(summary["rate_hz"])
    assert result.chatter["force_step_n"] <= step_limit + 1e-9
    if run.figure is not None:
        assert result.series is not None and len(result.series) == summary["n_samples"]


def test_the_plan_simulates_every_distinct_run_once(smoke: dict[str, RunResult]) -> None:
    plan = experiment_plan()
    assert set(smoke) == {run.key for run in plan}
    conditions = [run.conditions() for run in plan]
    assert len(set(conditions)) == len(conditions)
    # shared runs: the thesis's Fig. 5.3 and 5.6 reuse the runs of Sec. 5.2 and 5.3
    assert EXPERIMENTS.aliases() == {
        "gamma_ap_4": "ilc_only_r1",
        "gamma_ie_1": "ilc_only_r0",
        "priority_1": "ilc_only_r1",
        "priority_0": "ilc_only_r0",
    }
    for name, run in DECLARED:
        target = next(p for p in plan if p.key == EXPERIMENTS.canonical(run.key))
        assert target.conditions() == run.conditions(), (name, run.key)
        assert target.keep_series or not run.keep_series, (name, run.key)
    # runs that share an oracle differ only in the controller, not the conditions or r
    for result in smoke.values():
        run = next(p for p in plan if p.key == result.key)
        for other in plan:
            if oracle_key(other) == oracle_key(run):
                assert smoke[other.key].summary["oracle"] == result.summary["oracle"]


def test_replicates_differ_from_their_base_only_at_round_off(
    smoke: dict[str, RunResult],
) -> None:
    runs = EXPERIMENTS["sensitivity"].runs()
    bases = [run for run in runs if run.perturbation_seed is None]
    assert [b.key for b in bases] == [
        "gait_r1",
        "gait_r0",
        "gait_thesis_tables_r1",
        "gait_thesis_tables_r0",
    ]
    for run in runs:
        if run.perturbation_seed is None:
            base = smoke[run.key]
            continue
        replicate = smoke[run.key]
        for dof in ("ap", "ie"):
            assert replicate.oracle_recovery(dof) == pytest.approx(
                base.oracle_recovery(dof), abs=1e-6
            )


def test_every_sweep_varies_one_value_per_run() -> None:
    sweeps = [e for e in EXPERIMENTS if e.table == "sweep"]
    assert [e.name for e in sweeps] == ["gamma_ap", "gamma_ie", "priority", "slew"]
    swept = {
        "gamma_ap": lambda r: r.settings.gamma_ap_n_per_mm,
        "gamma_ie": lambda r: r.settings.gamma_ie_n_per_deg,
        "priority": lambda r: r.settings.priority_r,
        "slew": lambda r: r.slew_rate_nmax_per_s,
    }
    for experiment in sweeps:
        runs = experiment.runs()
        assert [swept[experiment.name](r) for r in runs] == list(experiment.values)
        assert experiment.figure and experiment.xlabel


def test_every_thesis_recovery_is_a_registered_run_and_every_table_kind_is_drawn() -> None:
    declared = {run.key for _, run in DECLARED}
    assert set(thesis_recoveries()) <= declared
    for experiment in EXPERIMENTS:
        assert experiment.section.startswith(("Sec. 5.", "ours")), experiment.name
        assert experiment.table is None or experiment.table in TABLES
    assert all(run.settings.anti_windup == THESIS_SETTINGS.anti_windup for _, run in DECLARED)


def test_every_prose_file_belongs_to_an_experiment_or_a_claim(
    smoke: dict[str, RunResult],
) -> None:
    sections = {p.name for p in (TEMPLATES / "sections").iterdir()}
    assert sections <= {f"{e.name}.md" for e in EXPERIMENTS if e.table is not None}
    claims = check_claims(smoke)
    prose = {p.name for p in (TEMPLATES / "claims").iterdir()}
    assert prose <= {f"{c}.{v}.md" for c in claims for v in ("holds", "fails")}
    # a finding that fails on our model is always explained
    assert {f"{c}.fails.md" for c in claims} <= prose


def test_the_report_renders_every_registered_section(
    smoke: dict[str, RunResult], tmp_path: Path
) -> None:
    text = write_report(smoke, tmp_path, duration_s=SMOKE_DURATION_S).read_text()
    assert "$" not in text
    assert f"({SMOKE_DURATION_S:g} s runs at 1 kHz" in text
    for experiment in EXPERIMENTS:
        if experiment.table is not None:
            assert f"\n### {experiment.title}\n" in text, experiment.name
    for case in thesis_recoveries():
        assert f"| {EXPERIMENTS.run(case).name}: AP |" in text, case
    for link in re.findall(r"\]\(([^)]+\.png)\)", text):
        assert (tmp_path / link).stat().st_size > 0, link
    assert len(re.findall(r"\]\(([^)]+\.png)\)", text)) == 16


def test_the_registry_refuses_conflicting_runs_and_unknown_references() -> None:
    registry = ExperimentRegistry()

    @registry.add("a", section="ours", title="A")
    def a():
        yield Run("x", 30.0, THESIS_SETTINGS)
        yield Run("same_as_x", 30.0, THESIS_SETTINGS, figure="X")

    @registry.add("b", section="ours", title="B")
    def b():
        yield registry.run("x")
        yield Run("y", 60.0, THESIS_SETTINGS)

    plan = registry.plan()
    assert [r.key for r in plan] == ["x", "y"]
    assert plan[0].keep_series  # an alias with a figure keeps the shared run's series
    assert registry.aliases() == {"same_as_x": "x"}
    with pytest.raises(ValueError, match="twice"):
        registry.add("a", section="ours", title="again")(a)

    @registry.add("c", section="ours", title="C")
    def c():
        yield Run("y", 90.0, THESIS_SETTINGS)  # the name of another run

    with pytest.raises(ValueError, match="'y'"):
        registry.plan()
    later = ExperimentRegistry()

    @later.add("d", section="ours", title="D")
    def d():
        yield later.run("not_registered")

    with pytest.raises(KeyError, match="not_registered"):
        later.plan()
