"""Closed-loop runs: the CLI contract, the safety path, and the loop on an analytic plant."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kneebrace.actuators import PamActuators
from kneebrace.cli import main
from kneebrace.control.controller import ThesisController
from kneebrace.control.inverse_plant import identify_inverse_plant
from kneebrace.gait import normative_gait
from kneebrace.loop import ClosedLoop, safety_limits_for
from kneebrace.model import default_plant
from kneebrace.safety import SafetySupervisor, UnsupervisedCommandError
from kneebrace.settings import BraceSettings
from kneebrace.simulation import simulate

#: The thesis's ideal actuators: the supervisor's 5120 N/s ceiling is the only rate limit.
IDEAL = BraceSettings(slew_rate_n_per_s=5120.0)


def _loop(supervisor) -> ClosedLoop:
    plant, geometry = default_plant()
    tables = identify_inverse_plant(plant, flexion_deg=(30.0,))
    return ClosedLoop(
        plant=plant,
        geometry=geometry,
        controller=ThesisController(tables, period_samples=1100),
        supervisor=supervisor,
        actuators=PamActuators(),
        dt_s=0.001,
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
    }
    assert set(summary["oracle"]["last_window"]) >= {"recovery_ap_pct", "recovery_ie_pct"}
    assert summary["settings"]["priority_r"] == 0.5
    assert summary["settings"]["slew_rate_n_per_s"] == 1280.0  # the profile default, stated
    assert summary["flexion"] == "gait"  # the REST default too
    assert [c["cycle"] for c in summary["per_cycle"]] == [0, 1, 2]
    assert 0.0 <= summary["peak_force_n"]["medial"] <= 80.0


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


def test_forces_reach_the_plant_only_through_the_supervisor() -> None:
    class Bypass:
        """A 'supervisor' that passes the controller's request straight on."""

        def step(self, medial, lateral, measurement):
            return (medial, lateral)

    loop = _loop(Bypass())
    with pytest.raises(UnsupervisedCommandError):
        loop.step(
            flexion_deg=30.0,
            ap_force_n=50.0,
            ie_torque_nmm=0.0,
            reference_ap_mm=1.0,
            reference_ie_deg=0.0,
        )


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


def _hold(loop: ClosedLoop):
    """One sample of a steady anterior load at 30 deg, the brace asked to hold 2 mm."""
    return loop.step(
        flexion_deg=30.0,
        ap_force_n=80.0,
        ie_torque_nmm=0.0,
        reference_ap_mm=2.0,
        reference_ie_deg=0.0,
    )


def test_nan_sensor_data_ramps_the_brace_to_zero_and_latches() -> None:
    supervisor = SafetySupervisor(safety_limits_for(IDEAL), dt_s=0.001)
    loop = _loop(supervisor)
    for _ in range(200):
        step = _hold(loop)
    assert max(step.delivered_medial_n, step.delivered_lateral_n) > 0.0
    loop.sensor = lambda k, ap, ie: (float("nan"), ie)  # the sensor returns garbage
    faults = []
    for _ in range(100):
        step = _hold(loop)
        faults.append(step.fault)
        assert np.isfinite(step.delivered_medial_n) and np.isfinite(step.delivered_lateral_n)
    assert faults[0] is not None and faults[-1] is not None
    assert step.delivered_medial_n == 0.0 and step.delivered_lateral_n == 0.0
    loop.sensor = lambda k, ap, ie: (ap, ie)  # fresh data again: still latched until reset
    step = _hold(loop)
    assert step.fault is not None and step.delivered_medial_n == 0.0
    assert supervisor.reset()


def test_sensor_dropout_trips_the_watchdog() -> None:
    supervisor = SafetySupervisor(safety_limits_for(IDEAL), dt_s=0.001)
    loop = _loop(supervisor)
    for _ in range(100):
        _hold(loop)
    loop.sensor = lambda k, ap, ie: (None, None)
    kinds = set()
    for _ in range(200):
        step = _hold(loop)
        kinds.add(step.fault)
    assert "watchdog_missing" in kinds
    assert step.delivered_medial_n == 0.0 and step.delivered_lateral_n == 0.0
