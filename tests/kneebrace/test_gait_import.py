"""Importers of measured gait: CSV tables and OpenSim motion files, including malformed files."""

from __future__ import annotations

import io
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kneebrace.errors import KneebraceDataError
from kneebrace.gait import GaitProfile, normative_at_phase, normative_gait
from kneebrace.gait_import import read_gait_csv
from kneebrace.gait_motion import read_opensim_mot
from tests.utils import assert_close

OPENSIM_NORMAL_GAIT = Path("/work/shared/data/external/normal_gait.mot")


def _csv(time_s: np.ndarray, **columns: np.ndarray) -> str:
    names = ["time_s", *columns]
    rows = [",".join(names)]
    for i, t in enumerate(time_s):
        rows.append(",".join([repr(float(t))] + [repr(float(columns[c][i])) for c in columns]))
    return "\n".join(rows) + "\n"


def _mot(time_s: np.ndarray, *, in_degrees: str | None = "yes", **columns: np.ndarray) -> str:
    header = ["walk", "version=1", f"nRows={time_s.size}", f"nColumns={len(columns) + 1}"]
    if in_degrees is not None:
        header.append(f"inDegrees={in_degrees}")
    lines = [*header, "endheader", "\t".join(["time", *columns])]
    for i, t in enumerate(time_s):
        lines.append("\t".join([f"{t:.6f}"] + [f"{columns[c][i]:.8f}" for c in columns]))
    return "\n".join(lines) + "\n"


def _problems(error: pytest.ExceptionInfo[KneebraceDataError]) -> list[tuple[object, ...]]:
    return [(p.file, p.row, p.column) for p in error.value.problems]


# every importer gets a file in its own format with the same flexion signal -------------------

Writer = Callable[[np.ndarray, np.ndarray], str]


def _csv_flexion(time_s: np.ndarray, flexion_deg: np.ndarray) -> str:
    _, ap, ie = normative_at_phase(np.mod(time_s / 1.1, 1.0) * 100.0)
    return _csv(time_s, flexion_deg=flexion_deg, ap_force_n=ap, ie_torque_nmm=ie)


def _mot_flexion(time_s: np.ndarray, flexion_deg: np.ndarray) -> str:
    return _mot(time_s, knee_angle_r=-flexion_deg)


IMPORTERS = {
    "csv": (read_gait_csv, _csv_flexion, "flexion_deg", "time_s"),
    "mot": (read_opensim_mot, _mot_flexion, "knee_angle_r", "time"),
}


def _read(kind: str, text: str, **options: Any) -> GaitProfile:
    reader = IMPORTERS[kind][0]
    if kind == "mot":
        options = {"fill_missing": "normative", "body_weight_kg": 87.5, **options}
    return reader(io.StringIO(text), file_name=f"walk.{kind}", **options)


@pytest.mark.parametrize("kind", IMPORTERS)
def test_importer_recovers_normative_flexion_and_stride(kind: str) -> None:
    truth = normative_gait(duration_s=5.0, rate_hz=100.0)
    text = IMPORTERS[kind][1](truth.time_s, truth.flexion_deg)
    profile = _read(kind, text, rate_hz=100.0, interpolation="cubic")
    assert profile.source == f"walk.{kind}"
    assert_close(profile.time_s, truth.time_s, atol=1e-9)
    assert_close(profile.flexion_deg, truth.flexion_deg, atol=1e-6)
    assert profile.stride_time_s is not None
    assert_close(profile.stride_time_s, 1.1, rtol=0.01)
    wrapped = np.mod(profile.gait_phase_pct - truth.gait_phase_pct + 50.0, 100.0) - 50.0
    assert np.all(np.abs(wrapped) < 1.0)  # phase within 1 % of the stride
    assert_close(profile.ap_force_n, truth.ap_force_n, atol=25.0)


