"""One patient, one loop: the settings type, the patient, the gait cycle, the builder, the live run.

A live run stepped in chunks must be the batch run of the same patient, sample for sample; the
settings' ranges exist once; every gait file shape (one stride, many strides, both knees, either
flexion sign) becomes the same kind of repeating cycle.
"""

from __future__ import annotations

import dataclasses
import io
import json

import numpy as np
import pytest

from kneebrace.errors import KneebraceDataError
from kneebrace.gait import GaitCycle, normative_cycle, normative_gait
from kneebrace.gait_import import read_gait_file
from kneebrace.gait_motion import detect_flexion_sign
from kneebrace.live import LiveRun
from kneebrace.metrics import RecoveryAccumulator, recovery_pct
from kneebrace.patient import InputFile, Patient
from kneebrace.profile import read_profile_export, settings_from_profile, upgrade_profile
from kneebrace.settings import BODY_WEIGHT, BraceSettings, number_specs
from kneebrace.simulation import simulate_patient
from tests.utils import assert_close

# --- settings ----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(number_specs()))
def test_every_setting_accepts_its_range_ends_and_refuses_beyond(name: str) -> None:
    spec = number_specs()[name]
    for value in (spec.low, spec.high):
        assert getattr(BraceSettings(**{name: value}), name) == value
    for value in (spec.low - spec.step, spec.high + spec.step, float("nan"), True, "1"):
        with pytest.raises(ValueError, match=name):
            BraceSettings(**{name: value})


def test_settings_round_trip_through_their_dict_with_soft_limits() -> None:
    settings = BraceSettings.from_dict(
        {
            "priority_r": 0.25,
            "soft_limits": [
                {"flexion_deg": 0.0, "max_anterior_ap_mm": 6.0, "max_internal_ie_deg": None},
                {"flexion_deg": 90.0, "max_anterior_ap_mm": 13.0, "max_internal_ie_deg": None},
            ],
        }
    )
    assert settings.soft_limits is not None and settings.soft_limits.max_ap_mm_at(45.0) == 9.5
    assert BraceSettings.from_dict(json.loads(json.dumps(settings.to_dict()))) == settings
    with pytest.raises(ValueError, match="unknown setting"):
        BraceSettings.from_dict({"r": 1.0})
    with pytest.raises(ValueError, match="missing setting"):
        BraceSettings.from_dict({"priority_r": 1.0}, partial=False)


def test_body_weight_range_is_the_patients() -> None:
    assert Patient(body_weight_kg=BODY_WEIGHT.high).body_weight_kg == BODY_WEIGHT.high
    with pytest.raises(ValueError, match="body_weight_kg"):
        Patient(body_weight_kg=BODY_WEIGHT.high + 1.0)


# --- gait cycles -------------------------------------------------------------------------------


def test_normative_cycle_repeated_is_the_normative_gait() -> None:
    cycle = normative_cycle()
    profile = cycle.profile(12.0)
    gait = normative_gait(duration_s=12.0)
    assert profile.n_samples == gait.n_samples == 12_001
    assert_close(profile.ap_force_n, gait.ap_force_n, atol=1e-9)
    assert_close(profile.flexion_deg, gait.flexion_deg, atol=1e-9)
    assert list(profile.stride_indices()[:3]) == [0, 1100, 2200]
    # live indexing and batch profile are the same samples, bit for bit
    at = cycle.sample_index(5000, 3000)
    assert np.array_equal(cycle.ap_force_n[at], profile.ap_force_n[5000:8000])


def _mot_text(time_s: np.ndarray, **knees: np.ndarray) -> str:
    lines = ["walk", "version=1", f"nRows={time_s.size}", "inDegrees=yes", "endheader"]
    lines.append("\t".join(["time", "pelvis_tilt", *knees]))
    for i, t in enumerate(time_s):
        lines.append("\t".join([f"{t:.4f}", "0.0"] + [f"{knees[k][i]:.4f}" for k in knees]))
    return "\n".join(lines) + "\n"


