"""Laxity data sets: the default cadaver knee and patient uploads (thesis Sec. 3.3.5.1, 3.3.6.1).

A laxity data set is two tables per knee:

* AP: ``flexion_deg, ap_force_n, ap_displacement_mm`` (force N, positive anterior; mm,
  positive anterior);
* IE: ``flexion_deg, ie_torque_nmm, ie_rotation_deg`` (torque N*mm, positive internal; deg,
  positive internal).

The default data set is cadaver C926B_R (Naghibi Beidokhti et al. 2017a) as printed in the thesis
appendices F (ACL intact) and G (ACL deficient, *augmented*: FE anterior/internal point plus the
intact posterior/external rows). Both zero-load rows per angle are data and are kept.

Every upload is checked cell by cell. All problems are collected and raised together as one
:class:`~kneebrace.errors.KneebraceDataError`, each problem naming the file, 1-based data row
(the header is row 0), column and flexion angle.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import IO, Final

import numpy as np
import pandas as pd

from kneebrace.conventions import FLEXION_MAX_DEG, FLEXION_MIN_DEG, LOAD_LIMIT, Dof, Knee
from kneebrace.errors import DataProblem, KneebraceDataError

__all__ = [
    "COLUMNS",
    "DEFAULT_DATASET_NAME",
    "DISPLACEMENT_PLAUSIBLE_LIMIT",
    "MONOTONE_TOLERANCE",
    "LaxityData",
    "default_laxity_file",
    "load_default_laxity",
    "read_laxity_csv",
    "read_laxity_data",
]

#: Column names per degree of freedom: (flexion, load, displacement).
COLUMNS: Final[dict[str, tuple[str, str, str]]] = {
    "ap": ("flexion_deg", "ap_force_n", "ap_displacement_mm"),
    "ie": ("flexion_deg", "ie_torque_nmm", "ie_rotation_deg"),
}

#: Largest believable |displacement| in an upload (mm for AP, deg for IE). The cadaver data reach
#: 23.5 mm and 28.5 deg; values far beyond these are a unit mistake (m, rad) or a typo, not laxity.
DISPLACEMENT_PLAUSIBLE_LIMIT: Final[dict[str, float]] = {"ap": 60.0, "ie": 90.0}

#: Largest decrease of displacement with increasing load that is still read as measurement noise
#: (mm for AP, deg for IE). The intact IE data at 0 deg decrease by up to 0.03 deg (rig noise,
#: ``shared/data/README.md``); a larger drop means the data cannot be fitted monotonically.
MONOTONE_TOLERANCE: Final[dict[str, float]] = {"ap": 0.5, "ie": 0.5}

DEFAULT_DATASET_NAME: Final = "cadaver C926B_R"

_DEFAULT_FILES: Final[dict[tuple[str, str], str]] = {
    ("intact", "ap"): "acl_intact_ap.csv",
    ("intact", "ie"): "acl_intact_ie.csv",
    ("deficient", "ap"): "acl_deficient_ap.csv",
    ("deficient", "ie"): "acl_deficient_ie.csv",
}


@dataclass(frozen=True, eq=False)
class LaxityData:
    """Laxity data of one knee (intact or injured), checked on construction.

    Attributes
    ----------
    name:
        Data set name shown to users, e.g. ``"cadaver C926B_R"``.
    ap:
        AP table with columns ``flexion_deg`` (deg, 0-90), ``ap_force_n`` (N, within +-400 N,
        positive anterior) and ``ap_displacement_mm`` (mm, positive anterior).
    ie:
        IE table with columns ``flexion_deg`` (deg, 0-90), ``ie_torque_nmm`` (N*mm, within
        +-12 500 N*mm, positive internal) and ``ie_rotation_deg`` (deg, positive internal).
    ap_file:
        File name the AP table came from, used in error messages.
    ie_file:
        File name the IE table came from, used in error messages.
    """

    name: str
    ap: pd.DataFrame
    ie: pd.DataFrame
    ap_file: str = field(default="ap.csv")
    ie_file: str = field(default="ie.csv")

    def __post_init__(self) -> None:
        problems: list[DataProblem] = []
        for dof in ("ap", "ie"):
            frame = self.table(dof)
            file_name = self.file_name(dof)
            if list(frame.columns) != list(COLUMNS[dof]):
                problems.append(
                    DataProblem(
                        f"columns must be {', '.join(COLUMNS[dof])}; got "
                        f"{', '.join(map(str, frame.columns))}",
                        file=file_name,
                    )
                )
                continue
            values = frame.to_numpy(dtype=float)
            rows = list(range(1, len(frame) + 1))
            problems += _check_values(values, rows, dof=dof, file_name=file_name)
        if problems:
            raise KneebraceDataError(problems)

    def table(self, dof: Dof) -> pd.DataFrame:
        """The AP (``"ap"``) or IE (``"ie"``) table."""
        return self.ap if dof == "ap" else self.ie

    def file_name(self, dof: Dof) -> str:
        """File name of the AP or IE table, for error messages."""
        return self.ap_file if dof == "ap" else self.ie_file

    def flexion_angles_deg(self, dof: Dof) -> tuple[float, ...]:
        """Sorted distinct flexion angles (deg) of the AP or IE table."""
        return tuple(float(a) for a in np.unique(self.table(dof)["flexion_deg"].to_numpy()))

    def block(self, dof: Dof, flexion_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows at one flexion angle: ``(load, displacement, row)``, in file order.

        Load is N (AP) or N*mm (IE); displacement mm (AP) or deg (IE); row is the 1-based data
        row of each point.
        """
        frame = self.table(dof)
        _, load_col, disp_col = COLUMNS[dof]
        mask = frame["flexion_deg"].to_numpy(dtype=float) == flexion_deg
        rows = np.arange(1, len(frame) + 1)[mask]
        return (
            frame[load_col].to_numpy(dtype=float)[mask],
            frame[disp_col].to_numpy(dtype=float)[mask],
            rows,
        )


