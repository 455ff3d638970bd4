"""Monotone laxity curves per flexion angle and their interpolation across flexion.

Thesis Sec. 3.3.5-3.3.6 (AP and IE stiffness), Appendices F-I (the MATLAB fits) and Sec. 3.6.2
(interpolation across flexion). See ``docs/laxity.md`` for the method and every departure from
the thesis.

Representation
--------------
Each fitted angle is one curve x(F) (displacement in mm or deg against load in N or N*mm) whose
*compliance* c(F) = dx/dF is piecewise linear on a load knot grid that spans the operating range
(AP +-400 N, IE +-12 500 N*mm; Sec. 3.7). So x(F) is a C1 piecewise quadratic,

* monotone increasing because c > 0 at every knot,
* with stiffness dF/dx = 1/c >= ``min_stiffness`` because c <= 1/min_stiffness at every knot,
* linear beyond the data (constant compliance, the linear region of ligament mechanics),
* cheap: one ``np.searchsorted`` per query, and exactly invertible (a quadratic per segment).

Fitting is bounded linear least squares in the displacement error at the data loads (the quantity
of Table 3.3) with a small curvature penalty on c. All angles of one knee share one knot grid, so
the ``"displacement"`` interpolation (Sec. 3.6.2 fix) blends knot tables directly.

The deficient knee (Sec. 3.3.5.1, 3.3.6.1) is the intact reference knee plus extra laxity on the
anterior/internal side only: c_def(F) = c_int(F) * (1 + (g - 1) r(F)) for F > 0, where r ramps
from 0 at zero load to 1 over the first two positive knot intervals and g >= 1 (one number per
angle) is fitted to the anterior/internal data (the single FE point of the cadaver set). For
F <= 0 the deficient tables are copies of the intact ones, so both knees agree exactly there.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import ClassVar, Final, Literal

import numpy as np
import numpy.typing as npt
from scipy.optimize import lsq_linear, minimize_scalar

from kneebrace.calibration_data import read_calibration
from kneebrace.conventions import DOFS, FLEXION_MAX_DEG, FLEXION_MIN_DEG, LOAD_LIMIT, as_dof
from kneebrace.datasets import COLUMNS, Dof, LaxityData, load_default_laxity
from kneebrace.errors import DataProblem, KneebraceDataError, OperatingRangeError

__all__ = [
    "DEFAULT_SMOOTHING",
    "EXTRA_LAXITY_MIN_COMPLIANCE_RATIO",
    "INTERPOLATIONS",
    "KNOT_INTERVALS_PER_SIDE",
    "MAX_STIFFNESS",
    "THESIS_LINEAR_FITS",
    "DataOffsets",
    "DeficientFit",
    "ExtraLaxityShape",
    "Interpolation",
    "KneeLaxityModel",
    "MinStiffness",
    "MonotoneCurve",
    "calibrated_data_offsets",
    "calibrated_extra_laxity_shapes",
    "default_knee_models",
    "default_load_knots",
    "extra_laxity_compliance",
    "fit_monotone_curve",
]

Interpolation = Literal["displacement", "load"]
INTERPOLATIONS: Final = ("displacement", "load")

#: Upper stiffness bound (N/mm for AP, N*mm/deg for IE), a numerical floor on compliance so every
#: curve is strictly increasing. The stiffest data, IE at 0 deg, are about 1.3e5 N*mm/deg.
MAX_STIFFNESS: Final[dict[str, float]] = {"ap": 1.0e4, "ie": 1.0e7}

#: Knot intervals on each side of zero load inside the data range.
KNOT_INTERVALS_PER_SIDE: Final = 16

#: Weight of the curvature penalty on the compliance (dimensionless, see ``docs/laxity.md``).
DEFAULT_SMOOTHING: Final = 1.0e-5

#: Fits that are straight lines (thesis App. F.2/G.2: ``fit(..., 'poly1')`` for IE at 0 deg,
#: where the data are flat and noisy).
THESIS_LINEAR_FITS: Final = frozenset({("ie", 0.0)})

_MAX_EXTRA_RATIO: Final = 1000.0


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
#: lower floor; 0.25 was tried and broke load-mode monotonicity between 0 and 30 deg.
EXTRA_LAXITY_MIN_COMPLIANCE_RATIO: Final = 1.0


@dataclass(frozen=True)
class ExtraLaxityShape:
    """Profile of the deficient knee's extra laxity at one angle (alternative to the ratio g).

    The extra laxity e(F) = x_def(F) - x_int(F) on the anterior/internal branch (F > 0) rises
    with a smoothstep from 0 at F = 0 to ``peak_ratio * e_end`` at F_p = ``peak_load_fraction *
    F_end``, falls with a smoothstep to ``e_end`` at F_end (the largest injured data load, the FE
    point of Sec. 3.3.5.1 / 3.3.6.1) and stays ``e_end`` beyond, so the injured curve runs
    parallel to the intact one outside the data. ``e_end`` is solved so that the curve passes
    through the FE point exactly; e >= 0 everywhere, so the injured knee is never less lax. The
    compliance (piecewise linear on the intact knots) is continuous, equals the intact one at
    zero load and must stay within [``EXTRA_LAXITY_MIN_COMPLIANCE_RATIO`` * intact,
    1 / min stiffness]. The shape between zero and the FE point is not measured (one FE point
    per angle); ``kneebrace.calibration`` sets it from the thesis's inverse-plant sweeps (App. J).

    Attributes
    ----------
    peak_load_fraction:
        F_p / F_end, dimensionless, in [0.05, 1].
    peak_ratio:
        e(F_p) / e_end, dimensionless, in [1, 5]; 1 means the extra laxity is all reached by F_p
        and constant after.
    """

    peak_load_fraction: float
    peak_ratio: float = 1.0

    BOUNDS: ClassVar[Mapping[str, tuple[float, float]]] = MappingProxyType(
        {"peak_load_fraction": (0.05, 1.0), "peak_ratio": (1.0, 5.0)}
    )

    def __post_init__(self) -> None:
        for name, (low, high) in self.BOUNDS.items():
            value = getattr(self, name)
            if not (isinstance(value, int | float) and np.isfinite(value) and low <= value <= high):
                raise ValueError(
                    f"{name} must be a finite number in [{low:g}, {high:g}], got {value!r}"
                )


#: Per DoF (``"ap"``/``"ie"``), flexion angle (deg) and data load (N or N*mm): an offset (mm or
#: deg) added to every data displacement at that load before a knee is fitted (see
#: :meth:`KneeLaxityModel.fit` ``data_offsets``). The model keeps the *measured* data.
DataOffsets = Mapping[str, Mapping[float, Mapping[float, float]]]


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


@dataclass(frozen=True, eq=False)
class _Tables:
    """Knot tables of one DoF of one knee: one row per fitted angle, one column per load knot."""

    angles: np.ndarray
    knots: np.ndarray
    disp: np.ndarray
    comp: np.ndarray

    @classmethod
    def from_curves(cls, angles: Collection[float], curves: Collection[MonotoneCurve]) -> _Tables:
        knots = next(iter(curves)).knots_load
        if any(not np.array_equal(c.knots_load, knots) for c in curves):
            raise ValueError("all curves of one knee must share the load knots")
        return cls(
            np.asarray(list(angles), dtype=float),
            knots,
            np.vstack([c.displacement for c in curves]),
            np.vstack([c.compliance for c in curves]),
        )

    def weights(self, flexion: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Neighbouring fitted angles (a, b) and weight w of b; constant beyond the fitted range."""
        a = np.clip(
            np.searchsorted(self.angles, flexion, side="right") - 1, 0, len(self.angles) - 2
        )
        b = a + 1
        w = np.clip((flexion - self.angles[a]) / (self.angles[b] - self.angles[a]), 0.0, 1.0)
        return a, b, w

    def disp_forward(
        self, load: np.ndarray, a: np.ndarray, b: np.ndarray, w: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``"displacement"`` mode: x = (1-w) x_a(F) + w x_b(F) and its compliance."""
        k = _segment(self.knots, load)
        h = self.knots[k + 1] - self.knots[k]
        t = load - self.knots[k]
        v = 1.0 - w
        x0 = v * self.disp[a, k] + w * self.disp[b, k]
        c0 = v * self.comp[a, k] + w * self.comp[b, k]
        c1 = v * self.comp[a, k + 1] + w * self.comp[b, k + 1]
        slope = (c1 - c0) / h
        return x0 + t * (c0 + 0.5 * slope * t), c0 + slope * t

    def disp_ends(
        self, a: np.ndarray, b: np.ndarray, w: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        v = 1.0 - w
        return (
            v * self.disp[a, 0] + w * self.disp[b, 0],
            v * self.disp[a, -1] + w * self.disp[b, -1],
        )

    def disp_inverse(
        self, x: np.ndarray, a: np.ndarray, b: np.ndarray, w: np.ndarray
    ) -> np.ndarray:
        """Inverse of :meth:`disp_forward` (x inside the blended table range)."""
        v = 1.0 - w
        # Vectorised binary search for the segment in the blended (monotone) knot row.
        lo = np.zeros(len(x), dtype=np.intp)
        hi = np.full(len(x), len(self.knots) - 1, dtype=np.intp)
        for _ in range(int(np.ceil(np.log2(len(self.knots)))) + 1):
            mid = (lo + hi) // 2
            right = v * self.disp[a, mid] + w * self.disp[b, mid] <= x
            lo = np.where(right, mid, lo)
            hi = np.where(right, hi, mid)
        k = np.clip(lo, 0, len(self.knots) - 2)
        c0 = v * self.comp[a, k] + w * self.comp[b, k]
        c1 = v * self.comp[a, k + 1] + w * self.comp[b, k + 1]
        xk = v * self.disp[a, k] + w * self.disp[b, k]
        h = self.knots[k + 1] - self.knots[k]
        t = _solve_segment(x - xk, c0, c1, h)
        return self.knots[k] + np.clip(t, 0.0, h)

    def curve_inverse(self, j: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Load and compliance of fitted curve ``j`` (per sample) at x, linear beyond the ends."""
        load = np.empty_like(x)
        comp = np.empty_like(x)
        for row in np.unique(j):
            sel = j == row
            disp, cmp_row = self.disp[row], self.comp[row]
            load[sel] = _inverse_rows(self.knots, disp, cmp_row, x[sel])
            inside = np.clip(load[sel], self.knots[0], self.knots[-1])
            k = _segment(self.knots, inside)
            h = self.knots[k + 1] - self.knots[k]
            comp[sel] = cmp_row[k] + (cmp_row[k + 1] - cmp_row[k]) * (inside - self.knots[k]) / h
        return load, comp

    def load_inverse(
        self, x: np.ndarray, a: np.ndarray, b: np.ndarray, w: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``"load"`` mode (thesis): F = (1-w) F_a(x) + w F_b(x) and its stiffness dF/dx."""
        fa, ca = self.curve_inverse(a, x)
        fb, cb = self.curve_inverse(b, x)
        return (1.0 - w) * fa + w * fb, (1.0 - w) / ca + w / cb

    def load_forward(
        self, load: np.ndarray, a: np.ndarray, b: np.ndarray, w: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """x with :meth:`load_inverse` (x) = F; the root lies between x_a(F) and x_b(F)."""
        xa, _ = self.disp_forward(load, a, a, np.zeros_like(w))
        xb, _ = self.disp_forward(load, b, b, np.zeros_like(w))

        def fun(x: np.ndarray, sel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return self.load_inverse(x, a[sel], b[sel], w[sel])

        x = _solve_increasing(
            fun, load, np.minimum(xa, xb), np.maximum(xa, xb), (1.0 - w) * xa + w * xb
        )
        _, stiffness = self.load_inverse(x, a, b, w)
        return x, 1.0 / stiffness


def _solve_increasing(
    fun: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
    target: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    start: np.ndarray,
    *,
    max_iterations: int = 100,
) -> np.ndarray:
    """Vectorised safeguarded Newton for increasing ``fun`` with a root in [lo, hi]."""
    x, lo, hi = start.copy(), lo.copy(), hi.copy()
    active = np.flatnonzero(hi > lo)
    scale = np.maximum(np.abs(hi - lo), 1e-12)
    for _ in range(max_iterations):
        if active.size == 0:
            break
        value, slope = fun(x[active], active)
        f = value - target[active]
        xa = x[active]
        lo[active] = np.where(f < 0, xa, lo[active])
        hi[active] = np.where(f > 0, xa, hi[active])
        step = xa - f / slope
        bisect = 0.5 * (lo[active] + hi[active])
        new = np.where((step > lo[active]) & (step < hi[active]), step, bisect)
        done = (np.abs(new - xa) <= 1e-13 * scale[active] + 1e-14) | (f == 0)
        x[active] = np.where(f == 0, xa, new)
        active = active[~done]
    return x


# --------------------------------------------------------------------------------------------
# One knee
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class KneeLaxityModel:
    """Fitted laxity of one knee (intact or deficient) over flexion 0-90 deg.

    Build with :meth:`fit`. All query methods are vectorised, broadcast their two arguments and
    raise :class:`~kneebrace.errors.OperatingRangeError` for flexion outside 0-90 deg, loads
    outside AP +-400 N / IE +-12 500 N*mm (Sec. 3.7), or displacements outside the range those
    loads produce at the queried flexion.

    Attributes
    ----------
    data:
        The laxity data the model was fitted to.
    interpolation:
        ``"displacement"`` (default; x(F, θ) = (1-w) x_a(F) + w x_b(F), the fix proposed in
        Sec. 3.6.2) or ``"load"`` (the thesis surface: F(x, θ) = (1-w) F_a(x) + w F_b(x)).
    min_stiffness:
        Minimum stiffness every curve keeps.
    curves:
        Per DoF (``"ap"``, ``"ie"``), the fitted curve at each fitted angle.
    flexion_deg_by_dof:
        Per DoF, the fitted flexion angles (deg).
    extra_laxity_ratio:
        Per DoF and fitted angle, the compliance ratio g >= 1 of the anterior/internal branch
        relative to the reference knee (all 1.0 for a knee fitted without reference).
    reference:
        The intact knee this (deficient) knee was fitted against, or ``None``.
    data_offsets:
        The displacement offsets (mm or deg) applied to :attr:`data` before fitting (empty: the
        measured data were fitted as they are), see :meth:`fit`.
    """

    data: LaxityData
    interpolation: Interpolation
    min_stiffness: MinStiffness
    curves: Mapping[str, tuple[MonotoneCurve, ...]]
    flexion_deg_by_dof: Mapping[str, tuple[float, ...]]
    extra_laxity_ratio: Mapping[str, tuple[float, ...]]
    reference: KneeLaxityModel | None = None
    data_offsets: DataOffsets = field(default_factory=dict)
    _own: Mapping[str, _Tables] = field(default_factory=dict, repr=False)
    _extra: Mapping[str, _Tables] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f"interpolation must be one of {INTERPOLATIONS}")

    @classmethod
    def fit(
        cls,
        data: LaxityData,
        *,
        interpolation: Interpolation = "displacement",
        reference: KneeLaxityModel | None = None,
        min_stiffness: MinStiffness = MinStiffness(),  # noqa: B008 (frozen, immutable)
        linear_fits: Collection[tuple[str, float]] = THESIS_LINEAR_FITS,
        smoothing: float = DEFAULT_SMOOTHING,
        extra_laxity_shapes: Mapping[str, Mapping[float, ExtraLaxityShape]] | None = None,
        data_offsets: DataOffsets | None = None,
    ) -> KneeLaxityModel:
        """Fit one knee.

        Parameters
        ----------
        data:
            Laxity data of this knee.
        interpolation:
            ``"displacement"`` or ``"load"``, see the class docstring.
        reference:
            The intact (healthy) knee fitted on the same subject. If given, this knee is the
            injured one: its posterior (AP) and external (IE) branches *are* the reference's
            (thesis Sec. 3.3.5.1, 3.3.6.1: the ACL restrains anterior translation and internal
            rotation only) and only its anterior/internal data are fitted, as extra laxity.
        min_stiffness:
            Minimum stiffness of every curve.
        linear_fits:
            ``(dof, flexion_deg)`` pairs fitted with a straight line (default: IE at 0 deg, as
            the thesis). Ignored for an injured knee (it follows its reference's shape).
        smoothing:
            Curvature penalty weight, see :func:`fit_monotone_curve`.
        extra_laxity_shapes:
            Injured knee only: per DoF and angle, an :class:`ExtraLaxityShape` replacing the
            ratio-g extra laxity there (default ``None``: the ratio g at every angle). See
            :meth:`with_extra_laxity_shapes`.
        data_offsets:
            Knee without reference only: per DoF, angle and data load, an offset (mm or deg)
            added to every data displacement at that load before fitting (default ``None``: the
            data as measured). ``kneebrace.calibration`` uses this to place each curve within
            the data's error (e.g. between the two differing zero-load readings) jointly with
            the brace, ``docs/calibration.md``. :attr:`data` stays the measured data, so fit
            errors are still reported against the measurements.

        Raises
        ------
        KneebraceDataError
            If an injured knee has flexion angles its reference lacks.
        ValueError
            If ``extra_laxity_shapes`` is given without ``reference`` or is infeasible, or
            ``data_offsets`` is given with ``reference`` or names a DoF, angle or load that the
            data lack, or an offset is not finite.
        """
        if extra_laxity_shapes is not None and reference is None:
            raise ValueError("extra_laxity_shapes needs a reference (intact) knee")
        if data_offsets and reference is not None:
            raise ValueError("data_offsets apply to a knee fitted without reference")
        offsets = _frozen_offsets(data, data_offsets or {})
        curves: dict[str, tuple[MonotoneCurve, ...]] = {}
        angles: dict[str, tuple[float, ...]] = {}
        ratios: dict[str, tuple[float, ...]] = {}
        extra: dict[str, _Tables] = {}
        if reference is None:
            for dof in ("ap", "ie"):
                angles[dof] = data.flexion_angles_deg(dof)
                blocks = [
                    _offset_block(data.block(dof, a), offsets.get(dof, {}).get(a, {}))
                    for a in angles[dof]
                ]
                knots = default_load_knots([blk[0] for blk in blocks], LOAD_LIMIT[dof])
                curves[dof] = tuple(
                    fit_monotone_curve(
                        loads,
                        disps,
                        min_stiffness=min_stiffness.for_dof(dof),
                        max_stiffness=MAX_STIFFNESS[dof],
                        load_limit=LOAD_LIMIT[dof],
                        linear=(dof, angle) in linear_fits,
                        knots_load=knots,
                        smoothing=smoothing,
                    )
                    for angle, (loads, disps, _) in zip(angles[dof], blocks, strict=True)
                )
                ratios[dof] = tuple(1.0 for _ in angles[dof])
        else:
            _check_angles_against_reference(data, reference)
            for dof in DOFS:
                angles[dof] = reference.flexion_deg_by_dof[dof]
                ratios[dof], curves[dof] = _fit_extra_laxity(
                    data, reference, dof, min_stiffness.for_dof(dof)
                )
                base = reference._own[dof]
                own = _Tables.from_curves(angles[dof], curves[dof])
                extra[dof] = _Tables(
                    base.angles, base.knots, own.disp - base.disp, own.comp - base.comp
                )
        own_tables = {dof: _Tables.from_curves(angles[dof], curves[dof]) for dof in curves}
        model = cls(
            data=data,
            interpolation=interpolation,
            min_stiffness=min_stiffness,
            curves=curves,
            flexion_deg_by_dof=angles,
            extra_laxity_ratio=ratios,
            reference=reference,
            data_offsets=offsets,
            _own=own_tables,
            _extra=extra,
        )
        return (
            model
            if not extra_laxity_shapes
            else model.with_extra_laxity_shapes(extra_laxity_shapes)
        )

    def with_extra_laxity_shapes(
        self, shapes: Mapping[str, Mapping[float, ExtraLaxityShape]]
    ) -> KneeLaxityModel:
        """This injured knee with the extra laxity at some angles given by a profile (no refit of
        the other angles).

        At each ``(dof, angle)`` of ``shapes`` the anterior/internal branch becomes the reference
        curve plus the :class:`ExtraLaxityShape` profile through the injured point at the largest
        load (the FE point); F <= 0 stays the reference's bit for bit. ``extra_laxity_ratio``
        there reports the mean compliance ratio over [0, F_end], (x(F_end) - x(0)) divided by the
        reference's. Used by :mod:`kneebrace.calibration`, cheap (no least squares).

        Raises
        ------
        ValueError
            If this knee has no reference, a DoF/angle is unknown or has no injured data with
            F > 0, or a profile is infeasible (see :func:`_shaped_extra_laxity_curve`).
        """
        reference = self.reference
        if reference is None:
            raise ValueError("extra-laxity shapes apply to an injured knee (fitted with reference)")
        curves, ratios = dict(self.curves), dict(self.extra_laxity_ratio)
        for key, per_angle in shapes.items():
            dof = as_dof(key)
            angles = reference.flexion_deg_by_dof[dof]
            dof_curves, dof_ratios = list(curves[dof]), list(ratios[dof])
            for angle, shape in per_angle.items():
                if angle not in angles or angle not in self.data.flexion_angles_deg(dof):
                    raise ValueError(f"no {dof.upper()} data at {angle:g} deg for a shape")
                loads, disps, _ = self.data.block(dof, angle)
                if not np.any(loads > 0):
                    raise ValueError(
                        f"no {dof.upper()} injured data with load > 0 at {angle:g} deg"
                    )
                end_load = float(loads.max())
                end_disp = float(np.mean(disps[loads == end_load]))
                j = angles.index(angle)
                base = reference.curves[dof][j]
                curve = _shaped_extra_laxity_curve(
                    base, shape, end_load, end_disp, self.min_stiffness.for_dof(dof)
                )
                dof_curves[j] = curve
                k = int(np.flatnonzero(base.knots_load == end_load)[0])
                zero = int(np.flatnonzero(base.knots_load == 0.0)[0])
                dof_ratios[j] = float(
                    (curve.displacement[k] - curve.displacement[zero])
                    / (base.displacement[k] - base.displacement[zero])
                )
            curves[dof], ratios[dof] = tuple(dof_curves), tuple(dof_ratios)
        own, extra = self._injured_tables(curves, reference)
        return replace(self, curves=curves, extra_laxity_ratio=ratios, _own=own, _extra=extra)

    def _injured_tables(
        self, curves: Mapping[str, tuple[MonotoneCurve, ...]], reference: KneeLaxityModel
    ) -> tuple[dict[str, _Tables], dict[str, _Tables]]:
        """Evaluation tables of injured-knee curves and of their extra laxity over
        ``reference`` (what load mode adds to the reference's load-mode surface)."""
        own = {
            dof: _Tables.from_curves(self.flexion_deg_by_dof[dof], curves[dof]) for dof in curves
        }
        extra = {
            dof: _Tables(
                reference._own[dof].angles,
                reference._own[dof].knots,
                own[dof].disp - reference._own[dof].disp,
                own[dof].comp - reference._own[dof].comp,
            )
            for dof in curves
        }
        return own, extra

    def with_reference(self, reference: KneeLaxityModel) -> KneeLaxityModel:
        """This injured knee's ratio-g extra laxity on another reference knee, g not refitted.

        Every curve becomes :func:`_extra_laxity_curve` of the new reference's curve with this
        knee's :attr:`extra_laxity_ratio` (so F <= 0 is the new reference bit for bit); profiles
        set by :meth:`with_extra_laxity_shapes` are dropped (apply them again). The injured data
        points are matched exactly only where the new reference equals the old one on that
        branch: a fast path for calibration loops (:mod:`kneebrace.calibration`); use
        :meth:`fit` for a final model.

        Raises
        ------
        ValueError
            If this knee has no reference or the new reference has other angles or knots.
        """
        if self.reference is None:
            raise ValueError("with_reference applies to an injured knee (fitted with reference)")
        curves: dict[str, tuple[MonotoneCurve, ...]] = {}
        for dof in ("ap", "ie"):
            if reference.flexion_deg_by_dof[dof] != self.flexion_deg_by_dof[dof] or any(
                not np.array_equal(new.knots_load, old.knots_load)
                for new, old in zip(reference.curves[dof], self.curves[dof], strict=True)
            ):
                raise ValueError("the new reference must have the same angles and load knots")
            curves[dof] = tuple(
                _extra_laxity_curve(base, g, self.min_stiffness.for_dof(dof))
                for base, g in zip(reference.curves[dof], self.extra_laxity_ratio[dof], strict=True)
            )
        own, extra = self._injured_tables(curves, reference)
        return replace(self, reference=reference, curves=curves, _own=own, _extra=extra)

    @property
    def fitted_flexion_deg(self) -> tuple[float, ...]:
        """Sorted union of the fitted flexion angles of both DoFs (deg)."""
        return tuple(
            sorted(set(self.flexion_deg_by_dof["ap"]) | set(self.flexion_deg_by_dof["ie"]))
        )

    def with_interpolation(self, mode: Interpolation) -> KneeLaxityModel:
        """The same fitted knee with another interpolation across flexion (no refit)."""
        if mode not in INTERPOLATIONS:
            raise ValueError(f"interpolation must be one of {INTERPOLATIONS}, got {mode!r}")
        reference = None if self.reference is None else self.reference.with_interpolation(mode)
        return replace(self, interpolation=mode, reference=reference)

    def displacement_tables(
        self, dof: Dof
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The knot tables ``"displacement"`` mode evaluates, as copies: fitted angles (deg),
        load knots (N or N*mm), and displacement (mm or deg) and compliance at the knots, one
        row per angle. What :mod:`kneebrace.kernel.pack` packs for the compiled kernel."""
        own = self._own[dof]
        return own.angles.copy(), own.knots.copy(), own.disp.copy(), own.comp.copy()

    # -- compliance direction -----------------------------------------------------------------
    def ap_displacement_mm(
        self, ap_force_n: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> np.ndarray:
        """AP tibial translation (mm, + anterior) under AP load ``ap_force_n`` (N, + anterior)."""
        return self._forward("ap", ap_force_n, flexion_deg)[0]

    def ie_rotation_deg(
        self, ie_torque_nmm: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> np.ndarray:
        """IE tibial rotation (deg, + internal) under IE torque ``ie_torque_nmm`` (N*mm)."""
        return self._forward("ie", ie_torque_nmm, flexion_deg)[0]

    def ap_compliance_mm_per_n(
        self, ap_force_n: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> np.ndarray:
        """d(AP displacement)/d(AP force) in mm/N; always <= 1 / min AP stiffness."""
        return self._forward("ap", ap_force_n, flexion_deg)[1]

    def ie_compliance_deg_per_nmm(
        self, ie_torque_nmm: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> np.ndarray:
        """d(IE rotation)/d(IE torque) in deg/(N*mm); always <= 1 / min IE stiffness."""
        return self._forward("ie", ie_torque_nmm, flexion_deg)[1]

    def displacement_and_compliance(
        self, dof: Dof, load: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> tuple[np.ndarray, np.ndarray]:
        """Displacement (mm or deg) and compliance (mm/N or deg/(N*mm)) in one evaluation."""
        return self._forward(dof, load, flexion_deg)

    # -- stiffness direction (inverse) --------------------------------------------------------
    def ap_force_n(
        self, ap_displacement_mm: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> np.ndarray:
        """AP load (N) that holds the tibia at ``ap_displacement_mm`` (mm)."""
        return self._inverse("ap", ap_displacement_mm, flexion_deg)

    def ie_torque_nmm(
        self, ie_rotation_deg: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> np.ndarray:
        """IE torque (N*mm) that holds the tibia at ``ie_rotation_deg`` (deg)."""
        return self._inverse("ie", ie_rotation_deg, flexion_deg)

    def ap_stiffness_n_per_mm(
        self, ap_displacement_mm: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> np.ndarray:
        """dF/dx (N/mm) at AP displacement ``ap_displacement_mm`` (mm)."""
        load = self.ap_force_n(ap_displacement_mm, flexion_deg)
        return 1.0 / self.ap_compliance_mm_per_n(load, flexion_deg)

    def ie_stiffness_nmm_per_deg(
        self, ie_rotation_deg: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> np.ndarray:
        """dT/dθ (N*mm/deg) at IE rotation ``ie_rotation_deg`` (deg)."""
        load = self.ie_torque_nmm(ie_rotation_deg, flexion_deg)
        return 1.0 / self.ie_compliance_deg_per_nmm(load, flexion_deg)

    def displacement_range(
        self, dof: Dof, flexion_deg: npt.ArrayLike
    ) -> tuple[np.ndarray, np.ndarray]:
        """Displacement (mm or deg) at the lower and upper operating load limit."""
        flex = _check_flexion(flexion_deg)
        limit = LOAD_LIMIT[dof]
        lo = self._forward(dof, np.full(flex.shape, -limit), flex)[0]
        hi = self._forward(dof, np.full(flex.shape, limit), flex)[0]
        return lo, hi

    # -- internals ----------------------------------------------------------------------------
    def _forward(
        self, dof: Dof, load: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> tuple[np.ndarray, np.ndarray]:
        limit = LOAD_LIMIT[dof]
        load_arr, flex = np.broadcast_arrays(
            np.asarray(load, dtype=float), _check_flexion(flexion_deg)
        )
        _within(load_arr, -limit, limit, what=f"{COLUMNS[dof][1]}")
        shape = load_arr.shape
        x, c = self._forward_flat(dof, load_arr.ravel(), flex.ravel())
        return x.reshape(shape), c.reshape(shape)

    def _forward_flat(
        self, dof: Dof, load: np.ndarray, flex: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        own = self._own[dof]
        a, b, w = own.weights(flex)
        if self.interpolation == "displacement":
            return own.disp_forward(load, a, b, w)
        if self.reference is None:
            return own.load_forward(load, a, b, w)
        x, c = self.reference._own[dof].load_forward(load, a, b, w)
        ex, ec = self._extra[dof].disp_forward(load, a, b, w)
        return x + ex, c + ec

    def _inverse(self, dof: Dof, disp: npt.ArrayLike, flexion_deg: npt.ArrayLike) -> np.ndarray:
        limit = LOAD_LIMIT[dof]
        disp_arr, flex = np.broadcast_arrays(
            np.asarray(disp, dtype=float), _check_flexion(flexion_deg)
        )
        shape = disp_arr.shape
        x, th = disp_arr.ravel(), flex.ravel()
        own = self._own[dof]
        a, b, w = own.weights(th)
        if self.interpolation == "displacement":
            lo, hi = own.disp_ends(a, b, w)
        else:
            lo = self._forward_flat(dof, np.full(x.shape, -limit), th)[0]
            hi = self._forward_flat(dof, np.full(x.shape, limit), th)[0]
        # Round-off slack: the range ends come from a separate (possibly iterative) evaluation.
        slack = 1e-9 * (hi - lo)
        bad = ~(np.isfinite(x) & (x >= lo - slack) & (x <= hi + slack))
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise OperatingRangeError(
                f"{COLUMNS[dof][2]} {x[i]:g} at flexion {th[i]:g} deg is outside "
                f"[{lo[i]:g}, {hi[i]:g}], the range of loads +-{limit:g} "
                f"({int(np.count_nonzero(bad))} value(s))"
            )
        if self.interpolation == "displacement":
            load = own.disp_inverse(x, a, b, w)
        elif self.reference is None:
            load = own.load_inverse(x, a, b, w)[0]
        else:
            load = self._deficient_load_mode_inverse(dof, x, th, a, b, w)
        return np.clip(load, -limit, limit).reshape(shape)

    def _deficient_load_mode_inverse(
        self,
        dof: Dof,
        x: np.ndarray,
        flex: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        w: np.ndarray,
    ) -> np.ndarray:
        base = self.reference._own[dof]  # type: ignore[union-attr]
        extra = self._extra[dof]
        limit = LOAD_LIMIT[dof]
        base_load = base.load_inverse(x, a, b, w)[0]
        # For F <= 0 the extra laxity is zero, so the base inverse is exact there.
        positive = np.flatnonzero(base_load > 0)
        load = base_load.copy()
        if positive.size:

            def fun(f: np.ndarray, sel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
                s = positive[sel]
                xb, cb = base.load_forward(f, a[s], b[s], w[s])
                xe, ce = extra.disp_forward(f, a[s], b[s], w[s])
                return xb + xe, cb + ce

            upper = np.minimum(base_load[positive], limit)
            load[positive] = _solve_increasing(
                fun, x[positive], np.zeros(positive.size), upper, 0.5 * upper
            )
        return load


def _frozen_offsets(data: LaxityData, offsets: DataOffsets) -> DataOffsets:
    """Validated read-only copy of ``offsets`` (see :meth:`KneeLaxityModel.fit`)."""
    out: dict[str, Mapping[float, Mapping[float, float]]] = {}
    for key, per_angle in offsets.items():
        dof = as_dof(key)
        angles = data.flexion_angles_deg(dof)
        dof_out: dict[float, Mapping[float, float]] = {}
        for angle, per_load in per_angle.items():
            if angle not in angles:
                raise ValueError(f"no {dof.upper()} data at {angle:g} deg for a data offset")
            loads = data.block(dof, angle)[0]
            for load, offset in per_load.items():
                if not np.any(loads == load):
                    raise ValueError(
                        f"no {dof.upper()} data at load {load:g} and {angle:g} deg for an offset"
                    )
                if not np.isfinite(offset):
                    raise ValueError(f"data offset must be finite, got {offset!r}")
            dof_out[float(angle)] = MappingProxyType(
                {float(k): float(v) for k, v in per_load.items()}
            )
        out[dof] = MappingProxyType(dof_out)
    return MappingProxyType(out)


def _offset_block(
    block: tuple[np.ndarray, np.ndarray, np.ndarray], offsets: Mapping[float, float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    loads, disps, rows = block
    if not offsets:
        return block
    shifted = disps.copy()
    for load, offset in offsets.items():
        shifted[loads == load] += offset
    return loads, shifted, rows


def _check_flexion(flexion_deg: npt.ArrayLike) -> np.ndarray:
    return _within(flexion_deg, FLEXION_MIN_DEG, FLEXION_MAX_DEG, what="flexion_deg")


def _check_angles_against_reference(data: LaxityData, reference: KneeLaxityModel) -> None:
    problems = []
    for dof in ("ap", "ie"):
        known = set(reference.flexion_deg_by_dof[dof])
        for angle in data.flexion_angles_deg(dof):
            if angle not in known:
                problems.append(
                    DataProblem(
                        f"injured-knee data at flexion {angle:g} deg, but the reference (healthy) "
                        f"knee {reference.data.name!r} has no {dof.upper()} data at this angle; "
                        f"reference angles: {', '.join(f'{a:g}' for a in sorted(known))}",
                        file=data.file_name(dof),
                        column="flexion_deg",
                        flexion_deg=angle,
                    )
                )
    if problems:
        raise KneebraceDataError(problems)


def _fit_extra_laxity(
    data: LaxityData, reference: KneeLaxityModel, dof: Dof, min_stiffness: float
) -> tuple[tuple[float, ...], tuple[MonotoneCurve, ...]]:
    """Compliance ratio g per reference angle and the injured curves (see module docstring)."""
    ref_angles = reference.flexion_deg_by_dof[dof]
    ref_curves = dict(zip(ref_angles, reference.curves[dof], strict=True))
    fitted: dict[float, float] = {}
    for angle in data.flexion_angles_deg(dof):
        loads, disps, _ = data.block(dof, angle)
        anterior = loads > 0
        if not np.any(anterior):
            continue
        curve = ref_curves[angle]
        f_ant, x_ant = loads[anterior], disps[anterior]

        def sse(
            g: float, curve: MonotoneCurve = curve, f: np.ndarray = f_ant, x: np.ndarray = x_ant
        ) -> float:
            model = _extra_laxity_curve(curve, g, min_stiffness)
            return float(np.sum((model.displacement_at(f) - x) ** 2))

        # x(F; g) increases with g but saturates where the compliance cap binds, so scan a
        # geometric grid first and refine between the best grid neighbours.
        grid = np.geomspace(1.0, _MAX_EXTRA_RATIO, 61)
        best = int(np.argmin([sse(float(g)) for g in grid]))
        lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)]
        result = minimize_scalar(sse, bounds=(lo, hi), method="bounded", options={"xatol": 1e-12})
        fitted[angle] = min((float(result.x), float(grid[best])), key=sse)
    if fitted:
        known = np.array(sorted(fitted))
        ratios = np.interp(ref_angles, known, [fitted[a] for a in known])
    else:
        ratios = np.ones(len(ref_angles))
    curves = tuple(
        _extra_laxity_curve(ref_curves[a], float(g), min_stiffness)
        for a, g in zip(ref_angles, ratios, strict=True)
    )
    return tuple(float(g) for g in ratios), curves


def _extra_laxity_curve(
    reference: MonotoneCurve, ratio: float, min_stiffness: float
) -> MonotoneCurve:
    """The reference curve with anterior/internal compliance scaled by ``ratio`` (F > 0 only).

    The ratio ramps in with a smoothstep over the first two positive knot intervals so the
    compliance stays continuous at zero load; tables for F <= 0 are copied bit for bit.
    """
    knots = reference.knots_load
    positive = knots[knots > 0]
    ramp_end = positive[1] if len(positive) > 1 else positive[0]
    s = np.clip(knots / ramp_end, 0.0, 1.0)
    ramp = s * s * (3.0 - 2.0 * s)
    comp = np.minimum(reference.compliance * (1.0 + (ratio - 1.0) * ramp), 1.0 / min_stiffness)
    comp = np.maximum(comp, reference.compliance)
    comp[knots <= 0] = reference.compliance[knots <= 0]
    disp = reference.displacement.copy()
    zero = int(np.flatnonzero(knots == 0.0)[0])
    steps = 0.5 * np.diff(knots[zero:]) * (comp[zero:-1] + comp[zero + 1 :])
    disp[zero + 1 :] = disp[zero] + np.cumsum(steps)
    return MonotoneCurve(knots.copy(), comp, disp)


def _smoothstep_slope(u: np.ndarray) -> np.ndarray:
    """d/du of the smoothstep 3u^2 - 2u^3 on [0, 1] (zero outside)."""
    inside = (u > 0.0) & (u < 1.0)
    return np.where(inside, 6.0 * u * (1.0 - u), 0.0)


def extra_laxity_compliance(
    reference: MonotoneCurve,
    shape: ExtraLaxityShape,
    *,
    end_load: float,
    end_displacement: float,
) -> np.ndarray:
    """Knot compliances of the injured curve with extra-laxity profile ``shape`` (unchecked).

    Parameters
    ----------
    reference:
        The intact curve at this angle.
    shape:
        The profile, see :class:`ExtraLaxityShape`.
    end_load:
        Load of the FE point (N or N*mm), > 0 and a knot of ``reference``.
    end_displacement:
        Displacement of the FE point (mm or deg), above the reference curve.

    Returns
    -------
    numpy.ndarray
        dx/dF at ``reference.knots_load`` (mm/N or deg/(N*mm)); equal to the reference for
        F <= 0. Not checked against the bounds :func:`_shaped_extra_laxity_curve` enforces (an
        optimiser uses this to penalise infeasible shapes smoothly).
    """
    knots = reference.knots_load
    zero = int(np.flatnonzero(knots == 0.0)[0])
    ends = np.flatnonzero(knots == end_load)
    if end_load <= 0 or ends.size != 1:
        raise ValueError(f"end load {end_load:g} must be a positive knot of the reference curve")
    end = int(ends[0])
    gap = end_displacement - reference.displacement[end]
    if not gap > 0:
        raise ValueError("the injured data point must lie above the reference curve")
    peak = shape.peak_load_fraction * end_load
    # de/dF per unit e_end at the knots (the compliance is piecewise linear on them).
    slope = shape.peak_ratio * _smoothstep_slope(knots / peak) / peak
    if peak < end_load:
        width = end_load - peak
        slope -= (shape.peak_ratio - 1.0) * _smoothstep_slope((knots - peak) / width) / width
    slope[: zero + 1] = 0.0
    unit = 0.5 * np.sum(
        np.diff(knots[zero : end + 1]) * (slope[zero:end] + slope[zero + 1 : end + 1])
    )
    if not unit > 0:
        raise ValueError(f"extra-laxity shape {shape} is narrower than the load knot grid")
    return np.asarray(reference.compliance + (gap / unit) * slope, dtype=float)


def _shaped_extra_laxity_curve(
    reference: MonotoneCurve,
    shape: ExtraLaxityShape,
    end_load: float,
    end_displacement: float,
    min_stiffness: float,
) -> MonotoneCurve:
    """The reference curve plus the extra-laxity profile ``shape`` through the FE point
    (``end_load``, ``end_displacement``); tables for F <= 0 are copied bit for bit.

    Raises
    ------
    ValueError
        If the profile needs a compliance outside [EXTRA_LAXITY_MIN_COMPLIANCE_RATIO * intact,
        1 / min_stiffness] (or as :func:`extra_laxity_compliance`).
    """
    comp = extra_laxity_compliance(
        reference, shape, end_load=end_load, end_displacement=end_displacement
    )
    low = EXTRA_LAXITY_MIN_COMPLIANCE_RATIO * reference.compliance
    if np.any(comp < low * (1.0 - 1e-12)) or np.any(comp > (1.0 + 1e-12) / min_stiffness):
        raise ValueError(
            f"extra-laxity shape {shape} needs a compliance outside "
            f"[{EXTRA_LAXITY_MIN_COMPLIANCE_RATIO:g} x intact, 1 / min stiffness]"
        )
    knots = reference.knots_load
    zero = int(np.flatnonzero(knots == 0.0)[0])
    comp[: zero + 1] = reference.compliance[: zero + 1]
    disp = reference.displacement.copy()
    steps = 0.5 * np.diff(knots[zero:]) * (comp[zero:-1] + comp[zero + 1 :])
    disp[zero + 1 :] = disp[zero] + np.cumsum(steps)
    return MonotoneCurve(knots.copy(), comp, disp)


def calibrated_extra_laxity_shapes() -> Mapping[str, Mapping[float, ExtraLaxityShape]]:
    """Calibrated extra-laxity profiles of the cadaver C926B_R deficient knee (IE at 30/60/90
    deg), read from ``kneebrace/data/calibration/C926B_R.json``: the result of
    :func:`kneebrace.calibration.calibrate` (joint with the brace geometry, against the thesis's
    App. J sweeps; see ``docs/calibration.md``). Other DoFs/angles keep the ratio g."""
    shapes = read_calibration().extra_laxity_shapes
    return MappingProxyType(
        {
            dof: MappingProxyType(
                {angle: ExtraLaxityShape(**fields) for angle, fields in per_angle.items()}
            )
            for dof, per_angle in shapes.items()
        }
    )


def calibrated_data_offsets() -> DataOffsets:
    """Calibrated offsets (mm, deg) of the intact C926B_R data, within the data error (zero
    loads: inside the band of the two zero-load readings), read from
    ``kneebrace/data/calibration/C926B_R.json``: the result of
    :func:`kneebrace.calibration.calibrate` jointly with the brace (``docs/calibration.md``)."""
    return _frozen_offsets(load_default_laxity("intact"), read_calibration().data_offsets)


DeficientFit = Literal["calibrated", "ratio"]


@functools.cache
def _default_models(deficient_fit: DeficientFit) -> tuple[KneeLaxityModel, KneeLaxityModel]:
    calibrated = deficient_fit == "calibrated"
    intact = KneeLaxityModel.fit(
        load_default_laxity("intact"),
        data_offsets=calibrated_data_offsets() if calibrated else None,
    )
    shapes = calibrated_extra_laxity_shapes() if calibrated else None
    deficient = KneeLaxityModel.fit(
        load_default_laxity("deficient"), reference=intact, extra_laxity_shapes=shapes
    )
    return intact, deficient


def default_knee_models(
    *, interpolation: Interpolation = "displacement", deficient_fit: DeficientFit = "calibrated"
) -> dict[str, KneeLaxityModel]:
    """The cadaver C926B_R knees, ``{"intact": ..., "deficient": ...}`` (fitted once, cached).

    Parameters
    ----------
    interpolation:
        Across flexion, see :class:`KneeLaxityModel`.
    deficient_fit:
        ``"calibrated"`` (default): the intact knee is fitted with the data offsets
        :func:`calibrated_data_offsets` (every curve within its data error: zero load between
        the two zero-load readings) and the deficient internal branch at 30/60/90 deg has the
        extra-laxity profile :func:`calibrated_extra_laxity_shapes`, both calibrated jointly
        with the brace against App. J (``docs/calibration.md``); ``"ratio"``: the intact knee
        fitted to the measured data and the ratio-g fit at every angle (``docs/laxity.md``,
        closest to the thesis). Both pass through every FE point and have deficient == intact
        for F <= 0.

    Examples
    --------
    >>> models = default_knee_models()
    >>> float(models["deficient"].ap_displacement_mm(-100.0, 30.0)) == float(
    ...     models["intact"].ap_displacement_mm(-100.0, 30.0))
    True
    """
    if deficient_fit not in ("calibrated", "ratio"):
        raise ValueError(f"deficient_fit must be 'calibrated' or 'ratio', got {deficient_fit!r}")
    intact, deficient = _default_models(deficient_fit)
    if interpolation != "displacement":
        intact, deficient = (
            intact.with_interpolation(interpolation),
            deficient.with_interpolation(interpolation),
        )
    return {"intact": intact, "deficient": deficient}