def _one_stride_mot(sign: float, *, both: bool = True) -> bytes:
    """An OpenSim-like motion file with one stride in 1 s at 50 Hz (51 rows, as OpenSim's
    tutorial ``normal_gait.mot``), knee angles of the normative shape times ``sign``."""
    time_s = np.linspace(0.0, 1.0, 51)
    flexion = normative_gait(duration_s=1.0, rate_hz=50.0, stride_time_s=1.0).flexion_deg
    knees = {"knee_angle_r": sign * flexion}
    if both:
        # the other leg half a stride later: left(t) = right(t + 0.5 s), a closed cycle too
        knees["knee_angle_l"] = sign * np.concatenate([flexion[25:50], flexion[0:26]])
    return _mot_text(time_s, **knees).encode()


@pytest.mark.parametrize("sign", [-1.0, 1.0])
def test_one_stride_motion_file_is_a_periodic_cycle_of_its_duration(sign: float) -> None:
    content = _one_stride_mot(sign)
    cycle = read_gait_file(
        io.BytesIO(content), file_name="normal_gait.mot", body_weight_kg=87.5, knee_side="right"
    )
    assert cycle.n_samples == 1000 and cycle.n_strides == 1 and cycle.stride_samples == 1000
    assert 55.0 < cycle.flexion_deg.max() < 65.0 and cycle.flexion_deg.min() > 0.0
    left = read_gait_file(
        io.BytesIO(content), file_name="normal_gait.mot", body_weight_kg=87.5, knee_side="left"
    )
    assert "left knee" in left.details
    assert_close(np.roll(left.flexion_deg, 500), cycle.flexion_deg, atol=0.5)


def test_flexion_sign_detection_and_override_on_both_conventions() -> None:
    flexion = normative_gait(duration_s=1.0, rate_hz=50.0, stride_time_s=1.0).flexion_deg
    assert detect_flexion_sign(-flexion) == "negative"
    assert detect_flexion_sign(flexion) == "positive"
    for sign, stated in ((-1.0, "negative"), (1.0, "positive")):
        content = _one_stride_mot(sign, both=False)
        auto = read_gait_file(io.BytesIO(content), file_name="k.mot", body_weight_kg=80.0)
        given = read_gait_file(
            io.BytesIO(content), file_name="k.mot", body_weight_kg=80.0, flexion_sign=stated
        )
        assert np.array_equal(auto.flexion_deg, given.flexion_deg)
        wrong = "positive" if stated == "negative" else "negative"
        with pytest.raises(KneebraceDataError, match="choose flexion sign") as error:
            read_gait_file(
                io.BytesIO(content), file_name="k.mot", body_weight_kg=80.0, flexion_sign=wrong
            )
        assert any(p.column == "knee_angle_r" and p.row is not None for p in error.value.problems)


def test_multi_stride_csv_keeps_its_complete_strides() -> None:
    buffer = io.StringIO()
    normative_gait(duration_s=12.0).write_csv(buffer)
    cycle = read_gait_file(
        io.BytesIO(buffer.getvalue().encode()), file_name="gait.csv", body_weight_kg=87.5
    )
    assert cycle.n_strides == 10 and cycle.stride_samples == 1100
    assert cycle.n_samples == 11_000
    assert_close(cycle.ap_force_n[:1100], normative_cycle().ap_force_n, atol=1e-6)


def test_a_stride_too_long_is_refused_with_its_time() -> None:
    time_s = np.linspace(0.0, 3.4, 35)
    flexion = 30.0 + 25.0 * np.sin(2 * np.pi * time_s / 3.4)
    text = "time_s,flexion_deg,ap_force_n,ie_torque_nmm\n" + "".join(
        f"{t:.3f},{f:.3f},0,0\n" for t, f in zip(time_s, flexion, strict=True)
    )
    with pytest.raises(KneebraceDataError, match="gait cycle found|outside 0.5-3"):
        read_gait_file(io.BytesIO(text.encode()), file_name="slow.csv", body_weight_kg=80.0)