def default_laxity_file(knee: Knee, dof: Dof) -> tuple[str, bytes]:
    """File name and bytes of one shipped cadaver C926B_R laxity table."""
    file_name = _DEFAULT_FILES[(knee, dof)]
    return file_name, resources.files("kneebrace").joinpath(
        "data", "laxity", file_name
    ).read_bytes()


def load_default_laxity(knee: Knee) -> LaxityData:
    """The thesis laxity data of cadaver C926B_R (App. F intact, App. G augmented deficient).

    Parameters
    ----------
    knee:
        ``"intact"`` or ``"deficient"``.

    Examples
    --------
    >>> data = load_default_laxity("intact")
    >>> data.flexion_angles_deg("ap")
    (0.0, 30.0, 60.0, 90.0)
    >>> len(data.ap), len(data.ie)
    (33, 42)
    """
    if knee not in ("intact", "deficient"):
        raise ValueError(f"knee must be 'intact' or 'deficient', got {knee!r}")
    tables = {}
    for dof in ("ap", "ie"):
        file_name, content = default_laxity_file(knee, dof)
        tables[dof] = read_laxity_csv(content, file_name=file_name, dof=dof)
    return LaxityData(
        name=DEFAULT_DATASET_NAME,
        ap=tables["ap"],
        ie=tables["ie"],
        ap_file=_DEFAULT_FILES[(knee, "ap")],
        ie_file=_DEFAULT_FILES[(knee, "ie")],
    )