@pytest.mark.parametrize("kind", IMPORTERS)
@pytest.mark.parametrize("interpolation", ["linear", "cubic"])
def test_importer_resamples_to_the_simulation_rate(kind: str, interpolation: str) -> None:
    time_s = np.array([0.0, 0.1, 0.25, 0.3, 0.5])  # non-uniform
    flexion = 10.0 + 40.0 * time_s  # linear: both interpolations are exact
    profile = _read(
        kind,
        IMPORTERS[kind][1](time_s, flexion),
        rate_hz=1000.0,
        stride_time_s=1.1,
        interpolation=interpolation,
    )
    assert profile.n_samples == 501
    assert_close(profile.flexion_deg, 10.0 + 40.0 * profile.time_s, atol=1e-9)
    assert_close(np.diff(profile.time_s), 1e-3)


@pytest.mark.parametrize("kind", IMPORTERS)
def test_cubic_resampling_does_not_overshoot(kind: str) -> None:
    time_s = np.linspace(0.0, 0.6, 7)
    flexion = np.array([0.0, 0.0, 0.0, 90.0, 90.0, 90.0, 90.0])  # a step at the range limits
    text = IMPORTERS[kind][1](time_s, flexion)
    profile = _read(kind, text, rate_hz=500.0, stride_time_s=1.1, interpolation="cubic")
    assert profile.flexion_deg.min() >= 0.0 and profile.flexion_deg.max() <= 90.0


@pytest.mark.parametrize("kind", IMPORTERS)
def test_malformed_time_is_reported_with_row_and_column(kind: str) -> None:
    time_s = np.array([0.0, 0.1, 0.1, 0.3, 0.2])
    flexion = np.full(5, 20.0)
    with pytest.raises(KneebraceDataError) as error:
        _read(kind, IMPORTERS[kind][1](time_s, flexion))
    time_column = IMPORTERS[kind][3]
    assert _problems(error) == [
        (f"walk.{kind}", 3, time_column),
        (f"walk.{kind}", 5, time_column),
    ]
    assert "does not increase" in str(error.value) and "row 3" in str(error.value)


@pytest.mark.parametrize("kind", IMPORTERS)
def test_flexion_outside_range_is_reported(kind: str) -> None:
    time_s = np.linspace(0.0, 0.4, 5)
    flexion = np.array([5.0, -3.0, 20.0, 95.0, 30.0])
    with pytest.raises(KneebraceDataError) as error:
        _read(kind, IMPORTERS[kind][1](time_s, flexion))
    column = IMPORTERS[kind][2]
    rows = [p for p in _problems(error) if p[1] is not None]
    assert rows == [(f"walk.{kind}", 2, column), (f"walk.{kind}", 4, column)]
    assert "outside the operating range" in str(error.value)
    if kind == "mot":  # a motion file's knee angle may be negative in flexion: the hint says so
        assert "read as negative in flexion (detected)" in str(error.value)


@pytest.mark.parametrize("kind", IMPORTERS)
def test_too_short_file_is_rejected(kind: str) -> None:
    with pytest.raises(KneebraceDataError, match="at least 4 data rows"):
        _read(kind, IMPORTERS[kind][1](np.array([0.0, 0.1]), np.array([5.0, 6.0])))


@pytest.mark.parametrize("kind", IMPORTERS)
def test_non_numeric_and_non_finite_cells_are_reported(kind: str) -> None:
    time_s = np.linspace(0.0, 0.4, 5)
    text = IMPORTERS[kind][1](time_s, np.full(5, 20.0))
    lines = text.splitlines()
    first_data = next(i for i, line in enumerate(lines) if line.startswith(("0.0,", "0.000000")))
    separator = "," if kind == "csv" else "\t"
    bad = {1: "abc", 3: "inf"}
    for row, value in bad.items():
        cells = lines[first_data + row - 1].split(separator)
        cells[1] = value
        lines[first_data + row - 1] = separator.join(cells)
    with pytest.raises(KneebraceDataError) as error:
        _read(kind, "\n".join(lines) + "\n")
    column = IMPORTERS[kind][2]
    assert _problems(error) == [(f"walk.{kind}", 1, column), (f"walk.{kind}", 3, column)]
    assert "'abc' is not a number" in str(error.value)
    assert "not finite" in str(error.value)


# CSV specifics --------------------------------------------------------------------------------