# --- the accumulator is Eq. 5.1 ----------------------------------------------------------------


def test_streaming_recovery_equals_eq_5_1_per_cycle_in_any_chunking() -> None:
    rng = np.random.default_rng(3)
    n = 2_500
    cycle = np.arange(n) // 700
    signals = {k: rng.normal(size=n) for k in ("b_ap", "i_ap", "d_ap", "b_ie", "i_ie", "d_ie")}
    acc = RecoveryAccumulator()
    for chunk in np.array_split(np.arange(n), 17):
        acc.add(
            cycle[chunk],
            braced_ap=signals["b_ap"][chunk],
            intact_ap=signals["i_ap"][chunk],
            deficient_ap=signals["d_ap"][chunk],
            braced_ie=signals["b_ie"][chunk],
            intact_ie=signals["i_ie"][chunk],
            deficient_ie=signals["d_ie"][chunk],
        )
    rows = acc.cycles()
    assert [r.cycle for r in rows] == [0, 1, 2, 3]
    for row in rows:
        mask = cycle == row.cycle
        ap = recovery_pct(signals["b_ap"], signals["i_ap"], signals["d_ap"], mask=mask)
        assert row.recovery_ap_pct is not None and abs(row.recovery_ap_pct - ap) < 1e-9


# --- one loop ----------------------------------------------------------------------------------


def _stepped(run: LiveRun, total: int, chunks: list[int]) -> dict[str, np.ndarray]:
    parts = []
    done = 0
    i = 0
    while done < total:
        n = min(chunks[i % len(chunks)], total - done)
        parts.append(run.step(n))
        done += n
        i += 1
    return {
        name: np.concatenate([getattr(p, name) for p in parts])
        for name in ("braced_ap_mm", "braced_ie_deg", "f_medial_n", "f_lateral_n", "cycle")
    }


@pytest.mark.parametrize(
    "settings",
    [
        BraceSettings(),
        BraceSettings(priority_r=0.4, gamma_ap_n_per_mm=6.0, slew_rate_n_per_s=640.0, f_max_n=60.0),
    ],
)
def test_live_run_in_chunks_is_the_batch_run_sample_for_sample(settings: BraceSettings) -> None:
    patient = Patient(code="P-1", body_weight_kg=75.0)
    batch = simulate_patient(patient, settings, duration_s=3.0, with_oracle=False).series
    live = _stepped(LiveRun(patient, settings), len(batch), [1, 37, 250, 33])
    assert np.abs(live["braced_ap_mm"] - batch["braced_ap_mm"].to_numpy()).max() < 1e-9
    assert np.abs(live["braced_ie_deg"] - batch["braced_ie_deg"].to_numpy()).max() < 1e-9
    assert np.abs(live["f_medial_n"] - batch["medial_n"].to_numpy()).max() < 1e-9
    assert np.abs(live["f_lateral_n"] - batch["lateral_n"].to_numpy()).max() < 1e-9
    assert np.array_equal(live["cycle"], batch["cycle"].to_numpy())


def test_live_history_and_recovery_stay_bounded() -> None:
    run = LiveRun(Patient(), BraceSettings(), history_samples=2_000, keep_cycles=3)
    for _ in range(12):
        run.step(500)
    assert run.history()["time_s"].size == 2_000
    assert run.history()["time_s"][-1] == pytest.approx((6_000 - 1) / 1000.0)
    assert len(run.completed_cycles()) == 3 and run.completed_cycles()[-1].cycle == 4


def test_live_settings_change_keeps_learning_and_is_recorded() -> None:
    run = LiveRun(Patient(), BraceSettings())
    run.step(2_300)
    learned = run.loop.learned_signal_n()
    run.apply_settings(run.settings.replace(priority_r=0.5))
    assert run.loop.settings.priority_r == 0.5
    assert all(
        np.array_equal(a, b) for a, b in zip(run.loop.learned_signal_n(), learned, strict=True)
    )
    change = run.changes[-1]
    assert (change.what, change.old, change.new, change.cycle) == ("priority_r", 1.0, 0.5, 2)


