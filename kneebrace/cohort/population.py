"""A virtual cohort: N patients drawn reproducibly from stated distributions, as a table.

Each row of a cohort (:data:`COHORT_COLUMNS`) is one virtual ACL-deficient patient; the table
is also a CSV a researcher can edit (:func:`read_cohort_csv`, :func:`write_cohort_csv`) and run
again. :class:`CohortSpec` holds the distributions of the default cohort; ``docs/cohort.md``
gives the source (or says "assumption") for each. Drawing is seeded: the same ``seed`` and spec
give the same table, bit for bit.

>>> cohort = draw_cohort(3, seed=7)
>>> list(cohort["patient_id"])
['V0001', 'V0002', 'V0003']
>>> cohort.equals(draw_cohort(3, seed=7))
True
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import IO, Final

import numpy as np
import pandas as pd

__all__ = [
    "COHORT_COLUMNS",
    "CohortSpec",
    "check_cohort",
    "draw_cohort",
    "read_cohort_csv",
    "write_cohort_csv",
]

#: Column -> (unit, description) of a cohort table, in order.
COHORT_COLUMNS: Final[dict[str, tuple[str, str]]] = {
    "patient_id": ("", "virtual patient code"),
    "knee_side": ("", "braced (injured) knee, left or right"),
    "sex": ("", "F or M (draws height)"),
    "height_m": ("m", "body height"),
    "body_weight_kg": ("kg", "body weight (BMI x height^2); scales the gait loads"),
    "stride_time_s": ("s", "mean stride time; the ILC period"),
    "stride_cv_pct": ("%", "stride-to-stride coefficient of variation of stride time"),
    "gait_seed": ("", "seed of this patient's stride-time sequence"),
    "ap_side_to_side_mm": (
        "mm",
        "anterior side-to-side difference at 30 deg, 133 N (arthrometer); sets the tear's AP "
        "extra laxity",
    ),
    "ie_extra_scale": ("", "the tear's internal-rotation extra laxity relative to the cadaver's"),
    "intact_ap_scale": ("", "healthy knee's AP compliance relative to the cadaver's"),
    "intact_ie_scale": ("", "healthy knee's IE compliance relative to the cadaver's"),
}

#: Bounds every row must meet (the same for a drawn and an edited cohort).
_BOUNDS: Final[dict[str, tuple[float, float]]] = {
    "height_m": (1.3, 2.2),
    "body_weight_kg": (40.0, 150.0),
    "stride_time_s": (0.8, 1.6),
    "stride_cv_pct": (0.0, 10.0),
    "ap_side_to_side_mm": (0.0, 20.0),
    "ie_extra_scale": (0.0, 5.0),
    "intact_ap_scale": (0.3, 3.0),
    "intact_ie_scale": (0.3, 3.0),
}


@dataclass(frozen=True)
class CohortSpec:
    """Distributions of a virtual cohort (``docs/cohort.md`` gives each one's source).

    Normal draws are truncated to ``[low, high]`` by redrawing; log-normal ones are given by
    their median and the standard deviation of their logarithm.

    Attributes
    ----------
    right_knee_fraction:
        Probability that the injured knee is the right one.
    female_fraction:
        Probability of a female patient.
    height_m:
        (mean, sd) of height for F and M, m.
    bmi_median, bmi_log_sd:
        Log-normal body-mass index, kg/m^2.
    stride_time_s:
        (mean, sd, low, high) of the mean stride time, s.
    stride_cv_pct:
        (mean, sd, low, high) of the stride-time coefficient of variation, %.
    ap_side_to_side_mm:
        (mean, sd, low, high) of the anterior side-to-side difference, mm.
    ie_extra_log_sd:
        Log-normal ``ie_extra_scale`` (median 1), sd of its logarithm.
    intact_ap_log_sd, intact_ie_log_sd:
        Log-normal healthy-knee compliance scales (median 1), sd of their logarithm.
    intact_ap_ie_correlation:
        Correlation of the two healthy-knee log scales.
    """

    right_knee_fraction: float = 41.0 / 85.0
    female_fraction: float = 0.4
    height_m: tuple[tuple[float, float], tuple[float, float]] = ((1.65, 0.065), (1.78, 0.07))
    bmi_median: float = 24.5
    bmi_log_sd: float = 0.13
    stride_time_s: tuple[float, float, float, float] = (1.10, 0.08, 0.90, 1.35)
    stride_cv_pct: tuple[float, float, float, float] = (1.3, 0.4, 0.5, 3.0)
    ap_side_to_side_mm: tuple[float, float, float, float] = (6.1, 2.6, 1.5, 15.0)
    ie_extra_log_sd: float = 0.35
    intact_ap_log_sd: float = 0.29
    intact_ie_log_sd: float = 0.25
    intact_ap_ie_correlation: float = 0.24


def _truncated_normal(
    rng: np.random.Generator, n: int, mean: float, sd: float, low: float, high: float
) -> np.ndarray:
    out = rng.normal(mean, sd, n)
    bad = (out < low) | (out > high)
    while np.any(bad):
        out[bad] = rng.normal(mean, sd, int(np.count_nonzero(bad)))
        bad = (out < low) | (out > high)
    return out


def draw_cohort(n: int, *, seed: int, spec: CohortSpec | None = None) -> pd.DataFrame:
    """``n`` virtual patients (:data:`COHORT_COLUMNS`) drawn from ``spec`` with ``seed``.

    Raises
    ------
    ValueError
        If ``n`` < 1.
    """
    if n < 1:
        raise ValueError(f"a cohort needs at least one patient, got {n}")
    spec = spec or CohortSpec()
    rng = np.random.default_rng(seed)
    female = rng.random(n) < spec.female_fraction
    (f_mean, f_sd), (m_mean, m_sd) = spec.height_m
    height = np.where(
        female,
        _truncated_normal(rng, n, f_mean, f_sd, 1.45, 1.90),
        _truncated_normal(rng, n, m_mean, m_sd, 1.55, 2.05),
    )
    bmi = spec.bmi_median * np.exp(spec.bmi_log_sd * rng.standard_normal(n))
    weight = np.clip(bmi * height**2, *_BOUNDS["body_weight_kg"])
    right = rng.random(n) < spec.right_knee_fraction
    stride = _truncated_normal(rng, n, *spec.stride_time_s)
    cv = _truncated_normal(rng, n, *spec.stride_cv_pct)
    ssd = _truncated_normal(rng, n, *spec.ap_side_to_side_mm)
    ie_extra = np.exp(spec.ie_extra_log_sd * rng.standard_normal(n))
    rho = spec.intact_ap_ie_correlation
    z = rng.standard_normal((n, 2))
    z_ie = rho * z[:, 0] + np.sqrt(1.0 - rho**2) * z[:, 1]
    table = pd.DataFrame(
        {
            "patient_id": [f"V{i + 1:04d}" for i in range(n)],
            "knee_side": np.where(right, "right", "left"),
            "sex": np.where(female, "F", "M"),
            "height_m": np.round(height, 3),
            "body_weight_kg": np.round(weight, 1),
            "stride_time_s": np.round(stride, 3),
            "stride_cv_pct": np.round(cv, 2),
            "gait_seed": rng.integers(0, 2**31 - 1, n),
            "ap_side_to_side_mm": np.round(ssd, 2),
            "ie_extra_scale": np.round(np.clip(ie_extra, *_BOUNDS["ie_extra_scale"]), 3),
            "intact_ap_scale": np.round(
                np.clip(np.exp(spec.intact_ap_log_sd * z[:, 0]), *_BOUNDS["intact_ap_scale"]), 3
            ),
            "intact_ie_scale": np.round(
                np.clip(np.exp(spec.intact_ie_log_sd * z_ie), *_BOUNDS["intact_ie_scale"]), 3
            ),
        }
    )
    return check_cohort(table)


def check_cohort(table: pd.DataFrame) -> pd.DataFrame:
    """``table`` with the cohort's columns in order and types, checked (an edited CSV too).

    Raises
    ------
    ValueError
        Naming the column and patient of a missing, unknown or out-of-range value.
    """
    missing = [c for c in COHORT_COLUMNS if c not in table.columns]
    unknown = [c for c in table.columns if c not in COHORT_COLUMNS]
    if missing or unknown:
        raise ValueError(f"cohort columns: missing {missing}, unknown {unknown}")
    if table.empty:
        raise ValueError("a cohort needs at least one patient")
    out = table[list(COHORT_COLUMNS)].copy()
    out["patient_id"] = out["patient_id"].astype(str)
    if out["patient_id"].duplicated().any():
        raise ValueError("patient_id values must be unique")
    for column, allowed in (("knee_side", {"left", "right"}), ("sex", {"F", "M"})):
        bad = ~out[column].isin(allowed)
        if bad.any():
            raise ValueError(f"{column} of {out['patient_id'][bad].iloc[0]} must be in {allowed}")
    out["gait_seed"] = out["gait_seed"].astype(np.int64)
    for column, (low, high) in _BOUNDS.items():
        values = pd.to_numeric(out[column], errors="coerce").astype(float)
        bad = ~((values >= low) & (values <= high))
        if bad.any():
            raise ValueError(
                f"{column} of {out['patient_id'][bad].iloc[0]} = {values[bad].iloc[0]!r} is "
                f"outside [{low:g}, {high:g}] {COHORT_COLUMNS[column][0]}"
            )
        out[column] = values
    return out.reset_index(drop=True)


def write_cohort_csv(table: pd.DataFrame, path_or_buffer: str | os.PathLike[str] | IO[str]) -> None:
    """Write a cohort as CSV (one row per patient, :data:`COHORT_COLUMNS`)."""
    check_cohort(table).to_csv(path_or_buffer, index=False)


def read_cohort_csv(path_or_buffer: str | os.PathLike[str] | IO[str]) -> pd.DataFrame:
    """Read and check a cohort CSV (:func:`check_cohort`).

    >>> import io
    >>> buffer = io.StringIO()
    >>> write_cohort_csv(draw_cohort(2, seed=1), buffer)
    >>> _ = buffer.seek(0)
    >>> read_cohort_csv(buffer).equals(draw_cohort(2, seed=1))
    True
    """
    return check_cohort(pd.read_csv(path_or_buffer, dtype={"patient_id": str}))
