"""The thesis's published numbers, once (kneebrace/data/thesis_reference.csv)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from kneebrace.reference import (
    REFERENCE_COLUMNS,
    thesis_by_angle,
    thesis_recoveries,
    thesis_reference,
    thesis_value,
)

THESIS_TEXT = Path(__file__).resolve().parents[3] / "shared" / "reference"
THESIS_FILE = "thesis_knee_brace_ilc.txt"


def _thesis_text() -> str:
    for folder in (THESIS_TEXT, Path("/work/shared/reference")):
        if (folder / THESIS_FILE).exists():
            return (folder / THESIS_FILE).read_text(encoding="utf-8")
    pytest.fail(f"the thesis text {THESIS_FILE} is not in shared/reference")


def test_every_row_is_complete_and_unique() -> None:
    rows = thesis_reference()
    assert len(rows) == 32
    keys = [(r.quantity, r.case, r.flexion_deg, r.dof) for r in rows]
    assert len({(q, c, "gait" if f != f else f, d) for q, c, f, d in keys}) == len(keys)
    units = {"fit_rmse": {"ap": "mm", "ie": "deg"}, "fit_rmse_load": {"ap": "N", "ie": "N*mm"}}
    for r in rows:
        assert r.source.startswith(("Table ", "Sec. "))
        assert r.unit == units.get(r.quantity, {"ap": "%", "ie": "%"})[r.dof]
        assert r.value >= 0


def test_every_number_is_printed_in_its_table_or_section() -> None:
    # Each value appears in the thesis text after the heading or caption that the row names.
    text = _thesis_text()
    for r in thesis_reference():
        label = r.source.removeprefix("Sec. ")
        anchor = (
            f"{label}:"
            if r.source.startswith("Table")
            else re.compile(rf"^{re.escape(label)} ", re.M)
        )
        if isinstance(anchor, str):
            # a table's numbers stand just before its caption
            end = text.index(anchor)
            window = text[max(0, end - 600) : end]
        else:
            match = anchor.search(text)
            assert match is not None, r.source
            window = text[match.start() : match.start() + 6000]
        printed = f"{r.value:g}" if r.unit != "%" else f"{r.value:.1f}%"
        assert printed in window, (r, printed)


def test_the_grouped_lookups_read_the_same_rows() -> None:
    # thesis_recoveries feeds the experiments' report and results.json, thesis_by_angle the
    # validation report; both are views of thesis_reference().
    recoveries = thesis_recoveries()
    assert recoveries["gait_r1"] == {"first_ap": 60.5, "first_ie": 16.1, "ap": 75.5, "ie": 19.5}
    assert all({"ap", "ie"} <= set(numbers) for numbers in recoveries.values())
    assert thesis_by_angle("fit_rmse", "intact")["ie"] == {
        "0": 0.06,
        "30": 1.35,
        "60": 1.06,
        "90": 1.16,
    }


def test_lookups_refuse_ambiguous_or_missing_values() -> None:
    assert thesis_value("fit_rmse", "intact", "ap", 60.0) == 0.64
    with pytest.raises(KeyError):
        thesis_value("fit_rmse", "intact", "ap")  # four angles
    with pytest.raises(KeyError):
        thesis_value("recovery_last_2s", "no_such_run", "ap")
    assert REFERENCE_COLUMNS[0] == "source" and REFERENCE_COLUMNS[-2:] == ("value", "unit")
