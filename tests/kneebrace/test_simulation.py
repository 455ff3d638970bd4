"""Closed-loop runs: the CLI contract, the safety path, and the loop on an analytic plant."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kneebrace.cli import main
from kneebrace.control.inverse_plant import identify_inverse_plant
from kneebrace.gait import normative_gait
from kneebrace.kernel.pam import pam_step_pair
from kneebrace.loop import ClosedLoop, SensorReadings, build_closed_loop, safety_limits_for
from kneebrace.model import default_plant
from kneebrace.safety import UnsupervisedCommandError
from kneebrace.settings import BraceSettings
from kneebrace.simulation import simulate

#: The thesis's ideal actuators: the supervisor's 5120 N/s ceiling is the only rate limit.
IDEAL = BraceSettings(slew_rate_n_per_s=5120.0)


def _loop() -> ClosedLoop:
    plant, geometry = default_plant()
    return build_closed_loop(
        plant=plant,
        geometry=geometry,
        settings=IDEAL,
        period_samples=1100,
        dt_s=0.001,
        tables=identify_inverse_plant(plant, flexion_deg=(30.0,)),
    )


#: A steady anterior load at 30 deg, the brace asked to hold 2 mm.
HOLD = ClosedLoop.inputs(
    flexion_deg=[30.0],
    ap_force_n=[80.0],
    ie_torque_nmm=[0.0],
    reference_ap_mm=[2.0],
    reference_ie_deg=[0.0],
)


def test_simulate_json_has_the_documented_keys(capsys) -> None:
    code = main(["simulate", "--duration", "2.2", "--json", "--priority", "0.5"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    for key in ("last_window", "first_window", "per_cycle", "peak_force_n", "settings", "sources"):
        assert key in summary
    assert set(summary["last_window"]) == {
        "start_s",
        "end_s",
        "recovery_ap_pct",
        "recovery_ie_pct",
        "kind",
        "strides",
    }
    # scored over the last 2 complete strides (1.1 s each, heel strike at t = 0)
    assert summary["scoring"] == "last_2_strides" and summary["complete_strides"] == [0, 1]
    assert summary["last_window"]["strides"] == [0, 1]
    assert summary["last_window"]["start_s"] == 0.0 and summary["last_window"]["end_s"] == 2.199
    assert set(summary["oracle"]["last_window"]) >= {"recovery_ap_pct", "recovery_ie_pct"}
    # at r = 0.5 the bound is of J, not of each DOF
    assert summary["pct_of_oracle"] == {"ap": None, "ie": None}
    assert "weighted objective J" in summary["pct_of_oracle_reason"]["ap"]
    j = (
        0.5 * summary["last_window"]["recovery_ap_pct"]
        + 0.5 * summary["last_window"]["recovery_ie_pct"]
    )
    assert summary["weighted_recovery_pct"] == pytest.approx(j, abs=1e-12)
    bound = summary["oracle"]["weighted_recovery_pct"]
    assert summary["j_reduction_pct_of_oracle"] == pytest.approx(100.0 * j / bound, abs=1e-9)
    assert "cycles_to_90pct_of_oracle" in summary
    assert set(summary["max_sign_alternating_steps"]) == {"medial", "lateral"}
    assert summary["settings"]["priority_r"] == 0.5
    assert summary["settings"]["slew_rate_n_per_s"] == 1280.0  # the profile default, stated
    assert summary["flexion"] == "gait"  # the REST default too
    assert [c["cycle"] for c in summary["per_cycle"]] == [0, 1, 2]
    assert 0.0 <= summary["peak_force_n"]["medial"] <= 80.0
    # 87.5 kg: inside the thesis's +-400 N range, but beyond the cadaver's measured +-99.8 N.
    assert summary["beyond_thesis_range_samples"] == 0 and summary["beyond_thesis_range_pct"] == 0
    assert 0 < summary["extrapolated_samples"] < summary["n_samples"]
    assert summary["extrapolation_notice"] == (
        f"outside the measured cadaver range: {summary['outside_measured_range_pct']:.0f} % of "
        "samples, extrapolated"
    )


def test_simulate_json_of_a_110_kg_patient_counts_the_extrapolation(capsys) -> None:
    code = main(["simulate", "--duration", "2.2", "--json", "--body-weight", "110"])
    assert code == 0, capsys.readouterr().err
    summary = json.loads(capsys.readouterr().out)
    assert summary["patient"]["body_weight_kg"] == 110.0
    assert summary["beyond_thesis_range_pct"] > 0 and summary["outside_measured_range_pct"] > 0
    assert "% beyond the loads the thesis simulated" in summary["extrapolation_notice"]
    assert main(["simulate", "--duration", "2.2", "--body-weight", "110"]) == 0
    assert "knee model: outside the measured cadaver range: " in capsys.readouterr().out
    assert main(["simulate", "--duration", "1.1", "--json", "--body-weight", "200"]) != 0
    assert "hard limit" in capsys.readouterr().err


@pytest.mark.parametrize("sign", [-1.0, 1.0])
def test_simulate_runs_an_opensim_one_stride_file_with_both_knees(tmp_path, capsys, sign) -> None:
    """`kneebrace simulate --gait normal_gait.mot --side r --flexion gait --json` on a file shaped
    like OpenSim's tutorial normal_gait.mot (51 rows, 1 s, both knees), either flexion sign."""
    from tests.kneebrace.test_one_loop import _one_stride_mot

    path = tmp_path / "normal_gait.mot"
    path.write_bytes(_one_stride_mot(sign))
    argv = ["simulate", "--gait", str(path), "--side", "r", "--flexion", "gait", "--json"]
    assert main([*argv, "--duration", "3"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["stride_samples"] == 1000  # one stride of 1 s, repeated
    assert summary["sources"]["gait"]["name"] == "normal_gait.mot"
    assert [c["cycle"] for c in summary["per_cycle"]] == [0, 1, 2, 3]
    # the flexion sign can be forced; forcing the wrong one is refused with the hint
    wrong = "positive" if sign < 0 else "negative"
    assert main([*argv, "--duration", "1", "--flexion-sign", wrong]) == 2
    assert "flexion sign" in capsys.readouterr().err


def test_simulate_out_writes_csv_and_plots(tmp_path) -> None:
    assert main(["simulate", "--duration", "1.1", "--flexion", "gait", "--out", str(tmp_path)]) == 0
    names = {p.name for p in tmp_path.iterdir()}
    assert {"timeseries.csv", "summary.json", "motion.png", "forces.png"} <= names
    assert (tmp_path / "motion.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_simulate_refuses_bad_options(capsys) -> None:
    assert main(["simulate", "--duration", "1", "--priority", "1.5"]) == 2
    assert "priority_r" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["simulate", "--flexion", "120"])


def test_the_pams_take_nothing_but_a_fresh_supervised_command() -> None:
    """The kernel's sealed command (docs/safety.md): the PAM stage has no force parameter, it
    reads the supervisor's output and takes each command once. PAMs stepped without a
    supervisor step in between (a loop that skips or replays the supervisor) are refused and
    nothing moves; so is a loop whose supervisor issued a command the PAMs never took."""
    loop = _loop()
    pulling = loop.step(HOLD, 200)
    assert pulling["medial_n"][-1] > 0.0
    state, settings = loop._state_arrays(), loop._settings_arrays()
    before = state.pam.delivered_n.copy()
    refused = pam_step_pair(
        loop._model.pam, 0, settings.pam, state.pam, state.supervisor, 0, 90.0, 90.0, 0.001
    )
    assert refused == (False, 0.0, 0.0, 0.0, 0.0, False)
    assert np.array_equal(state.pam.delivered_n, before)
    loop.step(HOLD, 1)  # the chain is intact: supervise, then the PAMs take it
    loop.supervisor.step(80.0, 80.0, None)  # a command issued outside the loop
    with pytest.raises(UnsupervisedCommandError):
        loop.step(HOLD, 1)
    assert loop.delivered_n == tuple(state.pam.delivered_n[0])


def test_every_delivered_force_is_within_limits_and_slew() -> None:
    gait = normative_gait(duration_s=3.3)
    plant, geometry = default_plant()
    result = simulate(
        plant=plant,
        geometry=geometry,
        gait=gait,
        settings=IDEAL.replace(gamma_ap_n_per_mm=20.0, gamma_ie_n_per_deg=20.0),
        with_oracle=False,
    )
    limits = safety_limits_for(IDEAL)
    forces = result.series[["medial_n", "lateral_n"]].to_numpy()
    assert np.all(np.isfinite(forces))
    assert forces.min() >= 0.0 and forces.max() <= 80.0
    steps = np.abs(np.diff(np.vstack([[0.0, 0.0], forces]), axis=0))
    assert steps.max() <= limits.rise_rate_n_per_s * 0.001 + 1e-9


def test_nan_sensor_data_ramps_the_brace_to_zero_and_latches() -> None:
    loop = _loop()
    step = loop.step(HOLD, 200)
    assert max(step["medial_n"][-1], step["lateral_n"][-1]) > 0.0
    loop.sensor = lambda first, n: SensorReadings(ap_offset_mm=float("nan"))  # garbage
    step = loop.step(HOLD, 100)
    assert np.all(np.isfinite(step["medial_n"])) and np.all(np.isfinite(step["lateral_n"]))
    assert np.all(step["fault_kind"] >= 0)
    assert step["medial_n"][-1] == 0.0 and step["lateral_n"][-1] == 0.0
    loop.sensor = None  # fresh data again: still latched until reset
    step = loop.step(HOLD, 1)
    assert step["fault_kind"][0] >= 0 and step["medial_n"][0] == 0.0
    assert loop.reset_fault()


def test_sensor_dropout_trips_the_watchdog() -> None:
    loop = _loop()
    loop.step(HOLD, 100)
    loop.sensor = lambda first, n: SensorReadings(missing=True)
    step = loop.step(HOLD, 200)
    assert loop.fault is not None and loop.fault.kind == "watchdog_missing"
    assert step["medial_n"][-1] == 0.0 and step["lateral_n"][-1] == 0.0
