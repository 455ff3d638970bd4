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

from dataclasses import dataclass

import numpy as np
import pandas as pd

from kneebrace.cohort.virtual import internal_rotation_increase_deg
from kneebrace.laxity.scaling import anterior_side_to_side_mm
from kneebrace.plant import KneeBracePlant

__all__ = ["POSITION_MEASURES", "CohortPosition", "cohort_position", "plant_laxity"]

#: The measures placed, columns of the study table.
POSITION_MEASURES = ("ap_side_to_side_mm", "ie_increase_deg", "recovery_ap_pct", "recovery_ie_pct")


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
    rows = table[table["arm"] == arm]
    if rows.empty:
        known = ", ".join(dict.fromkeys(table["arm"].astype(str)))
        raise ValueError(f"no cohort rows of arm {arm!r} (arms: {known})")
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