def read_laxity_csv(
    source: str | Path | bytes | IO[str] | IO[bytes], *, file_name: str, dof: Dof
) -> pd.DataFrame:
    """Read and check one laxity CSV file (AP or IE).

    Parameters
    ----------
    source:
        A file path (``str`` or ``Path``), the file content as ``bytes``, or an open text or
        binary file.
    file_name:
        Name to report in problems (the user's file name, never a server path).
    dof:
        ``"ap"`` (columns ``flexion_deg,ap_force_n,ap_displacement_mm``) or ``"ie"`` (columns
        ``flexion_deg,ie_torque_nmm,ie_rotation_deg``).

    Returns
    -------
    pandas.DataFrame
        The three columns as float64, in file order.

    Raises
    ------
    KneebraceDataError
        Listing every problem found: unreadable file, missing/extra/duplicate columns, wrong
        number of cells, empty or non-numeric cells, non-finite values, flexion outside 0-90 deg,
        load outside the operating range, implausible displacement, fewer than 2 angles or fewer
        than 2 distinct loads at an angle, and displacement that decreases with load by more than
        :data:`MONOTONE_TOLERANCE`.

    Examples
    --------
    >>> header = b"flexion_deg,ap_force_n,ap_displacement_mm\\n"
    >>> text = header + b"0,-10,-1\\n0,10,1\\n30,-10,0\\n30,10,3\\n"
    >>> read_laxity_csv(text, file_name="ap.csv", dof="ap").shape
    (4, 3)
    """
    if dof not in COLUMNS:
        raise ValueError(f"dof must be 'ap' or 'ie', got {dof!r}")
    try:
        text = _read_text(source)
    except (OSError, UnicodeDecodeError) as exc:
        raise KneebraceDataError(
            DataProblem(f"cannot read file: {exc.__class__.__name__}: {exc}", file=file_name)
        ) from exc

    expected = COLUMNS[dof]
    problems: list[DataProblem] = []
    lines = list(csv.reader(io.StringIO(text)))
    if not lines or not any(cell.strip() for cell in lines[0]):
        raise KneebraceDataError(DataProblem("file is empty or has no header row", file=file_name))
    header = [cell.strip() for cell in lines[0]]
    positions: dict[str, int] = {}
    for index, name in enumerate(header):
        if name in positions:
            problems.append(DataProblem("duplicate column", file=file_name, column=name))
        elif name not in expected:
            problems.append(
                DataProblem(
                    f"unexpected column; expected exactly {', '.join(expected)}",
                    file=file_name,
                    column=name,
                )
            )
        else:
            positions[name] = index
    for name in expected:
        if name not in positions:
            problems.append(DataProblem("missing column", file=file_name, column=name))

    parsed_rows: list[int] = []
    parsed_values: list[list[float]] = []
    for line_index, cells in enumerate(lines[1:], start=1):
        if not any(cell.strip() for cell in cells):
            continue  # blank line; row numbers still follow the file's lines
        if len(cells) != len(header):
            problems.append(
                DataProblem(
                    f"row has {len(cells)} cells, header has {len(header)}",
                    file=file_name,
                    row=line_index,
                )
            )
            continue
        row_values: list[float] = []
        row_ok = len(positions) == len(expected)
        flexion = (
            _try_float(cells[positions["flexion_deg"]]) if "flexion_deg" in positions else None
        )
        flexion_for_problem = flexion if flexion is not None and math.isfinite(flexion) else None
        for name in expected:
            if name not in positions:
                continue
            raw = cells[positions[name]].strip()
            value = _try_float(raw)
            if value is None:
                reason = "empty cell" if raw == "" else f"not a number: {raw!r}"
                problems.append(
                    DataProblem(
                        reason,
                        file=file_name,
                        row=line_index,
                        column=name,
                        flexion_deg=flexion_for_problem,
                    )
                )
                row_ok = False
            else:
                row_values.append(value)
        if row_ok:
            parsed_rows.append(line_index)
            parsed_values.append(row_values)

    values = np.array(parsed_values, dtype=float).reshape(-1, 3)
    if len(positions) == len(expected):
        if values.shape[0] == 0 and not problems:
            problems.append(DataProblem("file has no data rows", file=file_name))
        elif values.shape[0] > 0:
            problems += _check_values(
                values, parsed_rows, dof=dof, file_name=file_name, check_counts=not problems
            )
    if problems:
        raise KneebraceDataError(problems)
    return pd.DataFrame(values, columns=list(expected))


def read_laxity_data(
    name: str,
    ap_source: str | Path | bytes | IO[str] | IO[bytes],
    ie_source: str | Path | bytes | IO[str] | IO[bytes],
    *,
    ap_file_name: str,
    ie_file_name: str,
) -> LaxityData:
    """Read the AP and IE files of one knee; problems of both files are raised together.

    Parameters
    ----------
    name:
        Data set name shown to users.
    ap_source, ie_source:
        As ``source`` in :func:`read_laxity_csv`.
    ap_file_name, ie_file_name:
        File names to report in problems.
    """
    problems: list[DataProblem] = []
    tables: dict[str, pd.DataFrame] = {}
    for dof, source, file_name in (
        ("ap", ap_source, ap_file_name),
        ("ie", ie_source, ie_file_name),
    ):
        try:
            tables[dof] = read_laxity_csv(source, file_name=file_name, dof=dof)  # type: ignore[arg-type]
        except KneebraceDataError as exc:
            problems += exc.problems
    if problems:
        raise KneebraceDataError(problems)
    return LaxityData(name, tables["ap"], tables["ie"], ap_file=ap_file_name, ie_file=ie_file_name)


def _read_text(source: str | Path | bytes | IO[str] | IO[bytes]) -> str:
    if isinstance(source, bytes | bytearray):
        return bytes(source).decode("utf-8-sig")
    if isinstance(source, str | Path):
        return Path(source).read_bytes().decode("utf-8-sig")
    content = source.read()
    if isinstance(content, bytes):
        return content.decode("utf-8-sig")
    return content.lstrip("\ufeff")


def _try_float(raw: str) -> float | None:
    raw = raw.strip()
    if raw == "":
        return None
    try:
        return float(raw)
    except ValueError:
        return None


