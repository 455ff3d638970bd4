"""What one run of the plan produced (:class:`RunResult`) and how the claims and the report read
it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from kneebrace.conventions import Dof

__all__ = [
    "MEANINGFUL_ORACLE_PCT",
    "RunResult",
    "pct_of_oracle",
]

#: Below this oracle recovery (%), "% of oracle" is not meaningful and the report shows "-".
MEANINGFUL_ORACLE_PCT = 5.0


@dataclass
class RunResult:
    """One run's summary (:meth:`kneebrace.simulation.RunSummary.to_dict`, with the oracle),
    its chatter metrics (:func:`kneebrace.experiments.chatter.chatter_metrics`), its CPU time and,
    if the run has figures, its time series."""

    key: str
    summary: dict[str, object]
    seconds: float
    chatter: dict[str, Any] = field(default_factory=dict)
    series: pd.DataFrame | None = None

    def recovery(self, dof: Dof, *, first: bool = False) -> float:
        """Recovery (Eq. 5.1, %) over the last scoring window (2 complete strides), or the
        first if ``first``."""
        window: dict[str, Any] = self.summary["first_window" if first else "last_window"]  # type: ignore[assignment]
        return float(window[f"recovery_{dof}_pct"])

    def oracle_recovery(self, dof: Dof, *, first: bool = False) -> float:
        """The oracle's recovery (%) over the same window."""
        oracle: dict[str, Any] = self.summary["oracle"]  # type: ignore[assignment]
        return float(oracle["first_window" if first else "last_window"][f"recovery_{dof}_pct"])

    def prioritized(self, dof: Dof) -> bool:
        """Whether the oracle bounds ``dof``: the run's priority is that DOF alone (AP at
        r = 1, IE at r = 0; at 0 < r < 1 it bounds the weighted objective J only)."""
        r = float(self.summary["settings"]["priority_r"])  # type: ignore[index]
        return r == 1.0 if dof == "ap" else r == 0.0

    def weighted(self, *, oracle: bool = False) -> float | None:
        """``J = r Rec_AP + (1 - r) Rec_IE`` (%) over the last window, ours or the bound's."""
        source: dict[str, Any] = self.summary["oracle"] if oracle else self.summary  # type: ignore[assignment]
        value = source["weighted_recovery_pct"]
        return None if value is None else float(value)


def pct_of_oracle(ours: float, oracle: float) -> float | None:
    """Ours as a percentage of the oracle's recovery, where the oracle recovers something.

    Examples
    --------
    >>> pct_of_oracle(42.0, 84.0)
    50.0
    >>> pct_of_oracle(1.0, 2.0) is None
    True
    """
    return 100.0 * ours / oracle if oracle >= MEANINGFUL_ORACLE_PCT else None
