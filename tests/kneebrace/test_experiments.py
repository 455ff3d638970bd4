"""The thesis's Chapter-5 findings as claims checked on our model (short runs), and the oracle."""

from __future__ import annotations

import numpy as np
import pytest

from kneebrace.experiments import (
    THESIS_SETTINGS,
    Run,
    RunResult,
    check_claims,
    experiment_plan,
    ilc_alternation,
    run_plan,
    write_report,
)
from kneebrace.reference import thesis_value

DURATION_S = 6.6  # six strides of 1.1 s: enough for the trends, short enough for CI

ILC = THESIS_SETTINGS.replace(inverse_plant=False)
FULL = THESIS_SETTINGS.replace(inverse_plant=True)


@pytest.fixture(scope="module")
def results():
    plan = [
        Run("ilc_r1", 30.0, ILC.replace(priority_r=1.0)),
        Run("ilc_r0", 30.0, ILC.replace(priority_r=0.0)),
        Run("ip_r1", 30.0, FULL.replace(priority_r=1.0)),
        Run("ip_r0", 30.0, FULL.replace(priority_r=0.0)),
        Run("ip_r1_slew1", 30.0, FULL.replace(priority_r=1.0), slew_rate_nmax_per_s=1.0),
        Run("ilc_r0_gie8", 30.0, ILC.replace(priority_r=0.0, gamma_ie_n_per_deg=8.0)),
        Run("gait_r1", "gait", FULL.replace(priority_r=1.0)),
    ]
    return run_plan(plan, duration_s=DURATION_S, workers=1, progress=False)


def test_learning_raises_recovery_from_the_first_to_the_last_window(results) -> None:
    for key in ("ilc_r1", "ip_r1", "gait_r1"):
        assert results[key].recovery("ap") > results[key].recovery("ap", first=True) + 10.0, key


def test_ap_priority_gives_more_ap_and_less_ie_recovery_than_ie_priority(results) -> None:
    assert results["ilc_r1"].recovery("ap") > results["ilc_r0"].recovery("ap")
    assert results["ilc_r1"].recovery("ie") < results["ilc_r0"].recovery("ie")
    assert results["ip_r1"].recovery("ap") > results["ip_r0"].recovery("ap")
    assert results["ip_r1"].recovery("ie") < results["ip_r0"].recovery("ie")


def test_inverse_plant_gives_a_head_start(results) -> None:
    # Thesis Sec. 5.4: the inverse plant acts from t = 0, so the first window recovers more.
    head_start = results["ip_r1"].recovery("ap", first=True)
    assert head_start > results["ilc_r1"].recovery("ap", first=True)


def test_slower_pams_lower_ap_recovery(results) -> None:
    assert results["ip_r1_slew1"].recovery("ap") < results["ip_r1"].recovery("ap") - 10.0


def test_no_controller_beats_the_oracle_in_its_priority(results) -> None:
    for key, result in results.items():
        r = result.summary["settings"]["priority_r"]
        if r == 1.0:
            assert result.recovery("ap") <= result.oracle_recovery("ap") + 0.5, key
        if r == 0.0:
            assert result.recovery("ie") <= result.oracle_recovery("ie") + 0.5, key


def test_large_gamma_ie_learns_fast_then_zig_zags_where_the_knee_is_compliant(results) -> None:
    # Thesis Sec. 5.2: gamma_IE above 2 "behaves oscillatory". On the static plant the Arimoto
    # update oscillates only where gamma * b > 2 (docs/controller.md): at gamma_IE = 8 the
    # learning is fast overall, but the learned IE signal zig-zags in a few compliant phases and
    # the braced IE motion is restless-er than with the thesis's gamma_IE = 1.
    fast, slow = results["ilc_r0_gie8"], results["ilc_r0"]
    per_cycle = [c["recovery_ie_pct"] for c in fast.summary["per_cycle"]][:-1]  # full cycles
    assert per_cycle[1] > 2 * [c["recovery_ie_pct"] for c in slow.summary["per_cycle"]][1]
    assert 0.0 < fast.chatter["ilc_ie_alternating_pct"] < 20.0
    assert slow.chatter["ilc_ie_alternating_pct"] == 0.0
    assert fast.chatter["ie_excess_step_deg"] > slow.chatter["ie_excess_step_deg"]


