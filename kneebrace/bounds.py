"""The bounds of one run's conditions: what :mod:`kneebrace.oracle` gives over the run's scoring
windows and strides (not in the thesis).

A bound depends only on the external conditions, the reference, r, f_max, the slew rate and the
scoring windows, never on what a controller did, so runs of the same conditions share one
(:func:`run_bounds`; ``kneebrace experiments`` groups its runs by it).

* ``last``: over the scoring window of the summary (:class:`kneebrace.metrics.ScoringWindow`),
  with the window's ``D_AP``, ``D_IE`` in the weights (Eq. 5.1). If the per-sample optimum has a
  force step larger than the slew rate allows (``slew * dt``), it is replaced by the slew-limited
  optimum (:func:`kneebrace.oracle.slew_limited_oracle_forces`), and ``last_kind`` is
  ``"slew_limited"`` where that is worse than the per-sample optimum (the slew binds; where the
  optimum is not unique its steps may exceed the slew at no cost).
* ``first``: over the first window, the per-sample optimum (a bound at any slew rate, looser
  than the slew-limited one where the slew binds).
* ``per_stride``: per-sample optimum over every complete stride, each stride's own ``D`` in the
  weights, so each stride's bound of J (or of the prioritised DOF) is exact per stride.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import pandas as pd

from kneebrace.metrics import MIN_DEFICIENT_MAE, ScoringWindow
from kneebrace.oracle import OracleSolution, oracle_forces, slew_limited_oracle_forces

__all__ = [
    "MIN_BOUND_RECOVERY_PCT",
    "BoundKind",
    "RunBounds",
    "pct_of_bound",
    "prioritised_pct_of_bound",
    "run_bounds",
]

#: "% of the bound" is reported only where the bound's recovery is at least this (%): a ratio
#: to a bound near zero says nothing.
MIN_BOUND_RECOVERY_PCT = 5.0


def pct_of_bound(value: float | None, bound: float | None) -> tuple[float | None, str | None]:
    """``value`` as % of ``bound`` (recoveries or J, %), or None with the reason where the ratio
    says nothing (undefined, or the bound below :data:`MIN_BOUND_RECOVERY_PCT`).

    >>> pct_of_bound(45.0, 90.0)
    (50.0, None)
    """
    if value is None or bound is None or not (math.isfinite(value) and math.isfinite(bound)):
        return None, "recovery undefined in the window (the injury does not show)"
    if bound < MIN_BOUND_RECOVERY_PCT:
        return None, (
            f"the bound's recovery ({bound:.1f} %) is below {MIN_BOUND_RECOVERY_PCT:g} %: "
            "no force pattern does much better than no brace here, so a ratio says nothing"
        )
    return 100.0 * value / bound, None


def prioritised_pct_of_bound(
    priority_r: float,
    recovery: tuple[float | None, float | None],
    bound: tuple[float | None, float | None],
) -> dict[str, float | None]:
    """Where a ratio to the bound is one: ``{"ap": ..., "ie": ..., "j": ...}`` with AP at
    r = 1, IE at r = 0 and ``J = r Rec_AP + (1 - r) Rec_IE`` at 0 < r < 1 (each bound bounds
    only that), None elsewhere. ``recovery`` and ``bound`` are (AP %, IE %) over one window,
    the bound's the optimum of that window's J."""
    out: dict[str, float | None] = {"ap": None, "ie": None, "j": None}
    if priority_r == 1.0:
        out["ap"] = pct_of_bound(recovery[0], bound[0])[0]
    elif priority_r == 0.0:
        out["ie"] = pct_of_bound(recovery[1], bound[1])[0]
    else:
        out["j"] = pct_of_bound(_j(priority_r, *recovery), _j(priority_r, *bound))[0]
    return out


def _j(r: float, ap: float | None, ie: float | None) -> float | None:
    if ap is None or ie is None or not (math.isfinite(ap) and math.isfinite(ie)):
        return None
    return r * ap + (1.0 - r) * ie


BoundKind = Literal["per_sample", "slew_limited"]
#: A per-sample optimum's step may exceed ``slew * dt`` by this (N) before the slew "binds".
_SLEW_TOLERANCE_N = 1e-6


@dataclass(frozen=True)
class RunBounds:
    """The bound trajectories of one run's conditions (each over the samples ``*_at``)."""

    last: OracleSolution
    last_at: npt.NDArray[np.intp]
    last_kind: BoundKind
    first: OracleSolution
    first_at: npt.NDArray[np.intp]
    per_stride: OracleSolution
    per_stride_at: npt.NDArray[np.intp]
    seconds: float


def _scale(deficient: npt.NDArray[np.float64], intact: npt.NDArray[np.float64]) -> float:
    return max(float(np.mean(np.abs(deficient - intact))), MIN_DEFICIENT_MAE)


def _solve(
    plant,
    series: pd.DataFrame,
    at: npt.NDArray[np.intp],
    groups: npt.NDArray[np.intp],
    *,
    priority_r: float,
    f_max_n: float,
) -> OracleSolution:
    """Per-sample optimum over the samples ``at``, ``D`` per group of samples (``groups``)."""
    d_ap = np.empty(at.size)
    d_ie = np.empty(at.size)
    for group in np.unique(groups):
        sel = at[groups == group]
        d_ap[groups == group], d_ie[groups == group] = _scales(series, sel)
    return oracle_forces(
        plant,
        **_conditions(series, at),
        ap_scale_mm=d_ap,
        ie_scale_deg=d_ie,
        priority_r=priority_r,
        f_max_n=f_max_n,
    )