def _check_values(
    values: np.ndarray,
    rows: Iterable[int],
    *,
    dof: Dof,
    file_name: str,
    check_counts: bool = True,
) -> list[DataProblem]:
    """Range, count and monotonicity checks on parsed rows ``values[:, (flexion, load, disp)]``."""
    flexion_col, load_col, disp_col = COLUMNS[dof]
    rows_arr = np.asarray(list(rows), dtype=int)
    problems: list[DataProblem] = []
    load_limit = LOAD_LIMIT[dof]
    disp_limit = DISPLACEMENT_PLAUSIBLE_LIMIT[dof]
    good = np.ones(len(values), dtype=bool)
    for i, (flexion, load, disp) in enumerate(values):
        row = int(rows_arr[i])
        flexion_tag = float(flexion) if math.isfinite(flexion) else None
        for name, value in ((flexion_col, flexion), (load_col, load), (disp_col, disp)):
            if not math.isfinite(value):
                problems.append(
                    DataProblem(
                        f"value is not finite ({value})",
                        file=file_name,
                        row=row,
                        column=name,
                        flexion_deg=flexion_tag,
                    )
                )
                good[i] = False
        if math.isfinite(flexion) and not FLEXION_MIN_DEG <= flexion <= FLEXION_MAX_DEG:
            problems.append(
                DataProblem(
                    f"flexion {flexion:g} deg is outside {FLEXION_MIN_DEG:g}-"
                    f"{FLEXION_MAX_DEG:g} deg",
                    file=file_name,
                    row=row,
                    column=flexion_col,
                    flexion_deg=flexion_tag,
                )
            )
            good[i] = False
        if math.isfinite(load) and abs(load) > load_limit:
            problems.append(
                DataProblem(
                    f"load {load:g} is outside the operating range +-{load_limit:g}",
                    file=file_name,
                    row=row,
                    column=load_col,
                    flexion_deg=flexion_tag,
                )
            )
            good[i] = False
        if math.isfinite(disp) and abs(disp) > disp_limit:
            problems.append(
                DataProblem(
                    f"displacement {disp:g} is beyond the plausible +-{disp_limit:g} "
                    "(unit mistake?)",
                    file=file_name,
                    row=row,
                    column=disp_col,
                    flexion_deg=flexion_tag,
                )
            )
            good[i] = False
    if not check_counts:
        return problems

    # Angles with a bad row are not checked further: their counts and order would only echo
    # the problem already reported.
    in_range = np.isfinite(values[:, 0]) & (values[:, 0] >= FLEXION_MIN_DEG)
    in_range &= values[:, 0] <= FLEXION_MAX_DEG
    skipped = set(values[~good & in_range, 0].tolist())
    n_angles = len(np.unique(values[in_range, 0]))
    values = values[good]
    rows_arr = rows_arr[good]
    angles = [a for a in np.unique(values[:, 0]) if a not in skipped]
    if n_angles < 2:
        problems.append(
            DataProblem(
                f"need at least 2 flexion angles, found {n_angles}",
                file=file_name,
                column=flexion_col,
            )
        )
    tolerance = MONOTONE_TOLERANCE[dof]
    for angle in angles:
        mask = values[:, 0] == angle
        loads, disps, block_rows = values[mask, 1], values[mask, 2], rows_arr[mask]
        if len(np.unique(loads)) < 2:
            problems.append(
                DataProblem(
                    f"need at least 2 distinct loads at this angle, found {len(np.unique(loads))}",
                    file=file_name,
                    row=int(block_rows[0]),
                    column=load_col,
                    flexion_deg=float(angle),
                )
            )
            continue
        order = np.lexsort((disps, loads))
        loads, disps, block_rows = loads[order], disps[order], block_rows[order]
        # Each point against the largest displacement measured at any smaller load.
        for j in range(1, len(loads)):
            earlier = loads < loads[j]
            if not np.any(earlier):
                continue
            k = int(np.argmax(np.where(earlier, disps, -np.inf)))
            drop = disps[k] - disps[j]
            if drop > tolerance:
                problems.append(
                    DataProblem(
                        f"displacement decreases by {drop:.3g} from row {int(block_rows[k])} "
                        f"(load {loads[k]:g}) to this row (load {loads[j]:g}); laxity must "
                        f"increase with load (tolerance {tolerance:g})",
                        file=file_name,
                        row=int(block_rows[j]),
                        column=disp_col,
                        flexion_deg=float(angle),
                    )
                )
    return problems
