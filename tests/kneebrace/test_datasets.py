"""Laxity data: default cadaver set and the checks on uploaded CSV files."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from kneebrace.datasets import (
    COLUMNS,
    DEFAULT_DATASET_NAME,
    LaxityData,
    load_default_laxity,
    read_laxity_csv,
    read_laxity_data,
)
from kneebrace.errors import DataProblem, KneebraceDataError
from tests.utils import assert_close

AP_HEADER = "flexion_deg,ap_force_n,ap_displacement_mm"
IE_HEADER = "flexion_deg,ie_torque_nmm,ie_rotation_deg"
GOOD_AP = [
    "0,-50,-3",
    "0,0,0",
    "0,50,2",
    "30,-50,-2",
    "30,0,1",
    "30,50,4",
]


def _csv(header: str, rows: list[str]) -> bytes:
    return ("\n".join([header, *rows]) + "\n").encode()


def _problems(content: bytes, dof: str = "ap", file_name: str = "upload.csv") -> list[DataProblem]:
    with pytest.raises(KneebraceDataError) as info:
        read_laxity_csv(content, file_name=file_name, dof=dof)  # type: ignore[arg-type]
    return info.value.problems


# -- the default data set --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("knee", "ap_rows", "ie_rows"),
    [("intact", (10, 8, 8, 7), (11, 10, 11, 10)), ("deficient", (5,) * 4, (7,) * 4)],
)
def test_default_data_row_counts_match_the_thesis_appendices(knee, ap_rows, ie_rows):
    data = load_default_laxity(knee)
    assert data.name == DEFAULT_DATASET_NAME
    for dof, expected in (("ap", ap_rows), ("ie", ie_rows)):
        assert data.flexion_angles_deg(dof) == (0.0, 30.0, 60.0, 90.0)
        counts = tuple(len(data.block(dof, a)[0]) for a in (0.0, 30.0, 60.0, 90.0))
        assert counts == expected
        assert list(data.table(dof).columns) == list(COLUMNS[dof])


def test_default_intact_data_keep_both_zero_load_readings():
    data = load_default_laxity("intact")
    loads, disps, rows = data.block("ap", 0.0)
    assert_close(np.sort(disps[loads == 0]), [-0.528748403, 0.0])
    loads, disps, _ = data.block("ie", 60.0)
    assert_close(np.sort(disps[loads == 0]), [2.512236383, 4.219844471])
    assert rows[0] == 1  # 1-based data rows


def test_default_deficient_posterior_rows_are_the_rounded_intact_rows():
    intact, deficient = load_default_laxity("intact"), load_default_laxity("deficient")
    for angle in (0.0, 30.0, 60.0, 90.0):
        f_i, x_i, _ = intact.block("ap", angle)
        f_d, x_d, _ = deficient.block("ap", angle)
        for load in (-20.041, -51.597, -99.764):
            assert abs(x_d[f_d == load][0] - x_i[f_i == load][0]) <= 0.05 + 1e-12


# -- reading uploads --------------------------------------------------------------------------


def test_read_good_csv_from_bytes_path_and_file_objects(tmp_path: Path):
    content = _csv(AP_HEADER, GOOD_AP)
    path = tmp_path / "ap.csv"
    path.write_bytes(content)
    frames = [
        read_laxity_csv(content, file_name="ap.csv", dof="ap"),
        read_laxity_csv(path, file_name="ap.csv", dof="ap"),
        read_laxity_csv(str(path), file_name="ap.csv", dof="ap"),
        read_laxity_csv(io.BytesIO(b"\xef\xbb\xbf" + content), file_name="ap.csv", dof="ap"),
        read_laxity_csv(io.StringIO(content.decode()), file_name="ap.csv", dof="ap"),
    ]
    for frame in frames:
        assert list(frame.columns) == list(COLUMNS["ap"])
        assert_close(frame.to_numpy(), [[float(v) for v in r.split(",")] for r in GOOD_AP])


@pytest.mark.parametrize(
    ("cell", "reason"),
    [
        ("nan", "not finite"),
        ("inf", "not finite"),
        ("-inf", "not finite"),
        ("abc", "not a number"),
        ("", "empty"),
    ],
)
def test_bad_cell_names_file_row_column_and_angle(cell, reason):
    rows = list(GOOD_AP)
    rows[4] = f"30,0,{cell}"  # data row 5
    problems = _problems(_csv(AP_HEADER, rows), file_name="knee_ap.csv")
    assert len(problems) == 1
    (p,) = problems
    assert (p.file, p.row, p.column, p.flexion_deg) == (
        "knee_ap.csv",
        5,
        "ap_displacement_mm",
        30.0,
    )
    assert reason in p.reason


def test_every_problem_is_reported_not_just_the_first():
    rows = list(GOOD_AP)
    rows[0] = "0,-500,-3"  # load out of range, row 1
    rows[2] = "0,50,x"  # non-numeric, row 3
    rows[3] = "95,-50,-2"  # angle out of range, row 4
    problems = _problems(_csv(AP_HEADER, rows))
    where = {(p.row, p.column) for p in problems}
    assert {(1, "ap_force_n"), (3, "ap_displacement_mm"), (4, "flexion_deg")} <= where
    by_row = {p.row: p for p in problems if p.row in (1, 4)}
    assert by_row[1].flexion_deg == 0.0 and "operating range" in by_row[1].reason
    assert by_row[4].flexion_deg == 95.0 and "outside 0-90" in by_row[4].reason


def test_ie_torque_beyond_operating_range_is_rejected():
    rows = ["0,-5000,-3", "0,13000,2", "30,-5000,-2", "30,5000,4"]
    (p,) = _problems(_csv(IE_HEADER, rows), dof="ie")
    assert (p.row, p.column, p.flexion_deg) == (2, "ie_torque_nmm", 0.0)


@pytest.mark.parametrize(
    ("header", "missing", "extra"),
    [
        ("flexion_deg,ap_force_n", {"ap_displacement_mm"}, set()),
        ("flexion_deg,ap_force_n,ap_displacement_mm,comment", set(), {"comment"}),
        ("flexion_deg,ap_force_kn,ap_displacement_mm", {"ap_force_n"}, {"ap_force_kn"}),
        (
            "flexion_deg,ie_torque_nmm,ie_rotation_deg",
            {"ap_force_n", "ap_displacement_mm"},
            {"ie_torque_nmm", "ie_rotation_deg"},
        ),
    ],
)
def test_missing_extra_and_wrong_columns_are_named(header, missing, extra):
    width = len(header.split(","))
    rows = [",".join(["0"] * width), ",".join(["1"] * width)]
    problems = _problems(_csv(header, rows))
    named_missing = {p.column for p in problems if p.reason == "missing column"}
    named_extra = {p.column for p in problems if p.reason.startswith("unexpected column")}
    assert named_missing == missing
    assert named_extra == extra
    assert all(p.file == "upload.csv" for p in problems)


def test_row_with_wrong_number_of_cells_is_named():
    rows = list(GOOD_AP)
    rows[1] = "0,0,0,7"
    problems = _problems(_csv(AP_HEADER, rows))
    assert [(p.row, p.column) for p in problems] == [(2, None)]


def test_too_few_points_and_too_few_angles():
    problems = _problems(_csv(AP_HEADER, ["0,-50,-3", "0,-50,-2.9", "30,0,1", "30,50,4"]))
    (p,) = problems
    assert (p.row, p.column, p.flexion_deg) == (1, "ap_force_n", 0.0)
    assert "at least 2 distinct loads" in p.reason
    (q,) = _problems(_csv(AP_HEADER, ["30,-50,-2", "30,0,1", "30,50,4"]))
    assert q.column == "flexion_deg" and "at least 2 flexion angles" in q.reason


def test_non_monotone_data_name_the_row_that_decreases():
    rows = list(GOOD_AP)
    rows[5] = "30,50,-1"  # row 6: 4 mm -> -1 mm although the load rises
    (p,) = _problems(_csv(AP_HEADER, rows))
    assert (p.row, p.column, p.flexion_deg) == (6, "ap_displacement_mm", 30.0)
    assert "row 5" in p.reason and "decreases" in p.reason


def test_small_decrease_within_noise_is_accepted():
    # The default IE data at 0 deg decrease by 0.03 deg (rig noise); that must stay readable.
    rows = ["0,-5000,-2.84", "0,0,-2.87", "0,5000,-2.74", "30,-5000,-10", "30,5000,9"]
    frame = read_laxity_csv(_csv(IE_HEADER, rows), file_name="ie.csv", dof="ie")
    assert frame.shape == (5, 3)


def test_empty_and_implausible_files():
    (p,) = _problems(b"")
    assert p.file == "upload.csv" and p.row is None
    (r,) = _problems(_csv(AP_HEADER, ["0,-50,-3", "0,50,200", "30,-50,-2", "30,50,4"]))
    assert (r.row, r.column) == (2, "ap_displacement_mm") and "plausible" in r.reason


def test_read_laxity_data_reports_problems_of_both_files():
    ap = _csv(AP_HEADER, ["0,-50,-3", "0,50,nan", "30,-50,-2", "30,50,4"])
    ie = _csv(IE_HEADER, ["0,-5000,-3", "0,5000,2", "30,-5000,-2", "30,5000,4x"])
    with pytest.raises(KneebraceDataError) as info:
        read_laxity_data("patient 7", ap, ie, ap_file_name="a.csv", ie_file_name="i.csv")
    assert {(p.file, p.row) for p in info.value.problems} == {("a.csv", 2), ("i.csv", 4)}


def test_laxity_data_checks_frames_built_in_code():
    frame = pd.DataFrame(
        [[0, -50, -3], [0, 50, np.inf], [30, -50, -2], [30, 50, 4]], columns=list(COLUMNS["ap"])
    )
    good_ie = load_default_laxity("intact").ie
    with pytest.raises(KneebraceDataError) as info:
        LaxityData("x", frame, good_ie, ap_file="mine.csv")
    (p,) = info.value.problems
    assert (p.file, p.row, p.column) == ("mine.csv", 2, "ap_displacement_mm")
