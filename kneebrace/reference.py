"""The thesis's published numbers, once: ``kneebrace/data/thesis_reference.csv``.

One row per number of J. Jansen (2021) that kneebrace compares itself with (``kneebrace
validate``, ``kneebrace experiments``, the tests), with the columns

* ``source``: where the thesis prints it (``Table 3.3``, ``Sec. 5.2``, ...);
* ``quantity``: ``fit_rmse`` (model vs data displacement RMSE, Table 3.3), ``fit_rmse_load``
  (load-direction RMSE of the augmented deficient fits, Table 3.2), ``recovery_last_2s`` /
  ``recovery_first_2s`` (Eq. 5.1 recovery over the last / first 2 s of a run, Chapter 5);
* ``case``: the knee (``intact``, ``deficient``) or the Chapter-5 run (``ilc_only_r1``, ...,
  the keys of :func:`kneebrace.experiments.experiment_plan`);
* ``flexion_deg``: the discrete flexion angle, empty for gait runs;
* ``dof``: ``ap`` or ``ie``;
* ``value`` and ``unit`` (``mm``, ``deg``, ``N``, ``N*mm``, ``%``).

Examples
--------
>>> thesis_by_angle("fit_rmse", "intact")["ap"]["30"]
0.69
>>> thesis_value("recovery_last_2s", "gait_r1", "ap")
75.5
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Final

from kneebrace.conventions import Dof, as_dof

__all__ = [
    "REFERENCE_COLUMNS",
    "ReferenceValue",
    "thesis_by_angle",
    "thesis_recoveries",
    "thesis_reference",
    "thesis_value",
]

#: Columns of ``thesis_reference.csv``, in order.
REFERENCE_COLUMNS: Final = ("source", "quantity", "case", "flexion_deg", "dof", "value", "unit")


@dataclass(frozen=True)
class ReferenceValue:
    """One published number.

    Attributes
    ----------
    source:
        Table or section of the thesis, e.g. ``"Table 3.3"``.
    quantity:
        What it measures (see the module docstring).
    case:
        Knee or Chapter-5 run.
    flexion_deg:
        Discrete flexion angle (deg, 0-90), or NaN for gait.
    dof:
        ``"ap"`` or ``"ie"``.
    value:
        The number as printed.
    unit:
        Its unit.
    """

    source: str
    quantity: str
    case: str
    flexion_deg: float
    dof: Dof
    value: float
    unit: str


@cache
def thesis_reference() -> tuple[ReferenceValue, ...]:
    """Every row of ``kneebrace/data/thesis_reference.csv``."""
    path = resources.files("kneebrace") / "data" / "thesis_reference.csv"
    with path.open(encoding="utf-8") as handle:
        reader = csv.DictReader(handle.read().splitlines())
        if tuple(reader.fieldnames or ()) != REFERENCE_COLUMNS:
            raise ValueError(f"thesis_reference.csv: columns must be {REFERENCE_COLUMNS}")
        rows = []
        for row in reader:
            rows.append(
                ReferenceValue(
                    source=row["source"],
                    quantity=row["quantity"],
                    case=row["case"],
                    flexion_deg=float(row["flexion_deg"]) if row["flexion_deg"] else math.nan,
                    dof=as_dof(row["dof"]),
                    value=float(row["value"]),
                    unit=row["unit"],
                )
            )
    return tuple(rows)


def thesis_value(quantity: str, case: str, dof: Dof, flexion_deg: float | None = None) -> float:
    """The one published number of ``quantity`` for ``case`` and ``dof`` (and flexion angle).

    Raises
    ------
    KeyError
        If there is no such number, or more than one.
    """
    found = [
        r.value
        for r in thesis_reference()
        if (r.quantity, r.case, r.dof) == (quantity, case, dof)
        and (flexion_deg is None or r.flexion_deg == flexion_deg)
    ]
    if len(found) != 1:
        raise KeyError(f"{len(found)} thesis values for {quantity}, {case}, {dof}, {flexion_deg}")
    return found[0]


def thesis_by_angle(quantity: str, case: str) -> dict[str, dict[str, float]]:
    """``{dof: {"0"|"30"|...: value}}`` of ``quantity`` for ``case`` (angle keys as in
    ``kneebrace validate --json``)."""
    out: dict[str, dict[str, float]] = {}
    for r in thesis_reference():
        if (r.quantity, r.case) == (quantity, case):
            out.setdefault(r.dof, {})[f"{r.flexion_deg:g}"] = r.value
    return out


def thesis_recoveries() -> dict[str, dict[str, float]]:
    """Chapter-5 recoveries (%) by run: ``{case: {"ap", "ie"[, "first_ap", "first_ie"]}}``
    (last 2 s; ``first_*`` the first 2 s, Table 5.1)."""
    out: dict[str, dict[str, float]] = {}
    for r in thesis_reference():
        if r.quantity == "recovery_last_2s":
            out.setdefault(r.case, {})[r.dof] = r.value
        elif r.quantity == "recovery_first_2s":
            out.setdefault(r.case, {})[f"first_{r.dof}"] = r.value
    return out