def test_csv_in_percent_body_weight() -> None:
    time_s = np.linspace(0.0, 0.3, 4)
    text = _csv(
        time_s,
        flexion_deg=np.full(4, 10.0),
        ap_force_pct_bw=np.array([0.0, -10.0, -20.0, 5.0]),
        ie_torque_pct_bw_m=np.array([0.0, 0.5, 1.0, -0.5]),
    )
    profile = read_gait_csv(io.StringIO(text), rate_hz=10.0, body_weight_kg=80.0, stride_time_s=1.0)
    body_weight_n = 80.0 * 9.81
    assert_close(profile.ap_force_n, np.array([0.0, -10.0, -20.0, 5.0]) / 100 * body_weight_n)
    assert_close(profile.ie_torque_nmm, np.array([0.0, 0.5, 1.0, -0.5]) / 100 * body_weight_n * 1e3)
    assert profile.body_weight_kg == 80.0


def test_csv_missing_columns_are_errors_naming_them() -> None:
    text = _csv(np.linspace(0.0, 0.3, 4), flexion_deg=np.full(4, 10.0))
    with pytest.raises(KneebraceDataError) as error:
        read_gait_csv(io.StringIO(text), file_name="upload.csv")
    assert _problems(error) == [
        ("upload.csv", None, "ap_force_n"),
        ("upload.csv", None, "ie_torque_nmm"),
    ]
    assert "ap_force_pct_bw" in str(error.value) and "fill_missing" in str(error.value)
    no_time = "flexion_deg,ap_force_n,ie_torque_nmm\n" + "10,0,0\n" * 4
    with pytest.raises(KneebraceDataError) as error:
        read_gait_csv(io.StringIO(no_time), file_name="upload.csv")
    assert _problems(error) == [("upload.csv", None, "time_s")]


def test_csv_percent_column_needs_body_weight_and_not_both_units() -> None:
    time_s = np.linspace(0.0, 0.3, 4)
    zeros = np.zeros(4)
    text = _csv(time_s, flexion_deg=zeros + 5, ap_force_pct_bw=zeros, ie_torque_nmm=zeros)
    with pytest.raises(KneebraceDataError) as error:
        read_gait_csv(io.StringIO(text), file_name="a.csv")
    assert _problems(error) == [("a.csv", None, "ap_force_pct_bw")]
    both = _csv(
        time_s, flexion_deg=zeros + 5, ap_force_n=zeros, ap_force_pct_bw=zeros, ie_torque_nmm=zeros
    )
    with pytest.raises(KneebraceDataError, match="either"):
        read_gait_csv(io.StringIO(both), body_weight_kg=80.0)


def test_csv_loads_beyond_the_hard_limit_are_reported() -> None:
    time_s = np.linspace(0.0, 0.3, 4)
    text = _csv(
        time_s,
        flexion_deg=np.full(4, 10.0),
        ap_force_n=np.array([0.0, -850.0, 0.0, 0.0]),
        ie_torque_nmm=np.array([0.0, 0.0, 0.0, 26_000.0]),
    )
    with pytest.raises(KneebraceDataError) as error:
        read_gait_csv(io.StringIO(text), file_name="heavy.csv")
    assert _problems(error) == [("heavy.csv", 2, "ap_force_n"), ("heavy.csv", 4, "ie_torque_nmm")]
    # %BW loads are checked after conversion, under the column the user wrote
    pct = _csv(
        time_s,
        flexion_deg=np.full(4, 10.0),
        ap_force_pct_bw=np.array([0.0, -100.0, 0.0, 0.0]),
        ie_torque_nmm=np.zeros(4),
    )
    with pytest.raises(KneebraceDataError) as error:
        read_gait_csv(io.StringIO(pct), file_name="pct.csv", body_weight_kg=87.5)
    assert _problems(error) == [("pct.csv", 2, "ap_force_pct_bw")]