# --- profiles ----------------------------------------------------------------------------------


def test_version_1_profiles_read_as_version_2() -> None:
    v1 = {
        "knee_side": "left",
        "body_weight_kg": 70.0,
        "controller": {"r": 0.5, "gamma_ap": 2.0, "gamma_ie": 1.5, "slew_rate_n_per_s": 640.0},
    }
    settings = settings_from_profile(v1)
    assert (settings.priority_r, settings.gamma_ap_n_per_mm, settings.gamma_ie_n_per_deg) == (
        0.5,
        2.0,
        1.5,
    )
    assert settings.slew_rate_n_per_s == 640.0
    # Version 1 knew only the thesis controller: it keeps it (the default changed since).
    assert settings.controller == "thesis" and BraceSettings().controller == "phase_learning"
    assert upgrade_profile(upgrade_profile(v1)) == upgrade_profile(v1)
    with pytest.raises(ValueError, match="unknown"):
        upgrade_profile({"controller": {"gamma": 1.0}})


def test_a_profile_export_runs_the_patient_it_describes(tmp_path) -> None:
    gait = io.StringIO()
    normative_gait(duration_s=3.3, body_weight_kg=70.0).write_csv(gait)
    content = gait.getvalue().encode()
    upload = InputFile("walk.csv", content)
    export = {
        "format": "kneebrace-profile",
        "format_version": 1,
        "code": "P-7",
        "profile": {
            "format_version": 2,
            "knee_side": "left",
            "body_weight_kg": 70.0,
            "gait": {
                "source": "upload",
                "sha256": upload.sha256,
                "file_name": "walk.csv",
                "format": "csv",
            },
            "settings": {"priority_r": 0.5, "f_max_n": 60.0},
        },
        "files": {
            upload.sha256: {
                "kind": "gait-csv",
                "file_name": "walk.csv",
                "content": content.decode(),
            }
        },
    }
    path = tmp_path / "export.json"
    path.write_text(json.dumps(export))
    patient, settings = read_profile_export(path)
    assert patient == Patient(
        code="P-7", knee_side="left", body_weight_kg=70.0, gait=upload, gait_format="csv"
    )
    assert settings == BraceSettings(priority_r=0.5, f_max_n=60.0)
    export["files"][upload.sha256]["content"] = content.decode() + "0,0,0,0\n"
    path.write_text(json.dumps(export))
    with pytest.raises(KneebraceDataError, match="does not match its sha256"):
        read_profile_export(path)


def test_summary_names_everything_that_determined_the_run() -> None:
    upload = InputFile(
        "knee_ap.csv", Patient().laxity_data("deficient").ap.to_csv(index=False).encode()
    )
    patient = Patient(code="P-9", deficient_ap=upload)
    summary = simulate_patient(patient, BraceSettings(), duration_s=2.2).summary.to_dict()
    assert summary["sources"]["deficient_ap"] == {
        "name": "knee_ap.csv",
        "sha256": upload.sha256,
        "built_in": False,
    }
    assert summary["sources"]["intact_ap"]["name"] == "built-in cadaver knee C926B_R"
    assert set(summary["settings"]) == {f.name for f in dataclasses.fields(BraceSettings)}
    assert summary["software_version"]
    assert summary["patient"] == {"code": "P-9", "knee_side": "right", "body_weight_kg": 87.5}
    # at r = 1 the bound is of AP only: no IE ratio, and the reason says why
    assert summary["pct_of_oracle"]["ie"] is None
    assert "prioritised DOF only" in summary["pct_of_oracle_reason"]["ie"]
    assert summary["pct_of_oracle"]["ap"] is not None


def test_gait_cycle_type_checks_its_strides() -> None:
    with pytest.raises(ValueError, match="stride_starts"):
        GaitCycle("x", 1000.0, np.zeros(10), np.zeros(10), np.zeros(10), stride_starts=(1,))