def test_claim_checks_read_the_same_numbers() -> None:
    def fake(ap, ie, first_ap=0.0, chatter=0.0):
        return RunResult(
            key="x",
            summary={
                "last_window": {"recovery_ap_pct": ap, "recovery_ie_pct": ie},
                "first_window": {"recovery_ap_pct": first_ap, "recovery_ie_pct": 0.0},
                "oracle": {"last_window": {"recovery_ap_pct": 100.0, "recovery_ie_pct": 100.0}},
            },
            seconds=0.0,
            chatter={"ie_excess_step_deg": chatter},
        )

    plan_keys = [run.key for run in experiment_plan()]
    results = {key: fake(50.0, 20.0) for key in plan_keys}
    results["ilc_only_r1"] = fake(70.0, 10.0, first_ap=5.0)
    results["ilc_only_r0"] = fake(40.0, 50.0)
    results["inverse_plant_r1"] = fake(80.0, 30.0, first_ap=20.0)
    results["gait_r1"] = fake(60.0, 10.0, first_ap=30.0)
    results["slew_1"] = fake(10.0, 0.0)
    results["slew_16"] = fake(70.0, 0.0)
    results["gamma_ie_8"] = fake(0.0, 0.0, chatter=1.0)
    for g in (2, 4, 6):
        results[f"gamma_ie_{g}"] = fake(0.0, 0.0, chatter=0.01)
    claims = check_claims(results)
    assert all(claim["holds"] for claim in claims.values())
    results["inverse_plant_r1"] = fake(60.0, 30.0)
    assert not check_claims(results)["inverse_plant_raises_final_recovery_at_r1"]["holds"]


def test_ilc_alternation_flags_a_zig_zag_only() -> None:
    stride = 10
    steady = np.tile(np.linspace(0, 5, stride), 6)
    assert not ilc_alternation(steady, stride).any()
    growing = np.concatenate([np.linspace(0, 5, stride) + k for k in range(6)])
    assert not ilc_alternation(growing, stride).any()
    zigzag = np.concatenate([np.full(stride, 10.0 * (k % 2)) for k in range(6)])
    assert ilc_alternation(zigzag, stride).all()


def test_report_puts_ours_beside_the_thesis_and_the_oracle(tmp_path) -> None:
    def fake(run: Run) -> RunResult:
        return RunResult(
            key=run.key,
            summary={
                "last_window": {"recovery_ap_pct": 42.0, "recovery_ie_pct": 17.0},
                "first_window": {"recovery_ap_pct": 5.0, "recovery_ie_pct": 1.0},
                "weighted_recovery_pct": 30.0,
                "oracle": {
                    "last_window": {"recovery_ap_pct": 84.0, "recovery_ie_pct": 34.0},
                    "first_window": {"recovery_ap_pct": 84.0, "recovery_ie_pct": 34.0},
                    "weighted_recovery_pct": 60.0,
                },
                "settings": {"priority_r": run.settings.priority_r},
                "rate_hz": 1000.0,
            },
            seconds=0.0,
            chatter={
                "ie_excess_step_deg": 0.01,
                "force_step_n": 1.0,
                "sign_alternating_pct": 0.0,
                "ilc_ap_alternating_pct": 0.0,
                "ilc_ie_alternating_pct": 2.0,
                "ilc_ap_alternating_phase_pct": [],
                "ilc_ie_alternating_phase_pct": [[32.0, 33.0]],
            },
        )

    results = {run.key: fake(run) for run in experiment_plan()}
    text = write_report(results, tmp_path, duration_s=12.0).read_text()
    # Every thesis number stands in a row beside ours (42.0 / 17.0) and the oracle's.
    ilc_r1_ap = thesis_value("recovery_last_2s", "ilc_only_r1", "ap")
    ilc_r0_ie = thesis_value("recovery_last_2s", "ilc_only_r0", "ie")
    assert f"| 5.2 ILC only, r = 1: AP | 42.0 | {ilc_r1_ap:.1f} | 84.0 | 50 |" in text
    assert f"| 5.3 ILC only, r = 0: IE | 17.0 | {ilc_r0_ie:.1f} | 34.0 | 50 |" in text
    assert "| gait_r0 | 42.0 | 42.0, 42.0 | 17.0 | 17.0, 17.0 | 0 |" in text
    assert "IE 32.0-33.0 %" in text
    # the sweeps show J = r AP + (1 - r) IE beside its bound
    assert "| 0.5 | 42.0 | 17.0 | 84.0 | 34.0 | 30.0 | 60.0 | 0.0100 |" in text
    assert (tmp_path / "fig_5_9.png").is_file()


def test_progress_shows_on_stderr_only_when_asked_or_interactive(capsys) -> None:
    plan = [Run("one", 30.0, ILC.replace(priority_r=1.0))]
    run_plan(plan, duration_s=2.2, workers=1, progress=False)
    assert capsys.readouterr().err == ""
    run_plan(plan, duration_s=2.2, workers=1, progress=None)  # captured stderr: not a terminal
    assert capsys.readouterr().err == ""
    run_plan(plan, duration_s=2.2, workers=1, progress=True)
    err = capsys.readouterr().err
    assert "Chapter 5" in err and "1/1" in err
