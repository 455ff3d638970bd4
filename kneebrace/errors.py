"""Exceptions raised by :mod:`kneebrace`.

Data errors carry *where* (file, row, column, flexion angle) and *what* (reason), so the dashboard
and the REST API can show a clinician exactly which cell of an upload is wrong.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "DataProblem",
    "KneebraceDataError",
    "OperatingRangeError",
]


@dataclass(frozen=True)
class DataProblem:
    """One problem in an input file.

    Attributes
    ----------
    reason:
        Human-readable explanation, e.g. ``"value is not finite"``.
    file:
        File name as given by the user (never a server path), or ``None``.
    row:
        1-based data row number (the header is row 0), or ``None`` for whole-file problems.
    column:
        Column name, or ``None``.
    flexion_deg:
        Flexion angle block the problem belongs to, if any.
    """

    reason: str
    file: str | None = None
    row: int | None = None
    column: str | None = None
    flexion_deg: float | None = None

    def __str__(self) -> str:
        where = []
        if self.file is not None:
            where.append(f"file {self.file!r}")
        if self.row is not None:
            where.append(f"row {self.row}")
        if self.column is not None:
            where.append(f"column {self.column!r}")
        if self.flexion_deg is not None:
            where.append(f"flexion {self.flexion_deg:g} deg")
        prefix = ", ".join(where)
        return f"{prefix}: {self.reason}" if prefix else self.reason

    def as_dict(self) -> dict[str, object]:
        return {
            "file": self.file,
            "row": self.row,
            "column": self.column,
            "flexion_deg": self.flexion_deg,
            "reason": self.reason,
        }


class KneebraceDataError(ValueError):
    """Input data that cannot be used; ``problems`` lists every problem found."""

    def __init__(self, problems: list[DataProblem] | DataProblem) -> None:
        self.problems = [problems] if isinstance(problems, DataProblem) else list(problems)
        if not self.problems:
            raise ValueError("KneebraceDataError needs at least one problem")
        super().__init__("; ".join(str(p) for p in self.problems))


class OperatingRangeError(ValueError):
    """A query outside what the model answers: flexion outside 0-90 deg; an external load on
    the plant or the loop beyond the hard limit (AP +-800 N, IE +-25 000 N*mm,
    ``docs/model.md``); a direct laxity-curve query beyond the knot tables (AP +-400 N,
    IE +-12 500 N*mm; thesis Sec. 3.7). The model never extrapolates silently: the plant
    counts every extrapolated sample (:mod:`kneebrace.extrapolation`)."""
