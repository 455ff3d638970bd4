"""One fitted laxity curve per flexion angle: x(F), monotone, C1, exactly invertible.

Thesis Sec. 3.3.5-3.3.6 (AP and IE stiffness) and Appendices F-I (the MATLAB fits); see
``docs/laxity.md`` for the method and every departure from the thesis.

Each fitted angle is one curve x(F) (displacement in mm or deg against load in N or N*mm) whose
*compliance* c(F) = dx/dF is piecewise linear on a load knot grid that spans the operating range
(AP +-400 N, IE +-12 500 N*mm; Sec. 3.7). So x(F) is a C1 piecewise quadratic,

* monotone increasing because c > 0 at every knot,
* with stiffness dF/dx = 1/c >= ``min_stiffness`` because c <= 1/min_stiffness at every knot,
* linear beyond the data (constant compliance, the linear region of ligament mechanics),
* cheap: one ``np.searchsorted`` per query, and exactly invertible (a quadratic per segment).

Fitting is bounded linear least squares in the displacement error at the data loads (the quantity
of Table 3.3) with a small curvature penalty on c. All angles of one knee share one knot grid, so
the ``"displacement"`` interpolation (:mod:`kneebrace.laxity.interpolation`) blends knot tables
directly.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt
from scipy.optimize import lsq_linear

from kneebrace.datasets import Dof
from kneebrace.errors import OperatingRangeError

__all__ = [
    "DEFAULT_SMOOTHING",
    "KNOT_INTERVALS_PER_SIDE",
    "MAX_STIFFNESS",
    "MinStiffness",
    "MonotoneCurve",
    "default_load_knots",
    "fit_monotone_curve",
]

#: Upper stiffness bound (N/mm for AP, N*mm/deg for IE), a numerical floor on compliance so every
#: curve is strictly increasing. The stiffest data, IE at 0 deg, are about 1.3e5 N*mm/deg.
MAX_STIFFNESS: Final[dict[str, float]] = {"ap": 1.0e4, "ie": 1.0e7}

#: Knot intervals on each side of zero load inside the data range.
KNOT_INTERVALS_PER_SIDE: Final = 16

#: Weight of the curvature penalty on the compliance (dimensionless, see ``docs/laxity.md``).
DEFAULT_SMOOTHING: Final = 1.0e-5


@dataclass(frozen=True)
class MinStiffness:
    """Smallest stiffness any laxity curve may have (keeps the plant well conditioned).

    Attributes
    ----------
    ap_n_per_mm:
        AP minimum stiffness dF/dx in N/mm; > 0 and below the stiffness of the data (the softest
        intact data segment is about 6 N/mm at 30 deg). Default 2 N/mm.
    ie_nmm_per_deg:
        IE minimum stiffness dT/dθ in N*mm/deg; > 0 and below the data (the softest data segment
        is about 80 N*mm/deg, at 60 deg around zero torque). Default 20 N*mm/deg.
    """

    ap_n_per_mm: float = 2.0
    ie_nmm_per_deg: float = 20.0

    def __post_init__(self) -> None:
        for name, value, limit in (
            ("ap_n_per_mm", self.ap_n_per_mm, MAX_STIFFNESS["ap"]),
            ("ie_nmm_per_deg", self.ie_nmm_per_deg, MAX_STIFFNESS["ie"]),
        ):
            if not (np.isfinite(value) and 0.0 < value < limit):
                raise ValueError(f"{name} must be in (0, {limit:g}), got {value!r}")

    def for_dof(self, dof: Dof) -> float:
        """Minimum stiffness of ``"ap"`` (N/mm) or ``"ie"`` (N*mm/deg)."""
        return self.ap_n_per_mm if dof == "ap" else self.ie_nmm_per_deg


#: Smallest compliance of a shaped deficient curve relative to the intact one at the same load
#: (see :class:`ExtraLaxityShape`). 1: cutting the ACL never stiffens the knee, and the extra
#: compliance is >= 0, which keeps the ``"load"`` mode blend (intact surface + extra laxity)
#: monotone next to the very stiff IE curve at 0 deg. A taper (``peak_ratio > 1``) needs a


@dataclass(frozen=True, eq=False)
class MonotoneCurve:
    """One fitted laxity curve x(F): C1 piecewise quadratic with piecewise-linear compliance.

    Attributes
    ----------
    knots_load:
        Increasing load knots (N or N*mm); the first and last are the operating range limits.
    compliance:
        dx/dF at the knots (mm/N or deg/(N*mm)), all > 0.
    displacement:
        x at the knots (mm or deg).
    """

    knots_load: np.ndarray
    compliance: np.ndarray
    displacement: np.ndarray

    def __post_init__(self) -> None:
        knots, comp, disp = self.knots_load, self.compliance, self.displacement
        if not (knots.ndim == 1 and knots.shape == comp.shape == disp.shape and len(knots) >= 2):
            raise ValueError("knots_load, compliance and displacement must be 1-D, equal length")
        if not (np.all(np.diff(knots) > 0) and np.all(comp > 0) and np.all(np.isfinite(disp))):
            raise ValueError("knots must increase and compliance must be positive")
        for array in (knots, comp, disp):
            array.flags.writeable = False

    @property
    def load_range(self) -> tuple[float, float]:
        """Operating load range (N or N*mm) covered by the curve."""
        return float(self.knots_load[0]), float(self.knots_load[-1])

    def displacement_at(self, load: npt.ArrayLike) -> np.ndarray:
        """Displacement (mm or deg) at ``load`` (N or N*mm, within :attr:`load_range`)."""
        load_arr = _within(load, *self.load_range, what="load")
        idx = _segment(self.knots_load, load_arr)
        t = load_arr - self.knots_load[idx]
        return _quadratic(self, idx, t)

    def compliance_at(self, load: npt.ArrayLike) -> np.ndarray:
        """dx/dF (mm/N or deg/(N*mm)) at ``load``."""
        load_arr = _within(load, *self.load_range, what="load")
        idx = _segment(self.knots_load, load_arr)
        h = self.knots_load[idx + 1] - self.knots_load[idx]
        t = load_arr - self.knots_load[idx]
        c0, c1 = self.compliance[idx], self.compliance[idx + 1]
        return c0 + (c1 - c0) * (t / h)

    def load_at(self, displacement: npt.ArrayLike, *, extrapolate: bool = False) -> np.ndarray:
        """Inverse: load (N or N*mm) at ``displacement`` (mm or deg).

        Without ``extrapolate`` the displacement must lie in the range the operating loads
        produce; with it, the curve is continued linearly beyond (for fit diagnostics only).
        """
        if extrapolate:
            disp = np.asarray(displacement, dtype=float)
        else:
            lo, hi = float(self.displacement[0]), float(self.displacement[-1])
            # The range ends are sums of segment integrals; a value typed at the documented
            # limit (e.g. 21 mm where the sum gives 20.999999999999993) is inside.
            slack = 1e-9 * (hi - lo)
            disp = _within(displacement, lo - slack, hi + slack, what="displacement")
        return _inverse_rows(self.knots_load, self.displacement, self.compliance, disp)


def fit_monotone_curve(
    loads: npt.ArrayLike,
    displacements: npt.ArrayLike,
    *,
    min_stiffness: float,
    load_limit: float,
    linear: bool = False,
    max_stiffness: float | None = None,
    knots_load: npt.ArrayLike | None = None,
    smoothing: float = DEFAULT_SMOOTHING,
) -> MonotoneCurve:
    """Fit a monotone increasing curve x(F) minimising the displacement error at the data loads.

    Thesis Sec. 3.3.5.2 / 3.3.6.2 fit load against displacement with SLM monotone cubic pieces;
    here the fit is in the displacement direction (Table 3.3's error), see ``docs/laxity.md``.

    Parameters
    ----------
    loads:
        Data loads (N or N*mm), at least 2 distinct values, within ``+-load_limit``.
    displacements:
        Data displacements (mm or deg), same length.
    min_stiffness:
        Smallest allowed dF/dx (N/mm or N*mm/deg), > 0.
    load_limit:
        Half-width of the operating load range (N or N*mm); the curve spans ``+-load_limit``.
    linear:
        Fit a straight line (constant compliance), as the thesis does for IE at 0 deg.
    max_stiffness:
        Largest allowed dF/dx; default :data:`MAX_STIFFNESS`-like ``1e4 * min_stiffness``.
    knots_load:
        Load knots; must contain 0, the data load extremes and ``+-load_limit``. Default: a grid
        of :data:`KNOT_INTERVALS_PER_SIDE` intervals on each side of zero inside the data range.
    smoothing:
        Weight of the curvature penalty on the compliance (dimensionless, >= 0).

    Returns
    -------
    MonotoneCurve

    Examples
    --------
    A linear spring is recovered exactly:

    >>> curve = fit_monotone_curve([-50, 0, 50], [-5, 0, 5], min_stiffness=1, load_limit=400)
    >>> [round(float(v), 6) for v in curve.displacement_at([-400, 25, 400])]
    [-40.0, 2.5, 40.0]
    """
    loads_arr = np.asarray(loads, dtype=float).ravel()
    disps_arr = np.asarray(displacements, dtype=float).ravel()
    if loads_arr.shape != disps_arr.shape:
        raise ValueError("loads and displacements must have the same length")
    if not (np.all(np.isfinite(loads_arr)) and np.all(np.isfinite(disps_arr))):
        raise ValueError("loads and displacements must be finite")
    if len(np.unique(loads_arr)) < 2:
        raise ValueError("need at least 2 distinct loads")
    if np.max(np.abs(loads_arr)) > load_limit:
        raise ValueError("data loads must lie within +-load_limit")
    if not 0 < min_stiffness:
        raise ValueError("min_stiffness must be > 0")
    max_k = 1.0e4 * min_stiffness if max_stiffness is None else float(max_stiffness)
    if not max_k > min_stiffness:
        raise ValueError("max_stiffness must exceed min_stiffness")
    lo, hi = float(loads_arr.min()), float(loads_arr.max())
    knots = (
        default_load_knots([loads_arr], load_limit)
        if knots_load is None
        else np.asarray(knots_load, dtype=float)
    )
    for required in (0.0, lo, hi, -load_limit, load_limit):
        if not np.any(knots == required):
            raise ValueError(f"knots_load must contain {required:g}")

    # Free compliance parameters: knots inside the data range (one shared value if linear);
    # knots outside are tied to the nearest data-end knot, so the curve is linear beyond the data.
    inside = np.flatnonzero((knots >= lo) & (knots <= hi))
    n_free = 1 if linear else len(inside)
    tie = np.zeros((len(knots), n_free))
    for k in range(len(knots)):
        j = int(np.clip(np.searchsorted(knots[inside], knots[k]), 0, len(inside) - 1))
        if knots[k] < lo:
            j = 0
        tie[k, 0 if linear else j] = 1.0

    integrals = _hat_integrals(knots, loads_arr) @ tie  # x(F_i) - x(0), per free parameter
    design = np.hstack([np.ones((len(loads_arr), 1)), integrals])
    target = disps_arr
    if not linear and len(inside) >= 2 and smoothing > 0:
        penalty = _curvature_penalty(knots[inside], span=hi - lo) * np.sqrt(smoothing)
        design = np.vstack([design, np.hstack([np.zeros((len(penalty), 1)), penalty])])
        target = np.concatenate([target, np.zeros(len(penalty))])
    # Scale the compliance columns so the problem is well conditioned.
    scale = np.ones(design.shape[1])
    scale[1:] = 1.0 / min_stiffness
    lower = np.concatenate([[-np.inf], np.full(n_free, (1.0 / max_k) / scale[1])])
    upper = np.concatenate([[np.inf], np.full(n_free, (1.0 / min_stiffness) / scale[1])])
    solution = lsq_linear(design * scale, target, bounds=(lower, upper), method="bvls")
    params = solution.x * scale
    compliance = np.clip(tie @ params[1:], 1.0 / max_k, 1.0 / min_stiffness)
    return MonotoneCurve(knots, compliance, _knot_displacements(knots, compliance, params[0]))


def default_load_knots(loads_per_angle: Collection[np.ndarray], load_limit: float) -> np.ndarray:
    """Common knot grid (N or N*mm) for several angles' data loads.

    :data:`KNOT_INTERVALS_PER_SIDE` uniform intervals from the smallest data load to 0 and from 0
    to the largest, plus every angle's data extremes and the operating limits ``+-load_limit``.
    """
    all_loads = np.concatenate([np.asarray(x, dtype=float).ravel() for x in loads_per_angle])
    lo, hi = min(float(all_loads.min()), 0.0), max(float(all_loads.max()), 0.0)
    parts = [np.array([-load_limit, 0.0, load_limit])]
    if lo < 0:
        parts.append(np.linspace(lo, 0.0, KNOT_INTERVALS_PER_SIDE + 1))
    if hi > 0:
        parts.append(np.linspace(0.0, hi, KNOT_INTERVALS_PER_SIDE + 1))
    for loads in loads_per_angle:
        parts.append(np.array([np.min(loads), np.max(loads)], dtype=float))
    knots = np.unique(np.concatenate(parts))
    # Merge knots closer than 1e-6 of the range (keep data extremes exact).
    keep = np.concatenate([[True], np.diff(knots) > 1e-6 * load_limit])
    return knots[keep]


def _hat_integrals(knots: np.ndarray, loads: np.ndarray) -> np.ndarray:
    """Matrix of int_0^F phi_k(u) du for piecewise-linear hat functions phi_k on ``knots``."""

    def from_left(values: np.ndarray) -> np.ndarray:
        out = np.zeros((len(values), len(knots)))
        h = np.diff(knots)
        idx = _segment(knots, values)
        for i, (j, value) in enumerate(zip(idx, values, strict=True)):
            out[i, :j] += 0.5 * h[:j]
            out[i, 1 : j + 1] += 0.5 * h[:j]
            s = value - knots[j]
            out[i, j] += s - s * s / (2 * h[j])
            out[i, j + 1] += s * s / (2 * h[j])
        return out

    return from_left(loads) - from_left(np.zeros(1))


def _curvature_penalty(knots: np.ndarray, *, span: float) -> np.ndarray:
    """Rows whose squared sum is int c'(F)^2 dF * span^3 (displacement units squared).

    Penalising the slope of the compliance (not its curvature) keeps c close to the data
    secants between sparse data loads, so the compliance at the data ends, which is held
    constant beyond them, is the end secant rather than an overshoot.
    """
    h = np.diff(knots)
    rows = np.zeros((len(knots) - 1, len(knots)))
    weight = span**1.5 / np.sqrt(h)
    rows[np.arange(len(h)), np.arange(len(h))] = -weight
    rows[np.arange(len(h)), np.arange(1, len(h) + 1)] = weight
    return rows


def _knot_displacements(knots: np.ndarray, compliance: np.ndarray, x_at_zero: float) -> np.ndarray:
    """x at the knots from piecewise-linear compliance, anchored at x(0) = ``x_at_zero``."""
    increments = 0.5 * np.diff(knots) * (compliance[:-1] + compliance[1:])
    cumulative = np.concatenate([[0.0], np.cumsum(increments)])
    zero = int(np.flatnonzero(knots == 0.0)[0])
    return x_at_zero + (cumulative - cumulative[zero])


def _segment(knots: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.clip(np.searchsorted(knots, values, side="right") - 1, 0, len(knots) - 2)


def _quadratic(curve: MonotoneCurve, idx: np.ndarray, t: np.ndarray) -> np.ndarray:
    h = curve.knots_load[idx + 1] - curve.knots_load[idx]
    c0, c1 = curve.compliance[idx], curve.compliance[idx + 1]
    return curve.displacement[idx] + t * (c0 + 0.5 * (c1 - c0) / h * t)


def _solve_segment(dx: np.ndarray, c0: np.ndarray, c1: np.ndarray, h: np.ndarray) -> np.ndarray:
    """t in a segment with x - x_k = dx = c0 t + (c1 - c0) t^2 / (2 h) (stable root)."""
    slope = (c1 - c0) / h
    disc = np.maximum(c0 * c0 + 2.0 * slope * dx, 0.0)
    return 2.0 * dx / (c0 + np.sqrt(disc))


def _inverse_rows(
    knots: np.ndarray, disp: np.ndarray, comp: np.ndarray, x: np.ndarray
) -> np.ndarray:
    """Inverse of one curve (1-D tables), linear beyond the table ends."""
    idx = _segment(disp, x)
    h = knots[idx + 1] - knots[idx]
    t = _solve_segment(x - disp[idx], comp[idx], comp[idx + 1], h)
    load = knots[idx] + np.clip(t, 0.0, h)
    below, above = x < disp[0], x > disp[-1]
    load = np.where(below, knots[0] + (x - disp[0]) / comp[0], load)
    return np.where(above, knots[-1] + (x - disp[-1]) / comp[-1], load)


def _within(values: npt.ArrayLike, lo: float, hi: float, *, what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    bad = ~(np.isfinite(arr) & (arr >= lo) & (arr <= hi))
    if np.any(bad):
        first = arr[bad].ravel()[0]
        raise OperatingRangeError(
            f"{what} {first:g} is outside the operating range [{lo:g}, {hi:g}] "
            f"({int(np.count_nonzero(bad))} value(s))"
        )
    return arr


# --------------------------------------------------------------------------------------------
# Interpolation across flexion (Sec. 3.3.5.3, 3.3.6.3, 3.6.2)
# --------------------------------------------------------------------------------------------
