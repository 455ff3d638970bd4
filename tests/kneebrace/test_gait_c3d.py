"""C3D gait import: Plug-in Gait knee angles (and moments) through the one gait reader."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kneebrace.cli import main
from kneebrace.errors import KneebraceDataError
from kneebrace.gait import normative_at_phase, normative_gait
from kneebrace.gait_c3d import c3d_knee_sides, read_c3d_knee
from kneebrace.gait_import import gait_format, read_gait_file
from kneebrace.gait_motion import read_c3d
from kneebrace.patient import InputFile, Patient
from tests.c3d_files import knee_angles, one_stride_c3d, write_c3d
from tests.utils import assert_close


def _flexion(n: int = 101) -> np.ndarray:
    return normative_gait(duration_s=1.0, rate_hz=n - 1.0, stride_time_s=1.0).flexion_deg


def test_angles_and_moments_read_back_with_their_units() -> None:
    content = one_stride_c3d()
    knee = read_c3d_knee(content, file_name="walk.c3d", side="r")
    assert knee.rate_hz == 100.0 and knee.time_s.shape == (101,) and knee.time_s[-1] == 1.0
    assert_close(knee.flexion_deg, _flexion().astype(np.float32), atol=1e-6)
    assert_close(knee.knee_angles_deg[:, 1], 2.0)
    assert knee.knee_moment_nmm is not None
    assert_close(knee.knee_moment_nmm[[0, -1], 0], [-3e4, 4e4], rtol=1e-6)
    left = read_c3d_knee(content, side="l")
    assert left.knee_moment_nmm is not None
    assert_close(left.knee_moment_nmm, 2.0 * knee.knee_moment_nmm)
    assert c3d_knee_sides(content) == ("l", "r")


@pytest.mark.parametrize(
    ("units", "factor"), [("Nmm", 1.0), ("Nm", 1000.0), ("Nmm/kg", 70.0), ("Nm/kg", 70000.0)]
)
def test_moment_units_are_converted_to_nmm(units: str, factor: float) -> None:
    moment = np.tile([1.5, -2.0, 0.25], (5, 1))
    content = write_c3d(
        {"RKneeAngles": knee_angles(np.linspace(0, 40, 5)), "RKneeMoment": moment},
        rate_hz=50.0,
        moment_units=units,
    )
    knee = read_c3d_knee(content, body_weight_kg=70.0)
    assert knee.knee_moment_nmm is not None
    assert_close(knee.knee_moment_nmm, factor * moment, rtol=1e-6)


def test_radians_are_converted_and_units_are_checked() -> None:
    flexion = np.radians(np.linspace(5.0, 60.0, 6))
    content = write_c3d({"LKneeAngles": knee_angles(flexion)}, rate_hz=10.0, angle_units="rad")
    assert_close(read_c3d_knee(content).flexion_deg, np.linspace(5.0, 60.0, 6), rtol=1e-6)
    bad = write_c3d({"LKneeAngles": knee_angles(flexion)}, rate_hz=10.0, angle_units="grad")
    with pytest.raises(KneebraceDataError, match="angle units") as error:
        read_c3d_knee(bad, file_name="x.c3d")
    assert error.value.problems[0].column == "POINT:ANGLE_UNITS"
    per_kg = write_c3d(
        {"LKneeAngles": knee_angles(flexion), "LKneeMoment": knee_angles(flexion)},
        rate_hz=10.0,
        moment_units="Nmm/kg",
    )
    with pytest.raises(KneebraceDataError, match="body weight"):
        read_c3d_knee(per_kg)
    assert read_c3d_knee(per_kg, with_moments=False).knee_moment_nmm is None


def test_side_choice_missing_knee_gaps_and_non_c3d_are_named() -> None:
    content = one_stride_c3d()
    with pytest.raises(KneebraceDataError, match="both knees"):
        read_c3d_knee(content, file_name="w.c3d")
    no_knee = write_c3d({"LASI": np.ones((5, 3))}, rate_hz=10.0)
    with pytest.raises(KneebraceDataError, match="LASI") as error:
        read_c3d_knee(no_knee, file_name="m.c3d")
    assert error.value.problems[0].file == "m.c3d"
    one = write_c3d({"RKneeAngles": knee_angles(np.linspace(0, 40, 5))}, rate_hz=10.0)
    with pytest.raises(KneebraceDataError, match="'l' knee") as error:
        read_c3d_knee(one, side="l", file_name="r.c3d")
    assert error.value.problems[0].column == "LKneeAngles"
    gaps = write_c3d(
        {"RKneeAngles": knee_angles(np.linspace(0, 40, 6))},
        rate_hz=10.0,
        invalid={"RKneeAngles": [2, 4]},
    )
    with pytest.raises(KneebraceDataError) as error:
        read_c3d_knee(gaps, file_name="g.c3d")
    assert [(p.file, p.row, p.column) for p in error.value.problems] == [
        ("g.c3d", 3, "RKneeAngles"),
        ("g.c3d", 5, "RKneeAngles"),
    ]
    with pytest.raises(KneebraceDataError, match="not a readable C3D") as error:
        read_c3d_knee(b"time_s,flexion_deg\n0,1\n", file_name="fake.c3d")
    assert error.value.problems[0].file == "fake.c3d"


def test_one_stride_c3d_is_a_periodic_cycle_with_normative_loads() -> None:
    content = one_stride_c3d()
    assert gait_format("WALK.C3D") == "c3d"
    right = read_gait_file(
        io.BytesIO(content), file_name="walk.c3d", body_weight_kg=80.0, knee_side="right"
    )
    assert right.n_samples == 1000 and right.n_strides == 1
    assert right.details == "C3D, right knee angles, normative loads"
    # flexion is the file's (resampled from 100 Hz), the loads the normative ones at its phase
    grid = np.arange(1000) / 1000.0
    assert_close(right.flexion_deg, np.interp(grid, np.arange(101) / 100.0, _flexion()), atol=1e-4)
    phase = grid * 100.0
    _, ap, ie = normative_at_phase(phase, body_weight_kg=80.0)
    assert_close(right.ap_force_n, ap, atol=1e-9)
    assert_close(right.ie_torque_nmm, ie, atol=1e-9)
    left = read_gait_file(content, file_name="walk.c3d", body_weight_kg=80.0, knee_side="left")
    assert "left knee" in left.details
    assert_close(np.roll(left.flexion_deg, 500), right.flexion_deg, atol=0.5)
    # a file with one knee uses it whatever the patient's side
    single = one_stride_c3d(both=False)
    assert (
        "right knee"
        in read_gait_file(single, file_name="s.c3d", body_weight_kg=80.0, knee_side="left").details
    )


def test_flexion_sign_is_detected_or_given_as_for_motion_files() -> None:
    negative = one_stride_c3d(both=False, sign=-1.0)
    auto = read_gait_file(negative, file_name="n.c3d", body_weight_kg=80.0)
    positive = read_gait_file(one_stride_c3d(both=False), file_name="p.c3d", body_weight_kg=80.0)
    assert_close(auto.flexion_deg, positive.flexion_deg, atol=1e-9)
    with pytest.raises(KneebraceDataError, match="choose flexion sign 'negative'"):
        read_gait_file(negative, file_name="n.c3d", body_weight_kg=80.0, flexion_sign="positive")
    with pytest.raises(KneebraceDataError, match="normative"):
        read_c3d(negative, file_name="n.c3d")  # loads are never read from a C3D file


def test_patient_runs_a_c3d_gait_and_records_its_source() -> None:
    patient = Patient(
        code="P-3", knee_side="left", gait=InputFile("lab.c3d", one_stride_c3d()), gait_format="c3d"
    )
    cycle = patient.gait_cycle()
    assert "left knee" in cycle.details and cycle.n_strides == 1
    assert patient.sources()["gait"].name.startswith("lab.c3d")


def test_cli_simulates_a_c3d_gait(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "walk.c3d"
    path.write_bytes(one_stride_c3d())
    args = ["simulate", "--gait", str(path), "--knee-side", "left", "--duration", "2", "--json"]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["sources"]["gait"]["name"] == "walk.c3d"
    assert summary["sources"]["gait"]["built_in"] is False


@settings(max_examples=300, deadline=None)
@given(
    data=st.one_of(
        st.binary(max_size=3000),
        st.builds(
            lambda cut, flip: _damaged(cut, flip),
            st.integers(0, 4000),
            st.lists(st.integers(0, 4095), max_size=8),
        ),
    )
)
def test_damaged_or_random_bytes_give_a_data_error_naming_the_file(data: bytes) -> None:
    try:
        read_gait_file(data, file_name="bad.c3d", body_weight_kg=80.0)
    except KneebraceDataError as error:
        assert all(p.file == "bad.c3d" for p in error.problems)


def _damaged(cut: int, flips: list[int]) -> bytes:
    raw = bytearray(one_stride_c3d(both=False)[:cut] if cut else one_stride_c3d(both=False))
    for i in flips:
        if i < len(raw):
            raw[i] ^= 0xFF
    return bytes(raw)
