"""The science commands' output contracts (validate, bench) and the naive baseline's agreement."""

from __future__ import annotations

import json

import pytest

from kneebrace.benchmark import run_benchmark
from kneebrace.cli import main
from kneebrace.model import default_plant
from kneebrace.reference import thesis_by_angle


def test_validate_json_has_the_documented_shape(capsys) -> None:
    assert main(["validate", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    angles = {"0", "30", "60", "90"}
    for knee in ("intact", "deficient"):
        for dof, unit, load_unit in (("ap", "mm", "N"), ("ie", "deg", "N*mm")):
            entries = report["laxity"][knee][dof]
            assert set(entries) == angles
            for entry in entries.values():
                assert entry["unit"] == unit and entry["load_unit"] == load_unit
                assert entry["rmse"] >= 0 and entry["fit_rmse_load"] >= 0
    for dof in ("ap", "ie"):
        assert set(report["interpolated"][dof]) == {"15", "45", "75"}
        assert all(v["between_neighbours"] for v in report["interpolated"][dof].values())
        assert set(report["brace_calibration"][dof]) == angles
    # Thesis Table 3.3 (kneebrace/data/thesis_reference.csv): intact RMSE no worse than the
    # thesis at every angle.
    thesis = thesis_by_angle("fit_rmse", "intact")
    assert set(thesis) == {"ap", "ie"}
    for dof, limits in thesis.items():
        assert set(limits) == angles
        for angle, limit in limits.items():
            assert report["laxity"]["intact"][dof][angle]["rmse"] <= limit


def test_validate_table_names_the_thesis_values(capsys) -> None:
    assert main(["validate"]) == 0
    text = capsys.readouterr().out
    assert "thesis" in text and "brace calibration" in text


def test_benchmark_agrees_with_the_naive_baseline() -> None:
    plant, geometry = default_plant()
    result = run_benchmark(plant, geometry, duration_s=1.1, naive_samples=12, repeats=1)
    assert result.samples == 1101
    assert result.max_abs_difference_mm < 1e-6
    assert result.gait_12s_1khz_s > 0 and result.naive_baseline_s > 0
    assert set(result.as_dict()) >= {"gait_12s_1khz_s", "naive_baseline_s", "speedup"}


def test_every_command_prints_its_help(capsys) -> None:
    """Help texts are plain text with % signs ("%BW", "+-10 %"); --help must not fail on them."""
    from kneebrace import cli

    commands = cli.available_commands()
    for name in commands:
        with pytest.raises(SystemExit) as stop:
            cli.main([name, "--help"], commands)
        assert stop.value.code == 0
        assert "usage: kneebrace" in capsys.readouterr().out


def test_simulate_runs_under_conditions_and_reports_them(capsys) -> None:
    from kneebrace import cli

    argv = ["simulate", "--duration", "2.2", "--json", "--stride-variability", "0.1"]
    argv += ["--noise-flexion-deg", "0.3", "--seed", "4", "--load-timing", "early_stance_internal"]
    assert cli.main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["conditions"] == {
        "stride_variability": 0.1,
        "noise_ap_mm": 0.0,
        "noise_ie_deg": 0.0,
        "noise_flexion_deg": 0.3,
        "seed": 4,
        "model_mismatch": False,
        "load_timing": "early_stance_internal",
    }
    assert cli.main(["simulate", "--stride-variability", "0.5"]) == 2
    assert "stride_variability = 0.5 is outside [0, 0.3]" in capsys.readouterr().err
