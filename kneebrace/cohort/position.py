"""Where one patient sits in a cohort study: their laxity and expected recovery as percentiles
of the cohort's (the same measures as the study table, :data:`~kneebrace.cohort.RESULT_COLUMNS`).

>>> import pandas as pd
>>> table = pd.DataFrame({"arm": "thesis", "ap_side_to_side_mm": [2.0, 4.0, 6.0, 8.0],
...                       "ie_increase_deg": 4.0, "recovery_ap_pct": [10.0, 20.0, 30.0, 40.0],
...                       "recovery_ie_pct": 0.0})
>>> position = cohort_position(table, arm="thesis", ap_side_to_side_mm=5.0, ie_increase_deg=4.0,
...                            recovery_ap_pct=40.0, recovery_ie_pct=-1.0)
>>> position.percentiles["ap_side_to_side_mm"], position.percentiles["recovery_ap_pct"]
(50.0, 100.0)
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Final

import numpy as np
import pandas as pd

from kneebrace.cohort.virtual import internal_rotation_increase_deg
from kneebrace.laxity.scaling import anterior_side_to_side_mm
from kneebrace.plant import KneeBracePlant

__all__ = [
    "DEFAULT_ARM",
    "POSITION_MEASURES",
    "CohortPosition",
    "cohort_position",
    "default_cohort_table",
    "plant_laxity",
    "write_position_table",
]

#: The measures placed, columns of the study table.
POSITION_MEASURES = ("ap_side_to_side_mm", "ie_increase_deg", "recovery_ap_pct", "recovery_ie_pct")

#: The default cohort's arm that is shipped: the default controller at the default settings.
DEFAULT_ARM: Final = "phase_learning"
#: Package data: the default cohort's measures (:func:`write_position_table`).
_DEFAULT_TABLE: Final = "default_cohort_position.csv"


@dataclass(frozen=True)
class CohortPosition:
    """A patient's measures and their percentiles among one arm of a cohort study."""

    arm: str
    patients: int
    """Cohort patients of the arm with a value (per measure, the smallest count)."""
    values: dict[str, float]
    """Measure -> the patient's value (units of the study table)."""
    percentiles: dict[str, float]
    """Measure -> % of the arm's patients at or below the patient's value."""


def plant_laxity(plant: KneeBracePlant) -> tuple[float, float]:
    """A plant's anterior side-to-side difference (mm) and internal-rotation increase (deg), as
    the study table measures them."""
    return (
        anterior_side_to_side_mm(plant.intact, plant.deficient),
        internal_rotation_increase_deg(plant.intact, plant.deficient),
    )


def _arm_rows(table: pd.DataFrame, arm: str) -> pd.DataFrame:
    rows = table[table["arm"] == arm]
    if rows.empty:
        known = ", ".join(dict.fromkeys(table["arm"].astype(str)))
        raise ValueError(f"no cohort rows of arm {arm!r} (arms: {known})")
    return rows


def cohort_position(
    table: pd.DataFrame,
    *,
    arm: str,
    ap_side_to_side_mm: float,
    ie_increase_deg: float,
    recovery_ap_pct: float,
    recovery_ie_pct: float,
) -> CohortPosition:
    """The patient's place among ``arm``'s rows of a study table (``results.csv``).

    Raises
    ------
    ValueError
        If the table has no row of ``arm``.
    """
    rows = _arm_rows(table, arm)
    values = {
        "ap_side_to_side_mm": float(ap_side_to_side_mm),
        "ie_increase_deg": float(ie_increase_deg),
        "recovery_ap_pct": float(recovery_ap_pct),
        "recovery_ie_pct": float(recovery_ie_pct),
    }
    percentiles, counts = {}, []
    for measure, value in values.items():
        cohort = pd.to_numeric(rows[measure], errors="coerce").dropna().to_numpy(dtype=float)
        counts.append(cohort.size)
        percentiles[measure] = (
            float("nan") if cohort.size == 0 else 100.0 * float(np.mean(cohort <= value))
        )
    return CohortPosition(arm=arm, patients=min(counts), values=values, percentiles=percentiles)


def write_position_table(results: pd.DataFrame, out: str | Path, *, arm: str) -> int:
    """Write ``arm``'s rows of a study table, only the :data:`POSITION_MEASURES`, as the CSV
    :func:`default_cohort_table` reads; returns the rows written.

    Raises
    ------
    ValueError
        If the table has no row of ``arm``.
    """
    rows = _arm_rows(results, arm)
    rows[["arm", *POSITION_MEASURES]].to_csv(out, index=False, float_format="%.4f")
    return len(rows)


def default_cohort_table() -> pd.DataFrame:
    """The default 1 000-patient cohort's measures at the default settings (arm
    :data:`DEFAULT_ARM`), shipped with the package; ``kneebrace/data/SOURCE.md`` says how it was
    made (``python -m kneebrace.cohort.position RESULTS_CSV``)."""
    source = resources.files("kneebrace") / "data" / "cohort" / _DEFAULT_TABLE
    with source.open("r", encoding="utf-8") as handle:
        return pd.read_csv(handle)


def main(argv: list[str] | None = None) -> int:
    """Write the packaged default-cohort table from a ``kneebrace cohort`` study's results."""
    parser = argparse.ArgumentParser(prog="python -m kneebrace.cohort.position")
    parser.add_argument("results", type=Path, help="results.csv of the default cohort study")
    parser.add_argument("--arm", default=DEFAULT_ARM)
    parser.add_argument(
        "--out",
        type=Path,
        default=Path(__file__).resolve().parents[1] / "data" / "cohort" / _DEFAULT_TABLE,
    )
    args = parser.parse_args(argv)
    table = pd.read_csv(args.results, keep_default_na=False, na_values=[""])
    print(f"{write_position_table(table, args.out, arm=args.arm)} rows -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