def test_csv_missing_loads_filled_from_normative_at_the_same_phase() -> None:
    truth = normative_gait(duration_s=4.0, rate_hz=100.0, body_weight_kg=70.0)
    text = _csv(truth.time_s, flexion_deg=truth.flexion_deg)
    profile = read_gait_csv(
        io.StringIO(text), rate_hz=100.0, body_weight_kg=70.0, fill_missing="normative"
    )
    wrapped = np.mod(profile.gait_phase_pct - truth.gait_phase_pct + 50.0, 100.0) - 50.0
    assert np.all(np.abs(wrapped) < 1.0)
    _, ap_expected, ie_expected = normative_at_phase(profile.gait_phase_pct, body_weight_kg=70.0)
    assert_close(profile.ap_force_n, ap_expected)
    assert_close(profile.ie_torque_nmm, ie_expected)
    with pytest.raises(KneebraceDataError, match="body_weight_kg"):
        read_gait_csv(io.StringIO(text), rate_hz=100.0, fill_missing="normative")


def test_csv_file_on_disk_uses_its_base_name(tmp_path: Path) -> None:
    path = tmp_path / "patient_07.csv"
    normative_gait(duration_s=3.0, rate_hz=200.0).write_csv(path)
    profile = read_gait_csv(path, rate_hz=200.0)
    assert profile.source == "patient_07.csv"
    assert_close(
        profile.ie_torque_nmm,
        normative_gait(duration_s=3.0, rate_hz=200.0).ie_torque_nmm,
        atol=1e-5,
    )
    path.write_text("time_s,flexion_deg,ap_force_n,ie_torque_nmm\n0,1,2\n", encoding="utf-8")
    with pytest.raises(KneebraceDataError) as error:
        read_gait_csv(path)
    assert all(problem.file == "patient_07.csv" for problem in error.value.problems)


# OpenSim specifics ----------------------------------------------------------------------------

FILLED: dict[str, Any] = {"fill_missing": "normative", "body_weight_kg": 87.5}


def test_mot_in_radians_and_left_knee() -> None:
    time_s = np.linspace(0.0, 0.5, 6)
    flexion = np.array([5.0, 10.0, 20.0, 40.0, 60.0, 30.0])
    text = _mot(
        time_s, in_degrees="no", knee_angle_l=-np.radians(flexion), hip_flexion_l=np.zeros(6)
    )
    profile = read_opensim_mot(
        io.StringIO(text),
        rate_hz=10.0,
        stride_time_s=1.0,
        fill_missing="normative",
        body_weight_kg=87.5,
    )
    assert_close(profile.flexion_deg, flexion, atol=1e-6)


def test_mot_knee_side_problems() -> None:
    time_s = np.linspace(0.0, 0.5, 6)
    angle = -np.full(6, 10.0)
    none = _mot(time_s, hip_flexion_r=angle)
    with pytest.raises(KneebraceDataError) as error:
        read_opensim_mot(io.StringIO(none), file_name="x.mot", **FILLED)
    assert _problems(error) == [("x.mot", None, "knee_angle_r")]
    assert "unknown knee side" in str(error.value)
    both = _mot(time_s, knee_angle_r=angle, knee_angle_l=angle)
    with pytest.raises(KneebraceDataError, match="side='r' or side='l'"):
        read_opensim_mot(io.StringIO(both), file_name="x.mot", **FILLED)
    with pytest.raises(KneebraceDataError) as error:
        read_opensim_mot(
            io.StringIO(_mot(time_s, knee_angle_r=angle)), side="l", file_name="x.mot", **FILLED
        )
    assert _problems(error) == [("x.mot", None, "knee_angle_l")]


def test_mot_header_problems() -> None:
    time_s = np.linspace(0.0, 0.5, 6)
    angle = -np.full(6, 10.0)
    with pytest.raises(KneebraceDataError, match="inDegrees"):
        read_opensim_mot(io.StringIO(_mot(time_s, in_degrees=None, knee_angle_r=angle)))
    no_end = _mot(time_s, knee_angle_r=angle).replace("endheader\n", "")
    with pytest.raises(KneebraceDataError, match="endheader"):
        read_opensim_mot(io.StringIO(no_end))
    ragged = _mot(time_s, knee_angle_r=angle).rstrip("\n") + "\t1.0\n"
    with pytest.raises(KneebraceDataError) as error:
        read_opensim_mot(io.StringIO(ragged), file_name="r.mot", **FILLED)
    assert _problems(error) == [("r.mot", 6, None)]