def _conditions(series: pd.DataFrame, at: npt.NDArray[np.intp]) -> dict[str, Any]:
    """The external conditions and the reference of the samples ``at``, as the solvers take them."""
    names = {
        "flexion_deg": "flexion_deg",
        "ap_force_n": "ap_force_n",
        "ie_torque_nmm": "ie_torque_nmm",
        "reference_ap_mm": "intact_ap_mm",
        "reference_ie_deg": "intact_ie_deg",
    }
    return {key: series[column].to_numpy()[at] for key, column in names.items()}


def _scales(series: pd.DataFrame, at: npt.NDArray[np.intp]) -> tuple[float, float]:
    """``D_AP`` (mm), ``D_IE`` (deg) over the samples ``at``."""
    return tuple(  # type: ignore[return-value]
        _scale(series[f"deficient_{dof}"].to_numpy()[at], series[f"intact_{dof}"].to_numpy()[at])
        for dof in ("ap_mm", "ie_deg")
    )


def _restrict(solution: OracleSolution, at: npt.NDArray[np.intp]) -> OracleSolution:
    return OracleSolution(
        f_medial_n=solution.f_medial_n[at],
        f_lateral_n=solution.f_lateral_n[at],
        braced_ap_mm=solution.braced_ap_mm[at],
        braced_ie_deg=solution.braced_ie_deg[at],
    )


def _j_error(
    series: pd.DataFrame, at: npt.NDArray[np.intp], solution: OracleSolution, r: float
) -> float:
    """``mean(r |e_AP| / D_AP + (1 - r) |e_IE| / D_IE)`` of a bound over the samples ``at``."""
    d_ap, d_ie = _scales(series, at)
    e_ap = solution.braced_ap_mm - series["intact_ap_mm"].to_numpy()[at]
    e_ie = solution.braced_ie_deg - series["intact_ie_deg"].to_numpy()[at]
    return r * float(np.mean(np.abs(e_ap))) / d_ap + (1.0 - r) * float(np.mean(np.abs(e_ie))) / d_ie


def _max_step(solution: OracleSolution) -> float:
    forces = np.stack([solution.f_medial_n, solution.f_lateral_n], axis=1)
    return float(np.abs(np.diff(forces, axis=0)).max()) if forces.shape[0] > 1 else 0.0


def run_bounds(
    plant,
    series: pd.DataFrame,
    *,
    last: ScoringWindow,
    first: ScoringWindow,
    complete_strides: list[int],
    priority_r: float,
    f_max_n: float,
    slew_rate_n_per_s: float,
    rate_hz: float,
) -> RunBounds:
    """The bounds (module docstring) of a run's conditions.

    Parameters
    ----------
    plant:
        The :class:`~kneebrace.plant.KneeBracePlant` of the run.
    series:
        The run's time series (:func:`kneebrace.simulation.simulate`): it needs ``time_s``,
        ``cycle``, the conditions and the intact and deficient motion.
    last, first:
        The scoring windows of the summary.
    complete_strides:
        Stride numbers of the complete strides.
    priority_r, f_max_n, slew_rate_n_per_s:
        The run's priority, force limit (N) and PAM slew rate (N/s).
    rate_hz:
        Sample rate, Hz.
    """
    start = time.perf_counter()
    t = series["time_s"].to_numpy()
    cycle = series["cycle"].to_numpy()
    options = {"priority_r": priority_r, "f_max_n": f_max_n}
    stride_at = np.flatnonzero(np.isin(cycle, complete_strides))
    per_stride = _solve(plant, series, stride_at, cycle[stride_at], **options)
    windows = []
    for window in (last, first):
        at = np.flatnonzero(window.mask(t))
        if priority_r in (0.0, 1.0) and np.all(np.isin(at, stride_at)):
            # One DOF's error alone: the per-sample optimum does not depend on D (but for the
            # tie-break), so the strides' optimum is the window's.
            windows.append((at, _restrict(per_stride, np.searchsorted(stride_at, at))))
        else:
            windows.append((at, _solve(plant, series, at, np.zeros(at.size, np.intp), **options)))
    (last_at, last_solution), (first_at, first_solution) = windows
    kind: BoundKind = "per_sample"
    max_step_n = slew_rate_n_per_s / rate_hz
    if _max_step(last_solution) > max_step_n + _SLEW_TOLERANCE_N:
        d_ap, d_ie = _scales(series, last_at)
        limited = slew_limited_oracle_forces(
            plant,
            **_conditions(series, last_at),
            ap_scale_mm=d_ap,
            ie_scale_deg=d_ie,
            priority_r=priority_r,
            max_step_n=max_step_n,
            f_max_n=f_max_n,
            start=last_solution,
        )
        if (
            _j_error(series, last_at, limited, priority_r)
            > _j_error(series, last_at, last_solution, priority_r) * (1.0 + 1e-9) + 1e-9
        ):
            kind = "slew_limited"
        last_solution = limited
    return RunBounds(
        last=last_solution,
        last_at=last_at,
        last_kind=kind,
        first=first_solution,
        first_at=first_at,
        per_stride=per_stride,
        per_stride_at=stride_at,
        seconds=time.perf_counter() - start,
    )
