"""The injured (ACL-deficient) knee's extra laxity over its healthy reference knee.

Thesis Sec. 3.3.5.1, 3.3.6.1: the deficient knee is the intact reference knee plus extra laxity on
the anterior/internal side only: c_def(F) = c_int(F) * (1 + (g - 1) r(F)) for F > 0, where r ramps
from 0 at zero load to 1 over the first two positive knot intervals and g >= 1 (one number per
angle) is fitted to the anterior/internal data (the single FE point of the cadaver set). For
F <= 0 the deficient tables are copies of the intact ones, so both knees agree exactly there.
An :class:`ExtraLaxityShape` replaces the ratio g by a calibrated profile at chosen angles.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, ClassVar, Final

import numpy as np
from scipy.optimize import minimize_scalar

from kneebrace.datasets import Dof, LaxityData
from kneebrace.errors import DataProblem, KneebraceDataError
from kneebrace.laxity.curve import MonotoneCurve

if TYPE_CHECKING:
    from kneebrace.laxity.knee import KneeLaxityModel

__all__ = [
    "EXTRA_LAXITY_MIN_COMPLIANCE_RATIO",
    "ExtraLaxityShape",
    "extra_laxity_compliance",
]


_MAX_EXTRA_RATIO: Final = 1000.0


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