def test_mot_without_loads_is_an_error_unless_filled() -> None:
    # 0.4 s: shorter than the shortest stride (0.5 s) and than two strides, so no stride at all
    time_s = np.linspace(0.0, 0.4, 6)
    text = _mot(time_s, knee_angle_r=-np.full(6, 10.0))
    with pytest.raises(KneebraceDataError, match="stride is unknown"):
        read_opensim_mot(io.StringIO(text), fill_missing="normative", body_weight_kg=80.0)
    with pytest.raises(KneebraceDataError, match="fill_missing"):
        read_opensim_mot(io.StringIO(text), stride_time_s=1.0)


@pytest.mark.skipif(not OPENSIM_NORMAL_GAIT.exists(), reason="shared reference data not present")
def test_real_opensim_file() -> None:
    # one cycle in 1 s (opensim-core tutorial 4), starting at heel strike
    profile = read_opensim_mot(
        OPENSIM_NORMAL_GAIT,
        side="r",
        rate_hz=100.0,
        stride_time_s=1.0,
        fill_missing="normative",
        body_weight_kg=75.0,
    )
    assert profile.n_samples == 101 and profile.source == "normal_gait.mot"
    assert_close(profile.flexion_deg[0], 3.94)
    assert_close(profile.flexion_deg[72], 58.25)  # swing peak at 72 %
    assert_close(profile.flexion_deg[40], 2.37)  # mid-stance minimum at 40 %
    assert_close(profile.gait_phase_pct[:100], np.arange(100.0), atol=1e-6)
    profile.check_operating_range()
    left = read_opensim_mot(
        OPENSIM_NORMAL_GAIT,
        side="l",
        stride_time_s=1.0,
        fill_missing="normative",
        body_weight_kg=75.0,
    )
    assert_close(left.flexion_deg[0], 8.2)


def test_binary_upload_and_unreadable_files() -> None:
    buffer = io.StringIO()
    normative_gait(duration_s=3.0, rate_hz=100.0).write_csv(buffer)
    upload = io.BytesIO(buffer.getvalue().encode("utf-8"))
    profile = read_gait_csv(upload, file_name="upload.csv", rate_hz=100.0)
    assert profile.stride_time_s is not None
    assert_close(profile.stride_time_s, 1.1, rtol=1e-3)
    with pytest.raises(KneebraceDataError, match="not a readable CSV"):
        read_gait_csv(io.BytesIO(b""), file_name="empty.csv")
    with pytest.raises(KneebraceDataError, match="at least 4 data rows"):
        read_gait_csv(io.StringIO("time_s,flexion_deg,ap_force_n,ie_torque_nmm\n"))


@settings(max_examples=10, deadline=None)
@given(
    file_rate_hz=st.sampled_from([50.0, 100.0, 120.0, 200.0]),
    rate_hz=st.sampled_from([100.0, 250.0, 1000.0]),
    body_weight_kg=st.floats(min_value=40.0, max_value=87.5),
)
def test_csv_round_trip_at_any_rate(
    file_rate_hz: float, rate_hz: float, body_weight_kg: float
) -> None:
    truth = normative_gait(duration_s=3.0, rate_hz=file_rate_hz, body_weight_kg=body_weight_kg)
    buffer = io.StringIO()
    truth.write_csv(buffer)
    profile = read_gait_csv(
        io.StringIO(buffer.getvalue()),
        rate_hz=rate_hz,
        body_weight_kg=body_weight_kg,
        interpolation="cubic",
    )
    _, ap, ie = normative_at_phase(
        np.mod(profile.time_s / 1.1, 1.0) * 100.0, body_weight_kg=body_weight_kg
    )
    # cubic resampling of a smooth signal sampled at >= 50 Hz: within a few % of the peak
    assert np.abs(profile.ap_force_n - ap).max() < 0.05 * np.abs(ap).max()
    assert np.abs(profile.ie_torque_nmm - ie).max() < 0.05 * np.abs(ie).max()
    assert profile.stride_time_s is not None
    assert_close(profile.stride_time_s, 1.1, rtol=0.005)
